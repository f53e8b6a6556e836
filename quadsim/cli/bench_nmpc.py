"""``quadsim bench nmpc nmpc_step``: NMPC solve time per step, ours against do-mpc, in one run.

Every controller flies the same problem on the MuJoCo plant: the letters path (45 s, 225
steps; ``nmpc``) or a step from rest to (1, 1, 1) m (10 s; ``nmpc_step``), with the same
prediction model (RK4 of the course f over Ts = 0.2 s), horizon N = 40, cost and thrust bounds. The time per step is the wall time of the controller's optimization
(everything the controller does to turn a measured state into thrusts). One-time costs
(building the solver, compiling) are reported in their own columns, never in the per-step
numbers. Run with one BLAS thread (``quadsim bench`` pins it) on an otherwise idle machine;
compare ratios within one run.

do-mpc's configuration (fair, documented): a ``discrete`` model whose update is the same RK4
step (so no collocation, the same NLP), ``n_horizon`` 40, ``t_step`` 0.2, the same stage cost as
``lterm`` and ``mterm`` (do-mpc's lterm also weighs x_0, a constant), thrust bounds only, the
reference as a time-varying parameter held over the horizon, ``store_full_solution`` off, ipopt
with tol 1e-3 and ``warm_start_init_point`` as for our baseline (do-mpc warm-starts from its
previous, unshifted primal-dual solution). do-mpc bounds states only up to step N-1 unless its
terminal bounds are set; this problem has no state bounds, so that difference does not arise.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings

import numpy as np

from controllers.nmpc import NmpcSettings, NonlinearMPC
from controllers.nmpc_model import Weights, discrete_model, reference_selector, stage_cost_diagonal
from quadsim.plants import make_plant
from quadsim.cli import common
from quadsim.quad import Quad
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import Command, Diagnostics, Run, WallClock, simulate

PATH_DURATION = 45.0
STEP_DURATION = 10.0


class DoMpcController:
    """do-mpc's NMPC on our problem (see the module docstring), as a runner Controller."""

    name = "do-mpc"

    def __init__(self, quad: Quad, *, horizon: int = 40, ts: float = 0.2, weights: Weights = Weights()) -> None:
        import casadi as ca

        with warnings.catch_warnings():  # do-mpc announces its optional features on import
            warnings.simplefilter("ignore")
            import do_mpc
        # do-mpc calls numpy functions on casadi values, which casadi 3.8 warns about once.
        warnings.filterwarnings("ignore", message="\ncasadi: a numpy function", category=FutureWarning)

        start = time.perf_counter()
        p = quad.params
        _, self.u_trim = quad.trim()
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", (12, 1))
        u = model.set_variable("_u", "u", (4, 1))
        ref = model.set_variable("_tvp", "ref", (4, 1))
        model.set_rhs("x", discrete_model(p, ts)(x, u))
        model.setup()
        q, r = stage_cost_diagonal(weights)
        dx = x - ca.mtimes(ca.DM(reference_selector()), ref)
        state_cost = ca.dot(ca.DM(q), dx ** 2)
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = horizon
        mpc.settings.t_step = ts
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
            "ipopt.tol": 1e-3, "ipopt.warm_start_init_point": "yes",
        }
        mpc.set_objective(lterm=state_cost + ca.dot(ca.DM(r), (u - ca.DM(self.u_trim)) ** 2), mterm=state_cost)
        mpc.set_rterm(u=0.0)
        mpc.bounds["lower", "_u", "u"] = p.u_min
        mpc.bounds["upper", "_u", "u"] = p.u_max
        self._tvp = mpc.get_tvp_template()
        self._ref = np.zeros(4)
        self._horizon = horizon

        def tvp_fun(_t):
            for k in range(horizon + 1):
                self._tvp["_tvp", k, "ref"] = self._ref
            return self._tvp

        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        self._mpc = mpc
        self.build_s = time.perf_counter() - start
        self._started = False

    def reset(self) -> None:
        self._started = False

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        with WallClock() as clock:
            if not self._started:
                self._mpc.x0 = x
                self._mpc.u0 = self.u_trim
                self._mpc.set_initial_guess()
                self._started = True
            self._ref = np.asarray(ref, dtype=float)
            u = np.asarray(self._mpc.make_step(np.asarray(x, dtype=float).reshape(-1, 1))).ravel()
        stats = self._mpc.solver_stats
        ok = bool(stats.get("success", False))
        return Command(u, Diagnostics(solve_ms=clock.ms, status="solved" if ok else str(stats.get("return_status")),
                                      iterations=int(stats.get("iter_count", 0)), fallback=not ok))

    def config(self) -> dict:
        return {"kind": "do-mpc", "horizon": self._horizon}


