"""``quadsim bench linear_mpc``: quadsim's subsystem QPs solved by peers, on exactly the same problems.

The four subsystem states of every control step of one MuJoCo flight along the letters path are
recorded, then each implementation solves exactly those problems in sequence (warm-started from
its own previous solve, as in flight). Every peer is given the same problem as
:class:`~controllers.subsystem_mpc.SubsystemMPC`: the ZOH subsystem model, N, Q, R, the DARE
terminal cost P, the input box, |tilt| <= 0.035 at k = 1..N-1 and the maximal invariant terminal
set at k = N, in deviations from the steady-state target (on the letters path the targets
leave the bounded components and the input at zero, so the bounds do not move; checked per
step). Implementations:

- ``quadsim``: :class:`SubsystemMPC` (condensed QP in the LQR-prestabilized input, proxsuite).
- ``proxsuite-textbook``: the usual condensed QP in the inputs (H = Gamma' Q Gamma + R, g = F dx0
  every step, the input bounds as proxsuite box constraints), same tolerance and recovery as ours.
- ``osqp``: states and inputs as variables with the dynamics as equalities (OSQP's own sparse
  formulation), tilt states rescaled by 1/0.035 (without it OSQP hits its iteration limit and
  breaks |beta| <= 0.035), eps_abs = eps_rel = 1e-6 (its default 1e-3 misses max_du <= 1e-4),
  polishing and warm start on; only l, u change per step (the matrices are set up once).
- ``do-mpc``: a discrete ``LinearModel`` and do-mpc's ``MPC`` (ipopt at do-mpc's defaults, which
  warm-start from the previous primal-dual solution), the cost as ``lterm``/``mterm``, the input
  box as its bounds. do-mpc evaluates its constraints (``set_nl_cons``) at x_k, u_k for
  k = 0..N-1 only and has no polytopic terminal constraint (the source says "TODO: Add terminal
  constraints"); since x_{k+1} = A x_k + B u_k exactly, both the tilt bound at k + 1 and the
  terminal set are written on A x_k + B u_k, the terminal rows multiplied by a time-varying
  parameter that is 1 at k = N-1 and 0 elsewhere. (State bounds on ``_x`` would also bound the
  measured x_0, which MuJoCo's exact kinematics put up to 1.5e-4 rad beyond 0.035: infeasible.)
- ``casadi-opti``: the course's formulation style, CasADi ``Opti`` with the states and inputs
  as decision variables, one constraint per stage, ``opti.solve()`` every step with ipopt at its
  defaults; warm-started with the previous primal solution and multipliers
  (``warm_start_init_point``).

Reported per implementation: the wall time of the four solves of a control step (median, p99,
max over the flight; reading a peer's plan back for the tilt check is not timed), the same as this thread's CPU time (on a shared machine the difference is
time spent waiting for a core), ``max_du`` (the largest |u0 - quadsim's u0| in any of them; <= 1e-4
required), the largest violation of |tilt| <= 0.035 in any plan, and the failed solves.
"""

from __future__ import annotations

import argparse
import time
import warnings
from typing import Protocol

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from proxsuite import proxqp

from controllers.linear_mpc import MergedLinearMPC
from controllers.subsystem_mpc import MPCSettings, SubsystemMPC
from quadsim.plants import make_plant
from quadsim.cli import common
from quadsim.references import LettersPath
from quadsim.runner import simulate

DURATION = 40.0
QUICK_DURATION, QUICK_HORIZON = 3.0, 10  # `--quick`: the first 15 steps, N = 10
_REF_INDEX = {"x": 0, "y": 1, "z": 2, "yaw": 3}



class Peer(Protocol):
    """One implementation's solver of one subsystem's problems."""

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """(first input, solved?) for sub-state x and reference r; the timed part."""

    def plan(self) -> np.ndarray:
        """The last solve's predicted absolute sub-states (N+1, n), read after the timing."""


Problems = list[dict[str, tuple[np.ndarray, float]]]  # per step: subsystem -> (sub-state, reference)


def record_problems(horizon: int, duration: float) -> tuple[MergedLinearMPC, Problems]:
    """Fly the path once; return the controller and, per step, each subsystem's (state, reference)."""
    controller = MergedLinearMPC(common.nominal_quad(), settings=MPCSettings(horizon=horizon))
    run = simulate(make_plant("mujoco"), controller, LettersPath(), duration=duration)
    mpcs = controller.mpcs.items()
    problems = [{name: (x[list(mpc.sub.states)], float(ref[_REF_INDEX[name]])) for name, mpc in mpcs}
                for x, ref in zip(run.x[:-1], run.ref[:-1])]
    return controller, problems


