"""Nonlinear MPC on the full 12-state model (report section 6).

The prediction model is the ONE dynamics definition of :mod:`quadsim.dynamics` (course
kinematics by default, ``rigid`` selectable) evaluated with CasADi symbols and discretized by
RK4 over Ts; the problem is stated in :mod:`controllers.nmpc_model`. Two solver paths:

* ``fast`` (default): real-time iteration with hpipm (:mod:`controllers.nmpc_rti`), about
  1.5-2 ms per step here with no compiler, tracking the letters path as well as the converged
  solution;
* ``ipopt``: the course's baseline, Opti + ipopt with tol 1e-3 (:mod:`controllers.nmpc_ipopt`).

A failed solve never stops the flight. The controller then applies the previous plan shifted
by one step (the plan's next input) for up to ``fallback_plan_steps`` consecutive failures, and
after that (or before any plan exists) the saturated LQR law of the hover linearization with
the NMPC's own weights, which feeds back the measured state instead of replaying an open-loop
plan that drifts from it. Such a step is marked ``fallback`` with the solver's reason and what
was applied; the run summary counts them.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Literal

import numpy as np
import scipy.linalg

from controllers.nmpc_ipopt import IpoptSolver
from controllers.nmpc_model import Weights, discrete_model
from controllers.nmpc_rti import RtiSolver
from controllers.nmpc_solution import Plan
from quadsim.dynamics import KINEMATICS, Kinematics
from quadsim import state as S
from quadsim.quad import Quad, c2d
from quadsim.runner import Command, Diagnostics, WallClock

SolverName = Literal["fast", "ipopt"]
SOLVERS: tuple[str, ...] = ("fast", "ipopt")
DEFAULT_HORIZON = 40


@dataclasses.dataclass(frozen=True)
class NmpcSettings:
    """Settings of the nonlinear MPC (defaults: the report's).

    Attributes:
        horizon: N, prediction steps (the report used 40).
        ts: control period and RK4 step [s].
        kinematics: attitude kinematics of the prediction model, ``course`` or ``rigid``.
        weights: cost weights (position 10, velocity 5, input 2 on the deviation from trim).
        solver: ``fast`` (real-time iteration with hpipm) or ``ipopt`` (Opti, the baseline).
        tilt_limit: soft limit on |roll| and |pitch| [rad] with a slack penalty, or None (the
            default: the NMPC needs no angle limits, they only served the linearization).
        rk4_substeps: RK4 steps per Ts in the prediction model (the report: 1).
        sqp_iterations: fast path only: SQP iterations per step (1 = real-time iteration).
        compile_model: fast path only: compile the model's Jacobians with gcc (cached under
            ~/.cache/quadsim; the first build takes seconds).
        ipopt_tol: ipopt path only: convergence tolerance (the course: 1e-3).
        fallback_plan_steps: consecutive failed solves flown on the shifted previous plan before
            the saturated LQR takes over (5 steps = 1 s of open loop at Ts = 0.2 s).
    """

    horizon: int = DEFAULT_HORIZON
    ts: float = 0.2
    kinematics: Kinematics = "course"
    weights: Weights = Weights()
    solver: SolverName = "fast"
    tilt_limit: float | None = None
    rk4_substeps: int = 1
    sqp_iterations: int = 1
    compile_model: bool = False
    ipopt_tol: float = 1e-3
    fallback_plan_steps: int = 5

    def __post_init__(self) -> None:
        if self.fallback_plan_steps < 0:
            raise ValueError(f"fallback_plan_steps must be >= 0, got {self.fallback_plan_steps}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1 step, got {self.horizon}")
        if not self.ts > 0:
            raise ValueError(f"ts must be > 0 s, got {self.ts}")
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, got {self.kinematics!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.tilt_limit is not None and not self.tilt_limit > 0:
            raise ValueError(f"tilt_limit must be > 0 rad or None, got {self.tilt_limit}")
        if self.tilt_limit is not None and self.horizon < 2:
            raise ValueError("a tilt limit needs a horizon of at least 2 steps")


class NonlinearMPC:
    """Nonlinear MPC on the full model; implements the runner's Controller protocol.

    Args:
        quad: the controller's (nominal) model: parameters and trim.
        settings: see :class:`NmpcSettings`.
    """

    def __init__(self, quad: Quad, settings: NmpcSettings = NmpcSettings()) -> None:
        self.quad, self.settings = quad, settings
        p = quad.params
        _, self.u_trim = quad.trim()
        self.u_min, self.u_max = np.asarray(p.u_min), np.asarray(p.u_max)
        model = discrete_model(p, settings.ts, kinematics=settings.kinematics, substeps=settings.rk4_substeps)
        common = dict(horizon=settings.horizon, weights=settings.weights, tilt_limit=settings.tilt_limit)
        if settings.solver == "fast":
            self.solver = RtiSolver(model, self.u_trim, self.u_min, self.u_max, **common,
                                    sqp_iterations=settings.sqp_iterations,
                                    compile_model=settings.compile_model)
        else:
            self.solver = IpoptSolver(model, self.u_trim, self.u_min, self.u_max, **common,
                                      tol=settings.ipopt_tol)
        self.lqr_gain = hover_lqr_gain(quad, settings.ts, settings.weights)
        self.name = f"nmpc-{settings.solver}"
        self.reset()

    @property
    def build_s(self) -> float:
        """One-time cost of building the solver [s] (compiling excluded)."""
        return self.solver.build_s

    @property
    def compile_s(self) -> float:
        """One-time cost of compiling the model [s] (0 without a compiler or from the cache)."""
        return self.solver.compile_s

    def reset(self) -> None:
        self.solver.reset()
        self._plan: Plan | None = None
        self._failures = 0  # consecutive failed solves

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        """Rotor thrusts (4,) for measured state x (12,) and reference (x, y, z, yaw) at t [s]."""
        with WallClock() as clock:
            result = self.solver.solve(x, ref)
        if result.ok:
            self._plan, self._failures, status = result.plan, 0, result.status
            flown = self._plan
        else:
            self._failures += 1
            if self._plan is not None and self._failures <= self.settings.fallback_plan_steps:
                self._plan, how = self._plan.shifted(), "shifted plan"
                flown = self._plan
            else:  # no plan left to replay: the LQR from now until a solve succeeds
                self._plan, how = None, "saturated LQR"
                flown = self._lqr_plan(np.asarray(x, dtype=float), np.asarray(ref, dtype=float))
            status = f"fallback ({how}): {result.status}"
        # The solvers keep u within the bounds up to their tolerances; clip the last 1e-9.
        u = np.clip(flown.u[0], self.u_min, self.u_max)
        return Command(u, Diagnostics(solve_ms=clock.ms, status=status, iterations=result.iterations,
                                      predicted=flown.x.copy(), fallback=not result.ok))

    def lqr_input(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The saturated hover LQR law: u = clip(u_trim - K (x - x_ref), u_min, u_max)."""
        x_ref = np.zeros(S.NX)
        x_ref[S.POS], x_ref[S.GAMMA] = ref[:3], ref[3]
        return np.clip(self.u_trim - self.lqr_gain @ (x - x_ref), self.u_min, self.u_max)

    def _lqr_plan(self, x: np.ndarray, ref: np.ndarray) -> Plan:
        """The saturated LQR's input now; the plan holds it (the LQR predicts nothing)."""
        n = self.settings.horizon
        return Plan(x=np.tile(x, (n + 1, 1)), u=np.tile(self.lqr_input(x, ref), (n, 1)))

    def config(self) -> dict:
        s = self.settings
        return {
            "kind": "nmpc", "solver": s.solver, "solver_path": self.solver.name, "horizon": s.horizon,
            "ts": s.ts, "kinematics": s.kinematics, "weights": dataclasses.asdict(s.weights),
            "tilt_limit": s.tilt_limit, "rk4_substeps": s.rk4_substeps,
            "sqp_iterations": s.sqp_iterations, "compile_model": s.compile_model, "ipopt_tol": s.ipopt_tol,
            "fallback_plan_steps": s.fallback_plan_steps,
            "u_trim": self.u_trim.tolist(),
        }


