"""quadsim compare: open-loop agreement, prediction error, attitude sweep, CLI (numbers, not images)."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import scipy.linalg

from quadsim import compare
from quadsim import state as S
from quadsim.cli import common
from quadsim.cli import main as cli_main
from quadsim.log import McapSink
from quadsim.plants import MujocoPlant
from quadsim.quad import Quad, c2d
from quadsim.references import LettersPath
from quadsim.runner import Command, Diagnostics, Run, simulate

HORIZON = 20


class _LQR:
    """Stand-in model-based controller: discrete LQR on the hover linearization.

    Its "prediction" is the LQR closed loop of the linear model from the measured state, so
    prediction-error numbers mean what they mean for an MPC. The tests must not depend on the
    MPC controllers.
    """

    name = "lqr"

    def __init__(self, quad: Quad, ts: float = 0.2) -> None:
        x_s, self.u_s = quad.trim()
        ad, bd = c2d(*quad.linearize(x_s, self.u_s), ts)
        q = np.diag([1.0, 1.0, 1.0, 300.0, 300.0, 10.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
        r = 30.0 * np.eye(S.NU)
        p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
        self.k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
        self.closed = ad - bd @ self.k

    def reset(self) -> None:
        pass

    def config(self) -> dict:
        return {"kind": "lqr"}

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        target = np.zeros(S.NX)
        target[[S.X, S.Y, S.Z, S.GAMMA]] = ref
        dx = np.asarray(x) - target
        predicted = [dx]
        for _ in range(HORIZON):
            predicted.append(self.closed @ predicted[-1])
        return Command(self.u_s - self.k @ dx, Diagnostics(predicted=target + np.array(predicted)))


@pytest.fixture(scope="module")
def path_run(mj_model, quad) -> Run:
    """The stand-in flying the 40 s letters path on MuJoCo."""
    return simulate(MujocoPlant(mj_model), _LQR(quad), LettersPath(), duration=40.0)


def test_rigid_and_mujoco_agree_over_the_40s_path_commands(mj_model, path_run):
    assert path_run.status.value == "complete" and len(path_run.u) == 200
    ol = compare.open_loop(path_run.u_applied, x0=path_run.x[0], model=mj_model, plants=("mujoco", "rigid"))
    assert not ol.stopped and ol.t[-1] == pytest.approx(40.0)
    # MuJoCo replaying its own commands must reproduce the flight exactly (it is deterministic).
    np.testing.assert_array_equal(ol.states["mujoco"], path_run.fine_x)
    # The same rigid body integrated twice (RK4 at 5 ms vs DOP853 at rtol 1e-10): the bound.
    assert ol.position_divergence("rigid").max() <= 1e-4
    assert ol.attitude_divergence("rigid").max() <= 1e-6
    assert ol.summary()["plants"]["rigid"]["time_to_tolerance_s"] is None


def test_excitation_separates_the_course_model_by_its_kinematics(mj_model, quad):
    u = compare.excitation(quad)
    assert u.shape == (100, 4)
    ol = compare.open_loop(u, model=mj_model, source="excitation")
    assert not ol.stopped
    mj = ol.states["mujoco"]
    # The excitation climbs, turns to 45 degrees, tilts to 0.1 rad, and comes back to rest
    # in attitude, clear of the floor (z = -3 m) and far from the Euler singularity.
    assert mj[:, S.Z].max() == pytest.approx(1.0, abs=1e-6)
    assert mj[:, S.GAMMA].max() == pytest.approx(np.pi / 4, abs=0.01)
    assert S.tilt(mj).max() == pytest.approx(0.1, abs=0.005)
    assert mj[:, S.Z].min() > -2.0
    np.testing.assert_allclose(mj[-1, S.OMEGA], 0.0, atol=1e-9)
    assert ol.position_divergence("rigid").max() <= 1e-6
    # While yawed by gamma the course model applies a pitch (or roll) about the wrong axis: the
    # tilt vector ends up rotated by gamma, an attitude error of 2 tilt sin(gamma / 2).
    expected = 2 * 0.1 * np.sin(np.pi / 8)
    assert ol.attitude_divergence("analytic").max() == pytest.approx(expected, rel=0.02)
    # Nothing differs before the first tilt (t < 4 s), and then the course model drifts by metres.
    before = ol.t < 4.0
    assert ol.position_divergence("analytic")[before].max() < 1e-9
    assert ol.position_divergence("analytic")[-1] > 1.0
    np.testing.assert_array_less(np.abs(ol.angle_divergence("analytic")), np.pi)


def test_open_loop_rejects_bad_commands(mj_model):
    with pytest.raises(ValueError, match=r"\(K, 4\)"):
        compare.open_loop(np.zeros((5, 3)), model=mj_model)
    with pytest.raises(ValueError, match="non-finite"):
        compare.open_loop(np.full((2, 4), np.nan), model=mj_model)
    with pytest.raises(ValueError, match="include it"):
        compare.open_loop(np.zeros((2, 4)), model=mj_model, plants=("rigid",))
    with pytest.raises(ValueError, match="tilt"):
        compare.excitation(Quad(mj_model), tilt=0.8)
    with pytest.raises(ValueError, match="divides 1 s"):
        compare.excitation(Quad(mj_model), ts=0.15)


def test_open_loop_stops_at_the_floor(mj_model):
    ol = compare.open_loop(np.zeros((20, 4)), model=mj_model, plants=("mujoco", "rigid"))
    assert "collision" in ol.stopped and ol.t[-1] < 1.0


def test_wrap_and_rotation_angle():
    np.testing.assert_allclose(compare.wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.2])),
                               [-np.pi + 0.1, np.pi - 0.1, 0.2])
    # Yaw 3.1 and -3.1 rad are 0.0832 rad apart, not 6.2.
    assert compare.rotation_angle(np.array([0, 0, 3.1]), np.array([0, 0, -3.1])) == pytest.approx(
        2 * np.pi - 6.2)
    assert compare.rotation_angle(np.array([1e-9, 0, 0]), np.zeros(3)) == pytest.approx(1e-9, rel=1e-6)
    # Against the trace formula on the state module's own rotation matrices.
    rng = np.random.default_rng(7)
    a, b = rng.uniform(-1, 1, (20, 3)), rng.uniform(-1, 1, (20, 3))
    trace = [np.trace(S.euler_to_matrix(*p).T @ S.euler_to_matrix(*q)) for p, q in zip(a, b, strict=True)]
    np.testing.assert_allclose(compare.rotation_angle(a, b), np.arccos((np.array(trace) - 1) / 2), atol=1e-9)


@pytest.fixture(scope="module")
def sweep(mj_model) -> compare.AttitudeSweep:
    return compare.attitude_sweep(mj_model, angles=np.array([0.0, 0.01, 0.035, 0.1, 0.2, 0.3]),
                                  yaw_rates=np.array([0.0, 1.0]))


def test_sweep_course_errors_are_kinematic_and_grow_with_tilt(sweep):
    # Forces, moments and Euler's equations are the same in both: only the Euler rates differ.
    not_angles = [i for i in range(S.NX) if not S.ANGLES.start <= i < S.ANGLES.stop]
    assert np.abs(sweep.course_derivative_error[..., not_angles]).max() < 1e-9
    # By hand, for body rates R'(0, 0, w) at alpha = beta = s: the course model's Euler rates
    # are off by w cos s sin s (1/cos s - 1) in alpha and w sin^2 s in gamma.
    s, w = sweep.angles[:, None], sweep.yaw_rates[None, :]
    hand = w * np.hypot(np.cos(s) * np.sin(s) * (1 / np.cos(s) - 1), np.sin(s) ** 2)
    np.testing.assert_allclose(sweep.course_rate_error, hand, atol=1e-8)
    # No yaw rate, nothing moves: the course model is exact at any tilt.
    assert sweep.course_accel_error[:, 0].max() < 1e-9
    turning = sweep.course_accel_error[:, 1]
    assert turning[0] < 1e-9 and np.all(np.diff(turning) > 0)
    assert turning[-1] > 10 * turning[2]


def test_sweep_linear_model_error_is_the_small_angle_error(sweep, params):
    # Height-holding thrust F = m g / cos^2 s; by hand the linear model's accelerations
    # (g beta, -g alpha, g (1/cos^2 s - 1)) against the true (g tan s / cos s... below).
    s = sweep.angles
    g = params.gravity
    true = np.stack([g * np.sin(s) / np.cos(s) ** 2, -g * np.tan(s), np.zeros_like(s)], axis=1)
    linear = np.stack([g * s, -g * s, g * (1 / np.cos(s) ** 2 - 1)], axis=1)
    hand = np.linalg.norm(linear - true, axis=1)
    np.testing.assert_allclose(np.linalg.norm(sweep.linear_derivative_error[:, 0, S.VEL], axis=1), hand,
                               atol=1e-9)
    # Without a yaw rate the state stays put for both, so the error after Ts is the same.
    np.testing.assert_allclose(sweep.linear_accel_error[:, 0], hand, atol=1e-6)
    assert np.all(np.diff(sweep.linear_accel_error[:, 0]) > 0)
    # At the course's bound (0.035 rad) a fifth of the 0.1 m/s^2 threshold; at 0.1 rad just below it.
    assert sweep.linear_accel_error[2, 0] < 0.02
    assert sweep.breaks_at(sweep.linear_accel_error, 0.1)[0] == pytest.approx(0.2)


def test_sweep_rejects_bad_angles(mj_model):
    with pytest.raises(ValueError, match="Euler singularity"):
        compare.attitude_sweep(mj_model, angles=np.array([1.5]))


def test_prediction_error_indexes_steps_ahead():
    # A made-up run whose every prediction is off by 0.01 m per step ahead along x.
    k, n = 6, 3
    x = np.zeros((k + 1, S.NX))
    x[:, S.X] = np.arange(k + 1)
    diags = []
    for i in range(k):
        pred = np.zeros((n + 1, S.NX))
        rows = np.arange(n + 1)
        pred[:, S.X] = np.minimum(i + rows, k) + 0.01 * rows
        diags.append(Diagnostics(predicted=pred))
    run = Run(t=np.arange(k + 1) * 0.2, x=x, ref=np.zeros((k + 1, 4)), u=np.zeros((k, 4)),
              u_applied=np.zeros((k, 4)), diagnostics=diags, fine_t=np.zeros(1), fine_x=np.zeros((1, 12)))
    err = compare.prediction_error(run)
    np.testing.assert_allclose(err.median_position(), 0.01 * np.arange(n + 1))
    # The last step's prediction runs past the end of the run (one state after it): the rest is missing.
    np.testing.assert_allclose(err.position[-1, :2], [0.0, 0.01])
    assert np.isnan(err.position[-1, 2:]).all()
    assert err.trusted_steps(tolerance=0.015) == 1
    assert err.summary(tolerance=0.015)["trusted_s"] == pytest.approx(0.2)


def test_prediction_error_of_a_model_based_controller(path_run):
    err = compare.prediction_error(path_run)
    assert err.horizon == HORIZON
    # Every prediction starts from the measured state.
    np.testing.assert_allclose(err.position[:, 0], 0.0, atol=1e-12)
    med = err.median_position()
    assert med[1] < med[5] < med[HORIZON]
    assert 0 < err.trusted_steps() <= HORIZON


def test_model_error_feeds_the_flown_thrusts_steps_ahead():
    k = 5
    run = Run(t=np.arange(k + 1) * 0.2, x=np.zeros((k + 1, S.NX)), ref=np.zeros((k + 1, 4)),
              u=np.zeros((k, 4)), u_applied=np.arange(k)[:, None] * np.ones((1, 4)), diagnostics=[],
              fine_t=np.zeros(1), fine_x=np.zeros((1, 12)))
    seen = []

    def drifting(x, u):  # moves 0.01 m along x per step and records which thrusts it was fed
        seen.append(u[:, 0].tolist())
        return x + 0.01 * np.eye(S.NX)[S.X]

    err = compare.model_error(run, drifting, horizon=3)
    np.testing.assert_allclose(err.median_position(), [0.0, 0.01, 0.02, 0.03])
    # Step j of the prediction made at step k gets the thrust applied at step k + j - 1.
    assert seen == [[0, 1, 2, 3, 4], [1, 2, 3, 4], [2, 3, 4]]
    assert np.isnan(err.position[-1, 2:]).all()


def test_models_fed_the_flown_thrusts_rank_as_expected(quad, path_run):
    models = compare.model_steps(quad)
    med = {name: compare.model_error(path_run, step).median_position() for name, step in models.items()}
    # The rigid model differs from MuJoCo by RK4's error over one 0.2 s step only; the course model
    # adds its kinematics, the hover linearization its small-angle error.
    assert med["rigid"][1] < 1e-6
    assert med["rigid"][40] < med["course"][40] < med["linear"][40]
    # One step of the linear model is the hover ZOH model: check it against c2d by hand.
    x_s, u_s = quad.trim()
    ad, bd = c2d(*quad.linearize(x_s, u_s), 0.2)
    x, u = path_run.x[:3], path_run.u_applied[:3]
    np.testing.assert_allclose(models["linear"](x, u), (ad @ x.T + bd @ (u - u_s).T).T, atol=1e-12)


def test_prediction_error_needs_predictions(path_run):
    bare = Run(t=path_run.t, x=path_run.x, ref=path_run.ref, u=path_run.u, u_applied=path_run.u_applied,
               diagnostics=[Diagnostics() for _ in path_run.diagnostics], fine_t=path_run.fine_t,
               fine_x=path_run.fine_x)
    with pytest.raises(ValueError, match="no predicted trajectory"):
        compare.prediction_error(bare)


def test_closed_loop_row_counts_clipped_thrusts(path_run, params):
    row = compare.closed_loop_row(path_run, u_min=params.u_min, u_max=params.u_max)
    clipped = int(np.any((path_run.u < 0) | (path_run.u > 1.5), axis=1).sum())
    assert row["thrust_violations"] == clipped
    assert row["path_rmse_m"] == path_run.summary()["path_rmse_m"] and row["status"] == "complete"


@pytest.fixture
def coarse_sweep(monkeypatch):
    """The CLI's sweep on a coarse grid (the default one takes seconds)."""
    coarse = functools.partial(compare.attitude_sweep, angles=np.array([0.0, 0.035, 0.11, 0.2]),
                               yaw_rates=np.array([0.0, 1.0]))
    monkeypatch.setattr(compare, "attitude_sweep", coarse)


