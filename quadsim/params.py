"""Vehicle parameters read from the compiled MJCF: the model file is the single source of truth."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

from quadsim.errors import ModelError

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_SCENE = MODELS_DIR / "scene.xml"
BODY_NAME = "quad"
ROTOR_SITES = ("thrust1", "thrust2", "thrust3", "thrust4")


@dataclasses.dataclass(frozen=True)
class QuadParams:
    """Physical parameters of the quadcopter, in the course's units.

    Attributes:
        mass: body mass [kg].
        inertia: principal moments (Ixx, Iyy, Izz) about the body axes [kg m^2].
        gravity: magnitude of gravity, acting along world -z [m/s^2].
        rotor_positions: (4, 3) rotor positions in the body frame [m].
        thrust_gain: (4,) thrust along body +z per unit control (kF).
        yaw_gain: (4,) signed yaw reaction moment per unit control (+-kM).
        u_min: (4,) lower control bounds; u_max: (4,) upper control bounds.
    """

    mass: float
    inertia: tuple[float, float, float]
    gravity: float
    rotor_positions: np.ndarray
    thrust_gain: np.ndarray
    yaw_gain: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray

    def __post_init__(self) -> None:
        if self.mass <= 0 or min(self.inertia) <= 0:
            raise ModelError(f"mass {self.mass} and inertia {self.inertia} must be positive")
        for name in ("rotor_positions", "thrust_gain", "yaw_gain", "u_min", "u_max"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.u_min > self.u_max):
            raise ModelError("control range has lower > upper; fix the actuators' ctrlrange")

    @property
    def inertia_matrix(self) -> np.ndarray:
        return np.diag(self.inertia)

    @functools.cached_property
    def input_map(self) -> np.ndarray:
        """T (4, 4): v = T u with v = (F, M_alpha, M_beta, M_gamma) from rotor thrusts u.

        Cached: f(x, u) uses it on every evaluation (read-only, so sharing it is safe).
        """
        t = np.zeros((4, 4))
        for i, (r, kf, km) in enumerate(zip(self.rotor_positions, self.thrust_gain, self.yaw_gain)):
            force = np.array([0.0, 0.0, kf])
            t[0, i] = kf
            t[1:4, i] = np.cross(r, force) + np.array([0.0, 0.0, km])
        t.setflags(write=False)
        return t

    def with_payload(self, payload: float) -> "QuadParams":
        """The vehicle carrying an extra mass [kg] at its centre of mass.

        The payload is taken as distributed like the body (inertia scales with total mass), so
        both mass and inertia change, as in the MuJoCo plant.
        """
        if payload < 0:
            raise ValueError(f"payload must be >= 0 kg, got {payload}")
        scale = (self.mass + payload) / self.mass
        return dataclasses.replace(
            self, mass=self.mass + payload, inertia=tuple(float(i * scale) for i in self.inertia)
        )


def load_model(path: str | Path | None = None) -> mujoco.MjModel:
    """Compile an MJCF (default: models/scene.xml) and check it has what quadsim needs."""
    path = Path(path) if path is not None else DEFAULT_SCENE
    if not path.is_file():
        raise ModelError(f"model file {path} not found; pass an existing MJCF path")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # MuJoCo reports parse/compile errors as ValueError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "compile error"
        raise ModelError(f"cannot compile {path}: {first}") from exc
    validate_model(model)
    return model


def _body_id(model: mujoco.MjModel) -> int:
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
    if body < 0:
        raise ModelError(f"MJCF has no body named '{BODY_NAME}'; name the quadcopter body so")
    return body


def validate_model(model: mujoco.MjModel) -> None:
    """Raise ModelError naming what is missing or inconsistent in a quadcopter MJCF."""
    body = _body_id(model)
    if model.body_jntnum[body] != 1 or model.jnt_type[model.body_jntadr[body]] != mujoco.mjtJoint.mjJNT_FREE:
        raise ModelError(f"body '{BODY_NAME}' must have exactly one free joint")
    if model.nq != 7 or model.nv != 6:
        raise ModelError(f"expected only the quad's free joint (nq=7, nv=6), got nq={model.nq}, nv={model.nv}")
    missing = [s for s in ROTOR_SITES if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) < 0]
    if missing:
        raise ModelError(f"MJCF is missing thrust site(s) {', '.join(missing)}; add them to body '{BODY_NAME}'")
    if model.nu != 4:
        raise ModelError(f"MJCF must have 4 rotor actuators (one per thrust site), found {model.nu}")
    for i, site_name in enumerate(ROTOR_SITES):
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
        if model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_SITE or model.actuator_trnid[i, 0] != site:
            raise ModelError(f"actuator {i} must act on site '{site_name}' (site transmission, in rotor order)")
        if model.site_bodyid[site] != body:
            raise ModelError(f"site '{site_name}' must belong to body '{BODY_NAME}'")
        if not np.allclose(model.site_quat[site], [1, 0, 0, 0]):
            raise ModelError(f"site '{site_name}' must be aligned with the body axes (thrust along body z)")
        gear = model.actuator_gear[i]
        if not np.allclose(gear[[0, 1, 3, 4]], 0.0) or gear[2] <= 0:
            raise ModelError(f"actuator {i} gear must be (0 0 kF 0 0 +-kM) with kF > 0, got {gear}")
        if not model.actuator_ctrllimited[i]:
            raise ModelError(f"actuator {i} needs a ctrlrange (the rotor thrust limits)")
    _check_rotor_layout(model)
    if not np.allclose(model.body_ipos[body], 0.0) or not np.allclose(model.body_iquat[body], [1, 0, 0, 0]):
        raise ModelError(f"body '{BODY_NAME}' needs an explicit inertial at its origin along its axes")
    if not np.allclose(model.opt.gravity[:2], 0.0) or model.opt.gravity[2] >= 0:
        raise ModelError("gravity must point along world -z")


def _check_rotor_layout(model: mujoco.MjModel) -> None:
    """The thrust/moment map must allow hover and yaw control: a wrong rotor sign is a model bug.

    Neighbouring rotors spin opposite ways, so the yaw reaction signs (gear[5]) alternate around
    the frame; and equal thrusts must give no net moment (hover at equal thrust, as trim assumes).
    """
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in ROTOR_SITES]
    pos, gear = model.site_pos[sites], model.actuator_gear[:4]
    yaw_sign = np.sign(gear[:, 5])
    around = np.argsort(np.arctan2(pos[:, 1], pos[:, 0]))
    signs = yaw_sign[around]
    if np.any(signs == 0) or np.any(signs == np.roll(signs, 1)):
        symbol = {1.0: "+", -1.0: "-", 0.0: "0"}
        got = ", ".join(f"{ROTOR_SITES[i]} {symbol[float(yaw_sign[i])]}" for i in range(4))
        raise ModelError(f"rotor yaw-moment signs (actuator gear[5]) must alternate around the frame, got {got}; "
                         "neighbouring rotors spin opposite ways: flip the wrong sign")
    force = np.zeros((4, 3))
    force[:, 2] = gear[:, 2]
    moment = (np.cross(pos, force) + np.outer(gear[:, 5], [0.0, 0.0, 1.0])).sum(axis=0)
    scale = float(np.abs(gear[:, 2]).max() * np.linalg.norm(pos, axis=1).max() + np.abs(gear[:, 5]).max())
    if np.abs(moment).max() > 1e-9 * scale:
        raise ModelError(f"equal rotor thrusts give a net moment {moment.round(6).tolist()}; place the rotors and "
                         "their gains symmetrically about the centre of mass so that the quad can hover")


def params_from_model(model: mujoco.MjModel) -> QuadParams:
    """Read :class:`QuadParams` from a compiled, validated model."""
    validate_model(model)
    body = _body_id(model)
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in ROTOR_SITES]
    return QuadParams(
        mass=float(model.body_mass[body]),
        inertia=tuple(float(v) for v in model.body_inertia[body]),
        gravity=float(-model.opt.gravity[2]),
        rotor_positions=model.site_pos[sites].copy(),
        thrust_gain=model.actuator_gear[:, 2].copy(),
        yaw_gain=model.actuator_gear[:, 5].copy(),
        u_min=model.actuator_ctrlrange[:, 0].copy(),
        u_max=model.actuator_ctrlrange[:, 1].copy(),
    )
