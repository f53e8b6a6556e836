"""Offset-free tracking: the observer's poles and convergence, offsets removed on MuJoCo, heavy payloads."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controllers.linear_mpc import MergedLinearMPC
from controllers.offset_free import DisturbanceObserver, OffsetFreeMPC
from quadsim import state as S
from quadsim.plants import Disturbance, make_plant
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import RunStatus, simulate

HOLD = ConstantReference((0.0, 0.0, 1.0, 0.0))
START = S.make_state(position=(0.0, 0.0, 1.0))
# Holding the weight of a payload dm needs dv_z = dm g / (4 kF) more thrust per rotor, i.e. an
# equivalent input disturbance d = -dm g / (4 kF) (course parameters: 4 kF = 112).
PAYLOAD_D = -1.0 * 9.81 / 112.0


@pytest.fixture(scope="module")
def z_sub(quad):
    return quad.decompose(0.2)["z"]


def _hold(quad, controller, disturbance, duration=20.0):
    plant = make_plant("mujoco", disturbance=disturbance)
    return simulate(plant, controller, HOLD, duration=duration, x0=START)


def _settled_after(values: np.ndarray, target: float, tol: float, ts: float = 0.2) -> float:
    """First time [s] from which |values - target| <= tol for good."""
    bad = np.flatnonzero(np.abs(values - target) > tol)
    return 0.0 if bad.size == 0 else (bad[-1] + 1) * ts


@pytest.mark.parametrize("poles", [(0.1, 0.2, 0.3), (0.5, 0.6, 0.7), (0.0, 0.3 + 0.2j, 0.3 - 0.2j)])
def test_observer_error_dynamics_have_the_requested_poles(z_sub, poles):
    observer = DisturbanceObserver(z_sub, poles)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(observer.error_matrix)),
                               np.sort_complex(np.asarray(poles, dtype=complex)), atol=1e-9)


@pytest.mark.parametrize("poles, match", [
    ((0.1, 0.2), "needs 3 poles"),
    ((0.1, 0.2, 1.0), "inside the unit circle"),
    ((0.1, 0.2, -1.5), "inside the unit circle"),
])
def test_bad_poles_are_refused(z_sub, poles, match):
    with pytest.raises(ValueError, match=match):
        DisturbanceObserver(z_sub, poles)


def test_observer_recovers_state_and_disturbance_on_the_linear_model(z_sub, rng):
    """On the model itself the error is (A_bar + L C_bar)^k e0: gone to 1e-9 after 20 steps."""
    observer = DisturbanceObserver(z_sub)
    x, d = np.array([0.3, 1.0]), -0.1
    observer.reset(x[1] + 0.05)
    for u in rng.uniform(-0.2, 0.3, size=20):
        observer.update(u, x[1])
        x = z_sub.Ad @ x + z_sub.Bd[:, 0] * (u + d)
    np.testing.assert_allclose(observer.state, x, atol=1e-9)
    assert observer.d == pytest.approx(d, abs=1e-9)


def test_plain_linear_mpc_leaves_the_offset_the_lqr_gain_predicts(quad):
    controller = MergedLinearMPC(quad)
    run = _hold(quad, controller, Disturbance(bias=-0.1))
    offset = run.x[-1, S.Z] - 1.0
    # At rest the z input is v = -K (x - x_s) = K_z * (1 - z) and must cancel d = -0.1: the
    # offset is -0.1 / K_z with K the unconstrained LQR gain (about -0.53 m).
    mpc = controller.mpcs["z"]
    p = scipy.linalg.solve_discrete_are(mpc.A, mpc.B, 10.0 * np.eye(2), np.array([[100.0]]))
    k = np.linalg.solve(100.0 + mpc.B.T @ p @ mpc.B, mpc.B.T @ p @ mpc.A)[0]
    assert offset == pytest.approx(-0.1 / k[1], abs=1e-3)
    assert offset < -0.5


@pytest.mark.parametrize("disturbance, d_true", [
    (Disturbance(bias=-0.1), -0.1),
    (Disturbance(payload=1.0), PAYLOAD_D),
])
def test_offset_free_removes_the_offset_and_estimates_the_disturbance(quad, disturbance, d_true):
    run = _hold(quad, OffsetFreeMPC(quad), disturbance)
    assert run.status is RunStatus.COMPLETE
    z = run.x[:-1, S.Z]
    # Below 1 mm from 8 s on (the report's settling time); d_hat within 1e-3 from 4 s on.
    assert _settled_after(z, 1.0, 1e-3) <= 8.0
    assert _settled_after(run.d_hat, d_true, 1e-3) <= 4.0
    assert abs(run.x[-1, S.Z] - 1.0) < 1e-4
    assert run.d_hat[-1] == pytest.approx(d_true, abs=1e-5)


def test_slower_observer_poles_sag_further(quad):
    """The report: poles (0.5, 0.6, 0.7) give larger z overshoots than (0.1, 0.2, 0.3)."""
    worst = {}
    for poles in ((0.1, 0.2, 0.3), (0.5, 0.6, 0.7)):
        run = _hold(quad, OffsetFreeMPC(quad, poles=poles), Disturbance(bias=-0.1), duration=12.0)
        worst[poles] = np.abs(run.fine_x[:, S.Z] - 1.0).max()
    fast, slow = worst.values()
    assert slow > 2 * fast  # measured: 0.83 m against 0.34 m
    assert fast > 0.1  # the bias acts from t = 0, before any estimate: a real sag


def test_slower_observer_poles_overshoot_further_on_the_path(quad):
    """Figure 9 of the report: along the letters path under the bias, poles (0.5, 0.6, 0.7) give
    larger z overshoots than (0.1, 0.2, 0.3).

    Measured (MuJoCo, bias -0.1, 40 s): largest |z - z_ref| 0.86 m against 0.36 m, z velocity
    -0.82..0.38 m/s against -0.57..0.23 m/s. Both peaks come in the first 2 s, while d_hat
    converges; from 10 s on both track z within 4 cm.
    """
    worst, z_dot = {}, {}
    for poles in ((0.1, 0.2, 0.3), (0.5, 0.6, 0.7)):
        plant = make_plant("mujoco", disturbance=Disturbance(bias=-0.1))
        run = simulate(plant, OffsetFreeMPC(quad, poles=poles), LettersPath(), duration=40.0)
        assert run.status is RunStatus.COMPLETE
        on_path = run.fine_t <= run.path_tf + 1e-9
        # The reference is held over each control period, as the controller saw it.
        k = np.searchsorted(run.t, run.fine_t[on_path], side="right") - 1
        worst[poles] = np.abs(run.fine_x[on_path, S.Z] - run.ref[k, 2]).max()
        z_dot[poles] = run.fine_x[on_path, S.Z_DOT]
    fast, slow = worst.values()
    assert slow > 2 * fast
    (fast_lo, fast_hi), (slow_lo, slow_hi) = ((v.min(), v.max()) for v in z_dot.values())
    assert slow_lo < fast_lo - 0.1 and slow_hi > fast_hi + 0.1


def test_a_payload_too_heavy_for_the_input_bounds_is_reported(quad):
    # 4 kg needs v_z = 4 * 9.81 / 112 = 0.35 > 0.3 to hover.
    plant = make_plant("mujoco", disturbance=Disturbance(payload=4.0))
    run = simulate(plant, OffsetFreeMPC(quad), HOLD, duration=20.0, x0=START)
    assert run.status is RunStatus.INFEASIBLE
    assert "cannot hold the reference" in run.reason and "payload too heavy" in run.reason
    assert run.t[-1] < 5.0  # stopped within seconds, long before the 3 m drop to the floor
    assert any(d.status.startswith("z: infeasible target") for d in run.diagnostics)


def test_a_payload_too_heavy_to_lift_at_all_is_reported_when_it_falls(quad):
    # 10 kg: 18 kg in all needs 176.6 of thrust, the rotors give at most 168; it falls before
    # the estimate can settle, and the crash says why.
    plant = make_plant("mujoco", disturbance=Disturbance(payload=10.0))
    run = simulate(plant, OffsetFreeMPC(quad), HOLD, duration=20.0, x0=START)
    assert run.status in (RunStatus.COLLISION, RunStatus.INFEASIBLE)
    assert "infeasible target" in run.reason


def test_offset_free_flies_the_path_under_the_bias(quad):
    run = simulate(make_plant("mujoco", disturbance=Disturbance(bias=-0.1)), OffsetFreeMPC(quad), LettersPath(),
                   duration=50.0)
    summary = run.summary()
    assert run.status is RunStatus.COMPLETE and summary["fallbacks"] == 0
    assert summary["final_position_error_m"] <= 0.05
    assert 0.0 <= summary["u_min"] and summary["u_max"] <= 1.5
    assert summary["d_hat_final"] == pytest.approx(-0.1, abs=1e-4)


def test_fly_offset_free_reports_an_infeasible_payload(capsys, tmp_path):
    from quadsim.cli import main

    code = main(["fly", "--controller", "offset-free", "--payload", "4", "--reference", "hover",
                 "--target", "0", "0", "1", "0", "--no-video", "--log", str(tmp_path / "heavy.mcap")])
    assert code == 1
    assert "payload too heavy" in capsys.readouterr().err
