"""The NMPC's optimal control problem, shared by its two solver paths.

One multiple-shooting problem over N steps of Ts::

    min   sum_{k=0}^{N-1} w_u ||u_k - u_s||^2 + w_s s_k^2
        + sum_{k=1}^{N}   w_p ||p_k - p_ref||^2 + w_yaw (gamma_k - yaw_ref)^2 + w_v ||v_k||^2
    s.t.  x_0 = x_measured,  x_{k+1} = F(x_k, u_k)       (RK4 of the ONE f over Ts)
          u_min <= u_k <= u_max                           (absolute rotor thrusts, 0..1.5)
          |alpha_k|, |beta_k| <= tilt_limit + s_k, s_k >= 0   for k = 1..N-1 (only when a
                                                          soft tilt limit is asked for)

The reference (x, y, z, yaw) is held over the horizon, as the course did. The input weight
penalizes the deviation from the trim thrust u_s, not the absolute thrust: an absolute penalty
would pull the optimum below hover thrust and leave a steady height error, whereas with the
deviation the hover at the reference costs exactly zero, so the NMPC's first input at rest on
the reference is the trim itself.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from quadsim import state as S
from quadsim.dynamics import Kinematics, rk4_step
from quadsim.params import QuadParams


@dataclasses.dataclass(frozen=True)
class Weights:
    """Cost weights (the report's: velocity 5, position 10, input 2).

    Attributes:
        position: on ||p - p_ref||^2 [1/m^2].
        yaw: on (gamma - yaw_ref)^2 [1/rad^2]; yaw is part of the tracked pose, weighted like
            position by default.
        velocity: on ||v||^2 (the target velocity is zero) [s^2/m^2].
        input: on ||u - u_s||^2, the deviation from trim thrust [1/thrust unit^2].
        tilt_slack: on s^2, the squared violation of the soft tilt limit [1/rad^2].
    """

    position: float = 10.0
    yaw: float = 10.0
    velocity: float = 5.0
    input: float = 2.0
    tilt_slack: float = 1e4

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"weight {field.name} must be a finite number >= 0, got {value}")
        if self.input <= 0:
            raise ValueError("the input weight must be > 0 (it makes every step's problem strictly convex)")


def discrete_model(
    params: QuadParams, ts: float, *, kinematics: Kinematics = "course", substeps: int = 1
) -> ca.Function:
    """The prediction model x_{k+1} = F(x_k, u_k): ``substeps`` RK4 steps of f over ts [s].

    Returns:
        A CasADi SX function ``F(x (12,), u (4,)) -> x_next (12,)``.
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    x, u = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
    x_next = x
    for _ in range(substeps):
        x_next = rk4_step(x_next, u, params, ts / substeps, kinematics)
    return ca.Function("F", [x, u], [x_next], ["x", "u"], ["x_next"])


def stage_cost_diagonal(weights: Weights) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal state and input weights (12,), (4,) of the stage cost (no cross terms)."""
    q = np.zeros(S.NX)
    q[S.POS] = weights.position
    q[S.GAMMA] = weights.yaw
    q[S.VEL] = weights.velocity
    return q, np.full(S.NU, weights.input)


def reference_state(ref: np.ndarray) -> np.ndarray:
    """The 12-state a reference (x, y, z, yaw) asks for: at rest there, level."""
    x = np.zeros(S.NX)
    x[[S.X, S.Y, S.Z, S.GAMMA]] = np.asarray(ref, dtype=float)[:4]
    return x


def reference_selector() -> np.ndarray:
    """(12, 4) matrix mapping a reference (x, y, z, yaw) to the state it asks for."""
    return np.column_stack([reference_state(e) for e in np.eye(4)])


def tilt_rows() -> np.ndarray:
    """C (4, 12) of the soft tilt limit: C x <= limit + s gives |alpha|, |beta| <= limit + s."""
    c = np.zeros((4, S.NX))
    c[0, S.ALPHA], c[1, S.ALPHA], c[2, S.BETA], c[3, S.BETA] = 1.0, -1.0, 1.0, -1.0
    return c