QUICK_DURATION, QUICK_HORIZON = 2.0, 10  # `--quick`: 10 steps, N = 10, no compiler


def fly(controller, reference, duration: float) -> Run:
    """``controller`` along ``reference`` on the MuJoCo plant for ``duration`` seconds."""
    return simulate(make_plant("mujoco"), controller, reference, duration=duration)


def timing(run: Run) -> dict:
    """Per-step solve time (median, p99, max) [ms], tracking and how the run ended."""
    s = run.summary()
    return {
        "median_ms": s["solve_ms_median"],
        "p99_ms": s["solve_ms_p99"],
        "max_ms": s["solve_ms_max"],
        "rmse_m": s.get("path_rmse_m"),
        "final_error_m": s.get("final_position_error_m"),
        "fallbacks": s["fallbacks"],
        "status": s["status"],
    }


def _compiled_nmpc(quad: Quad, horizon: int) -> tuple[NonlinearMPC, float]:
    """The fast NMPC with its model compiled into an empty cache (so the compile is timed),
    then built again from that cache; returns the cached one and the compile time [s]."""
    previous = os.environ.get("QUADSIM_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["QUADSIM_CACHE"] = cache
        try:
            cold = NonlinearMPC(quad, NmpcSettings(horizon=horizon, compile_model=True))
            cached = NonlinearMPC(quad, NmpcSettings(horizon=horizon, compile_model=True))
        finally:
            if previous is None:
                os.environ.pop("QUADSIM_CACHE")
            else:
                os.environ["QUADSIM_CACHE"] = previous
    return cached, cold.compile_s


def nmpc_controllers(quad: Quad, *, horizon: int, compiled: bool) -> dict[str, tuple[object, float]]:
    """Implementation name -> (controller, compile time [s]); do-mpc only when installed."""
    out: dict[str, tuple[object, float]] = {
        "quadsim": (NonlinearMPC(quad, NmpcSettings(horizon=horizon)), 0.0)}
    if compiled:
        out["quadsim-compiled"] = _compiled_nmpc(quad, horizon)
    out["quadsim-ipopt"] = (NonlinearMPC(quad, NmpcSettings(horizon=horizon, solver="ipopt")), 0.0)
    try:
        out["do-mpc"] = (DoMpcController(quad, horizon=horizon), 0.0)
    except ImportError:
        pass
    return out


def _compare(args: argparse.Namespace, reference, duration: float) -> dict[str, dict]:
    """Fast path (no compiler, and compiled), ipopt baseline and do-mpc on one reference."""
    quick = getattr(args, "quick", False)
    horizon = QUICK_HORIZON if quick else NmpcSettings.horizon
    duration = QUICK_DURATION if quick else duration
    results = {}
    controllers = nmpc_controllers(common.nominal_quad(), horizon=horizon, compiled=not quick)
    for name, (controller, compile_s) in controllers.items():
        results[name] = {**timing(fly(controller, reference, duration)), "build_s": controller.build_s,
                         "compile_s": compile_s}
    if "do-mpc" not in results:
        results["do-mpc"] = {"error": "do-mpc not installed (pip install -e '.[bench]')"}
    do_mpc_ms = results["do-mpc"].get("median_ms")
    for row in results.values():
        if do_mpc_ms and "median_ms" in row:
            row["do_mpc_over_this"] = do_mpc_ms / row["median_ms"]
    return results


def bench_nmpc_path(args: argparse.Namespace) -> dict[str, dict]:
    """The letters path, 45 s (225 steps)."""
    return _compare(args, LettersPath(), PATH_DURATION)


def bench_nmpc_step(args: argparse.Namespace) -> dict[str, dict]:
    """A simple reference: from rest at the origin to (1, 1, 1) m, 10 s (50 steps)."""
    return _compare(args, ConstantReference((1.0, 1.0, 1.0, 0.0), name="step"), STEP_DURATION)


BENCHMARKS = {"nmpc": bench_nmpc_path, "nmpc_step": bench_nmpc_step}
