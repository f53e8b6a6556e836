"""Replay of logs through the plants, and the fly command's log/video outputs end to end."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from flight_helpers import PDController

from quadsim import cli
from quadsim.cli import common
from quadsim.log import McapSink, read_log, read_run
from quadsim.plants import Disturbance, make_plant
from quadsim.references import LettersPath
from quadsim.replay import replay_log
from quadsim.runner import simulate

DISTURBED = Disturbance(bias=-0.05, payload=0.5, mass_scale=1.1, inertia_scale=0.9)


def _fly(path, plant="mujoco", disturbance=DISTURBED, duration=3.0):
    plant = make_plant(plant, disturbance=disturbance)
    reference = LettersPath(tf=4.0)
    controller = PDController(make_plant("analytic").params)
    info = {"controller": {"name": "pd"}, "plant": plant.name,
            "disturbance": dataclasses.asdict(disturbance),
            "reference": reference.config()}
    return simulate(plant, controller, reference, ts=0.2, duration=duration, info=info,
                    sinks=[McapSink(path)])


@pytest.fixture(scope="module")
def mujoco_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "mujoco.mcap"
    _fly(path)
    return path


def test_mujoco_log_replays_through_mujoco_to_1e_9(mujoco_log):
    result = replay_log(mujoco_log, "mujoco")
    assert result.steps == 15 and not result.fault
    assert result.state_error.max() < 1e-9
    assert result.fine_position_error.max() < 1e-9


def test_replay_applies_the_payload_once_and_the_bias_not_again(mujoco_log):
    """The same open-loop replay with the bias added again, or without the payload, diverges."""
    log = read_log(mujoco_log)
    run = log.run

    def replay_with(disturbance):
        plant = make_plant("mujoco", disturbance=disturbance)
        plant.reset(run.x[0])
        return np.array([plant.step(u, run.ts) for u in run.u_applied])

    ok = replay_log(log, "mujoco").position_error[-1]
    twice = np.linalg.norm(replay_with(DISTURBED)[-1, 9:12] - run.x[-1, 9:12])
    no_payload = np.linalg.norm(replay_with(Disturbance(bias=0.0))[-1, 9:12] - run.x[-1, 9:12])
    assert ok < 1e-9 and twice > 0.1 and no_payload > 0.1


def test_analytic_plants_diverge_by_their_model_error(mujoco_log):
    rigid = replay_log(mujoco_log, "rigid")
    course = replay_log(mujoco_log, "analytic")
    # Rigid-body Euler kinematics is MuJoCo's model: only integrator error (RK4 at 5 ms vs DOP853).
    assert rigid.fine_position_error.max() < 1e-6
    # The course's small-angle kinematics differs at second order in the tilt: small, but not zero.
    assert 1e-8 < course.fine_position_error.max() < 0.05


def test_analytic_log_replays_through_its_own_plant(tmp_path):
    path = tmp_path / "analytic.mcap"
    _fly(path, plant="analytic", duration=2.0)
    assert replay_log(path, "analytic").state_error.max() < 1e-9


def test_replay_cli_prints_a_table_and_json(mujoco_log, capsys):
    assert cli.main(["replay", str(mujoco_log), "--plant", "rigid", "--every", "1"]) == 0
    out = capsys.readouterr().out
    assert "through rigid" in out and "|dp| [m]" in out
    assert cli.main(["replay", str(mujoco_log), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["plant"] == "mujoco" and data["max_state_error"] < 1e-9 and len(data["t"]) == 16


def test_replay_of_a_truncated_log_uses_what_was_recovered(mujoco_log, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mujoco_log.read_bytes()[: mujoco_log.stat().st_size // 2])
    assert cli.main(["replay", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    assert "warning" in captured.err and "recovered" in captured.err
    assert 0 < json.loads(captured.out)["steps"] < 15


def test_fly_writes_a_log_that_reads_back_as_the_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(common.CONTROLLERS, "pd", ("flight_helpers", "from_cli"))
    log = tmp_path / "fly.mcap"
    argv = ["fly", "--controller", "pd", "--duration", "2", "--tf", "3", "--bias", "-0.05",
            "--payload", "0.5", "--mass-scale", "1.1", "--inertia-scale", "0.9", "--log", str(log), "--no-video", "--json"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["log"] == str(log) and "video" not in summary
    back = read_run(log)
    # The same flight again, by hand: the logged run is exactly what simulate() gives.
    plant = make_plant("mujoco", disturbance=DISTURBED)
    controller = PDController(make_plant("analytic").params)
    again = simulate(plant, controller, LettersPath(tf=3.0), ts=0.2, duration=2.0)
    for name in ("t", "x", "u", "u_applied", "fine_t", "fine_x", "ref"):
        assert np.array_equal(getattr(back, name), getattr(again, name)), name
    assert back.info["controller"]["name"] == "pd"
    assert back.info["disturbance"] == {"bias": -0.05, "payload": 0.5, "mass_scale": 1.1, "inertia_scale": 0.9}


def test_fly_reports_a_crash_and_logs_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(common.CONTROLLERS, "pd", ("flight_helpers", "from_cli"))
    log = tmp_path / "crash.mcap"
    argv = ["fly", "--controller", "pd", "--reference", "step", "--start", "0", "0", "-2.5", "0",
            "--target", "0", "0", "-6", "0", "--duration", "5", "--log", str(log), "--no-video"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "ended early (collision)" in err and str(log) in err
    assert read_run(log).status.value == "collision"


@pytest.mark.render
def test_fly_with_the_linear_mpc_logs_and_renders(tmp_path, capsys):
    pytest.importorskip("controllers.linear_mpc", reason="the linear MPC is not in this checkout")
    from quadsim import gl

    try:
        gl.configure()
    except gl.GLUnavailable as exc:
        pytest.skip(f"no offscreen OpenGL backend: {exc}")
    log = tmp_path / "linear.mcap"
    argv = ["fly", "--duration", "2", "--tf", "2", "--log", str(log), "--width", "160", "--height", "96",
            "--fps", "10", "--json"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["video"] == str(log.with_suffix(".mp4")) and log.with_suffix(".mp4").stat().st_size > 1000
    back = read_log(log)
    assert back.complete and len(back.run.u) == 10 and back.run.diagnostics[0].predicted is not None
    assert replay_log(back, "mujoco").state_error.max() < 1e-9


def test_fly_without_a_gl_backend_still_logs_and_says_why_no_video(tmp_path, monkeypatch, capsys):
    from quadsim import gl

    monkeypatch.setitem(common.CONTROLLERS, "pd", ("flight_helpers", "from_cli"))
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setattr(gl, "probe", lambda backend: "cannot open display")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    log = tmp_path / "novideo.mcap"
    argv = ["fly", "--controller", "pd", "--reference", "hover", "--duration", "1", "--log", str(log)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "video skipped" in err and "apt-get install -y libegl1 libopengl0 libgl1-mesa-dri" in err
    assert read_log(log).complete and not log.with_suffix(".mp4").exists()
