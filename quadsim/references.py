"""References r(t) = (x, y, z, yaw): the course's "MPC" letters path, a held point, a step."""

from __future__ import annotations

import dataclasses

import numpy as np

# Waypoints (x, y) of the letters M, P, C seen from above, before the course's scaling by 1/2.
MPC_WAYPOINTS = np.array([
    (0, 0), (0, 2), (1, 1), (2, 2), (2, 0),                  # M
    (3, 0), (3, 2), (4, 2), (4, 1), (3, 1), (3, 0),          # P
    (7, 0), (5, 0), (5, 2), (7, 2),                          # C
], dtype=float) / 2.0


@dataclasses.dataclass(frozen=True)
class LettersPath:
    """The course's "MPC" path: piecewise-constant waypoint steps and a z ramp.

    Each segment gets a share of ``tf`` proportional to its length; during a segment the
    reference is the segment's END point (so at t = 0 it is already the first corner).
    z_ref = height * t / tf, yaw_ref = 0; after tf every component holds its final value.
    """

    tf: float = 40.0
    height: float = 1.0
    name: str = "mpc"

    def __post_init__(self) -> None:
        if not self.tf > 0:
            raise ValueError(f"path duration tf must be > 0 s, got {self.tf}")

    @property
    def waypoints(self) -> np.ndarray:
        return MPC_WAYPOINTS

    @property
    def step_times(self) -> np.ndarray:
        """Start time of each segment [s], shape (n_segments,)."""
        lengths = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum() * self.tf

    @property
    def path_xy(self) -> np.ndarray:
        """The letters polyline (x, y), for distance-to-path measures and drawing."""
        return self.waypoints

    @property
    def final(self) -> np.ndarray:
        return np.array([*self.waypoints[-1], self.height, 0.0])

    def __call__(self, t: float) -> np.ndarray:
        segment = int(np.searchsorted(self.step_times, t, side="right")) - 1
        segment = min(max(segment, 0), len(self.waypoints) - 2)
        xy = self.waypoints[segment + 1]
        z = self.height * min(max(t, 0.0), self.tf) / self.tf
        return np.array([xy[0], xy[1], z, 0.0])

    def config(self) -> dict:
        return {"kind": "mpc", "tf": self.tf, "height": self.height}


@dataclasses.dataclass(frozen=True)
class ConstantReference:
    """A reference held at one target (x, y, z [m], yaw [rad]) from t = 0 on."""

    target: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    name: str = "hover"

    def __post_init__(self) -> None:
        target = tuple(float(v) for v in self.target)
        if len(target) != 4 or not np.all(np.isfinite(target)):
            raise ValueError(f"target must be 4 finite numbers (x, y, z, yaw), got {self.target}")
        object.__setattr__(self, "target", target)

    path_xy = None

    @property
    def final(self) -> np.ndarray:
        return np.array(self.target)

    def __call__(self, t: float) -> np.ndarray:
        return np.array(self.target)

    def config(self) -> dict:
        return {"kind": self.name, "target": list(self.target)}


def reference_from_config(config: dict):
    """Rebuild a reference from its :meth:`config` dict (as stored in a log)."""
    kind = config.get("kind")
    if kind == "mpc":
        return LettersPath(tf=config["tf"], height=config["height"])
    if kind in ("hover", "step"):
        return ConstantReference(tuple(config["target"]), name=kind)
    raise ValueError(f"unknown reference kind {kind!r}")


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Shortest distance of each point (n, 2) to a polyline (m, 2), shape (n,)."""
    points = np.atleast_2d(points)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    seg_len2 = np.maximum((ab * ab).sum(axis=1), 1e-300)
    ap = points[:, None, :] - a[None, :, :]
    s = np.clip((ap * ab[None]).sum(axis=2) / seg_len2[None], 0.0, 1.0)
    closest = a[None] + s[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)
