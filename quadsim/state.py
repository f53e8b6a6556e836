"""The course's 12-state layout and the conversions between it and MuJoCo's free joint.

State order (course, 0-based here)::

    0:3   omega = (alpha_dot, beta_dot, gamma_dot)  body angular rates, body frame   [rad/s]
    3:6   theta = (alpha, beta, gamma)              roll, pitch, yaw                 [rad]
    6:9   v     = (x_dot, y_dot, z_dot)             velocity, world frame            [m/s]
    9:12  p     = (x, y, z)                         position, world frame, z up      [m]

Euler convention of the course: body-to-world rotation R = Rx(alpha) Ry(beta) Rz(gamma).
MuJoCo's free joint stores qpos = (p, quat) with a scalar-first quaternion and
qvel = (v world, omega body). All conversions live in this module.
"""

from __future__ import annotations

import numpy as np

NX = 12
NU = 4

OMEGA = slice(0, 3)
ANGLES = slice(3, 6)
VEL = slice(6, 9)
POS = slice(9, 12)

# Named single indices, for readable calling code.
ALPHA_DOT, BETA_DOT, GAMMA_DOT = 0, 1, 2
ALPHA, BETA, GAMMA = 3, 4, 5
X_DOT, Y_DOT, Z_DOT = 6, 7, 8
X, Y, Z = 9, 10, 11

STATE_NAMES = (
    "alpha_dot", "beta_dot", "gamma_dot",
    "alpha", "beta", "gamma",
    "x_dot", "y_dot", "z_dot",
    "x", "y", "z",
)


def make_state(
    *,
    omega=(0.0, 0.0, 0.0),
    angles=(0.0, 0.0, 0.0),
    velocity=(0.0, 0.0, 0.0),
    position=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """Build a 12-state from its named parts (each a 3-vector)."""
    x = np.zeros(NX)
    x[OMEGA], x[ANGLES], x[VEL], x[POS] = omega, angles, velocity, position
    return x


def euler_to_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Body-to-world rotation R = Rx(alpha) Ry(beta) Rz(gamma), shape (3, 3)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]])
    return rx @ ry @ rz


def matrix_to_euler(r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` (beta in [-pi/2, pi/2]), returns (alpha, beta, gamma)."""
    beta = np.arcsin(np.clip(r[0, 2], -1.0, 1.0))
    alpha = np.arctan2(-r[1, 2], r[2, 2])
    gamma = np.arctan2(-r[0, 1], r[0, 0])
    return np.array([alpha, beta, gamma])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.empty(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q, dtype=float)
    return q if q[0] >= 0 else -q


def state_from_mujoco(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """12-state (course order) from a free joint's qpos (7,) and qvel (6,)."""
    x = np.empty(NX)
    x[OMEGA] = qvel[3:6]
    x[ANGLES] = matrix_to_euler(quat_to_matrix(qpos[3:7]))
    x[VEL] = qvel[0:3]
    x[POS] = qpos[0:3]
    return x


def state_to_mujoco(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free-joint (qpos (7,), qvel (6,)) of a 12-state."""
    x = np.asarray(x, dtype=float)
    qpos = np.concatenate([x[POS], matrix_to_quat(euler_to_matrix(*x[ANGLES]))])
    qvel = np.concatenate([x[VEL], x[OMEGA]])
    return qpos, qvel


def tilt(x: np.ndarray) -> np.ndarray:
    """Tilt of the body z axis from vertical [rad]; x is (..., 12)."""
    x = np.asarray(x)
    return np.arccos(np.clip(np.cos(x[..., ALPHA]) * np.cos(x[..., BETA]), -1.0, 1.0))
