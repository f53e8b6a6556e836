"""Plants: the MuJoCo physics and the analytic course model behind one small interface.

A plant holds the 12-state, applies rotor thrusts with zero-order hold over a period and
reports faults. Disturbances (an input bias on every rotor, an extra payload mass, the body's
mass and inertia scaled: a plant that is not the one the controller was designed for) are plant
settings: the controller does not know them.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np
import scipy.integrate

from quadsim import state as S
from quadsim.dynamics import Kinematics, dynamics
from quadsim.errors import QuadsimError
from quadsim.params import BODY_NAME, DEFAULT_SCENE, QuadParams, load_model, params_from_model

# Fine samples inside each control period, for smooth replay and video [s].
DEFAULT_SAMPLE_DT = 0.02
FLOOR_GEOM = "floor"


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """Disturbances a plant applies without the controller's knowledge.

    Attributes:
        bias: added to every rotor's thrust command (course units; the course used -0.1).
        payload: extra mass [kg] carried at the centre of mass (mass and inertia change).
        mass_scale: factor on the body's own mass (a plant perturbation; 1 = nominal).
        inertia_scale: factor on the body's principal moments of inertia (1 = nominal).

    The body is scaled first, then the payload is added to it (see :meth:`apply`).
    """

    bias: float = 0.0
    payload: float = 0.0
    mass_scale: float = 1.0
    inertia_scale: float = 1.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.bias):
            raise ValueError("bias must be a finite number")
        if not (np.isfinite(self.payload) and self.payload >= 0):
            raise ValueError(f"payload must be a mass >= 0 kg, got {self.payload}")
        for name in ("mass_scale", "inertia_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a factor > 0 (1 = nominal), got {value}")

    @property
    def changes_body(self) -> bool:
        """True when the plant's mass or inertia differ from the model's."""
        return bool(self.payload) or self.mass_scale != 1.0 or self.inertia_scale != 1.0

    def apply(self, nominal: QuadParams) -> QuadParams:
        """The vehicle the plant flies: ``nominal`` with the body scaled, then the payload added."""
        scaled = dataclasses.replace(
            nominal, mass=nominal.mass * self.mass_scale,
            inertia=tuple(float(i * self.inertia_scale) for i in nominal.inertia),
        )
        return scaled.with_payload(self.payload) if self.payload else scaled

    @classmethod
    def of_body(cls, logged: dict) -> "Disturbance":
        """The body changes (payload, scales) of a logged disturbance, without its bias.

        Replays feed the logged applied thrusts, which already include the bias.
        """
        return cls(payload=float(logged.get("payload") or 0.0),
                   mass_scale=float(logged.get("mass_scale") or 1.0),
                   inertia_scale=float(logged.get("inertia_scale") or 1.0))


class Plant(Protocol):
    """What the runner needs from a plant."""

    name: str
    params: QuadParams
    disturbance: Disturbance
    sample_dt: float

    def reset(self, x0: np.ndarray) -> None: ...

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold rotor thrusts u (4,) for dt [s]; return the new 12-state."""

    def state(self) -> np.ndarray: ...

    def applied(self, u: np.ndarray) -> np.ndarray:
        """Thrusts the rotors really produce for command u (bias added, limits applied)."""

    def fault(self) -> str | None:
        """None while flying; else 'STATUS: reason', STATUS a RunStatus value ('collision', 'nan')."""

    @property
    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        """Fine samples (t offsets (k,), states (k, 12)) of the last step, end included."""


def compiled_model(model: mujoco.MjModel | str | Path | None) -> mujoco.MjModel:
    """``model`` itself, or the MJCF at that path (None: models/scene.xml) compiled and checked.

    Compiled models are shared per path and modification time: a sweep builds a plant for every
    flight, and compiling the MJCF was most of that (27 of 32 ms). Plants never change it (the
    MuJoCo plant flies a private copy).
    """
    if isinstance(model, mujoco.MjModel):
        return model
    path = Path(model) if model is not None else DEFAULT_SCENE
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        return load_model(path)  # which says what is wrong with the path
    return _compiled(str(path.resolve()), stamp)


@functools.lru_cache(maxsize=8)
def _compiled(path: str, _stamp: int) -> mujoco.MjModel:
    return load_model(path)


