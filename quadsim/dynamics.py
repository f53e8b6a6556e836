"""The quadcopter's continuous dynamics x_dot = f(x, u), written once for numpy and CasADi.

Two kinematic variants share everything but the attitude kinematics:

* ``course``: the course's simplified theta_dot = omega (agrees with a rigid body at hover only);
* ``rigid``: the exact Euler-rate map of R = Rx(alpha) Ry(beta) Rz(gamma) with body rates, the
  model MuJoCo integrates.

Both take the rotor thrusts u (4,) directly. With numpy inputs the thrusts are clipped to the
rotor limits first, as the course plant does; CasADi symbols are left unclipped (an optimizer
imposes the bounds as constraints, and clipping would break the derivatives).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Literal

import casadi as ca
import numpy as np

from quadsim import state as S
from quadsim.params import QuadParams

Kinematics = Literal["course", "rigid"]
KINEMATICS: tuple[str, ...] = ("course", "rigid")

_NUMPY = SimpleNamespace(
    sin=np.sin, cos=np.cos, concat=lambda parts: np.concatenate([np.ravel(p) for p in parts]),
    matvec=lambda a, b: a @ b, cross=np.cross, symbolic=False,
)
_CASADI = SimpleNamespace(
    sin=ca.sin, cos=ca.cos, concat=lambda parts: ca.vertcat(*parts),
    matvec=lambda a, b: ca.mtimes(ca.DM(a), b), cross=lambda a, b: ca.cross(a, b), symbolic=True,
)


def _backend(*values) -> SimpleNamespace:
    return _CASADI if any(isinstance(v, (ca.SX, ca.MX, ca.DM)) for v in values) else _NUMPY


def dynamics(x, u, params: QuadParams, kinematics: Kinematics = "course"):
    """Time derivative of the 12-state (course order, see :mod:`quadsim.state`).

    Args:
        x: state (12,), numpy array or CasADi column.
        u: rotor thrusts (4,), numpy array or CasADi column.
        params: vehicle parameters.
        kinematics: ``"course"`` (theta_dot = omega) or ``"rigid"`` (exact Euler rates).

    Returns:
        x_dot (12,), of the same kind as the inputs.
    """
    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics must be one of {KINEMATICS}, got {kinematics!r}")
    lib = _backend(x, u)
    if not lib.symbolic:
        x = np.asarray(x, dtype=float)
        u = np.clip(np.asarray(u, dtype=float), params.u_min, params.u_max)

    omega = x[S.OMEGA]
    alpha, beta, gamma = x[S.ALPHA], x[S.BETA], x[S.GAMMA]
    vel = x[S.VEL]

    wrench = lib.matvec(params.input_map, u)  # (F, M_alpha, M_beta, M_gamma)
    force, moment = wrench[0], wrench[1:4]

    # Body z axis in the world: R e3 for R = Rx(alpha) Ry(beta) Rz(gamma) (independent of yaw).
    ca_, sa = lib.cos(alpha), lib.sin(alpha)
    cb, sb = lib.cos(beta), lib.sin(beta)
    body_z = [sb, -sa * cb, ca_ * cb]
    m, g = params.mass, params.gravity
    accel = [force * body_z[0] / m, force * body_z[1] / m, force * body_z[2] / m - g]

    ixx, iyy, izz = params.inertia
    p, q, r = omega[0], omega[1], omega[2]
    # Euler's equations for principal axes: I w_dot = M - w x (I w).
    omega_dot = [
        (moment[0] - (izz - iyy) * q * r) / ixx,
        (moment[1] - (ixx - izz) * p * r) / iyy,
        (moment[2] - (iyy - ixx) * p * q) / izz,
    ]

    if kinematics == "course":
        theta_dot = [p, q, r]
    else:
        # Body rates omega = M(beta, gamma) theta_dot, inverted in closed form (singular at
        # beta = +-pi/2, far outside any flight here).
        cg, sg = lib.cos(gamma), lib.sin(gamma)
        alpha_dot = (cg * p - sg * q) / cb
        theta_dot = [alpha_dot, sg * p + cg * q, r - sb * alpha_dot]

    return lib.concat([
        lib.concat(omega_dot), lib.concat(theta_dot), lib.concat(accel), vel
    ])


def rk4_step(x, u, params: QuadParams, dt: float, kinematics: Kinematics = "course"):
    """One classical Runge-Kutta 4 step of length dt [s] with u held (numpy or CasADi)."""
    k1 = dynamics(x, u, params, kinematics)
    k2 = dynamics(x + dt / 2 * k1, u, params, kinematics)
    k3 = dynamics(x + dt / 2 * k2, u, params, kinematics)
    k4 = dynamics(x + dt * k3, u, params, kinematics)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
