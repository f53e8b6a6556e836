"""The format of quadsim's MCAP logs: names, topics, the JSON schemas of the quadsim.* messages
and the JSON encoding (exact floats; non-finite values as null, since JSON has no NaN).

The foxglove.* schemas live in :mod:`quadsim.foxglove`; the writer and reader in :mod:`quadsim.log`.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from quadsim import state as S
from quadsim.errors import QuadsimError
from quadsim.runner import RunStatus

# Version 2 renamed the run status "crash" to "collision" and added "out_of_bounds"; version 1
# logs are still read (their statuses renamed on the way in).
FORMAT = "quadsim-log/2"
READABLE_FORMATS = ("quadsim-log/1", FORMAT)
RENAMED_STATUSES = {"quadsim-log/1": {"crash": RunStatus.COLLISION.value}}
RUN_METADATA = "quadsim.run"
RESULT_METADATA = "quadsim.result"
MODEL_ATTACHMENT = "model.xml"
MCAP_MAGIC = b"\x89MCAP0\r\n"
# Uncompressed chunk size: about one control step with a 40-step MPC prediction (0.2 s of
# flight), a few steps without; a run that dies loses at most that much.
CHUNK_SIZE = 16 * 1024

_FLOAT = {"type": ["number", "null"], "description": "null stands for a non-finite value"}
_TIME_S = {"type": "number", "description": "simulation time [s]"}
_STEP = {"type": ["integer", "null"], "description": "control step index k (null: a physics sample)"}


def _vector(n: int, description: str, nullable: bool = False) -> dict:
    vec = {"type": "array", "items": _FLOAT, "minItems": n, "maxItems": n, "description": description}
    return {"anyOf": [vec, {"type": "null"}]} if nullable else vec


def _schema(title: str, properties: dict) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": properties, "required": list(properties)}


QUADSIM_SCHEMAS: dict[str, dict] = {
    "quadsim.State": _schema("quadsim.State", {
        "t": _TIME_S, "k": _STEP,
        "source": {"enum": ["control", "physics"],
                   "description": "control: the state the controller saw at step k; physics: a fine sample"},
        "x": _vector(S.NX, "12-state in course order: omega [rad/s], angles [rad], velocity [m/s], "
                           "position [m]"),
    }),
    "quadsim.Command": _schema("quadsim.Command", {
        "t": _TIME_S, "k": _STEP,
        "u": _vector(S.NU, "commanded rotor thrusts, held over [t, t + Ts)"),
        "u_applied": _vector(S.NU, "thrusts the rotors produced (bias added, limits applied)"),
        "v": _vector(4, "subsystem inputs (x, y, z, yaw) where the controller has them", nullable=True),
    }),
    "quadsim.Reference": _schema("quadsim.Reference", {
        "t": _TIME_S, "k": _STEP, "r": _vector(4, "reference (x [m], y [m], z [m], yaw [rad])"),
    }),
    "quadsim.Diagnostics": _schema("quadsim.Diagnostics", {
        "t": _TIME_S, "k": _STEP,
        "solve_ms": {"type": "number", "description": "optimization wall time [ms]"},
        "status": {"type": "string"}, "iterations": {"type": "integer"}, "fallback": {"type": "boolean"},
        "d_hat": {"description": "disturbance estimate (number, array or null)"},
        "predicted": {"anyOf": [{"type": "array", "items": _vector(S.NX, "predicted 12-state")},
                                {"type": "null"}], "description": "predicted trajectory (N+1, 12)"},
    }),
    "quadsim.RunStatus": _schema("quadsim.RunStatus", {
        "t": _TIME_S, "status": {"enum": [s.value for s in RunStatus]}, "reason": {"type": "string"},
        "steps": {"type": "integer"}, "final_ref": _vector(4, "final reference", nullable=True),
        "path_xy": {"description": "reference polyline (m, 2) [m] or null"},
        "path_tf": {"type": ["number", "null"], "description": "end of the path [s]; distances cover [0, path_tf]"},
        "summary": {"type": "object"},
    }),
}

#: topic -> schema name. The quadsim.* topics carry the Run; the foxglove.* ones are for viewing.
TOPICS: dict[str, str] = {
    "/quad/state": "quadsim.State",
    "/quad/command": "quadsim.Command",
    "/reference": "quadsim.Reference",
    "/controller/diagnostics": "quadsim.Diagnostics",
    "/run/status": "quadsim.RunStatus",
    "/tf": "foxglove.FrameTransform",
    "/quad/pose": "foxglove.PoseInFrame",
    "/reference/path": "foxglove.SceneUpdate",
    "/mpc/prediction": "foxglove.SceneUpdate",
    "/quad/model": "foxglove.SceneUpdate",
}
RUN_TOPICS = {t for t, s in TOPICS.items() if s.startswith("quadsim.")}


class LogError(QuadsimError):
    """A file that is not a (readable) quadsim log."""


class LogRecoveryWarning(UserWarning):
    """A log was truncated or corrupted; the message says how much of the run was recovered."""


def log_time(t: float) -> int:
    """Simulation time [s] as a log time [ns]."""
    return round(t * 1e9)


def floats(values) -> list:
    """Exact JSON list of an array (any shape); non-finite entries become None."""
    arr = np.asarray(values, dtype=float)
    if np.all(np.isfinite(arr)):
        return arr.tolist()
    return np.where(np.isfinite(arr), arr, None).tolist()


def plain(obj: Any) -> Any:
    """JSON-ready copy: numpy converted, non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def dumps(obj: Any) -> bytes:
    """Compact JSON bytes of a message."""
    # allow_nan=False: a NaN that slipped through would make the message unreadable in Foxglove.
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
