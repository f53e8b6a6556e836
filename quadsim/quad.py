"""The course's analytic quadcopter: trim, linearization, decomposition and discretization.

Names follow the course hand-out (``quad.trim()``, ``quad.linearize()``, ``quad.decompose()``)
so that users of the course feel at home.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np
import scipy.linalg
import scipy.optimize

from quadsim import state as S
from quadsim.dynamics import Kinematics, dynamics
from quadsim.errors import ModelError, TrimError
from quadsim.params import QuadParams, load_model, params_from_model


@dataclasses.dataclass(frozen=True)
class Subsystem:
    """One single-input linear subsystem of the decomposed hover model.

    Attributes:
        name: ``"x"``, ``"y"``, ``"z"`` or ``"yaw"``.
        states: indices into the 12-state, in course order.
        direction: T_i (4,): rotor thrust pattern of the subsystem input, u = u_s + T_i' v.
        A, B: continuous-time model of the sub-state (n, n) and (n, 1).
        C: (1, n) output row (the tracked position or yaw).
        ts: sampling period [s] of ``Ad``/``Bd``, or None when not discretized.
        Ad, Bd: zero-order-hold discretization at ``ts``.
    """

    name: str
    states: tuple[int, ...]
    direction: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ts: float | None = None
    Ad: np.ndarray | None = None
    Bd: np.ndarray | None = None

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(S.STATE_NAMES[i] for i in self.states)

    def discretize(self, ts: float) -> "Subsystem":
        """Zero-order-hold discretization with period ts [s]."""
        ad, bd = c2d(self.A, self.B, ts)
        return dataclasses.replace(self, ts=ts, Ad=ad, Bd=bd)


def c2d(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization: expm([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]]."""
    if ts <= 0:
        raise ValueError(f"sampling period must be > 0 s, got {ts}")
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a, b
    phi = scipy.linalg.expm(block * ts)
    return phi[:n, :n], phi[:n, n:]


# The course's unscaled thrust combinations per subsystem, and the output state each tracks.
SUBSYSTEM_DIRECTIONS: dict[str, tuple[tuple[float, ...], int]] = {
    "x": ((-1.0, 0.0, 1.0, 0.0), S.X),
    "y": ((0.0, 1.0, 0.0, -1.0), S.Y),
    "z": ((1.0, 1.0, 1.0, 1.0), S.Z),
    "yaw": ((-1.0, 1.0, -1.0, 1.0), S.GAMMA),
}


class Quad:
    """The quadcopter as the course's analytic model, with parameters read from the MJCF.

    Args:
        model: a compiled MjModel, a path to an MJCF, or None for models/scene.xml.
        kinematics: ``"course"`` (theta_dot = omega) or ``"rigid"`` (exact Euler rates).
        payload: extra mass [kg] carried at the centre of mass.
    """

    def __init__(
        self,
        model: mujoco.MjModel | str | Path | None = None,
        *,
        kinematics: Kinematics = "course",
        payload: float = 0.0,
    ) -> None:
        if not isinstance(model, mujoco.MjModel):
            model = load_model(model)
        self.model = model
        self.kinematics = kinematics
        params = params_from_model(model)
        self.params: QuadParams = params.with_payload(payload) if payload else params

    @classmethod
    def from_params(cls, params: QuadParams, *, kinematics: Kinematics = "course") -> "Quad":
        """A Quad with given parameters (no MJCF attached)."""
        quad = cls.__new__(cls)
        quad.model, quad.kinematics, quad.params = None, kinematics, params
        return quad

    def f(self, x, u):
        """Continuous dynamics x_dot = f(x, u) (numpy clips u; CasADi does not)."""
        return dynamics(x, u, self.params, self.kinematics)

    @cached_property
    def _jacobians(self) -> ca.Function:
        x, u = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
        xdot = dynamics(x, u, self.params, self.kinematics)
        return ca.Function("jac_f", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])

    def trim(self, x_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Find a hover equilibrium (x_s, u_s) with f(x_s, u_s) = 0 numerically.

        Solves f(x_s, u) = 0 for u within the rotor limits. Any position and yaw are equilibria;
        by default the state is the origin.

        Raises:
            TrimError: when no thrust within the rotor limits balances gravity.
        """
        x_s = np.zeros(S.NX) if x_s is None else np.asarray(x_s, dtype=float)
        p = self.params
        # Bounded least squares on f itself: nothing about the answer (symmetry, which rows of f
        # depend on u) is assumed; the start is the middle of the rotor range.
        result = scipy.optimize.least_squares(
            lambda u: dynamics(x_s, u, p, self.kinematics),
            x0=(np.asarray(p.u_min) + np.asarray(p.u_max)) / 2,
            jac=lambda u: np.asarray(self._jacobians(x_s, u)[1]),
            bounds=(p.u_min, p.u_max),
            xtol=1e-15, ftol=1e-15, gtol=1e-15,
        )
        residual = float(np.abs(dynamics(x_s, result.x, p, self.kinematics)).max())
        if residual > 1e-9:
            needed = p.mass * p.gravity
            available = float(np.sum(p.thrust_gain * p.u_max))
            raise TrimError(
                f"no hover trim: gravity needs {needed:.3g} of thrust, the rotors give at most "
                f"{available:.3g} (residual {residual:.2g}); lower the mass/payload or raise ctrlrange"
            )
        return x_s, result.x

    def linearize(self, x_s: np.ndarray | None = None, u_s: np.ndarray | None = None):
        """Continuous Jacobians (A (12, 12), B (12, 4)) of f at (x_s, u_s), by CasADi AD.

        Defaults to the trim point.
        """
        if x_s is None or u_s is None:
            x_s, u_s = self.trim()
        a, b = self._jacobians(x_s, u_s)
        return np.asarray(a), np.asarray(b)

    def decompose(self, ts: float | None = 0.2) -> dict[str, Subsystem]:
        """Split the hover linearization into the course's subsystems x, y, z and yaw.

        Each subsystem's states are found from the structure of (A, B T_i'), not written in:
        the states its input reaches. Raises ModelError when an input direction leaks into
        another subsystem (the model is then not decoupled at hover).

        Args:
            ts: ZOH sampling period [s]; None leaves the subsystems continuous.
        """
        a, b = self.linearize()
        subsystems: dict[str, Subsystem] = {}
        claimed: dict[int, str] = {}
        for name, (direction, output) in SUBSYSTEM_DIRECTIONS.items():
            direction = np.asarray(direction)
            b_i = b @ direction
            reached = np.abs(b_i) > 1e-12
            for _ in range(S.NX):
                reached = reached | (np.abs(a) > 1e-12) @ reached
            states = tuple(int(i) for i in np.flatnonzero(reached))
            if output not in states:
                raise ModelError(f"subsystem {name}: its input does not reach {S.STATE_NAMES[output]}")
            for i in states:
                if i in claimed:
                    raise ModelError(f"subsystems {claimed[i]} and {name} both drive {S.STATE_NAMES[i]}")
                claimed[i] = name
            idx = np.array(states)
            if np.abs(np.delete(a[idx], idx, axis=1)).max(initial=0.0) > 1e-9:
                raise ModelError(f"subsystem {name} depends on states outside it at hover")
            sub = Subsystem(
                name=name, states=states, direction=direction,
                A=a[np.ix_(idx, idx)], B=b_i[idx].reshape(-1, 1),
                C=(idx == output).astype(float).reshape(1, -1),
            )
            subsystems[name] = sub.discretize(ts) if ts is not None else sub
        return subsystems
