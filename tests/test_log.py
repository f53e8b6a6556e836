"""MCAP logs: exact read-back, Foxglove schema validity, metadata, faults, truncation recovery."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jsonschema
import mujoco
import numpy as np
import pytest
from flight_helpers import FailingController, PDController
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from quadsim import state as S
from quadsim.log import (
    MODEL_ATTACHMENT,
    RUN_METADATA,
    TOPICS,
    LogError,
    LogRecoveryWarning,
    McapSink,
    read_log,
    read_run,
    write_run,
)
from quadsim.plants import Disturbance, make_plant
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import RunStatus, simulate

SCHEMA_DIR = Path(__file__).parent / "schemas"
RUN_FIELDS = ("t", "x", "ref", "u", "u_applied", "fine_t", "fine_x", "path_xy", "final_ref")


LOADED = Disturbance(bias=-0.05, payload=0.5)


def fly(path: Path, *, plant="mujoco", duration=3.0, controller=None, reference=None,
        disturbance=LOADED, x0=None, chunk_size=16 * 1024):
    plant = make_plant(plant, disturbance=disturbance)
    reference = reference or LettersPath(tf=4.0)
    params = make_plant("analytic").params  # the controller's nominal model
    controller = controller or PDController(params)
    info = {"controller": {"name": controller.name, **controller.config()}, "plant": plant.name,
            "disturbance": {"bias": disturbance.bias, "payload": disturbance.payload},
            "reference": reference.config(), "seed": 7}
    return simulate(plant, controller, reference, ts=0.2, duration=duration, x0=x0, info=info,
                    sinks=[McapSink(path, chunk_size=chunk_size)])


def assert_same_run(a, b, *, steps: int | None = None) -> None:
    """b equals a (or a's first `steps` control steps) exactly, NaN included."""
    k = len(a.u) if steps is None else steps
    t_end = a.t[k]
    cut = {"t": k + 1, "x": k + 1, "ref": k + 1, "u": k, "u_applied": k}
    for name in RUN_FIELDS:
        va, vb = getattr(a, name), getattr(b, name)
        if name in cut:
            va = va[: cut[name]]
        elif name.startswith("fine"):
            va = va[a.fine_t <= t_end + 1e-9]
        if va is None:
            assert vb is None, name
            continue
        assert np.array_equal(va, vb, equal_nan=True), name
    assert len(b.diagnostics) == k
    for da, db in zip(a.diagnostics, b.diagnostics):
        assert (da.solve_ms, da.status, da.iterations, da.fallback, da.d_hat) == \
            (db.solve_ms, db.status, db.iterations, db.fallback, db.d_hat)
        assert np.array_equal(da.predicted, db.predicted) and np.array_equal(da.v, db.v)


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    return fly(path), path


def test_read_run_returns_the_same_run(logged):
    run, path = logged
    back = read_run(path)
    assert_same_run(run, back)
    assert (back.status, back.reason, back.ts) == (run.status, run.reason, run.ts)
    assert back.info == json.loads(json.dumps(run.info))
    assert back.summary() == run.summary()


def test_mcaps_own_reader_gives_the_same_arrays_at_simulation_time(logged):
    run, path = logged
    control, fine, commands = [], [], []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            body = json.loads(message.data)
            if channel.topic == "/quad/state":
                assert message.log_time == round(body["t"] * 1e9)
                (control if body["source"] == "control" else fine).append(body)
            elif channel.topic == "/quad/command":
                commands.append(body)
    assert np.array_equal([m["x"] for m in control], run.x)
    assert np.array_equal([m["t"] for m in control], run.t)
    assert np.array_equal([m["x"] for m in fine], run.fine_x)
    assert np.array_equal([m["u_applied"] for m in commands], run.u_applied)
    # Physics samples at 50 Hz, the control states every Ts.
    assert np.allclose(np.diff([m["t"] for m in fine]), 0.02)
    assert len(control) == len(run.u) + 1


def _complete(message, schema, where="") -> list[str]:
    """Fields the published schema lists that the message leaves out (recursively)."""
    missing = []
    if schema.get("type") == "object" and isinstance(message, dict):
        for key, sub in schema.get("properties", {}).items():
            if key not in message:
                missing.append(f"{where}.{key}")
            else:
                missing += _complete(message[key], sub, f"{where}.{key}")
    elif schema.get("type") == "array" and isinstance(message, list):
        for i, item in enumerate(message):
            missing += _complete(item, schema.get("items", {}), f"{where}[{i}]")
    return missing


def _validator(schema: dict) -> jsonschema.protocols.Validator:
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def test_every_foxglove_message_validates_against_foxglove_schemas(logged):
    _run, path = logged
    published = {p.stem: json.loads(p.read_text()) for p in SCHEMA_DIR.glob("foxglove.*.json")}
    validators = {name: _validator(schema) for name, schema in published.items()}
    embedded: dict[str, jsonschema.protocols.Validator] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            body = json.loads(message.data)
            if schema.name not in embedded:
                embedded[schema.name] = _validator(json.loads(schema.data))
            embedded[schema.name].validate(body)  # our own (embedded) schema holds for every message
            assert schema.name == TOPICS[channel.topic] and channel.message_encoding == "json"
            if schema.name.startswith("foxglove."):
                validators[schema.name].validate(body)
                assert not _complete(body, published[schema.name]), channel.topic
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert set(counts) == set(TOPICS), "every topic carries messages"
    assert counts["/tf"] == counts["/quad/pose"] == len(_run.fine_t)


def test_foxglove_messages_carry_the_states(logged):
    run, path = logged
    with open(path, "rb") as f:
        tfs = [json.loads(m.data) for _s, c, m in make_reader(f).iter_messages(topics=["/tf"])]
    tf = tfs[-1]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "quad")
    assert np.allclose([tf["translation"][k] for k in "xyz"], run.fine_x[-1, S.POS], atol=0)
    q = np.array([tf["rotation"][k] for k in "wxyz"])
    assert np.allclose(S.quat_to_matrix(q), S.euler_to_matrix(*run.fine_x[-1, S.ANGLES]), atol=1e-12)


