"""Plants: MuJoCo against the rigid analytic model, disturbances, faults."""

from __future__ import annotations

import numpy as np
import pytest

from quadsim import state as S
from quadsim.plants import AnalyticPlant, Disturbance, MujocoPlant, make_plant

U_TRIM = np.full(4, 8 * 9.81 / 112)


def _excitation(k: int) -> np.ndarray:
    """A command that tilts, yaws and climbs: small sinusoids on top of trim."""
    return U_TRIM + np.array([0.004 * np.sin(0.7 * k), 0.003 * np.sin(0.5 * k + 1),
                              -0.004 * np.sin(0.6 * k + 2), 0.002 + 0.003 * np.sin(0.4 * k)])


def test_mujoco_matches_the_rigid_model_to_integration_accuracy(mj_model):
    x0 = S.make_state(omega=(0.01, -0.005, 0.1), angles=(0.02, -0.03, 0.4), velocity=(0.1, 0, 0),
                      position=(0, 0, 2.0))  # high enough to stay clear of the floor
    mj, rigid = MujocoPlant(mj_model), AnalyticPlant("rigid", model=mj_model)
    mj.reset(x0)
    rigid.reset(x0)
    worst = 0.0
    for k in range(50):  # 10 s
        u = _excitation(k)
        diff = mj.step(u, 0.2) - rigid.step(u, 0.2)
        diff[S.ANGLES] = np.angle(np.exp(1j * diff[S.ANGLES]))  # yaw may wrap at +-pi
        worst = max(worst, np.abs(diff).max())
        np.testing.assert_allclose(mj.trace[0], rigid.trace[0], atol=1e-12)
    assert np.abs(mj.state()[S.ANGLES]).max() > 0.1  # the excitation really tilts and yaws
    assert mj.fault() is None
    assert worst < 1e-8  # both integrate the same rigid body; only integration error remains


def test_course_model_departs_from_mujoco_when_rotating_and_tilted(mj_model):
    x0 = S.make_state(omega=(0.5, 0.0, 0.8), angles=(0.0, 0.3, 0.5))
    mj, course = MujocoPlant(mj_model), AnalyticPlant("course", model=mj_model)
    mj.reset(x0)
    course.reset(x0)
    diff = np.abs(mj.step(U_TRIM, 0.2) - course.step(U_TRIM, 0.2))
    assert diff[S.ANGLES].max() > 1e-2


def test_state_reset_roundtrips(mj_model, rng):
    plant = MujocoPlant(mj_model)
    x0 = rng.uniform(-0.5, 0.5, 12)
    plant.reset(x0)
    np.testing.assert_allclose(plant.state(), x0, atol=1e-12)


@pytest.mark.parametrize("name", ["mujoco", "analytic", "rigid"])
def test_payload_changes_the_vertical_acceleration(mj_model, name):
    plant = make_plant(name, model=mj_model, disturbance=Disturbance(payload=2.0))
    plant.reset(np.zeros(12))
    x = plant.step(U_TRIM, 0.2)
    expected_acc = 112 * U_TRIM[0] / 10.0 - 9.81  # thrust / (8 + 2) - g
    assert x[S.Z_DOT] == pytest.approx(expected_acc * 0.2, rel=1e-6)
    assert plant.params.mass == pytest.approx(10.0)
    assert plant.params.inertia[2] == pytest.approx(15 * 10 / 8)


def test_payload_does_not_touch_the_callers_model(mj_model):
    MujocoPlant(mj_model, disturbance=Disturbance(payload=3.0))
    assert mj_model.body_mass[1] == 8.0


@pytest.mark.parametrize("name", ["mujoco", "analytic"])
def test_bias_is_added_to_every_rotor(mj_model, name):
    plant = make_plant(name, model=mj_model, disturbance=Disturbance(bias=-0.1))
    np.testing.assert_allclose(plant.applied(U_TRIM), U_TRIM - 0.1)
    np.testing.assert_allclose(plant.applied(np.full(4, 1.6)), 1.5)
    plant.reset(np.zeros(12))
    x = plant.step(U_TRIM, 0.2)
    assert x[S.Z_DOT] == pytest.approx(-0.1 * 112 / 8 * 0.2, rel=1e-6)