def _applied(params: QuadParams, disturbance: Disturbance, u: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(u, dtype=float) + disturbance.bias, params.u_min, params.u_max)


def check_can_hover(plant: "Plant") -> None:
    """Raise QuadsimError when the plant's rotors cannot hold it up under its disturbance.

    Hovering needs every rotor at m g / sum(kF) (the loaded mass); the bias shifts what the
    commands in [u_min, u_max] give to [u_min + bias, u_max + bias], clipped to the same range.
    """
    p, d = plant.params, plant.disturbance
    need = p.mass * p.gravity / float(np.sum(p.thrust_gain))
    lo = float(np.max(_applied(p, d, p.u_min)))
    hi = float(np.min(_applied(p, d, p.u_max)))
    if need >= hi:
        empty = p.mass - d.payload
        max_payload = hi * float(np.sum(p.thrust_gain)) / p.gravity - empty
        raise QuadsimError(
            f"the rotors cannot carry this: hovering with a {d.payload:g} kg payload needs {need:.4f} per rotor, "
            f"the bias {d.bias:g} leaves at most {hi:.4f}; carry at most {max(max_payload, 0.0):.3f} kg "
            f"or use a bias above {need - float(np.min(p.u_max)):.4f}")
    if need <= lo:
        raise QuadsimError(
            f"the rotors cannot hold height: the bias {d.bias:g} gives at least {lo:.4f} per rotor, more than the "
            f"{need:.4f} hovering needs; use a bias below {need - float(np.max(p.u_min)):.4f}")


def _substeps(dt: float, step: float, what: str) -> int:
    n = round(dt / step)
    if n < 1 or abs(n * step - dt) > 1e-9 * max(dt, 1.0):
        raise ValueError(f"{what} {dt} s is not a whole multiple of {step} s; choose a multiple")
    return n


_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADCTRL,
)


