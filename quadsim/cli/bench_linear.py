"""``quadsim bench linear``: the merged linear MPC's speed on the letters path (MuJoCo, no rendering).

Measured over REPEATS fresh 40 s flights (200 control steps each):

- ``4 QPs per step``: ``Diagnostics.solve_ms``, the wall time of the four subsystem solves of one
  control step (targets, bounds, the QP or its exact unconstrained shortcut, the plan);
  targets: median <= 0.3 ms, p99 <= 1 ms.
- ``controller step``: the whole ``MergedLinearMPC.step`` (adds assembling u and the 12-state plan),
  as wall time and as this thread's CPU time: on a shared machine the difference is time spent
  waiting for a core, not work.
- ``closed loop 40 s``: wall time of ``simulate`` on MuJoCo, controller included; target < 1 s.
- ``build``: constructing the controller (DARE, four invariant sets by LPs, condensing, QP setup).

``quadsim bench linear-peers``: the same QPs solved by other formulations and solvers. The four
subsystem states of every control step of one MuJoCo path flight are recorded, then each peer
solves exactly those problems in sequence (warm-started from its previous solve, as in flight):

- ``ours``: :class:`~controllers.subsystem_mpc.SubsystemMPC` (LQR-prestabilized condensed QP).
- ``textbook condensed, proxsuite``: the usual condensed QP in the inputs (H = Gamma' Q Gamma + R,
  g = F dx0 every step, the input bounds as proxsuite box constraints), same constraints and
  tolerance, warm-started from the previous result, duality-gap check on.
- ``sparse OSQP``: states and inputs as variables with the dynamics as equalities (OSQP's own
  formulation), tilt states rescaled by 1/0.035 (without it OSQP hits its iteration limit and
  breaks |beta| <= 0.035), eps_abs = eps_rel = 1e-6, polishing on, warm start on; only l, u
  change per step (the matrices are set up once).

Columns: solve time of the four QPs per step, the largest difference of the first input from
ours, the largest violation of |tilt| <= 0.035 in any plan, and the solves that failed.

Run with one BLAS thread (``quadsim bench`` pins it) on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from proxsuite import proxqp

from controllers.linear_mpc import MergedLinearMPC
from controllers.subsystem_mpc import SubsystemMPC
from quadsim.plants import make_plant
from quadsim.quad import Quad
from quadsim.references import LettersPath
from quadsim.runner import simulate

REPEATS = 5
DURATION = 40.0


class _TimedStep:
    """Wraps a controller and records the wall and CPU time of each ``step`` [ms]."""

    def __init__(self, controller) -> None:
        self.controller, self.name, self.step_ms, self.step_cpu_ms = controller, controller.name, [], []

    def reset(self) -> None:
        self.controller.reset()

    def config(self) -> dict:
        return self.controller.config()

    def step(self, x, ref, t):
        start, start_cpu = time.perf_counter(), time.thread_time()
        command = self.controller.step(x, ref, t)
        self.step_ms.append((time.perf_counter() - start) * 1e3)
        self.step_cpu_ms.append((time.thread_time() - start_cpu) * 1e3)
        return command


def _row(quantity: str, values: np.ndarray, target: str) -> dict:
    return {
        "quantity": quantity,
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
        "unit": "ms" if "loop" not in quantity and "build" not in quantity else "s",
        "target": target,
    }


def bench_linear(args: argparse.Namespace) -> list[dict]:
    """Per-step solve times and closed-loop wall time on the letters path."""
    quad = Quad()
    solve, step, step_cpu, loop, build, solved_by_qp = [], [], [], [], [], 0
    for _ in range(REPEATS):
        start = time.perf_counter()
        controller = _TimedStep(MergedLinearMPC(quad))
        build.append(time.perf_counter() - start)
        plant = make_plant("mujoco")
        start = time.perf_counter()
        run = simulate(plant, controller, LettersPath(), duration=DURATION)
        loop.append(time.perf_counter() - start)
        solve.extend(run.solve_ms)
        step.extend(controller.step_ms)
        step_cpu.extend(controller.step_cpu_ms)
        solved_by_qp += sum(d.iterations > 0 for d in run.diagnostics)
    rows = [
        _row("4 QPs per step", np.array(solve), "median <= 0.3, p99 <= 1"),
        _row("controller step", np.array(step), ""),
        _row("controller step, CPU time", np.array(step_cpu), ""),
        _row("closed loop 40 s (MuJoCo)", np.array(loop), "< 1"),
        _row("build", np.array(build), ""),
    ]
    steps = len(solve)
    rows.append({"quantity": "steps needing proxsuite iterations", "median": solved_by_qp / steps,
                 "p99": None, "max": None, "unit": f"fraction of {steps}", "target": ""})
    return rows


def _record_problems(quad: Quad) -> tuple[MergedLinearMPC, list[dict[str, tuple[np.ndarray, float]]]]:
    """Fly the path once; return the controller and, per step, each subsystem's (state, reference)."""
    controller = MergedLinearMPC(quad)
    run = simulate(make_plant("mujoco"), controller, LettersPath(), duration=DURATION)
    ref_index = {"x": 0, "y": 1, "z": 2, "yaw": 3}
    problems = [
        {name: (x[list(mpc.sub.states)], float(ref[ref_index[name]])) for name, mpc in controller.mpcs.items()}
        for x, ref in zip(run.x[:-1], run.ref[:-1])
    ]
    return controller, problems


