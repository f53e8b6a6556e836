"""MCAP logs of runs: a streaming writer (a runner sink) and ``read_run``, which gives the Run back.

A log is a complete, self-describing record of a run: render, replay and plots work from the
log alone. It holds

- a metadata record ``quadsim.run`` with the run's configuration (controller and settings,
  plant, disturbances, reference, Ts, durations, seed, package versions, git revision), and
  ``quadsim.result`` with the summary once the run has ended;
- the MJCF as an attachment ``model.xml`` (flattened: includes resolved), nominal (a payload is
  a plant setting, re-applied from the metadata);
- JSON messages whose log time is the simulation time [ns] (topics in ``TOPICS``).

Chunks are small and compressed, and the file is flushed after every control step, so a run
that dies keeps everything up to its last complete chunk; :func:`read_run` recovers such a file
with a :class:`LogRecoveryWarning` saying how much was recovered.

Non-finite numbers (a run that diverged) are written as JSON ``null`` (JSON has no NaN) and
read back as NaN.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import platform
import struct
import subprocess
import time
import warnings
from pathlib import Path
from typing import IO

import mujoco
import numpy as np
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from quadsim import foxglove
from quadsim import state as S
from quadsim.log_format import (
    CHUNK_SIZE,
    FORMAT,
    MCAP_MAGIC,
    MODEL_ATTACHMENT,
    READABLE_FORMATS,
    RENAMED_STATUSES,
    QUADSIM_SCHEMAS,
    RESULT_METADATA,
    RUN_METADATA,
    RUN_TOPICS,
    TOPICS,
    LogError,
    LogRecoveryWarning,
    dumps,
    floats,
    log_time,
    plain,
)
from quadsim.params import DEFAULT_SCENE
from quadsim.references import reference_from_config
from quadsim.runner import Command, Diagnostics, Run, RunStatus, StepRecord


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("quadsim", "mujoco", "numpy", "scipy", "casadi", "proxsuite", "mcap"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("-dirty" if dirty else "")


def model_xml(model_path: str | Path | None = None) -> str:
    """The MJCF at model_path (default models/scene.xml) as one flattened XML document."""
    path = Path(model_path) if model_path is not None else DEFAULT_SCENE
    return mujoco.MjSpec.from_file(str(path)).to_xml()


def reference_curve(reference) -> np.ndarray | None:
    """Points (n, 3) [m] of the reference to draw; None when it has no path.

    The letters path is drawn through its corners at the height the z ramp has when each corner
    is due (the end of its segment), so the drawing climbs like the flight.
    """
    path_xy = getattr(reference, "path_xy", None)
    if path_xy is None:
        return None
    path_xy = np.asarray(path_xy, dtype=float)
    times = getattr(reference, "step_times", None)
    if times is None:
        due = np.zeros(len(path_xy))
    else:
        tf = getattr(reference, "tf", float(times[-1]))
        due = np.concatenate([[0.0], np.asarray(times, dtype=float)[1:], [tf]])
    z = np.array([reference(t)[2] for t in due])
    return np.column_stack([path_xy, z])


class McapSink:
    """Runner sink that streams a run into an MCAP file while it flies.

    Args:
        path: the .mcap file to write (folders are created).
        model_path: the MJCF the run used (attached to the log); default models/scene.xml.
        chunk_size: uncompressed chunk size [bytes]; smaller loses less when a run dies.
    """

    def __init__(self, path: str | Path, *, model_path: str | Path | None = None,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.model_path = Path(model_path) if model_path is not None else DEFAULT_SCENE
        self.chunk_size = chunk_size
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._steps = 0

    def begin(self, info: dict) -> None:
        xml = model_xml(self.model_path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - open across begin/record/end
        except OSError as exc:
            reason = exc.strerror or exc
            raise LogError(f"cannot write the log {self.path}: {reason}; choose another --log") from exc
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(library=f"quadsim {_versions().get('quadsim', '?')}")
        schema_ids = {}
        for name, schema in {**QUADSIM_SCHEMAS, **foxglove.SCHEMAS}.items():
            schema_ids[name] = self._writer.register_schema(name, "jsonschema", dumps(schema))
        for topic, name in TOPICS.items():
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_ids[name])
        self._writer.add_metadata(RUN_METADATA, run_metadata(info))
        self._writer.add_attachment(create_time=time.time_ns(),
                                    log_time=0, name=MODEL_ATTACHMENT, media_type="application/xml",
                                    data=xml.encode())
        self._write("/quad/model", 0, foxglove.quad_model(mujoco.MjModel.from_xml_string(xml)))
        if "reference" in info:
            curve = reference_curve(reference_from_config(info["reference"]))
            if curve is not None:
                self._write("/reference/path", 0, foxglove.scene_update(0, "reference", curve,
                                                                        foxglove.REFERENCE_RGBA))
        self._steps = 0
        self._file.flush()

    def _write(self, topic: str, ns: int, message: dict) -> None:
        self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns, data=dumps(message))

    def _state(self, t: float, k: int | None, x: np.ndarray) -> None:
        ns = log_time(t)
        source = "physics" if k is None else "control"
        self._write("/quad/state", ns, {"t": float(t), "k": k, "source": source, "x": floats(x)})
        if k is None:  # the 3-D view moves at the physics rate
            pose = foxglove.body_pose(x)
            self._write("/tf", ns, foxglove.frame_transform(ns, pose))
            self._write("/quad/pose", ns, foxglove.pose_in_frame(ns, pose))

    def _reference(self, t: float, k: int, r: np.ndarray) -> None:
        self._write("/reference", log_time(t), {"t": float(t), "k": k, "r": floats(r)})

    def record(self, step: StepRecord) -> None:
        ns = log_time(step.t)
        if step.k == 0:
            self._state(step.t, None, step.x)
        self._state(step.t, step.k, step.x)
        self._reference(step.t, step.k, step.ref)
        d = step.command.diagnostics
        self._write("/quad/command", ns, {
            "t": float(step.t), "k": step.k, "u": floats(step.command.u),
            "u_applied": floats(step.u_applied), "v": None if d.v is None else floats(d.v),
        })
        predicted = None if d.predicted is None else np.asarray(d.predicted, dtype=float)
        self._write("/controller/diagnostics", ns, {
            "t": float(step.t), "k": step.k, "solve_ms": float(d.solve_ms), "status": str(d.status),
            "iterations": int(d.iterations), "fallback": bool(d.fallback), "d_hat": plain(d.d_hat),
            "predicted": None if predicted is None else floats(predicted),
        })
        if predicted is not None:
            self._write("/mpc/prediction", ns, foxglove.scene_update(
                ns, "prediction", predicted[:, S.POS], foxglove.PREDICTION_RGBA))
        for t, x in zip(step.fine_t, step.fine_x):
            self._state(float(t), None, x)
        self._steps += 1
        self._file.flush()

    def end(self, run: Run) -> None:
        k = len(run.u)
        t_end = float(run.t[-1])
        if self._steps == 0:  # the run stopped before its first step: keep the start state
            self._state(float(run.fine_t[0]), None, run.fine_x[0])
        self._state(t_end, k, run.x[-1])
        self._reference(t_end, k, run.ref[-1])
        summary = plain(run.summary())
        self._write("/run/status", log_time(t_end), {
            "t": t_end, "status": run.status.value, "reason": run.reason, "steps": k,
            "final_ref": None if run.final_ref is None else floats(run.final_ref),
            "path_xy": None if run.path_xy is None else floats(run.path_xy), "path_tf": run.path_tf,
            "summary": summary,
        })
        self._writer.add_metadata(RESULT_METADATA, {key: json.dumps(v) for key, v in summary.items()})
        self._writer.finish()
        self._file.close()


def write_run(run: Run, path: str | Path, *, model_path: str | Path | None = None) -> Path:
    """Log an existing Run (e.g. a replay, or a run flown without a sink) to an MCAP file."""
    sink = McapSink(path, model_path=model_path)
    sink.begin(run.info)
    for k in range(len(run.u)):
        # Fine times are sums t_k + offset: compare with a margin far below the sample spacing.
        inside = (run.fine_t > run.t[k] + 1e-9) & (run.fine_t <= run.t[k + 1] + 1e-9)
        command = Command(run.u[k], run.diagnostics[k])
        sink.record(StepRecord(k, float(run.t[k]), run.x[k], run.ref[k], command, run.u_applied[k],
                               run.fine_t[inside], run.fine_x[inside]))
    sink.end(run)
    return sink.path


def run_metadata(info: dict) -> dict[str, str]:
    """The ``quadsim.run`` metadata record (string values; JSON where structured)."""
    info = plain(info)
    meta = {"format": FORMAT, "created": datetime.datetime.now(datetime.UTC).isoformat()}
    for key in ("controller", "plant", "disturbance", "reference", "ts", "duration", "x0", "seed"):
        meta[key] = json.dumps(info.get(key))
    meta["versions"] = json.dumps(_versions())
    meta["git"] = _git_revision() or "unknown"
    meta["model"] = MODEL_ATTACHMENT
    meta["info"] = json.dumps(info)
    return meta


@dataclasses.dataclass
class Log:
    """What a log file holds.

    Attributes:
        run: the Run (cut to the last complete control step when the file is incomplete).
        metadata: the ``quadsim.run`` record, JSON values decoded.
        model_xml: the attached MJCF, or None.
        complete: True when the file ended properly (footer read).
        problem: why reading stopped early ("" when complete).
        recovery: the warning for an incomplete file: what was recovered ("" when complete).
    """

    run: Run
    metadata: dict
    model_xml: str | None
    complete: bool
    problem: str = ""
    recovery: str = ""

    @property
    def disturbance(self) -> dict:
        return self.metadata.get("disturbance") or {}


def read_run(path: str | Path) -> Run:
    """The Run stored in a log (the same arrays ``simulate()`` returned).

    A truncated or corrupted log is read up to its last complete chunk and a
    :class:`LogRecoveryWarning` says how much was recovered.

    Raises:
        LogError: the file is missing, is not MCAP, or is not a quadsim log.
    """
    log = read_log(path, warn=False)
    if log.recovery:
        warnings.warn(log.recovery, LogRecoveryWarning, stacklevel=2)
    return log.run


def read_log(path: str | Path, *, warn: bool = True) -> Log:
    """Read a whole log (see :func:`read_run`); ``warn=False`` leaves reporting to the caller."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"log {path} not found")
    size = path.stat().st_size
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    metadata: dict[str, dict] = {}
    attachments: dict[str, bytes] = {}
    messages: dict[str, list[dict]] = {t: [] for t in RUN_TOPICS}
    complete, problem, chunks, offset = False, "", 0, 0
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogError(f"{path} is not an MCAP file (it lacks the MCAP magic bytes); pass a .mcap log "
                           "written by quadsim fly")
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)

        def take(record) -> None:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id)
                if topic in messages:
                    messages[topic].append(json.loads(record.data))

        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)  # all or nothing per chunk
                    for item in inner:
                        take(item)
                    chunks += 1
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    complete = True
                else:
                    take(record)
                offset = f.tell()
        except Exception as exc:  # noqa: BLE001 - a damaged file can fail anywhere in mcap/zstd/json
            problem = _describe(exc, at_end=offset == size)
    if RUN_METADATA not in metadata:
        if problem:
            raise LogError(f"{path} holds no quadsim run metadata: {problem} after byte {offset} of {size}, "
                           "before the metadata; nothing can be recovered (or it is not a quadsim log)")
        raise LogError(f"{path} is an MCAP file but not a quadsim log (no '{RUN_METADATA}' metadata)")
    fmt = metadata[RUN_METADATA].get("format", "")
    if fmt not in READABLE_FORMATS:
        raise LogError(f"{path} is a quadsim log in format {fmt or '(none)'}, which this quadsim cannot read "
                       f"(it reads {', '.join(READABLE_FORMATS)}); open it with the quadsim version that wrote it")
    renamed = RENAMED_STATUSES.get(fmt, {})
    for message in messages["/run/status"]:
        message["status"] = renamed.get(message["status"], message["status"])
    xml = attachments.get(MODEL_ATTACHMENT)
    try:
        meta = {k: (v if k in ("format", "created", "git", "model") else json.loads(v))
                for k, v in metadata[RUN_METADATA].items()}
        run = _assemble(messages, meta)
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        # The metadata record has no checksum (chunks do): damage there shows up as nonsense.
        raise LogError(f"{path} has a corrupted run description ({type(exc).__name__}: {exc}); "
                       "it cannot be read, re-fly the run or restore the file") from exc
    if xml is not None:
        try:
            xml = xml.decode()
        except UnicodeDecodeError:  # the flight data is intact; only the drawing model is lost
            xml, problem = None, problem or "the attached model is corrupted (the default scene is used)"
    if not complete and not problem:
        problem = "the file ends without its footer"
    complete = complete and not problem  # e.g. a footer followed by a damaged end magic
    recovery = "" if complete else recovery_message(path, run, size, offset, chunks, problem)
    if recovery and warn:
        warnings.warn(recovery, LogRecoveryWarning, stacklevel=2)
    return Log(run=run, metadata=meta, model_xml=xml, complete=complete, problem=problem, recovery=recovery)


