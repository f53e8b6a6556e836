"""The NMPC's baseline path, as in the course: CasADi Opti with ipopt (tol 1e-3).

The same multiple-shooting problem as the fast path (:mod:`controllers.nmpc_model`), solved to
convergence each step. Warm start: the previous solution's states, inputs and constraint
multipliers, shifted by one step, with ipopt's ``warm_start_init_point``. ``expand`` turns
the MX graph into SX, which makes ipopt's function evaluations several times faster.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from controllers.nmpc_model import Weights, reference_selector, stage_cost_diagonal, tilt_rows
from controllers.nmpc_solution import Plan, SolveResult
from quadsim import state as S

# ipopt statuses whose point is a usable solution.
IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class IpoptSolver:
    """Converged NMPC with Opti + ipopt.

    Args:
        model: the prediction model F(x, u) -> x_next over one step (CasADi SX function).
        u_trim: trim thrusts u_s (4,).
        u_min, u_max: rotor thrust bounds (4,).
        horizon: N, steps in the horizon.
        weights: the cost weights.
        tilt_limit: soft limit on |alpha|, |beta| [rad], or None for none.
        tol: ipopt's convergence tolerance (the course used 1e-3).
        max_iter: ipopt's iteration limit; reaching it counts as a failure.
    """

    name = "opti-ipopt"

    def __init__(
        self,
        model: ca.Function,
        u_trim: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
        *,
        horizon: int,
        weights: Weights,
        tilt_limit: float | None = None,
        tol: float = 1e-3,
        max_iter: int = 200,
    ) -> None:
        start = time.perf_counter()
        n = horizon
        self.horizon, self.u_trim = n, np.asarray(u_trim, dtype=float)
        opti = ca.Opti()
        self._X = opti.variable(S.NX, n + 1)
        self._U = opti.variable(S.NU, n)
        self._x0 = opti.parameter(S.NX)
        self._ref = opti.parameter(4)
        q, r = stage_cost_diagonal(weights)
        x_ref = ca.mtimes(ca.DM(reference_selector()), self._ref)
        dx = self._X[:, 1:] - ca.repmat(x_ref, 1, n)
        du = self._U - ca.repmat(ca.DM(self.u_trim), 1, n)
        cost = ca.sum2(ca.mtimes(ca.DM(q).T, dx ** 2)) + ca.sum2(ca.mtimes(ca.DM(r).T, du ** 2))

        # Constraint order fixes the layout of lam_g, which the warm start shifts.
        opti.subject_to(self._X[:, 0] == self._x0)
        opti.subject_to(self._X[:, 1:] == model.map(n)(self._X[:, :-1], self._U))
        opti.subject_to(opti.bounded(ca.repmat(ca.DM(u_min), 1, n), self._U, ca.repmat(ca.DM(u_max), 1, n)))
        blocks = [(S.NX, 1), (S.NX, n), (S.NU, n)]
        if tilt_limit is not None:
            slack = opti.variable(1, n - 1)
            tilt = ca.mtimes(ca.DM(tilt_rows()), self._X[:, 1:n])
            opti.subject_to(tilt <= tilt_limit + ca.repmat(slack, 4, 1))
            opti.subject_to(slack >= 0)
            cost += weights.tilt_slack * ca.sumsqr(slack)
            blocks += [(4, n - 1), (1, n - 1)]
        opti.minimize(cost)
        opti.solver("ipopt", {"expand": True, "print_time": False}, {
            "tol": tol, "max_iter": max_iter, "print_level": 0, "sb": "yes",
            "warm_start_init_point": "yes",
        })
        self._opti = opti
        self._lam_shift = _shift_index(blocks)
        # Opti builds (and expands) the NLP at its first solve: pay that here, with a hover
        # problem, so that it counts as build time and not as the first step's solve time.
        self.reset()
        self.solve(np.zeros(S.NX), np.zeros(4))
        self.reset()
        self.build_s = time.perf_counter() - start
        self.compile_s = 0.0

    def reset(self) -> None:
        """Forget the warm start; the next solve starts from hover at the measured state."""
        self._guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def solve(self, x: np.ndarray, ref: np.ndarray) -> SolveResult:
        """One control step from measured state x (12,) towards ref (x, y, z, yaw)."""
        opti, n = self._opti, self.horizon
        x = np.asarray(x, dtype=float)
        if self._guess is None:
            xs, us, lam = np.tile(x[:, None], (1, n + 1)), np.tile(self.u_trim[:, None], (1, n)), None
        else:
            xs, us, lam = self._guess
            xs = np.hstack([xs[:, 1:], xs[:, -1:]])
            us = np.hstack([us[:, 1:], us[:, -1:]])
            lam = lam[self._lam_shift]
        xs[:, 0] = x
        opti.set_value(self._x0, x)
        opti.set_value(self._ref, np.asarray(ref, dtype=float)[:4])
        opti.set_initial(self._X, xs)
        opti.set_initial(self._U, us)
        if lam is not None:
            opti.set_initial(opti.lam_g, lam)
        # Until a solve succeeds the warm start is this shifted guess (see RtiSolver.solve).
        self._guess = (xs, us, lam if lam is not None else np.zeros(opti.ng))
        try:
            # solve_limited: a non-converged ipopt returns its point instead of raising.
            sol = opti.solve_limited()
            stats = opti.stats()
        except RuntimeError as exc:  # e.g. NaN in a function evaluation
            return SolveResult(None, f"ipopt error: {exc}".splitlines()[0], 0)
        status, iterations = str(stats.get("return_status")), int(stats.get("iter_count", 0))
        if status not in IPOPT_OK:
            return SolveResult(None, f"ipopt: {status}", iterations)
        xs, us = np.asarray(sol.value(self._X)), np.asarray(sol.value(self._U)).reshape(S.NU, n)
        self._guess = (xs, us, np.asarray(sol.value(opti.lam_g)).ravel())
        return SolveResult(Plan(x=xs.T, u=us.T), "solved", iterations)


def _shift_index(blocks: list[tuple[int, int]]) -> np.ndarray:
    """Gather index shifting constraint multipliers one stage forward, block by block.

    Each block is (rows per stage, stages), stored stage-major; a block of one stage keeps its
    values, otherwise stage k takes stage k+1's and the last stage repeats.
    """
    index, start = [], 0
    for rows, stages in blocks:
        for k in range(stages):
            src = min(k + 1, stages - 1)
            index.extend(start + src * rows + np.arange(rows))
        start += rows * stages
    return np.asarray(index, dtype=int)
