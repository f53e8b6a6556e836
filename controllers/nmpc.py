"""Nonlinear MPC on the full 12-state model (report section 6).

The prediction model is the ONE dynamics definition of :mod:`quadsim.dynamics` (course
kinematics by default, ``rigid`` selectable) evaluated with CasADi symbols and discretized by
RK4 over Ts; the problem is stated in :mod:`controllers.nmpc_model`. Two solver paths:

* ``fast`` (default): real-time iteration with hpipm (:mod:`controllers.nmpc_rti`), about
  1.5-2 ms per step here with no compiler, tracking the letters path as well as the converged
  solution;
* ``ipopt``: the course's baseline, Opti + ipopt with tol 1e-3 (:mod:`controllers.nmpc_ipopt`).

A failed solve never stops the flight: the controller then applies the previous plan shifted
by one step (the plan's next input), marks the step ``fallback`` with the solver's reason, and
the run summary counts such steps.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Literal

import numpy as np

from controllers.nmpc_ipopt import IpoptSolver
from controllers.nmpc_model import Weights, discrete_model
from controllers.nmpc_rti import RtiSolver
from controllers.nmpc_solution import Plan
from quadsim.dynamics import KINEMATICS, Kinematics
from quadsim.quad import Quad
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

    def __post_init__(self) -> None:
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

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        """Rotor thrusts (4,) for measured state x (12,) and reference (x, y, z, yaw) at t [s]."""
        with WallClock() as clock:
            result = self.solver.solve(x, ref)
        if result.ok:
            self._plan = result.plan
            fallback = False
        else:
            self._plan = self._fallback_plan(np.asarray(x, dtype=float))
            fallback = True
        # The solvers keep u within the bounds up to their tolerances; clip the last 1e-9.
        u = np.clip(self._plan.u[0], self.u_min, self.u_max)
        status = result.status if result.ok else f"fallback (shifted plan): {result.status}"
        return Command(u, Diagnostics(solve_ms=clock.ms, status=status, iterations=result.iterations,
                                      predicted=self._plan.x.copy(), fallback=fallback))

    def _fallback_plan(self, x: np.ndarray) -> Plan:
        """The previous plan one step on; before any plan exists, hover thrust at x."""
        if self._plan is not None:
            return self._plan.shifted()
        n = self.settings.horizon
        return Plan(x=np.tile(x, (n + 1, 1)), u=np.tile(self.u_trim, (n, 1)))

    def config(self) -> dict:
        s = self.settings
        return {
            "kind": "nmpc", "solver": s.solver, "solver_path": self.solver.name, "horizon": s.horizon,
            "ts": s.ts, "kinematics": s.kinematics, "weights": dataclasses.asdict(s.weights),
            "tilt_limit": s.tilt_limit, "rk4_substeps": s.rk4_substeps,
            "sqp_iterations": s.sqp_iterations, "compile_model": s.compile_model, "ipopt_tol": s.ipopt_tol,
            "u_trim": self.u_trim.tolist(),
        }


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

