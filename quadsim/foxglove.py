"""Foxglove messages (JSON encoding) for the 3-D view of a run, and the schemas they follow.

Foxglove shows JSON messages natively when the channel's schema is named like
``foxglove.FrameTransform`` and the message follows Foxglove's published JSON schema. The
schemas embedded in our logs (``SCHEMAS``) describe exactly the fields written here; the tests
validate every message against Foxglove's own published schemas (vendored in tests/schemas/).

Frames: ``world`` (MuJoCo's world frame, z up) and ``quad`` (the body frame, its origin at the
centre of mass). Times are simulation times in nanoseconds.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from quadsim import state as S

WORLD_FRAME = "world"
BODY_FRAME = "quad"
LINE_STRIP = 0  # foxglove.LineType

# Colours (r, g, b, a in [0, 1]) shared with the video so both views read the same.
REFERENCE_RGBA = (1.0, 0.85, 0.1, 1.0)
PREDICTION_RGBA = (0.2, 1.0, 0.35, 1.0)
TRAIL_RGBA = (0.95, 0.35, 0.9, 1.0)

_NUM = {"type": "number"}
_NSEC = {"type": "integer", "minimum": 0, "maximum": 999_999_999}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": _NSEC}}
_DURATION = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": _NSEC}}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: _NUM for k in "xyzw"}}
_COLOR = {"type": "object", "properties": {k: _NUM for k in "rgba"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}


def _obj(title: str, properties: dict) -> dict:
    return {"title": title, "type": "object", "properties": properties}


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


_LINE = _obj("foxglove.LinePrimitive", {
    "type": {"type": "integer", "enum": [0, 1, 2]}, "pose": _POSE, "thickness": _NUM,
    "scale_invariant": {"type": "boolean"}, "points": _array(_VEC3), "color": _COLOR,
    "colors": _array(_COLOR), "indices": _array({"type": "integer", "minimum": 0}),
})
_CUBE = _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_CYLINDER = _obj("foxglove.CylinderPrimitive", {
    "pose": _POSE, "size": _VEC3, "bottom_scale": _NUM, "top_scale": _NUM, "color": _COLOR,
})
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _DURATION,
    "frame_locked": {"type": "boolean"}, "metadata": _array({"type": "object"}),
    "arrows": _array({"type": "object"}), "cubes": _array(_CUBE), "spheres": _array(_SPHERE),
    "cylinders": _array(_CYLINDER), "lines": _array(_LINE), "triangles": _array({"type": "object"}),
    "texts": _array({"type": "object"}), "models": _array({"type": "object"}),
})

#: JSON schemas (as embedded in the logs) of the Foxglove messages written here.
SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransform": _obj("foxglove.FrameTransform", {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
        "translation": _VEC3, "rotation": _QUAT,
    }),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
    }),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": _array(_obj("foxglove.SceneEntityDeletion", {
            "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"},
        })),
        "entities": _array(_ENTITY),
    }),
}


def stamp(ns: int) -> dict:
    """foxglove.Time of a time in nanoseconds."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec3(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat_wxyz(q) -> dict:
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def _color(rgba) -> dict:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def euler_to_quat(alpha: float, beta: float, gamma: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of R = Rx(alpha) Ry(beta) Rz(gamma): the product qx * qy * qz.

    Scalar math instead of going through the matrix: this runs for every logged physics sample.
    """
    ca, sa = math.cos(alpha / 2), math.sin(alpha / 2)
    cb, sb = math.cos(beta / 2), math.sin(beta / 2)
    cg, sg = math.cos(gamma / 2), math.sin(gamma / 2)
    # qx * qy = (ca cb, sa cb, ca sb, sa sb); then times qz = (cg, 0, 0, sg).
    w, x, y, z = ca * cb, sa * cb, ca * sb, sa * sb
    return (w * cg - z * sg, x * cg + y * sg, y * cg - x * sg, z * cg + w * sg)


def body_pose(x: np.ndarray) -> tuple[list[float], tuple[float, float, float, float]]:
    """Position [m] and orientation quaternion (w, x, y, z) of a 12-state; non-finite -> identity."""
    values = [float(v) for v in x]
    if not all(math.isfinite(v) for v in values[S.ANGLES] + values[S.POS]):
        return [0.0, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0)
    return values[S.POS], euler_to_quat(*values[S.ANGLES])


def frame_transform(ns: int, pose) -> dict:
    """foxglove.FrameTransform world -> quad of a :func:`body_pose` at time ns."""
    p, q = pose
    return {"timestamp": stamp(ns), "parent_frame_id": WORLD_FRAME, "child_frame_id": BODY_FRAME,
            "translation": _vec3(p), "rotation": _quat_wxyz(q)}


def pose_in_frame(ns: int, pose) -> dict:
    """foxglove.PoseInFrame of a :func:`body_pose` in the world frame."""
    p, q = pose
    return {"timestamp": stamp(ns), "frame_id": WORLD_FRAME,
            "pose": {"position": _vec3(p), "orientation": _quat_wxyz(q)}}


def _entity(ns: int, entity_id: str, *, frame: str = WORLD_FRAME, frame_locked: bool = False,
            lines=(), cubes=(), spheres=(), cylinders=()) -> dict:
    # Lifetime zero: the entity stays until an update with the same id replaces it.
    return {"timestamp": stamp(ns), "frame_id": frame, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": frame_locked, "metadata": [], "arrows": [], "cubes": list(cubes),
            "spheres": list(spheres), "cylinders": list(cylinders), "lines": list(lines),
            "triangles": [], "texts": [], "models": []}


def line_strip(points: np.ndarray, rgba, thickness: float) -> dict:
    """foxglove.LinePrimitive through points (n, 3) [m], thickness in pixels."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = [{"x": x, "y": y, "z": z} for x, y, z in points[np.all(np.isfinite(points), axis=1)].tolist()]
    return {"type": LINE_STRIP, "pose": _IDENTITY, "thickness": float(thickness), "scale_invariant": True,
            "points": pts, "color": _color(rgba), "colors": [], "indices": []}


def scene_update(ns: int, entity_id: str, points: np.ndarray, rgba, thickness: float = 3.0) -> dict:
    """foxglove.SceneUpdate with one world-frame line-strip entity (replaces the same id)."""
    entity = _entity(ns, entity_id, lines=[line_strip(points, rgba, thickness)])
    return {"deletions": [], "entities": [entity]}


def quad_model(model: mujoco.MjModel, body: str = BODY_FRAME) -> dict:
    """foxglove.SceneUpdate drawing the quad's visual geoms in its body frame (frame-locked).

    Boxes become cubes, cylinders and capsules become cylinders, spheres stay spheres; sizes,
    poses and colours come from the compiled model, so the Foxglove quad matches the video.
    """
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    cubes, spheres, cylinders = [], [], []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body_id or model.geom_contype[g] or model.geom_conaffinity[g]:
            continue  # only the visual geoms; collision boxes would hide the rotors
        mat = model.geom_matid[g]
        rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
        pose = {"position": _vec3(model.geom_pos[g]), "orientation": _quat_wxyz(model.geom_quat[g])}
        size = model.geom_size[g]
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            cubes.append({"pose": pose, "size": _vec3(2 * size), "color": _color(rgba)})
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            spheres.append({"pose": pose, "size": _vec3([2 * size[0]] * 3), "color": _color(rgba)})
        elif kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            length = 2 * size[1] + (2 * size[0] if kind == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0)
            cylinders.append({"pose": pose, "size": _vec3([2 * size[0], 2 * size[0], length]),
                              "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(rgba)})
    entity = _entity(0, "quad", frame=BODY_FRAME, frame_locked=True, cubes=cubes, spheres=spheres,
                     cylinders=cylinders)
    return {"deletions": [], "entities": [entity]}