def hover_lqr_gain(quad: Quad, ts: float, weights: Weights) -> np.ndarray:
    """K (4, 12) of the discrete LQR at hover with the NMPC's stage weights (its fallback law).

    The angles and rates are unweighted, as in the NMPC's cost; they are detectable through the
    positions, so the DARE has its stabilizing solution.
    """
    a, b = c2d(*quad.linearize(), ts)
    q = np.zeros(S.NX)
    q[S.POS], q[S.VEL], q[S.GAMMA] = weights.position, weights.velocity, weights.yaw
    r = weights.input * np.eye(S.NU)
    p = scipy.linalg.solve_discrete_are(a, b, np.diag(q), r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


def from_cli(quad: Quad, args: argparse.Namespace) -> NonlinearMPC:
    """The NMPC that ``quadsim fly --controller nmpc`` asks for.

    Reads --solver, --horizon, --ts, --nmpc-kinematics, --tilt-limit and --nmpc-compile.
    """
    horizon = getattr(args, "horizon", None)
    settings = NmpcSettings(
        horizon=DEFAULT_HORIZON if horizon is None else horizon,
        ts=getattr(args, "ts", 0.2),
        kinematics=getattr(args, "nmpc_kinematics", None) or quad.kinematics,
        solver=getattr(args, "solver", "fast"),
        tilt_limit=getattr(args, "tilt_limit", None),
        compile_model=getattr(args, "nmpc_compile", False),
    )
    return NonlinearMPC(quad, settings)

