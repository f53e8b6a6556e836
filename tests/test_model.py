"""The MJCF: course parameters, rotor signs, hover keyframe, clean stepping, validation."""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from quadsim.errors import ModelError
from quadsim.params import DEFAULT_SCENE, MODELS_DIR, load_model, params_from_model

# The course hand-out's input map v = T u, v = (F, M_alpha, M_beta, M_gamma).
COURSE_T = np.array([
    [28.0, 28.0, 28.0, 28.0],
    [0.0, 5.6, 0.0, -5.6],
    [-5.6, 0.0, 5.6, 0.0],
    [11.0, -11.0, 11.0, -11.0],
])


def _rotor_wrenches(model: mujoco.MjModel) -> np.ndarray:
    """(4, 4): for each rotor alone at unit control, MuJoCo's (F_z, M_x, M_y, M_z) on the body."""
    data = mujoco.MjData(model)
    out = np.empty((4, 4))
    for i in range(4):
        mujoco.mj_resetData(model, data)
        data.ctrl[:] = 0.0
        data.ctrl[i] = 1.0
        mujoco.mj_forward(model, data)
        force, torque = data.qfrc_actuator[0:3], data.qfrc_actuator[3:6]
        assert np.allclose(force[:2], 0.0, atol=1e-12), "a rotor must push along body z only"
        out[:, i] = [force[2], *torque]
    return out


def test_parameters_are_the_course_values(params):
    assert params.mass == 8.0
    assert params.inertia == (10.0, 10.0, 15.0)
    assert params.gravity == pytest.approx(9.81)
    np.testing.assert_allclose(params.rotor_positions, [[0.2, 0, 0], [0, 0.2, 0], [-0.2, 0, 0], [0, -0.2, 0]])
    np.testing.assert_allclose(params.u_min, 0.0)
    np.testing.assert_allclose(params.u_max, 1.5)
    np.testing.assert_allclose(params.input_map, COURSE_T, atol=1e-12)


def test_each_rotor_alone_gives_the_course_force_and_moment_signs(mj_model):
    np.testing.assert_allclose(_rotor_wrenches(mj_model), COURSE_T, atol=1e-9)


def test_a_wrong_yaw_sign_is_caught():
    xml = (MODELS_DIR / "quadrotor.xml").read_text()
    flipped = xml.replace('site="thrust1" gear="0 0 28 0 0 11"', 'site="thrust1" gear="0 0 28 0 0 -11"')
    assert flipped != xml
    model = mujoco.MjModel.from_xml_string(flipped)
    wrenches = _rotor_wrenches(model)
    assert not np.allclose(wrenches, COURSE_T, atol=1e-9)
    assert wrenches[3, 0] == pytest.approx(-11.0)
    # The model checker refuses it before any parameter is read from it.
    with pytest.raises(ModelError, match=r"must alternate around the frame, got thrust1 -, thrust2 -"):
        params_from_model(model)


def test_rotors_that_cannot_hover_at_equal_thrust_are_refused():
    xml = (MODELS_DIR / "quadrotor.xml").read_text()
    shifted = xml.replace('name="thrust1" pos="0.2 0 0"', 'name="thrust1" pos="0.3 0 0"')
    assert shifted != xml
    with pytest.raises(ModelError, match="equal rotor thrusts give a net moment"):
        params_from_model(mujoco.MjModel.from_xml_string(shifted))


def test_hover_keyframe_is_an_equilibrium(mj_model):
    data = mujoco.MjData(mj_model)
    key = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_KEY, "hover")
    mujoco.mj_resetDataKeyframe(mj_model, data, key)
    mujoco.mj_forward(mj_model, data)
    # The keyframe's 0.70071 is m g / (4 kF) = 0.7007142... rounded to 5 digits.
    rounding = abs(0.70071 - 8 * 9.81 / 112)
    assert np.abs(data.qacc[[0, 1, 3, 4, 5]]).max() < 1e-12
    assert abs(data.qacc[2]) <= 112 * rounding / 8 + 1e-12


def test_scene_steps_under_random_controls_without_warnings(mj_model, rng):
    data = mujoco.MjData(mj_model)
    key = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_KEY, "hover")
    mujoco.mj_resetDataKeyframe(mj_model, data, key)
    lo, hi = mj_model.actuator_ctrlrange.T
    for _ in range(int(2.0 / mj_model.opt.timestep)):
        data.ctrl[:] = 0.70071 + 0.05 * rng.uniform(-1, 1, 4)
        mujoco.mj_step(mj_model, data)
    assert all(w.number == 0 for w in data.warning), [w.number for w in data.warning]
    assert np.all(np.isfinite(data.qpos))
    assert np.all(data.ctrl >= lo) and np.all(data.ctrl <= hi)


def test_physics_settings(mj_model):
    assert mj_model.opt.density == 0 and mj_model.opt.viscosity == 0
    assert mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert (0.2 / mj_model.opt.timestep) == pytest.approx(round(0.2 / mj_model.opt.timestep), abs=1e-9)
    assert mj_model.vis.global_.offwidth >= 1920 and mj_model.vis.global_.offheight >= 1080
    for cam in ("chase", "overview"):
        assert mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, cam) >= 0
    floor = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert mj_model.geom_pos[floor, 2] <= -2.5  # +-2 m experiments fly free
    # Visual geoms never collide; collision geoms are separate.
    visual = mj_model.geom_group == 2
    assert visual.any() and np.all(mj_model.geom_contype[visual] == 0)
    assert np.any((mj_model.geom_group == 3) & (mj_model.geom_contype > 0))


def _write_variant(tmp_path, edit) -> str:
    robot = edit((MODELS_DIR / "quadrotor.xml").read_text())
    (tmp_path / "quadrotor.xml").write_text(robot)
    scene = DEFAULT_SCENE.read_text()
    (tmp_path / "scene.xml").write_text(scene)
    return str(tmp_path / "scene.xml")


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('<site name="thrust3" pos="-0.2 0 0"/>', ""), "thrust3"),
    (lambda s: re.sub(r"<actuator>.*</actuator>", "", s, flags=re.S).replace(
        'ctrl="0.70071 0.70071 0.70071 0.70071"', ""), "4 rotor actuators"),
    (lambda s: s.replace('<motor class="rotor" name="rotor4" site="thrust4" gear="0 0 28 0 0 -11"/>', "").replace(
        'ctrl="0.70071 0.70071 0.70071 0.70071"', 'ctrl="0.70071 0.70071 0.70071"'), "found 3"),
    (lambda s: s.replace('<body name="quad"', '<body name="drone"'), "no body named 'quad'"),
])
def test_incomplete_mjcf_is_refused_naming_what_is_missing(tmp_path, edit, message):
    with pytest.raises(ModelError, match=message):
        load_model(_write_variant(tmp_path, edit))


def test_missing_or_malformed_file_is_refused(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelError, match="cannot compile"):
        load_model(bad)