def _describe(exc: Exception, *, at_end: bool) -> str:
    """A reader failure in words: where a file was cut short, or what is corrupted."""
    if isinstance(exc, EndOfFile) and at_end:
        return "the file stops after a complete record, without its footer: the writer was stopped"
    if isinstance(exc, (EndOfFile, RecordLengthLimitExceeded, struct.error)):
        return "the file is cut short inside a record"
    if isinstance(exc, CRCValidationError):
        return "a chunk fails its checksum (corrupted bytes)"
    return f"{type(exc).__name__}: {exc}".strip().rstrip(":")


def recovery_message(path: Path, run: Run, size: int, offset: int, chunks: int, problem: str) -> str:
    """The warning for an incomplete log: what went wrong, where, and how much was recovered."""
    where = f"{path} is incomplete ({problem}; its last complete record ends at byte {offset} of {size})"
    if not len(run.t):
        return f"{where}: recovered no flight data (it ends before its first complete chunk)"
    return (f"{where}: recovered {len(run.u)} control steps (t = 0 to {float(run.t[-1]):.2f} s) and "
            f"{len(run.fine_t)} physics samples from {chunks} complete chunks")


def _by_k(items: list[dict]) -> dict[int, dict]:
    return {m["k"]: m for m in items if m.get("k") is not None}