def tilt_rows(mpc: SubsystemMPC) -> list[int]:
    """Indices of the bounded (tilt) states of a subsystem."""
    return [i for i, hi in enumerate(mpc.limits.x_max) if np.isfinite(hi)]


def deviation(mpc: SubsystemMPC, x: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(x - x_s, x_s) for reference r, refusing targets that would move the peers' fixed bounds."""
    xs, us = mpc.target(r)
    if us != 0.0 or np.any(xs[tilt_rows(mpc)] != 0.0) or mpc.target_scale(r) != 1.0:
        raise ValueError(f"subsystem {mpc.sub.name}: the target for r = {r} moves the bounds, "
                         "which the peers' fixed bounds assume it does not")
    return x - xs, xs


class TextbookProxsuite:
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
        tilt = tilt_rows(mpc)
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

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """One step; a failure gets ours' treatment: a fresh solver (its warm start is poisoned)
        and one retry."""
        dx0, xs = deviation(self.mpc, x, r)
        offset = self.D @ dx0
        for _ in range(2):
            self.qp.update(g=self.F @ dx0, l=self.lo - offset, u=self.hi - offset)
            self.qp.solve()
            ok = self.qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
            if ok:
                break
            self.qp = self._build()
        self._last = dx0, xs, self.qp.results.x.copy()
        return float(self._last[2][0]), ok

    def plan(self) -> np.ndarray:
        """The predicted sub-states of the last solve."""
        dx0, xs, du = self._last
        return (self.phi @ dx0 + self.gamma @ du).reshape(-1, self.n) + xs


class SparseOsqp:
    """OSQP on (dx_1..dx_N, dU_0..dU_{N-1}) with the dynamics as equalities (see module doc)."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        import osqp

        a, b, n, N = mpc.A, mpc.B, mpc.sub.nx, mpc.settings.horizon
        tilt = tilt_rows(mpc)
        scale = np.ones(n)
        scale[tilt] = [mpc.limits.x_max[i] for i in tilt]  # x = S x_tilde: the tilt in units of its bound
        s, s_inv = np.diag(scale), np.diag(1 / scale)
        a_t, b_t = s_inv @ a @ s, s_inv @ b
        cost = sp.block_diag([sp.kron(sp.eye(N - 1), s @ mpc.Q @ s), s @ mpc.P @ s, mpc.R * sp.eye(N)],
                             format="csc")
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
        self.hi = np.concatenate([np.zeros(N * n), np.ones(n_tilt), mpc.terminal.h,
                                  np.full(N, mpc.limits.u_max)])
        self.mpc, self.n, self.N, self.s, self.a_t = mpc, n, N, s, a_t
        self.solver = osqp.OSQP()
        self.solver.setup(cost, np.zeros(cost.shape[0]), self.A, self.lo, self.hi, verbose=False,
                          eps_abs=1e-6, eps_rel=1e-6, polishing=True, warm_starting=True, max_iter=4000)

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """One step: only the first dynamics row's bounds (A x_0) change."""
        dx0, xs = deviation(self.mpc, x, r)
        x0_t = np.linalg.solve(self.s, dx0)
        lo, hi = self.lo.copy(), self.hi.copy()
        lo[: self.n] = hi[: self.n] = self.a_t @ x0_t  # first dynamics row: x_1 - B u_0 = A x_0
        self.solver.update(l=lo, u=hi)
        result = self.solver.solve(raise_error=False)  # a failure is counted, not raised
        self._last = dx0, xs, result.x
        return float(result.x[self.N * self.n]), result.info.status_val == 1

    def plan(self) -> np.ndarray:
        """The predicted sub-states of the last solve (scaled back)."""
        dx0, xs, z = self._last
        return np.vstack([dx0, z[: self.N * self.n].reshape(self.N, self.n) @ self.s.T]) + xs


def _quadratic(ca, v, weight: np.ndarray):
    return ca.mtimes([v.T, ca.DM(weight), v])


class DoMpc:
    """do-mpc's linear MPC of one subsystem (see the module docstring for the terminal set)."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        import casadi as ca

        with warnings.catch_warnings():  # do-mpc announces its optional features on import
            warnings.simplefilter("ignore")
            import do_mpc
        # do-mpc calls numpy functions on casadi values, which casadi 3.8 warns about.
        warnings.filterwarnings("ignore", message="\ncasadi: a numpy function", category=FutureWarning)

        n, N, lim = mpc.sub.nx, mpc.settings.horizon, mpc.limits
        model = do_mpc.model.LinearModel("discrete")
        x = model.set_variable("_x", "dx", (n, 1))
        u = model.set_variable("_u", "du", (1, 1))
        model.set_variable("_tvp", "last", (1, 1))
        model.set_rhs("dx", ca.mtimes(ca.DM(mpc.A), x) + ca.mtimes(ca.DM(mpc.B), u))
        model.setup()
        # setup() rebuilds the symbols: the constraints must use the model's own.
        x, u, last = model.x["dx"], model.u["du"], model.tvp["last"]
        nxt = ca.mtimes(ca.DM(mpc.A), x) + ca.mtimes(ca.DM(mpc.B), u)
        ctrl = do_mpc.controller.MPC(model)
        ctrl.settings.n_horizon = N
        ctrl.settings.t_step = mpc.sub.ts
        ctrl.settings.store_full_solution = False
        ctrl.settings.supress_ipopt_output()
        ctrl.set_objective(lterm=_quadratic(ca, x, mpc.Q) + mpc.R * u ** 2, mterm=_quadratic(ca, x, mpc.P))
        ctrl.set_rterm(du=0.0)
        ctrl.bounds["lower", "_u", "du"] = lim.u_min
        ctrl.bounds["upper", "_u", "du"] = lim.u_max
        tilt = tilt_rows(mpc)
        bound = np.array([lim.x_max[i] for i in tilt])
        if tilt:
            ctrl.set_nl_cons("tilt", ca.vertcat(nxt[tilt], -nxt[tilt]), ub=np.concatenate([bound, bound]))
        ctrl.set_nl_cons("terminal", last * ca.mtimes(ca.DM(mpc.terminal.H), nxt), ub=mpc.terminal.h)
        tvp = ctrl.get_tvp_template()
        for k in range(N + 1):
            tvp["_tvp", k, "last"] = 1.0 if k == N - 1 else 0.0
        ctrl.set_tvp_fun(lambda _t: tvp)
        ctrl.setup()
        self.mpc, self.ctrl, self.N, self._started = mpc, ctrl, N, False

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """One ``make_step``; do-mpc warm-starts from its previous solution itself."""
        dx0, xs = deviation(self.mpc, x, r)
        if not self._started:
            self.ctrl.x0 = dx0
            self.ctrl.set_initial_guess()
            self._started = True
        u0 = float(np.asarray(self.ctrl.make_step(dx0.reshape(-1, 1))).ravel()[0])
        self._xs = xs
        return u0, bool(self.ctrl.solver_stats.get("success", False))

    def plan(self) -> np.ndarray:
        """The predicted sub-states of the last ``make_step`` (from do-mpc's solution struct)."""
        states = [np.asarray(self.ctrl.opt_x_num["_x", k, 0, -1]).ravel() for k in range(self.N + 1)]
        return np.array(states) + self._xs


class CasadiOpti:
    """The course's style: CasADi Opti over states and inputs, ipopt, warm-started (module doc)."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        import casadi as ca

        n, N, lim = mpc.sub.nx, mpc.settings.horizon, mpc.limits
        opti = ca.Opti()
        X, U, x0 = opti.variable(n, N + 1), opti.variable(1, N), opti.parameter(n)
        A, B = ca.DM(mpc.A), ca.DM(mpc.B)
        tilt = tilt_rows(mpc)
        bound = ca.DM([lim.x_max[i] for i in tilt])
        opti.subject_to(X[:, 0] == x0)
        cost = 0
        for k in range(N):
            opti.subject_to(X[:, k + 1] == A @ X[:, k] + B @ U[:, k])
            opti.subject_to(opti.bounded(lim.u_min, U[:, k], lim.u_max))
            if k > 0 and tilt:
                opti.subject_to(opti.bounded(-bound, X[tilt, k], bound))
            cost += _quadratic(ca, X[:, k], mpc.Q) + mpc.R * U[:, k] ** 2
        opti.subject_to(ca.mtimes(ca.DM(mpc.terminal.H), X[:, N]) <= ca.DM(mpc.terminal.h))
        opti.minimize(cost + _quadratic(ca, X[:, N], mpc.P))
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 0, "sb": "yes", "warm_start_init_point": "yes"})
        self.mpc, self.opti, self.X, self.U, self.x0 = mpc, opti, X, U, x0

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """``opti.solve()``, then the solution becomes the next initial guess."""
        dx0, xs = deviation(self.mpc, x, r)
        opti = self.opti
        opti.set_value(self.x0, dx0)
        try:
            sol, ok = opti.solve(), True
        except RuntimeError:  # Opti raises when ipopt does not converge; its last iterate is in debug
            sol, ok = opti.debug, False
        opti.set_initial(sol.value_variables())
        opti.set_initial(opti.lam_g, sol.value(opti.lam_g))
        self._last = sol, xs
        return float(sol.value(self.U[0, 0])), ok

    def plan(self) -> np.ndarray:
        """The predicted sub-states of the last solve."""
        sol, xs = self._last
        return np.asarray(sol.value(self.X)).reshape(self.mpc.sub.nx, -1).T + xs


# Peers by implementation name; each needs its optional package (the `bench` extra).
PEERS: dict[str, type[Peer]] = {
    "proxsuite-textbook": TextbookProxsuite,
    "osqp": SparseOsqp,
    "do-mpc": DoMpc,
    "casadi-opti": CasadiOpti,
}


class QuadsimPeer:
    """quadsim's own :class:`SubsystemMPC`, fresh (its own warm start), behind the Peer interface."""

    def __init__(self, mpc: SubsystemMPC) -> None:
        self.mpc = SubsystemMPC(mpc.sub, limits=mpc.limits, settings=mpc.settings)

    def solve(self, x: np.ndarray, r: float) -> tuple[float, bool]:
        """One step; the plan is part of every solve (the controller logs it)."""
        self._last = self.mpc.solve(x, r)
        return self._last.u, not self._last.fallback

    def plan(self) -> np.ndarray:
        """The predicted sub-states of the last solve."""
        return self._last.x_pred


def _measure(peers: dict[str, Peer], controller: MergedLinearMPC, problems: Problems,
             reference: list[dict[str, float]] | None) -> dict:
    """Solve every recorded step with one implementation's subsystem solvers."""
    times, cpu_times, u0s, du, tilt, failed = [], [], [], 0.0, 0.0, 0
    for k, step in enumerate(problems):
        total, cpu, u0_step = 0.0, 0.0, {}
        for name, (x, r) in step.items():
            start, start_cpu = time.perf_counter(), time.thread_time()
            u0, ok = peers[name].solve(x, r)
            total += time.perf_counter() - start
            cpu += time.thread_time() - start_cpu
            plan = peers[name].plan()
            failed += not ok
            u0_step[name] = u0
            if reference is not None:
                du = max(du, abs(u0 - reference[k][name]))
            mpc = controller.mpcs[name]
            for i in tilt_rows(mpc):
                tilt = max(tilt, np.abs(plan[1:, i]).max() - mpc.limits.x_max[i])
        times.append(total * 1e3)
        cpu_times.append(cpu * 1e3)
        u0s.append(u0_step)
    times, cpu_times = np.array(times), np.array(cpu_times)
    return {"median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
            "max_ms": float(times.max()), "cpu_median_ms": float(np.median(cpu_times)),
            "cpu_p99_ms": float(np.percentile(cpu_times, 99)), "max_du": du,
            "max_tilt_violation_rad": max(tilt, 0.0),
            "failed_solves": failed, "u0": u0s}


def bench_linear_mpc(args: argparse.Namespace) -> dict[str, dict]:
    """quadsim's linear MPC against do-mpc, OSQP, CasADi Opti and a textbook QP on the same QPs."""
    quick = getattr(args, "quick", False)
    horizon = QUICK_HORIZON if quick else MPCSettings.horizon
    controller, problems = record_problems(horizon, QUICK_DURATION if quick else DURATION)
    quadsim = {name: QuadsimPeer(mpc) for name, mpc in controller.mpcs.items()}
    ours = _measure(quadsim, controller, problems, None)
    results = {"quadsim": ours}
    for label, peer in PEERS.items():
        try:
            peers = {name: peer(mpc) for name, mpc in controller.mpcs.items()}
        except ImportError as exc:
            results[label] = {"error": f"{exc.name} not installed (pip install -e '.[bench]')"}
            continue
        results[label] = _measure(peers, controller, problems, ours["u0"])
    for row in results.values():
        if "u0" in row:
            del row["u0"]
            row.update(steps=len(problems), horizon=horizon)
    ours["max_du"] = 0.0
    return results

BENCHMARKS = {"linear_mpc": bench_linear_mpc}
