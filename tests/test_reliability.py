"""Reliability: bad input is refused cleanly, faults are survived and recorded, no log is lost.

Bad input: one line on stderr that says what is wrong and what to do, exit code 2, no traceback,
no output file left behind. Faults: each is injected for real (a failing QP, a NaN in the
physics, a geofence, signals and SIGKILL to a real ``quadsim fly`` process) and must end in the
matching status, in the summary and in the log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from proxsuite import proxqp

from controllers.linear_mpc import MergedLinearMPC
from quadsim import gl, outputs
from quadsim import state as S
from quadsim.cli import main
from quadsim.log import McapSink, read_log, read_run, write_run
from quadsim.params import MODELS_DIR
from quadsim.plants import MujocoPlant
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import Command, FlightVolume, RunStatus, simulate

QUADSIM = Path(sys.executable).with_name("quadsim")
QUAD_XML = (MODELS_DIR / "quadrotor.xml").read_text()


def _variant(tmp_path: Path, *edits: str) -> str:
    """A copy of the quadrotor MJCF with edits (old, new, old, new, ...), as a --model path."""
    xml = QUAD_XML
    for old, new in zip(edits[::2], edits[1::2]):
        assert old in xml
        xml = xml.replace(old, new)
    path = tmp_path / "variant.xml"
    path.write_text(xml)
    return str(path)


def _refused(argv: list[str], capsys) -> str:
    """Run the command; it must exit 2 with one line on stderr. Returns that line."""
    assert main(argv) == 2, argv
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("quadsim: error:") and len(err.splitlines()) == 1, err
    assert "Traceback" not in captured.err
    return err


# Each case: extra fly arguments, or a function of tmp_path giving them, and words the message
# must contain (what is wrong and what to do).
FLY_MISTAKES = {
    "model missing": (["--model", "no/such.xml"], ["not found", "existing MJCF"]),
    "malformed XML": (lambda d: ["--model", _variant(d, "</mujoco>", "")], ["cannot compile", "XML"]),
    "no thrust site": (lambda d: ["--model", _variant(d, "thrust3", "prop3")],
                       ["thrust site(s) thrust3"]),
    "actuator missing": (lambda d: ["--model", _variant(
        d, '<motor class="rotor" name="rotor4" site="thrust4" gear="0 0 28 0 0 -11"/>', "",
        'ctrl="0.70071 0.70071 0.70071 0.70071"', 'ctrl="0.70071 0.70071 0.70071"')],
        ["4 rotor actuators", "found 3"]),
    "rotor sign": (lambda d: ["--model", _variant(d, 'site="thrust2" gear="0 0 28 0 0 -11"',
                                                  'site="thrust2" gear="0 0 28 0 0 11"')],
                   ["must alternate", "flip the wrong sign"]),
    "zero mass": (lambda d: ["--model", _variant(d, 'mass="8"', 'mass="0"')], ["cannot compile", "mass"]),
    "negative inertia": (lambda d: ["--model", _variant(d, 'diaginertia="10 10 15"', 'diaginertia="10 -10 15"')],
                         ["cannot compile"]),
    "duration 0": (["--duration", "0"], ["--duration", "must be > 0"]),
    "duration under Ts": (["--duration", "0.1"], ["shorter than one control period"]),
    "Ts not a multiple": (["--ts", "0.123"], ["not a whole multiple", "choose e.g. Ts = 0.125"]),
    "horizon 0": (["--horizon", "0"], ["--horizon", "must be >= 1"]),
    "pole outside": (["--controller", "offset-free", "--poles", "0.1", "0.2", "1.2"], ["unit circle"]),
    "bias too negative": (["--bias", "-0.85"], ["cannot carry", "bias above -0.7993"]),
    "bias too positive": (["--bias", "0.8"], ["cannot hold height", "bias below 0.7007"]),
    "payload too heavy": (["--payload", "9.5"], ["cannot carry", "at most 9.125 kg"]),
    "start infeasible": (["--reference", "step", "--start", "90", "0", "0", "0", "--target", "0", "0", "0", "0"],
                         ["outside the MPC's feasible set", "closer to the reference"]),
    "start outside volume": (["--reference", "hover", "--start", "0", "0", "5", "0", "--volume",
                              "-1", "1", "-1", "1", "-1", "1"], ["outside the flight volume", "widen"]),
    "empty volume": (["--volume", "1", "-1", "-1", "1", "-1", "1"], ["XMIN < XMAX"]),
    "negative R": (["--r-weight", "-1"], ["--r-weight", "must be > 0"]),
    "negative Q": (["--controller", "offset-free", "--q-weight", "-2"], ["--q-weight", "must be > 0"]),
    "another controller's option": (["--controller", "nmpc", "--poles", "0.1", "0.2", "0.3"],
                                    ["--poles applies only to --controller offset-free, not nmpc"]),
    "unknown controller": (["--controller", "pid"], ["invalid choice", "'linear', 'offset-free', 'nmpc'"]),
    "unknown plant": (["--plant", "gazebo"], ["invalid choice", "'mujoco', 'analytic', 'rigid'"]),
    "unknown reference": (["--reference", "circle"], ["invalid choice", "'mpc', 'hover', 'step'"]),
    "unknown camera": (["--camera", "top"], ["invalid choice", "'chase', 'overview'"]),
}


@pytest.mark.parametrize("case", FLY_MISTAKES)
def test_fly_refuses_bad_input_with_one_line_and_writes_nothing(case, tmp_path, capsys):
    extra, words = FLY_MISTAKES[case]
    extra = extra(tmp_path) if callable(extra) else extra
    log = tmp_path / "out" / "run.mcap"
    err = _refused(["fly", *extra, "--log", str(log)], capsys)
    for word in words:
        assert word in err, err
    assert not log.exists() and not log.with_suffix(".mp4").exists() and not log.parent.exists()


def test_other_commands_refuse_unwritable_output_folders_before_working(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for argv in (["figures", "fig10", "--out", str(blocker / "figs")], ["compare", "--out", str(blocker / "cmp")]):
        assert "is a file, not a folder" in _refused(argv, capsys)
    log = _short_log(tmp_path)
    log.with_suffix(".mp4").write_bytes(b"an older video")
    err = _refused(["render", str(log), "--output", str(log.with_suffix(".mp4"))], capsys)
    assert "already exists" in err and log.with_suffix(".mp4").read_bytes() == b"an older video"


@pytest.mark.parametrize("argv, words", [
    (["figures", "fig99"], ["unknown figure(s) fig99", "choose from", "linear-regulation"]),
    (["bench", "warp"], ["unknown benchmark(s) warp", "choose from", "linear"]),
])
def test_unknown_names_list_the_valid_ones(argv, words, capsys):
    err = _refused(argv, capsys)
    for word in words:
        assert word in err, err


def _short_log(tmp_path: Path, name: str = "run.mcap", duration: float = 1.0) -> Path:
    log = tmp_path / name
    assert main(["fly", "--reference", "hover", "--duration", str(duration), "--no-video", "--log", str(log)]) == 0
    return log


def test_existing_outputs_are_never_overwritten_silently(tmp_path, capsys, monkeypatch):
    log = _short_log(tmp_path)
    before = log.read_bytes()
    err = _refused(["fly", "--reference", "hover", "--duration", "1", "--no-video", "--log", str(log)], capsys)
    assert "already exists" in err and "--force" in err and log.read_bytes() == before
    # --force replaces it.
    assert main(["fly", "--reference", "hover", "--duration", "2", "--no-video", "--log", str(log), "--force"]) == 0
    assert len(read_run(log).u) == 10
    # Default names are numbered instead: both flights are kept.
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["fly", "--reference", "hover", "--duration", "1", "--no-video"]) == 0
    assert sorted(p.name for p in (tmp_path / "renders").iterdir()) == [
        "linear-hover-mujoco-2.mcap", "linear-hover-mujoco.mcap"]
    capsys.readouterr()


def test_only_named_outputs_count_as_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    taken = tmp_path / "renders" / "linear-hover-mujoco.mcap"
    taken.parent.mkdir()
    taken.write_bytes(b"an earlier flight")
    # Naming only the video: the default log is numbered, not refused, and never overwritten.
    log, video = outputs.claim([taken, tmp_path / "mine.mp4"], explicit=[False, True], force=True, option="--video")
    assert log.name == "linear-hover-mujoco-2.mcap" and video.name == "mine.mp4"
    # Nothing named: --force means the defaults.
    assert outputs.claim([taken], explicit=False, force=True, option="--log") == [taken]
    with pytest.raises(outputs.OutputError, match="same file"):
        outputs.claim([tmp_path / "a.mcap", tmp_path / "a.mcap"], explicit=True, force=True, option="--log")


@pytest.mark.parametrize("argv, words", [
    (["--video", "clip"], ["--video clip", ".mp4 or .mkv or .mov"]),
    (["--log", "run.txt"], ["--log run.txt", "must end in .mcap"]),
])
def test_output_names_the_writers_cannot_handle_are_refused_before_flying(argv, words, tmp_path, capsys,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _refused(["fly", "--reference", "hover", *argv], capsys)
    for word in words:
        assert word in err, err
    assert list(tmp_path.iterdir()) == []


def test_replaced_files_get_ordinary_permissions(tmp_path):
    fresh = tmp_path / "new.png"
    with outputs.replaced_atomically(fresh) as partial:
        partial.write_bytes(b"png")
    umask = os.umask(0)
    os.umask(umask)
    assert fresh.stat().st_mode & 0o777 == 0o666 & ~umask
    fresh.chmod(0o640)
    with outputs.replaced_atomically(fresh) as partial:
        partial.write_bytes(b"png again")
    assert fresh.stat().st_mode & 0o777 == 0o640


def test_an_output_folder_that_cannot_be_written_is_refused_before_flying(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("a file where a folder should be")
    err = _refused(["fly", "--reference", "hover", "--no-video", "--log", str(blocker / "run.mcap")], capsys)
    assert "is a file, not a folder" in err and "choose another" in err
    with pytest.raises(outputs.OutputError, match="is a folder"):
        outputs.claim([tmp_path], explicit=True, force=False, option="--log")


def test_an_interrupted_write_leaves_the_old_file_and_no_partial_one(tmp_path):
    video = tmp_path / "flight.mp4"
    video.write_bytes(b"the previous video")
    with pytest.raises(KeyboardInterrupt):
        with outputs.replaced_atomically(video) as partial:
            assert partial.suffix == ".mp4" and partial.parent == tmp_path
            partial.write_bytes(b"half a vid")
            raise KeyboardInterrupt
    assert video.read_bytes() == b"the previous video" and [p.name for p in tmp_path.iterdir()] == ["flight.mp4"]
    with outputs.replaced_atomically(video) as partial:
        partial.write_bytes(b"the new video")
    assert video.read_bytes() == b"the new video" and len(list(tmp_path.iterdir())) == 1


def test_logs_that_cannot_be_read_get_one_line(tmp_path, capsys):
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello\n")
    assert "not an MCAP file" in _refused(["replay", str(not_mcap)], capsys)

    from mcap.writer import Writer  # a valid MCAP file that quadsim did not write
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.finish()
    assert "not a quadsim log" in _refused(["render", str(foreign)], capsys)

    log = _short_log(tmp_path)
    newer = tmp_path / "newer.mcap"
    newer.write_bytes(log.read_bytes().replace(b"quadsim-log/2", b"quadsim-log/9"))
    err = _refused(["compare", str(newer)], capsys)
    assert "format quadsim-log/9" in err and "version that wrote it" in err

    head = tmp_path / "head.mcap"
    head.write_bytes(log.read_bytes()[:200])  # cut before the metadata: nothing to recover
    assert "nothing can be recovered" in _refused(["replay", str(head)], capsys)


def test_a_format_1_log_is_read_with_its_statuses_renamed(tmp_path):
    class Idle:  # no thrust: the quad drops onto the floor 3 m below within a second
        name = "idle"
        def reset(self): ...
        def config(self): return {}
        def step(self, x, ref, t): return Command(np.zeros(4))

    run = simulate(MujocoPlant(), Idle(), ConstantReference((0, 0, 0, 0)), duration=2.0)
    assert run.status is RunStatus.COLLISION
    log = write_run(run, tmp_path / "v2.mcap")
    old = tmp_path / "v1.mcap"
    # Same length replacements keep every record's length field valid (CRCs are of compressed data
    # in zstd chunks: rewrite uncompressed).
    old.write_bytes(log.read_bytes().replace(b"quadsim-log/2", b"quadsim-log/1"))
    assert read_log(old, warn=False).run.status is RunStatus.COLLISION


def test_no_rendering_backend_names_the_packages(tmp_path, capsys, monkeypatch):
    log = _short_log(tmp_path)
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setattr(gl, "probe", lambda backend: f"{backend}: library not found")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    err = _refused(["render", str(log)], capsys)
    assert "libegl1" in err and "libosmesa6" in err
    assert not any(p.suffix == ".mp4" for p in tmp_path.iterdir())


# ---- faults during a run ------------------------------------------------------------------------

def _nominal_quad():
    from quadsim.cli.common import nominal_quad
    return nominal_quad()


class _FailingQP:
    """A real proxsuite QP whose every solve is then marked failed (the injected fault)."""

    def __init__(self, qp) -> None:
        self._qp = qp
        self.results = qp.results

    def update(self, **kwargs) -> None:
        self._qp.update(**kwargs)

    def solve(self) -> None:
        self._qp.solve()
        self.results.info.status = proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED


def test_failing_linear_qps_fall_back_to_the_plan_then_the_lqr_and_the_flight_goes_on(tmp_path, monkeypatch):
    """From t = 8 s every QP of every subsystem fails, and the plans are forgotten at that moment.

    On this path the steps at 8.2-9.0 s and 13.2-14.0 s need the QP (elsewhere the LQR input is
    feasible and optimal, no QP is solved): the first failures meet no plan and must use the
    saturated LQR, the later ones the rest of the last plan. The flight goes on on the letters."""
    mpc = MergedLinearMPC(_nominal_quad())
    broken = {"on": False}
    for sub in mpc.mpcs.values():
        real_build = sub._build_qp
        monkeypatch.setattr(sub, "_build_qp", lambda real=real_build: _FailingQP(real()) if broken["on"] else real())

    class Breaker:  # a sink, so it acts between two control steps
        def begin(self, info): ...
        def record(self, step):
            if step.t >= 7.9 and not broken["on"]:
                broken["on"] = True
                for sub in mpc.mpcs.values():
                    sub._qp = sub._build_qp()
                    sub.reset()
        def end(self, run): ...

    log = tmp_path / "qp.mcap"
    run = simulate(MujocoPlant(), mpc, LettersPath(), duration=20.0, sinks=[Breaker(), McapSink(log)])
    summary = run.summary()
    statuses = [d.status for d in run.diagnostics]
    assert run.status is RunStatus.COMPLETE and summary["fallbacks"] >= 5
    assert not any(d.fallback for d in run.diagnostics[:40])
    assert any("previous plan" in s for s in statuses) and any("saturated LQR" in s for s in statuses)
    assert summary["path_max_m"] < 0.5  # still on the letters
    logged = read_run(log)
    assert [d.status for d in logged.diagnostics] == statuses and logged.summary()["fallbacks"] == summary["fallbacks"]


def test_the_open_loop_plan_is_replayed_for_a_few_failed_steps_only(monkeypatch):
    from controllers.subsystem_mpc import MPCSettings, SubsystemMPC

    mpc = SubsystemMPC(_nominal_quad().decompose(0.2)["x"], settings=MPCSettings(fallback_plan_steps=5))
    far = np.array([0.0, 0.0, 0.0, 3.0])  # 3 m away: the LQR input breaks its bound, the QP is needed
    good = mpc.solve(far)
    assert not good.fallback and good.iterations > 0
    real_build = mpc._build_qp
    monkeypatch.setattr(mpc, "_build_qp", lambda: _FailingQP(real_build()))
    mpc._qp = mpc._build_qp()
    sols = [mpc.solve(far) for _ in range(8)]
    assert all(s.fallback for s in sols)
    assert [s.status.endswith("previous plan") for s in sols] == [True] * 5 + [False] * 3
    np.testing.assert_allclose([s.u for s in sols[:5]], good.u_pred[1:6])
    # Then the saturated LQR, from the measured state: u = clip(-K x) = the bound here.
    assert all(s.status.endswith("saturated LQR") and s.u == pytest.approx(mpc.limits.u_min) for s in sols[5:])


def test_a_non_finite_physics_state_stops_the_run(tmp_path):
    plant = MujocoPlant()

    class Poison:  # corrupts MuJoCo's velocity after 1 s, as a diverging model would
        def begin(self, info): ...
        def record(self, step):
            if step.k == 4:
                plant.data.qvel[0] = np.nan
        def end(self, run): ...

    log = tmp_path / "nan.mcap"
    run = simulate(plant, MergedLinearMPC(_nominal_quad()), ConstantReference((0, 0, 0, 0)), duration=5.0,
                   sinks=[Poison(), McapSink(log)])
    assert run.status is RunStatus.NAN_VALUE and "unstable" in run.reason
    assert len(run.u) <= 7 and np.all(np.isfinite(run.x[:-1]))
    assert read_run(log).status is RunStatus.NAN_VALUE


def test_leaving_the_flight_volume_ends_the_run_out_of_bounds(tmp_path, capsys):
    log = tmp_path / "fence.mcap"
    rc = main(["fly", "--duration", "10", "--no-video", "--log", str(log), "--json",
               "--volume", "-1", "1", "-1", "0.5", "-1", "1"])
    assert rc == 1
    logged = read_run(log)
    assert logged.status is RunStatus.OUT_OF_BOUNDS and "y = 0.50" in logged.reason
    # It stopped at the end of the control step in which y passed 0.5 m.
    before = logged.fine_t <= logged.t[-2] + 1e-9
    assert logged.fine_x[before, S.Y].max() <= 0.5 < logged.fine_x[~before, S.Y].max()
    assert '"status": "out_of_bounds"' in capsys.readouterr().out
    with pytest.raises(ValueError, match="lower < upper"):
        FlightVolume((0, 0, 0), (1, 1, 0))


def _fly_in_background(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    """A long `quadsim fly` in a real process, returned once its log is being written."""
    log = tmp_path / "long.mcap"
    proc = subprocess.Popen([str(QUADSIM), "fly", "--duration", "600", "--no-video", "--log", str(log), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 60
    while not (log.exists() and log.stat().st_size > 100_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the flight did not start logging within 60 s"
        time.sleep(0.05)
    return proc, log


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_the_flight_with_a_complete_log_and_a_summary(sig, tmp_path):
    proc, log = _fly_in_background(tmp_path)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert '"status": "interrupted"' in out and f"stopped by {sig.name}" in out
    logged = read_log(log)  # no warning: the file was finished properly
    assert logged.complete and logged.run.status is RunStatus.INTERRUPTED
    assert 0 < logged.run.t[-1] < 600


def test_a_killed_flight_keeps_everything_up_to_its_last_complete_chunk(tmp_path):
    proc, log = _fly_in_background(tmp_path)
    time.sleep(0.3)
    proc.kill()
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    with pytest.warns(UserWarning, match="recovered"):
        logged = read_log(log)
    run = logged.run
    assert not logged.complete and run.status is RunStatus.INTERRUPTED and len(run.u) >= 5
    # What was recovered is a consistent flight: every step, its state and the physics samples.
    np.testing.assert_allclose(np.diff(run.t), 0.2, atol=1e-9)
    assert len(run.x) == len(run.u) + 1 and run.fine_t[-1] <= run.t[-1] + 1e-9
    assert np.all(np.isfinite(run.x)) and np.abs(run.x[:, S.Z] - run.ref[:, 2]).max() < 0.2