def test_a_period_that_is_not_a_multiple_of_the_physics_step_is_refused(mj_model):
    plant = MujocoPlant(mj_model)
    with pytest.raises(ValueError, match="whole multiple"):
        plant.step(U_TRIM, 0.2013)


@pytest.mark.parametrize("name", ["mujoco", "rigid"])
def test_falling_into_the_ground_is_a_fault(mj_model, name):
    plant = make_plant(name, model=mj_model)
    plant.reset(np.zeros(12))
    for _ in range(20):  # free fall reaches -3 m after 0.78 s
        plant.step(np.zeros(4), 0.2)
        if plant.fault():
            break
    assert plant.fault() and plant.fault().startswith("collision")


def test_bad_disturbances_are_refused():
    with pytest.raises(ValueError, match="payload"):
        Disturbance(payload=-1.0)
    with pytest.raises(ValueError, match="bias"):
        Disturbance(bias=float("nan"))


@pytest.mark.parametrize("name", ["mujoco", "analytic"])
def test_a_non_finite_command_is_a_fault_not_a_silent_reset_or_a_hang(mj_model, name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT in the working folder
    plant = make_plant(name, model=mj_model)
    plant.reset(np.zeros(12))
    plant.step(np.array([0.7, np.nan, 0.7, 0.7]), 0.2)
    assert plant.fault() and plant.fault().startswith("nan")


@pytest.mark.parametrize("name", ["mujoco", "analytic", "rigid"])
@pytest.mark.parametrize(("mass_scale", "payload"), [(1.25, 0.0), (0.5, 1.0)])
def test_hover_thrust_scales_with_the_perturbed_mass(mj_model, name, mass_scale, payload):
    # Hover needs 4 kF u = m g per rotor command u: m = 8 * mass_scale + payload [kg], kF = 28.
    mass = 8.0 * mass_scale + payload
    u_hover = np.full(4, mass * 9.81 / 112)
    plant = make_plant(name, model=mj_model, disturbance=Disturbance(mass_scale=mass_scale, payload=payload))
    plant.reset(np.zeros(12))
    x = plant.step(u_hover, 1.0)
    assert abs(x[S.Z_DOT]) < 1e-9 and abs(x[S.Z]) < 1e-9
    assert plant.params.mass == pytest.approx(mass)
    nominal = make_plant(name, model=mj_model)
    nominal.reset(np.zeros(12))
    assert nominal.step(u_hover, 0.2)[S.Z_DOT] == pytest.approx((112 * u_hover[0] / 8 - 9.81) * 0.2, rel=1e-6)


@pytest.mark.parametrize("name", ["mujoco", "rigid"])
def test_inertia_scale_divides_the_angular_acceleration(mj_model, name):
    # A roll moment from rotors 2 and 4 (the +-y arms) about the body x axis: omega_dot = M / Ixx.
    u = U_TRIM + np.array([0.0, 0.01, 0.0, -0.01])
    rates = {}
    for scale in (1.0, 2.0):
        plant = make_plant(name, model=mj_model, disturbance=Disturbance(inertia_scale=scale))
        plant.reset(np.zeros(12))
        rates[scale] = plant.step(u, 0.01)[S.OMEGA]
    assert rates[1.0][0] == pytest.approx(0.2 * 28 * 0.02 / 10 * 0.01, rel=1e-6)  # arm kF du / Ixx * t
    np.testing.assert_allclose(rates[2.0], rates[1.0] / 2.0, rtol=1e-6, atol=1e-15)


def test_body_perturbations_are_refused_unless_positive_and_leave_the_callers_model(mj_model):
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="mass_scale must be a factor > 0"):
            Disturbance(mass_scale=bad)
        with pytest.raises(ValueError, match="inertia_scale must be a factor > 0"):
            Disturbance(inertia_scale=bad)
    MujocoPlant(mj_model, disturbance=Disturbance(mass_scale=2.0, inertia_scale=3.0))
    assert mj_model.body_mass[1] == 8.0 and mj_model.body_inertia[1, 2] == 15.0