class MujocoPlant:
    """The high-fidelity plant: MuJoCo integrates the MJCF with the thrusts held.

    Args:
        model: compiled MjModel, MJCF path, or None for models/scene.xml (copied).
        disturbance: input bias, payload and body perturbation.
        sample_dt: spacing of the fine samples kept for replay/video [s]; a multiple of the
            physics timestep.
    """

    name = "mujoco"

    def __init__(
        self,
        model: mujoco.MjModel | str | Path | None = None,
        *,
        disturbance: Disturbance = Disturbance(),
        sample_dt: float = DEFAULT_SAMPLE_DT,
    ) -> None:
        model = compiled_model(model)
        # A private copy: a payload or a perturbation must never change the caller's model.
        self.model = copy.deepcopy(model)
        self.disturbance = disturbance
        if disturbance.changes_body:
            body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
            loaded = disturbance.apply(params_from_model(self.model))
            self.model.body_mass[body] = loaded.mass
            self.model.body_inertia[body] = loaded.inertia
        self.data = mujoco.MjData(self.model)
        if disturbance.changes_body:
            mujoco.mj_setConst(self.model, self.data)
        self.params = params_from_model(self.model)
        self.timestep = float(self.model.opt.timestep)
        self.sample_dt = sample_dt
        self._steps_per_sample = _substeps(sample_dt, self.timestep, "sample period")
        self._trace = (np.zeros(1), np.zeros((1, S.NX)))
        self._fault: str | None = None
        self.reset(np.zeros(S.NX))

    def reset(self, x0: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        qpos, qvel = S.state_to_mujoco(x0)
        self.data.qpos[:], self.data.qvel[:] = qpos, qvel
        mujoco.mj_forward(self.model, self.data)
        self._fault = None
        self._trace = (np.zeros(1), self.state()[None, :])

    def state(self) -> np.ndarray:
        return S.state_from_mujoco(self.data.qpos, self.data.qvel)

    def applied(self, u: np.ndarray) -> np.ndarray:
        return _applied(self.params, self.disturbance, u)

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        n = _substeps(dt, self.timestep, "control period")
        self.data.ctrl[:] = self.applied(u)
        times, states = [0.0], [self.state()]
        done = 0
        while done < n:
            chunk = min(self._steps_per_sample, n - done)
            mujoco.mj_step(self.model, self.data, nstep=chunk)
            done += chunk
            times.append(done * self.timestep)
            states.append(self.state())
        self._trace = (np.asarray(times), np.asarray(states))
        x = states[-1]
        unstable = [w for w in _INSTABILITY_WARNINGS if self.data.warning[w].number > 0]
        if unstable or not np.all(np.isfinite(x)):
            # MuJoCo resets itself on these instead of propagating NaN: report, don't fly on.
            names = ", ".join(mujoco.mjtWarning(w).name for w in unstable) or "non-finite state"
            self._fault = f"nan: the physics became unstable ({names})"
        elif self.data.ncon > 0:
            self._fault = f"collision: contact with the ground at z = {x[S.Z]:.2f} m"
        return x

    def fault(self) -> str | None:
        return self._fault

    @property
    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        return self._trace

    @property
    def ground_height(self) -> float:
        return _ground_height(self.model)


def _ground_height(model: mujoco.MjModel | None) -> float:
    if model is None:
        return -np.inf
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    return float(model.geom_pos[floor, 2]) if floor >= 0 else -np.inf


class AnalyticPlant:
    """The analytic model integrated like the course plant (adaptive Runge-Kutta, tight tolerance).

    Args:
        kinematics: ``"course"`` (the course model) or ``"rigid"`` (exact Euler kinematics).
        model: MJCF the parameters (and the ground height, for crash detection) come from.
        disturbance: input bias, payload and body perturbation.
        sample_dt: spacing of the fine samples [s].
        rtol, atol: integrator tolerances (DOP853).
    """

    def __init__(
        self,
        kinematics: Kinematics = "course",
        *,
        model: mujoco.MjModel | str | Path | None = None,
        disturbance: Disturbance = Disturbance(),
        sample_dt: float = DEFAULT_SAMPLE_DT,
        rtol: float = 1e-10,
        atol: float = 1e-12,
    ) -> None:
        model = compiled_model(model)
        self.kinematics = kinematics
        self.name = "analytic" if kinematics == "course" else "rigid"
        self.disturbance = disturbance
        self.params = disturbance.apply(params_from_model(model))
        self.ground_height = _ground_height(model)
        self.sample_dt = sample_dt
        self.rtol, self.atol = rtol, atol
        self.reset(np.zeros(S.NX))

    def reset(self, x0: np.ndarray) -> None:
        self._x = np.asarray(x0, dtype=float).copy()
        self._fault: str | None = None
        self._trace = (np.zeros(1), self._x[None, :])

    def state(self) -> np.ndarray:
        return self._x.copy()

    def applied(self, u: np.ndarray) -> np.ndarray:
        return _applied(self.params, self.disturbance, u)

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        if dt <= 0:
            raise ValueError(f"step length must be > 0 s, got {dt}")
        u_applied = self.applied(u)
        if not (np.all(np.isfinite(u_applied)) and np.all(np.isfinite(self._x))):
            # An adaptive integrator would shrink its step forever on NaN: fail at once.
            self._fault = "nan: non-finite thrusts or state"
            return self._x.copy()
        n = max(1, round(dt / self.sample_dt))
        t_eval = np.linspace(0.0, dt, n + 1)
        sol = scipy.integrate.solve_ivp(
            lambda _t, x: dynamics(x, u_applied, self.params, self.kinematics),
            (0.0, dt), self._x, method="DOP853", t_eval=t_eval, rtol=self.rtol, atol=self.atol,
        )
        if not sol.success or not np.all(np.isfinite(sol.y)):
            self._fault = f"nan: integration failed ({sol.message})"
            return self._x.copy()
        self._trace = (sol.t, sol.y.T.copy())
        self._x = sol.y[:, -1].copy()
        if self._x[S.Z] <= self.ground_height:
            self._fault = f"collision: reached the ground at z = {self.ground_height:.2f} m"
        return self._x.copy()

    def fault(self) -> str | None:
        return self._fault

    @property
    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        return self._trace


PLANTS = ("mujoco", "analytic", "rigid")


def make_plant(name: str, *, model=None, disturbance: Disturbance = Disturbance()) -> Plant:
    """Build a plant by name: ``mujoco``, ``analytic`` (the course model) or ``rigid``."""
    if name == "mujoco":
        return MujocoPlant(model, disturbance=disturbance)
    if name == "analytic":
        return AnalyticPlant("course", model=model, disturbance=disturbance)
    if name == "rigid":
        return AnalyticPlant("rigid", model=model, disturbance=disturbance)
    raise ValueError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