def test_cli_flies_the_matrix_and_writes_json_and_plots(monkeypatch, capsys, tmp_path, coarse_sweep):
    monkeypatch.setattr(common, "build_controller", lambda name, quad, args: _LQR(quad, ts=args.ts))
    code = cli_main(["compare", "--controllers", "linear", "--plants", "mujoco", "rigid", "--duration", "2",
                     "--json", "--out", str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    flown = [(r["controller"], r["plant"]) for r in out["closed_loop"]]
    assert flown == [("linear", "mujoco"), ("linear", "rigid")]
    assert [o["source"] for o in out["open_loop"]] == ["excitation", "linear path commands"]
    assert out["open_loop"][1]["plants"]["rigid"]["max_position_m"] <= 1e-4
    assert len(out["prediction"]) == 2 and out["prediction"][0]["at_step"]["1"]["median_position_m"] >= 0
    # The models alone are measured on the physics plant's run only.
    assert [(m["plant"], m["model"]) for m in out["model_error"]] == [
        ("mujoco", "linear"), ("mujoco", "course"), ("mujoco", "rigid")]
    assert out["sweep"]["linear_breaks_at_rad"][0] == pytest.approx(0.11)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "attitude_sweep.png", "closed_loop_tracks.png", "open_loop_excitation.png",
        "open_loop_linear_path_commands.png", "prediction_error.png"]


class _Broken(_LQR):
    def step(self, x, ref, t):
        raise RuntimeError("solver exploded")


def test_cli_reports_a_controller_that_fails_at_once(monkeypatch, capsys, coarse_sweep):
    monkeypatch.setattr(common, "build_controller", lambda name, quad, args: _Broken(quad))
    assert cli_main(["compare", "--controllers", "nmpc", "--plants", "mujoco", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "controller_error" in text and "nmpc on mujoco: RuntimeError: solver exploded" in text
    assert "Model error" not in text and "path commands" not in text


def test_cli_bad_input_is_one_line_and_exit_2(capsys, tmp_path):
    assert cli_main(["compare", str(tmp_path / "missing.mcap"), "--controllers", "nmpc"]) == 2
    assert "nothing is flown" in capsys.readouterr().err
    assert cli_main(["compare", "--horizon", "0", "--skip-closed-loop"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_cli_compares_a_log_alone(capsys, tmp_path, mj_model, quad, coarse_sweep):
    reference = LettersPath()
    info = {"controller": {"name": "lqr"}, "plant": "mujoco", "reference": reference.config()}
    path = tmp_path / "lqr.mcap"
    flown = simulate(MujocoPlant(mj_model), _LQR(quad), reference, duration=3.0, info=info,
                     sinks=[McapSink(path)])
    assert cli_main(["compare", str(path), "--json", "--no-plots"]) == 0
    out = json.loads(capsys.readouterr().out)
    [ol] = out["open_loop"]
    assert ol["source"] == "log lqr.mcap" and ol["duration_s"] == pytest.approx(3.0)
    # The log's own flight is the MuJoCo replay, bit for bit; rigid agrees to integration accuracy.
    assert ol["plants"]["log"]["max_position_m"] == 0.0
    assert ol["plants"]["rigid"]["max_position_m"] <= 1e-6
    [row] = out["closed_loop"]
    assert (row["controller"], row["plant"]) == ("lqr", "mujoco")
    assert row["path_rmse_m"] == pytest.approx(flown.summary()["path_rmse_m"])
    assert out["prediction"][0]["horizon_steps"] == HORIZON and len(out["model_error"]) == 3
    # The same as tables: one section each.
    assert cli_main(["compare", str(path), "--no-plots"]) == 0
    text = capsys.readouterr().out
    for heading in ("Open loop: log lqr.mcap", "Closed loop: the logged run", "Prediction error",
                    "Model error", "Attitude sweep"):
        assert heading in text


def test_cli_rejects_a_file_that_is_not_a_log(capsys, tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log")
    assert cli_main(["compare", str(bad), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadsim: error:") and err.count("\n") == 1
