"""Attitude sweep: the course model's and its hover linearization's error against MuJoCo's
own derivative, over tilt and yaw rate."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from quadsim import state as S
from quadsim.check import MujocoDerivative
from quadsim.compare.angles import EULER_LIMIT
from quadsim.dynamics import dynamics, rk4_step
from quadsim.params import load_model
from quadsim.plants import MujocoPlant
from quadsim.quad import Quad, c2d
from quadsim.runner import TILT_LIMIT

# Acceleration error [m/s^2] called significant: held for 1 s it moves a prediction 5 cm.
ACCEL_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class AttitudeSweep:
    """The analytic models' error against MuJoCo over tilt and yaw rate.

    Each point is a vehicle tilted by ``alpha = beta = angle`` (the corner of the course's tilt
    box), turning its heading at ``yaw_rate`` about the world vertical (body rates
    R' (0, 0, yaw_rate)), yaw angle 0, with the collective thrust that holds its height.

    Attributes:
        angles: (na,) |alpha| = |beta| [rad].
        yaw_rates: (ny,) heading rate [rad/s].
        ts: period [s] the accelerations are propagated over.
        course_derivative_error: (na, ny, 12) f_course(x, u) - MuJoCo's x_dot (course order).
        linear_derivative_error: (na, ny, 12) the same for the hover linearization A dx + B du.
        course_accel_error: (na, ny) |translational acceleration error| [m/s^2] after ts from the
            same state and thrusts: the course kinematics' error, turned into an acceleration.
        linear_accel_error: (na, ny) the same for the hover linearization (exact ZOH over ts).
    """

    angles: np.ndarray
    yaw_rates: np.ndarray
    ts: float
    course_derivative_error: np.ndarray
    linear_derivative_error: np.ndarray
    course_accel_error: np.ndarray
    linear_accel_error: np.ndarray

    @property
    def course_rate_error(self) -> np.ndarray:
        """(na, ny) |Euler-rate error| [rad/s] of the course model (its only nonzero rows)."""
        return np.linalg.norm(self.course_derivative_error[..., S.ANGLES], axis=-1)

    def breaks_at(self, error: np.ndarray, threshold: float = ACCEL_TOLERANCE) -> list[float | None]:
        """Per yaw rate, the smallest swept angle [rad] whose ``error`` (na, ny) exceeds ``threshold``."""
        out: list[float | None] = []
        for j in range(len(self.yaw_rates)):
            over = np.flatnonzero(error[:, j] > threshold)
            out.append(float(self.angles[over[0]]) if over.size else None)
        return out

    def summary(self, threshold: float = ACCEL_TOLERANCE) -> dict:
        """Errors at the swept angle nearest the course's tilt bound, and where each model passes
        ``threshold`` [m/s^2] (JSON-ready)."""
        limit = int(np.argmin(np.abs(self.angles - TILT_LIMIT)))
        not_angles = [i for i in range(S.NX) if i not in range(S.ANGLES.start, S.ANGLES.stop)]
        return {
            "ts": self.ts,
            "angles_rad": self.angles.tolist(),
            "yaw_rates_rad_s": self.yaw_rates.tolist(),
            "threshold_m_s2": threshold,
            "course_instant_accel_error_max": float(
                np.abs(self.course_derivative_error[..., not_angles]).max()),
            "at_tilt_limit": {
                "angle_rad": float(self.angles[limit]),
                "course_rate_error_rad_s": self.course_rate_error[limit].tolist(),
                "course_accel_error_m_s2": self.course_accel_error[limit].tolist(),
                "linear_accel_error_m_s2": self.linear_accel_error[limit].tolist(),
            },
            "course_breaks_at_rad": self.breaks_at(self.course_accel_error, threshold),
            "linear_breaks_at_rad": self.breaks_at(self.linear_accel_error, threshold),
        }


def sweep_state(angle: float, yaw_rate: float) -> np.ndarray:
    """The sweep's 12-state: tilted by alpha = beta = angle [rad], turning at yaw_rate [rad/s]."""
    rot = S.euler_to_matrix(angle, angle, 0.0)
    return S.make_state(omega=rot.T @ np.array([0.0, 0.0, yaw_rate]), angles=(angle, angle, 0.0))


def attitude_sweep(
    model: mujoco.MjModel | str | Path | None = None,
    *,
    angles: np.ndarray | None = None,
    yaw_rates: np.ndarray | None = None,
    ts: float = 0.2,
) -> AttitudeSweep:
    """Sweep the course model and its hover linearization against MuJoCo (see :class:`AttitudeSweep`).

    Args:
        model: the MJCF (default models/scene.xml).
        angles: |alpha| = |beta| values [rad], default 0..0.5 in 0.01 steps and the course's
            bound 0.035; each below 1.3.
        yaw_rates: heading rates [rad/s], default (0, 0.5, 1, 2).
        ts: propagation period [s], a multiple of MuJoCo's timestep.

    Raises:
        ValueError: angles outside [0, 1.3) rad or non-finite yaw rates.
    """
    if angles is None:
        angles = np.union1d(np.linspace(0.0, 0.5, 51), [TILT_LIMIT])
    angles = np.asarray(angles, dtype=float)
    yaw_rates = np.array([0.0, 0.5, 1.0, 2.0]) if yaw_rates is None else np.asarray(yaw_rates, dtype=float)
    if angles.ndim != 1 or not np.all((angles >= 0) & (angles < EULER_LIMIT)):
        raise ValueError(f"sweep angles must lie in [0, {EULER_LIMIT}) rad (Euler singularity at pi/2)")
    if yaw_rates.ndim != 1 or not np.all(np.isfinite(yaw_rates)):
        raise ValueError("sweep yaw rates must be finite numbers [rad/s]")
    model = model if isinstance(model, mujoco.MjModel) else load_model(model)
    quad = Quad(model)
    p = quad.params
    x_trim, u_trim = quad.trim()
    a, b = quad.linearize(x_trim, u_trim)
    ad, bd = c2d(a, b, ts)
    mj = MujocoDerivative(model)
    plant = MujocoPlant(model)
    # RK4 at ts/10 (20 ms): its error, ~(0.02 s * 2 rad/s)^5, is far below the effects measured.
    substeps, h = 10, ts / 10

    shape = (len(angles), len(yaw_rates))
    course_d, linear_d = np.empty((*shape, S.NX)), np.empty((*shape, S.NX))
    course_acc, linear_acc = np.empty(shape), np.empty(shape)
    for i, angle in enumerate(angles):
        # The collective thrust that holds height at this tilt (the ratio of vertical thrust).
        u = np.clip(u_trim / (np.cos(angle) ** 2), p.u_min, p.u_max)
        for j, rate in enumerate(yaw_rates):
            x = sweep_state(angle, rate)
            truth = mj(x, u)
            course_d[i, j] = dynamics(x, u, p, "course") - truth
            dx, du = x - x_trim, u - u_trim
            linear_d[i, j] = a @ dx + b @ du - truth

            plant.reset(x)
            x_mj = plant.step(u, ts)
            acc_mj = mj(x_mj, u)[S.VEL]
            x_c = x.copy()
            for _ in range(substeps):
                x_c = rk4_step(x_c, u, p, h, "course")
            course_acc[i, j] = np.linalg.norm(dynamics(x_c, u, p, "course")[S.VEL] - acc_mj)
            dx_lin = ad @ dx + bd @ du
            linear_acc[i, j] = np.linalg.norm((a @ dx_lin + b @ du)[S.VEL] - acc_mj)
    return AttitudeSweep(angles, yaw_rates, ts, course_d, linear_d, course_acc, linear_acc)