def _array(values) -> np.ndarray:
    return np.array(values, dtype=float)  # None (a non-finite value) becomes NaN


def _assemble(messages: dict[str, list[dict]], meta: dict) -> Run:
    """Build the Run from decoded messages, cut to the last step whose records are all present."""
    states = [m for m in messages["/quad/state"] if m["source"] == "control"]
    ctrl, refs = _by_k(states), _by_k(messages["/reference"])
    cmds, diags = _by_k(messages["/quad/command"]), _by_k(messages["/controller/diagnostics"])
    steps = 0
    while steps in cmds and steps in diags and steps + 1 in ctrl and steps + 1 in refs:
        steps += 1
    if 0 not in ctrl or 0 not in refs:
        steps = -1  # not even the start state survived
    ks = range(steps + 1)
    t = _array([ctrl[k]["t"] for k in ks])
    fine = [m for m in messages["/quad/state"] if m["source"] == "physics"]
    if len(t):  # fine times are sums (t_k + offset): allow for their rounding against t_K
        fine = [m for m in fine if m["t"] <= t[-1] + 1e-9]
    diagnostics = [_diagnostics(diags[k], cmds[k]) for k in range(steps)]
    status_msgs = messages["/run/status"]
    info = meta.get("info") or {}
    reference = reference_from_config(info["reference"]) if info.get("reference") else None
    if status_msgs and status_msgs[-1]["steps"] == steps:
        end = status_msgs[-1]
        status, reason = RunStatus(end["status"]), end["reason"]
        final_ref = None if end["final_ref"] is None else _array(end["final_ref"])
        path_xy = None if end["path_xy"] is None else _array(end["path_xy"])
        path_tf = end.get("path_tf")
    else:
        t_end = float(t[-1]) if len(t) else 0.0
        status = RunStatus.INTERRUPTED
        reason = f"the log ends at t = {t_end:.2f} s without the run's end (truncated or corrupted)"
        path_xy = None if reference is None or reference.path_xy is None else _array(reference.path_xy)
        path_tf = getattr(reference, "tf", None) if path_xy is not None else None
        final_ref = None
        if reference is not None:
            final_ref = _array(getattr(reference, "final", reference(info.get("duration", t_end))))
    return Run(
        t=t,
        x=_array([ctrl[k]["x"] for k in ks]).reshape(-1, S.NX),
        ref=_array([refs[k]["r"] for k in ks]).reshape(-1, 4),
        u=_array([cmds[k]["u"] for k in range(steps)]).reshape(-1, S.NU),
        u_applied=_array([cmds[k]["u_applied"] for k in range(steps)]).reshape(-1, S.NU),
        diagnostics=diagnostics,
        fine_t=_array([m["t"] for m in fine]),
        fine_x=_array([m["x"] for m in fine]).reshape(-1, S.NX),
        status=status,
        reason=reason,
        ts=float(meta.get("ts") or info.get("ts", 0.2)),
        path_xy=path_xy,
        path_tf=path_tf,
        final_ref=final_ref,
        info=info,
    )


def _diagnostics(diag: dict, cmd: dict) -> Diagnostics:
    d_hat = diag["d_hat"]
    return Diagnostics(
        solve_ms=diag["solve_ms"],
        status=diag["status"],
        iterations=diag["iterations"],
        predicted=None if diag["predicted"] is None else _array(diag["predicted"]),
        v=None if cmd["v"] is None else _array(cmd["v"]),
        d_hat=_array(d_hat) if isinstance(d_hat, list) else d_hat,
        fallback=diag["fallback"],
    )


__all__ = ["CHUNK_SIZE", "FORMAT", "MODEL_ATTACHMENT", "RESULT_METADATA", "RUN_METADATA", "TOPICS",
           "Log", "LogError", "LogRecoveryWarning", "McapSink", "read_log", "read_run", "write_run"]