def _tilt_rows(mpc: SubsystemMPC) -> list[int]:
    return [i for i, hi in enumerate(mpc.limits.x_max) if np.isfinite(hi)]


class _TextbookProxsuite:
    """min dU' (Gamma' Qbar Gamma + R) dU + 2 dx0' F' dU, state/terminal rows, input box (see module doc)."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        a, b, n, N = mpc.A, mpc.B, mpc.sub.nx, mpc.settings.horizon
        phi = np.vstack([np.linalg.matrix_power(a, k) for k in range(N + 1)])
        gamma = np.zeros(((N + 1) * n, N))
        for k in range(1, N + 1):
            for j in range(k):
                gamma[k * n:(k + 1) * n, j] = (np.linalg.matrix_power(a, k - 1 - j) @ b)[:, 0]
        q_bar = scipy.linalg.block_diag(np.zeros((n, n)), *([mpc.Q] * (N - 1)), mpc.P)
        self.mpc, self.n, self.N, self.phi, self.gamma = mpc, n, N, phi, gamma
        self.H = gamma.T @ q_bar @ gamma + mpc.R * np.eye(N)
        self.F = gamma.T @ q_bar @ phi
        tilt = _tilt_rows(mpc)
        rows = [k * n + i for k in range(1, N) for i in tilt]
        self.C = np.vstack([gamma[rows], mpc.terminal.H @ gamma[N * n:]])
        self.D = np.vstack([phi[rows], mpc.terminal.H @ phi[N * n:]])
        bound = np.array([mpc.limits.x_max[i] for i in tilt] * (N - 1))
        self.lo = np.concatenate([-bound, np.full(len(mpc.terminal.h), -1e20)])
        self.hi = np.concatenate([bound, mpc.terminal.h])
        self.qp = self._build()

    def _build(self) -> proxqp.dense.QP:
        N, lim = self.N, self.mpc.limits
        qp = proxqp.dense.QP(N, 0, len(self.lo), True)
        st = qp.settings
        st.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        st.eps_abs, st.eps_rel, st.check_duality_gap = self.mpc.settings.eps_abs, 0.0, True
        st.eps_duality_gap_abs, st.eps_duality_gap_rel = self.mpc.settings.eps_abs, 0.0
        st.max_iter, st.max_iter_in = 1000, 10
        qp.init(self.H, np.zeros(N), None, None, self.C, self.lo, self.hi,
                l_box=np.full(N, lim.u_min), u_box=np.full(N, lim.u_max))
        qp.solve()
        return qp

    def solve(self, x: np.ndarray, r: float) -> tuple[float, np.ndarray, bool]:
        """(first input, plan's sub-states (N+1, n), solved?); a failure gets ours' treatment:
        a fresh solver (its warm start is poisoned) and one retry."""
        xs, _ = self.mpc.target(r)
        dx0 = x - xs
        offset = self.D @ dx0
        for _ in range(2):
            self.qp.update(g=self.F @ dx0, l=self.lo - offset, u=self.hi - offset)
            self.qp.solve()
            ok = self.qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
            if ok:
                break
            self.qp = self._build()
        du = self.qp.results.x
        plan = (self.phi @ dx0 + self.gamma @ du).reshape(-1, self.n) + xs
        return float(du[0]), plan, ok


class _SparseOsqp:
    """OSQP on (dx_1..dx_N, dU_0..dU_{N-1}) with the dynamics as equalities (see module doc)."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        import osqp

        a, b, n, N = mpc.A, mpc.B, mpc.sub.nx, mpc.settings.horizon
        tilt = _tilt_rows(mpc)
        scale = np.ones(n)
        scale[tilt] = [mpc.limits.x_max[i] for i in tilt]  # x = S x_tilde: the tilt in units of its bound
        s, s_inv = np.diag(scale), np.diag(1 / scale)
        a_t, b_t = s_inv @ a @ s, s_inv @ b
        cost = sp.block_diag([sp.kron(sp.eye(N - 1), s @ mpc.Q @ s), s @ mpc.P @ s, mpc.R * sp.eye(N)], format="csc")
        # Dynamics: x_1 = A x_0 + B u_0 (x_0 enters through the bounds), x_{k+1} - A x_k - B u_k = 0.
        dyn_x = sp.eye(N * n) - sp.kron(sp.eye(N, k=-1), a_t)
        dyn_u = -sp.kron(sp.eye(N), b_t)
        rows = [sp.hstack([dyn_x, dyn_u])]
        pick = np.zeros((len(tilt), n))
        pick[np.arange(len(tilt)), tilt] = 1.0
        rows.append(sp.hstack([sp.kron(sp.eye(N - 1, N), pick), sp.csc_matrix((len(tilt) * (N - 1), N))]))
        term = np.zeros((len(mpc.terminal.h), N * n))
        term[:, (N - 1) * n:] = mpc.terminal.H @ s
        rows.append(sp.hstack([sp.csc_matrix(term), sp.csc_matrix((len(term), N))]))
        rows.append(sp.hstack([sp.csc_matrix((N, N * n)), sp.eye(N)]))
        self.A = sp.vstack(rows, format="csc")
        n_tilt = len(tilt) * (N - 1)
        self.lo = np.concatenate([np.zeros(N * n), -np.ones(n_tilt), np.full(len(term), -np.inf),
                                  np.full(N, mpc.limits.u_min)])
        self.hi = np.concatenate([np.zeros(N * n), np.ones(n_tilt), mpc.terminal.h, np.full(N, mpc.limits.u_max)])
        self.mpc, self.n, self.N, self.s, self.a_t = mpc, n, N, s, a_t
        self.solver = osqp.OSQP()
        self.solver.setup(cost, np.zeros(cost.shape[0]), self.A, self.lo, self.hi, verbose=False,
                          eps_abs=1e-6, eps_rel=1e-6, polishing=True, warm_starting=True, max_iter=4000)

    def solve(self, x: np.ndarray, r: float) -> tuple[float, np.ndarray, bool]:
        xs, _ = self.mpc.target(r)
        x0_t = np.linalg.solve(self.s, x - xs)
        lo, hi = self.lo.copy(), self.hi.copy()
        lo[: self.n] = hi[: self.n] = self.a_t @ x0_t  # first dynamics row: x_1 - B u_0 = A x_0
        self.solver.update(l=lo, u=hi)
        result = self.solver.solve()
        states = result.x[: self.N * self.n].reshape(self.N, self.n) @ self.s.T
        plan = np.vstack([x - xs, states]) + xs
        return float(result.x[self.N * self.n]), plan, result.info.status_val == 1


def bench_linear_peers(args: argparse.Namespace) -> list[dict]:
    """Ours against the textbook condensed QP (proxsuite) and sparse OSQP, on the same recorded QPs."""
    quad = Quad()
    controller, problems = _record_problems(quad)
    ours = {name: SubsystemMPC(mpc.sub, limits=mpc.limits, settings=mpc.settings)
            for name, mpc in controller.mpcs.items()}

    def solve_ours(name, x, r):
        sol = ours[name].solve(x, r)
        return sol.u, sol.x_pred, not sol.fallback

    peers = {"ours (LQR-prestabilized condensed, proxsuite)": solve_ours}
    textbook = {name: _TextbookProxsuite(mpc) for name, mpc in controller.mpcs.items()}
    peers["textbook condensed, proxsuite"] = lambda name, x, r: textbook[name].solve(x, r)
    try:
        sparse = {name: _SparseOsqp(mpc) for name, mpc in controller.mpcs.items()}
    except ImportError:
        sparse = None
    if sparse is not None:
        peers["sparse OSQP, tilt rescaled"] = lambda name, x, r: sparse[name].solve(x, r)
    reference = [{name: ours[name].solve(x, r).u for name, (x, r) in step.items()} for step in problems]
    rows = []
    for label, solve in peers.items():
        times, du, tilt, failed = [], 0.0, 0.0, 0
        for step, ref_u in zip(problems, reference):
            total = 0.0
            for name, (x, r) in step.items():
                start = time.perf_counter()
                u0, plan, ok = solve(name, x, r)
                total += time.perf_counter() - start
                failed += not ok
                du = max(du, abs(u0 - ref_u[name]))
                for i in _tilt_rows(controller.mpcs[name]):
                    tilt = max(tilt, np.abs(plan[1:, i]).max() - controller.mpcs[name].limits.x_max[i])
            times.append(total * 1e3)
        times = np.array(times)
        rows.append({"solver": label, "median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
                     "max_ms": float(times.max()), "max_du0_vs_ours": du, "max_tilt_violation_rad": max(tilt, 0.0),
                     "failed_solves": failed})
    if sparse is None:
        rows.append({"solver": "sparse OSQP: not installed (pip install -e '.[bench]')", "median_ms": None,
                     "p99_ms": None, "max_ms": None, "max_du0_vs_ours": None, "max_tilt_violation_rad": None,
                     "failed_solves": None})
    return rows


BENCHMARKS = {"linear": bench_linear, "linear-peers": bench_linear_peers}
