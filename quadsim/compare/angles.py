"""Attitude differences free of wrapping and (as far as they can be) of Euler singularities."""

from __future__ import annotations

import numpy as np

# Past this |beta| [rad] the Euler-rate map (singular at pi/2) amplifies rounding too much for
# the angle comparison to mean anything.
EULER_LIMIT = 1.3



def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rotation_angle(angles_a: np.ndarray, angles_b: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between two attitudes given as Euler angles (..., 3).

    Free of wrapping and of Euler singularities: 2 asin(|Ra - Rb|_F / sqrt 8), accurate also
    for tiny angles (where acos of the trace loses half the digits).
    """
    diff = np.linalg.norm(_rotations(angles_a) - _rotations(angles_b), axis=(-2, -1))
    return 2 * np.arcsin(np.clip(diff / np.sqrt(8.0), 0.0, 1.0))


def _rotations(angles: np.ndarray) -> np.ndarray:
    """R = Rx(alpha) Ry(beta) Rz(gamma) (..., 3, 3) of Euler angles (..., 3), vectorized."""
    angles = np.asarray(angles, dtype=float)
    ca_, cb, cg = np.cos(angles[..., 0]), np.cos(angles[..., 1]), np.cos(angles[..., 2])
    sa, sb, sg = np.sin(angles[..., 0]), np.sin(angles[..., 1]), np.sin(angles[..., 2])
    return np.stack([
        np.stack([cb * cg, -cb * sg, sb], axis=-1),
        np.stack([sa * sb * cg + ca_ * sg, -sa * sb * sg + ca_ * cg, -sa * cb], axis=-1),
        np.stack([-ca_ * sb * cg + sa * sg, ca_ * sb * sg + sa * cg, ca_ * cb], axis=-1),
    ], axis=-2)

