"""The linearization checked three ways (``quadsim check``).

1. The CasADi Jacobians of f against central finite differences of the numpy f (both variants).
2. The ``rigid`` model against MuJoCo: MuJoCo's continuous-time state derivative (from
   ``mj_forward`` accelerations and MuJoCo's own quaternion integration, mapped into the
   12-state) and its finite-difference Jacobian, and MuJoCo's ``mjd_transitionFD`` against the
   analytic discrete transition over one physics step (MuJoCo's semi-implicit Euler step: the
   finite-difference transition is not available for RK4).
3. The ``course`` model against MuJoCo: equal at hover; away from hover its simplified
   kinematics (theta_dot = omega) differ, and by how much is reported, not failed.
"""

from __future__ import annotations

import copy
import dataclasses

import casadi as ca
import mujoco
import numpy as np

from quadsim import state as S
from quadsim.dynamics import dynamics
from quadsim.params import load_model, params_from_model
from quadsim.quad import Quad


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """One row of the check table. ``tolerance`` None means reported, not judged."""

    pair: str
    point: str
    quantity: str
    error: float
    tolerance: float | None

    @property
    def passed(self) -> bool:
        return self.tolerance is None or self.error <= self.tolerance


def operating_points(u_trim: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Hover and off-hover (tilted, rotating, moving) states with inputs inside the limits."""
    return {
        "hover": (np.zeros(S.NX), u_trim.copy()),
        "tilted": (S.make_state(angles=(0.3, -0.2, 0.5), position=(1.0, -1.0, 0.5)),
                   u_trim + np.array([0.05, -0.02, 0.03, 0.0])),
        "rotating": (S.make_state(omega=(0.4, -0.3, 0.6), angles=(0.1, 0.05, -0.3)),
                     u_trim + np.array([0.1, -0.1, 0.05, -0.05])),
        "moving": (S.make_state(omega=(-0.1, 0.2, 0.05), angles=(0.05, 0.02, 1.0),
                                velocity=(1.0, -0.5, 0.3), position=(2.0, 1.0, -1.0)),
                   u_trim + np.array([-0.03, 0.04, 0.02, 0.01])),
    }


class MujocoDerivative:
    """MuJoCo's continuous-time derivative of the 12-state, from its own physics and kinematics."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)

    def _set(self, x: np.ndarray, u: np.ndarray) -> None:
        self.data.qpos[:], self.data.qvel[:] = S.state_to_mujoco(x)
        self.data.ctrl[:] = u
        mujoco.mj_forward(self.model, self.data)

    def __call__(self, x: np.ndarray, u: np.ndarray, h: float = 1e-5) -> np.ndarray:
        self._set(x, u)
        qpos, qvel = self.data.qpos.copy(), self.data.qvel.copy()
        xdot = np.empty(S.NX)
        xdot[S.OMEGA] = self.data.qacc[3:6]
        xdot[S.VEL] = self.data.qacc[0:3]
        xdot[S.POS] = qvel[0:3]
        # Euler-angle rates from MuJoCo's own quaternion integration, by central differences.
        angles = []
        for sign in (1.0, -1.0):
            q = qpos.copy()
            mujoco.mj_integratePos(self.model, q, qvel, sign * h)
            angles.append(S.matrix_to_euler(S.quat_to_matrix(q[3:7])))
        xdot[S.ANGLES] = (angles[0] - angles[1]) / (2 * h)
        return xdot


def central_jacobians(fun, x: np.ndarray, u: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central finite-difference Jacobians (d fun/dx, d fun/du) of fun(x, u)."""
    def jac(g, z):
        cols = []
        for i in range(len(z)):
            dz = np.zeros_like(z)
            dz[i] = eps
            cols.append((g(z + dz) - g(z - dz)) / (2 * eps))
        return np.stack(cols, axis=1)
    return jac(lambda z: fun(z, u), x), jac(lambda z: fun(x, z), u)


def _tangent_to_state(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """G (12, 12) = d state / d (MuJoCo tangent dq (6), dv (6)) at (qpos, qvel)."""
    g = np.empty((S.NX, 12))
    for i in range(12):
        cols = []
        for sign in (1.0, -1.0):
            q, v = qpos.copy(), qvel.copy()
            if i < 6:
                dq = np.zeros(6)
                dq[i] = 1.0
                mujoco.mj_integratePos(model, q, dq, sign * eps)
            else:
                v[i - 6] += sign * eps
            cols.append(S.state_from_mujoco(q, v))
        g[:, i] = (cols[0] - cols[1]) / (2 * eps)
    return g


def semi_implicit_euler_step(x, u, params, dt: float):
    """The analytic counterpart of MuJoCo's Euler integrator over one step (CasADi symbols).

    MuJoCo's "Euler" is semi-implicit: velocities first, then positions with the new velocity,
    the orientation rotated in the body frame by exp(dt [omega+]). The exponential is a 6th-order
    series: dt |omega| is tiny here and the series stays differentiable at omega = 0.
    """
    xdot = dynamics(x, u, params, "rigid")
    omega = x[S.OMEGA] + dt * xdot[S.OMEGA]
    vel = x[S.VEL] + dt * xdot[S.VEL]
    pos = x[S.POS] + dt * vel
    a, b, g = x[S.ALPHA], x[S.BETA], x[S.GAMMA]
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(a), -ca.sin(a)), ca.horzcat(0, ca.sin(a), ca.cos(a)))
    ry = ca.vertcat(ca.horzcat(ca.cos(b), 0, ca.sin(b)), ca.horzcat(0, 1, 0), ca.horzcat(-ca.sin(b), 0, ca.cos(b)))
    rz = ca.vertcat(ca.horzcat(ca.cos(g), -ca.sin(g), 0), ca.horzcat(ca.sin(g), ca.cos(g), 0), ca.horzcat(0, 0, 1))
    w = ca.skew(dt * omega)
    expw, term = ca.SX.eye(3), ca.SX.eye(3)
    for k in range(1, 7):
        term = ca.mtimes(term, w) / k
        expw = expw + term
    r1 = ca.mtimes(ca.mtimes(ca.mtimes(rx, ry), rz), expw)
    angles = ca.vertcat(ca.asin(r1[0, 2]), ca.atan2(-r1[1, 2], r1[2, 2]), ca.atan2(-r1[0, 1], r1[0, 0]))
    return ca.vertcat(omega, angles[1], angles[0], angles[2], vel, pos)


def mujoco_transition(model: mujoco.MjModel, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's one-step transition Jacobians (mjd_transitionFD) in 12-state coordinates.

    mjd_transitionFD does not support RK4, so a copy of the model steps with MuJoCo's Euler
    integrator; compare with :func:`semi_implicit_euler_step`.
    """
    model = copy.deepcopy(model)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = S.state_to_mujoco(x)
    data.ctrl[:] = u
    mujoco.mj_forward(model, data)
    q0, v0 = data.qpos.copy(), data.qvel.copy()
    a = np.zeros((12, 12))
    b = np.zeros((12, model.nu))
    mujoco.mjd_transitionFD(model, data, 1e-7, True, a, b, None, None)
    g0 = _tangent_to_state(model, q0, v0)
    mujoco.mj_step(model, data)
    g1 = _tangent_to_state(model, data.qpos, data.qvel)
    return g1 @ a @ np.linalg.inv(g0), g1 @ b


def _max_abs(*diffs: np.ndarray) -> float:
    return float(max(np.abs(d).max() for d in diffs))


def run_checks(model: mujoco.MjModel | None = None) -> tuple[list[CheckResult], dict]:
    """Run every check; returns the rows and the hover linearization (A, B)."""
    model = model if model is not None else load_model()
    params = params_from_model(model)
    quads = {k: Quad(model, kinematics=k) for k in ("course", "rigid")}
    _, u_trim = quads["course"].trim()
    points = operating_points(u_trim)
    mj = MujocoDerivative(model)
    rows: list[CheckResult] = []

    dt = float(model.opt.timestep)
    xs, us = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
    step = semi_implicit_euler_step(xs, us, params, dt)
    step_jac = ca.Function("step_jac", [xs, us], [ca.jacobian(step, xs), ca.jacobian(step, us)])

    for name, (x, u) in points.items():
        for kin, quad in quads.items():
            a, b = quad.linearize(x, u)
            a_fd, b_fd = central_jacobians(lambda x_, u_: dynamics(x_, u_, params, kin), x, u)
            rows.append(CheckResult(f"{kin} AD vs finite differences", name, "A, B", _max_abs(a - a_fd, b - b_fd), 1e-6))

        f_mj = mj(x, u)
        a_r, b_r = quads["rigid"].linearize(x, u)
        rows.append(CheckResult("rigid vs MuJoCo", name, "f(x, u)", _max_abs(f_mj - quads["rigid"].f(x, u)), 1e-6))
        a_mj, b_mj = central_jacobians(mj, x, u, eps=1e-4)
        # Nested central differences (eps 1e-4 over an inner 1e-5): about 1e-7 of numerical error.
        rows.append(CheckResult("rigid vs MuJoCo", name, "A, B", _max_abs(a_r - a_mj, b_r - b_mj), 1e-6))
        ad_mj, bd_mj = mujoco_transition(model, x, u)
        ad, bd = (np.asarray(m) for m in step_jac(x, u))
        rows.append(CheckResult("rigid vs mjd_transitionFD", name, f"Ad, Bd (Euler step {dt:g} s)", _max_abs(ad - ad_mj, bd - bd_mj), 1e-6))

        a_c, b_c = quads["course"].linearize(x, u)
        judged = 1e-6 if name == "hover" else None  # away from hover the course model is expected to differ
        rows.append(CheckResult("course vs MuJoCo", name, "A, B", _max_abs(a_c - a_mj, b_c - b_mj), judged))
        rows.append(CheckResult("course vs MuJoCo", name, "f(x, u)", _max_abs(f_mj - quads["course"].f(x, u)),
                                1e-6 if name == "hover" else None))

    a_h, b_h = quads["course"].linearize(*points["hover"])
    return rows, {"A": a_h, "B": b_h, "u_trim": u_trim}