def test_metadata_and_attached_model_make_the_log_self_contained(logged):
    _run, path = logged
    log = read_log(path)
    meta = log.metadata
    assert meta["plant"] == "mujoco" and meta["disturbance"] == {"bias": -0.05, "payload": 0.5}
    assert meta["controller"]["name"] == "pd"
    assert meta["reference"] == {"kind": "mpc", "tf": 4.0, "height": 1.0}
    assert meta["ts"] == 0.2 and meta["duration"] == 3.0 and meta["seed"] == 7
    assert {"mujoco", "numpy", "mcap", "python"} <= set(meta["versions"])
    assert meta["git"] and meta["model"] == MODEL_ATTACHMENT
    # The attachment is the nominal model (payload not baked in) and compiles on its own.
    model = mujoco.MjModel.from_xml_string(log.model_xml)
    nominal = make_plant("mujoco").model
    assert np.array_equal(model.body_mass, nominal.body_mass)
    assert np.array_equal(model.actuator_gear, nominal.actuator_gear)
    with open(path, "rb") as f:
        reader = make_reader(f)
        names = [m.name for m in reader.iter_metadata()]
        assert RUN_METADATA in names and "quadsim.result" in names


@pytest.mark.parametrize("case", ["crash", "controller_error"])
def test_a_run_that_ends_early_is_logged_with_its_status(tmp_path, case):
    path = tmp_path / f"{case}.mcap"
    if case == "crash":  # the floor is 3 m below: falling from z = -2.5 hits it within a second
        controller = PDController(make_plant("analytic").params)
        run = fly(path, controller=controller, reference=ConstantReference((0, 0, -6, 0)),
                  x0=S.make_state(position=(0, 0, -2.5)), duration=5.0)
        assert run.status is RunStatus.COLLISION
    else:
        run = fly(path, controller=FailingController(make_plant("analytic").params, fail_at=1.0))
        assert run.status is RunStatus.CONTROLLER_ERROR
    back = read_run(path)
    assert (back.status, back.reason) == (run.status, run.reason)
    assert_same_run(run, back)


def test_write_run_logs_an_existing_run_and_non_finite_values_read_as_nan(tmp_path):
    run = fly(tmp_path / "first.mcap", plant="analytic", duration=1.0, disturbance=Disturbance())
    again = read_run(write_run(run, tmp_path / "again.mcap"))
    assert_same_run(run, again)
    run.x[-1, 0] = np.nan  # as a diverged run would end
    run.fine_x[-1, 1] = np.inf
    back = read_run(write_run(run, tmp_path / "nan.mcap"))
    assert np.isnan(back.x[-1, 0]) and np.isnan(back.fine_x[-1, 1])  # JSON has no inf: read as NaN
    assert np.array_equal(back.x[:-1], run.x[:-1])


def _expected_steps(path: Path, cut: int) -> int:
    """Control steps whose records all lie in chunks ending before byte `cut`, counted with mcap's
    own chunk index and record parser (not quadsim's reader)."""
    counts = {"control": 0, "cmd": 0, "ref": 0}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        for index in summary.chunk_indexes:
            if index.chunk_start_offset + index.chunk_length > cut:
                continue
            f.seek(index.chunk_start_offset + 9)  # past the record's opcode (1 byte) and length (8)
            for record in breakup_chunk(Chunk.read(ReadDataStream(f))):
                if not isinstance(record, Message):
                    continue
                topic, body = topics[record.channel_id], json.loads(record.data)
                if topic == "/quad/state" and body["source"] == "control":
                    counts["control"] += 1
                elif topic == "/quad/command":
                    counts["cmd"] += 1
                elif topic == "/reference":
                    counts["ref"] += 1
    return max(0, min(counts["cmd"], counts["control"] - 1, counts["ref"] - 1))


def test_truncated_logs_recover_every_complete_chunk(tmp_path):
    full = tmp_path / "full.mcap"
    run = fly(full, duration=4.0, chunk_size=4096)
    data = full.read_bytes()
    size = len(data)
    cuts = sorted({60, 300, 2000, size // 5, size // 3, size // 2, 2 * size // 3, size - 300, size - 1})
    recovered = []
    for cut in cuts:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                back = read_run(path)
            except LogError as exc:  # cut inside the header/metadata: a clear error, nothing to recover
                assert "quadsim log" in str(exc)
                recovered.append(None)
                continue
        assert any(issubclass(w.category, LogRecoveryWarning) for w in caught), cut
        message = str(next(w.message for w in caught if issubclass(w.category, LogRecoveryWarning)))
        assert len(back.u) == _expected_steps(full, cut), cut
        if not len(back.t):  # no complete chunk yet: an empty run, said so
            assert "recovered no flight data" in message
            recovered.append(0)
            continue
        assert f"recovered {len(back.u)} control steps" in message
        # Only a cut inside the file's summary keeps the run's own end (status) record.
        assert back.status is (run.status if len(back.u) == len(run.u) else RunStatus.INTERRUPTED)
        assert_same_run(run, back, steps=len(back.u))
        recovered.append(len(back.u))
    steps = [r for r in recovered if r is not None]
    assert steps == sorted(steps) and steps[-1] >= len(run.u) - 1, recovered
    assert recovered[0] is None  # 60 bytes: not even the metadata


def test_corrupted_bytes_recover_the_chunks_before_them(tmp_path):
    full = tmp_path / "full.mcap"
    run = fly(full, duration=4.0, chunk_size=4096)
    data = bytearray(full.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    with pytest.warns(LogRecoveryWarning, match="recovered"):
        back = read_run(path)
    assert 0 < len(back.u) < len(run.u)
    assert_same_run(run, back, steps=len(back.u))


def test_files_that_are_not_quadsim_logs_get_a_clear_error(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_run(text)
    other = tmp_path / "other.mcap"
    from mcap.writer import Writer

    with open(other, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/x", "json", schema)
        writer.add_message(channel, log_time=0, publish_time=0, data=b"{}")
        writer.finish()
    with pytest.raises(LogError, match="not a quadsim log"):
        read_run(other)
    with pytest.raises(LogError, match="not found"):
        read_run(tmp_path / "missing.mcap")


def test_the_foxglove_layout_shows_only_topics_the_logs_have():
    import re

    layout = json.loads((Path(__file__).parent.parent / "foxglove" / "quadsim-layout.json").read_text())
    text = json.dumps(layout)
    used = set(re.findall(r'"(/[a-z_/]+)(?=[{.\[]|")', text)) - {"/move_base_simple/goal", "/clicked_point",
                                                                   "/initialpose"}
    assert used and used <= set(TOPICS), used - set(TOPICS)
    panel = layout["configById"]["3D!quadsim"]
    assert {"/quad/model", "/reference/path", "/mpc/prediction"} <= set(panel["topics"])
    plots = [c for k, c in layout["configById"].items() if k.startswith("Plot!")]
    assert len(plots) == 3 and all(c["paths"] for c in plots)


def test_the_log_is_streamed_while_the_run_flies(tmp_path):
    """What a killed process leaves: read the file while it is still being written."""
    path = tmp_path / "live.mcap"
    seen = []

    class Reader:  # runs after the McapSink on every step
        def begin(self, info):
            pass

        def record(self, step):
            seen.append(len(read_log(path, warn=False).run.u))

        def end(self, run):
            pass

    plant = make_plant("mujoco")
    reference = LettersPath(tf=4.0)
    simulate(plant, PDController(plant.params), reference, ts=0.2, duration=3.0,
             info={"reference": reference.config()}, sinks=[McapSink(path), Reader()])
    assert seen == sorted(seen) and seen[-1] >= len(seen) - 4, seen  # at most a chunk (~3 steps) behind
