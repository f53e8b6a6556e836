"""Where the course's analytic model and MuJoCo agree, where they part (``quadsim compare``).

Controller-agnostic analyses on plain arrays and Runs; the CLI wires controllers and plants:

* :func:`open_loop`: one thrust sequence through several plants, and how far they drift apart;
* :func:`excitation`: the standard open-loop thrust sequence (climb and yaw, then pitch, then roll);
* :func:`prediction_error`: a controller's predicted trajectories against what the plant then did;
* :func:`model_error`: the controllers' models fed the flown thrusts, against what the plant did;
* :func:`attitude_sweep`: the course model's (and its hover linearization's) error against
  MuJoCo's own derivative, over tilt and yaw rate;
* :func:`closed_loop_row`: the headline numbers of one closed-loop run, for the side-by-side table.

Why the models differ at all: the course model and the ``rigid`` model share forces, moments
and Euler's equations; only the attitude kinematics differ. The course integrates
theta_dot = omega, the rigid body (and MuJoCo, on a quaternion) theta_dot = E(theta)^-1 omega,
with E = I only at beta = gamma = 0. So the course model is exact at hover, rotates roll and
pitch responses into each other once the vehicle is yawed, and mis-integrates a tilted,
turning vehicle's attitude (an Euler-rate error of second order in the tilt, which the yaw
turned through within a control period makes first order).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np

from quadsim import state as S
from quadsim.check import MujocoDerivative
from quadsim.dynamics import dynamics, rk4_step
from quadsim.params import load_model
from quadsim.plants import Disturbance, MujocoPlant, make_plant
from quadsim.quad import SUBSYSTEM_DIRECTIONS, Quad, c2d
from quadsim.runner import TILT_LIMIT, Run

REFERENCE_PLANT = "mujoco"
OPEN_LOOP_PLANTS = ("mujoco", "rigid", "analytic")
# Past this |beta| [rad] the Euler-rate map (singular at pi/2) amplifies rounding too much for
# the angle comparison to mean anything.
EULER_LIMIT = 1.3
# Divergence [m] after which an open-loop model no longer tells where the vehicle is.
POSITION_TOLERANCE = 0.01
# Prediction error [m] up to which a controller's plan is taken as trustworthy (a fifth of the
# letters path's 0.5 m strokes).
PREDICTION_TOLERANCE = 0.1
# Acceleration error [m/s^2] called significant: held for 1 s it moves a prediction 5 cm.
ACCEL_TOLERANCE = 0.1


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rotation_angle(angles_a: np.ndarray, angles_b: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between two attitudes given as Euler angles (..., 3).

    Free of wrapping and of Euler singularities: 2 asin(|Ra - Rb|_F / sqrt 8), accurate also
    for tiny angles (where acos of the trace loses half the digits).
    """
    diff = np.linalg.norm(_rotations(angles_a) - _rotations(angles_b), axis=(-2, -1))
    return 2 * np.arcsin(np.clip(diff / np.sqrt(8.0), 0.0, 1.0))


def _rotations(angles: np.ndarray) -> np.ndarray:
    """R = Rx(alpha) Ry(beta) Rz(gamma) (..., 3, 3) of Euler angles (..., 3), vectorized."""
    angles = np.asarray(angles, dtype=float)
    ca_, cb, cg = np.cos(angles[..., 0]), np.cos(angles[..., 1]), np.cos(angles[..., 2])
    sa, sb, sg = np.sin(angles[..., 0]), np.sin(angles[..., 1]), np.sin(angles[..., 2])
    return np.stack([
        np.stack([cb * cg, -cb * sg, sb], axis=-1),
        np.stack([sa * sb * cg + ca_ * sg, -sa * sb * sg + ca_ * cg, -sa * cb], axis=-1),
        np.stack([-ca_ * sb * cg + sa * sg, ca_ * sb * sg + sa * cg, ca_ * cb], axis=-1),
    ], axis=-2)


# ----------------------------------------------------------------------------------- open loop

@dataclasses.dataclass(frozen=True)
class OpenLoop:
    """One thrust sequence flown open loop through several plants from the same start.

    Attributes:
        source: where the commands came from (``"excitation"``, ``"log run.mcap"``, ...).
        ts: period [s] each command was held for.
        t: sample times (n,) [s] (the plants' fine samples, 50 Hz by default).
        states: plant name -> 12-states (n, 12) at ``t``.
        stopped: why the comparison ended before the commands did; empty when it did not.
    """

    source: str
    ts: float
    t: np.ndarray
    states: dict[str, np.ndarray]
    stopped: str = ""

    def position_divergence(self, plant: str, reference: str = REFERENCE_PLANT) -> np.ndarray:
        """Distance (n,) [m] between the two plants' positions."""
        return np.linalg.norm(self.states[plant][:, S.POS] - self.states[reference][:, S.POS], axis=1)

    def angle_divergence(self, plant: str, reference: str = REFERENCE_PLANT) -> np.ndarray:
        """Wrapped Euler-angle differences (n, 3) [rad], (alpha, beta, gamma)."""
        return wrap_angle(self.states[plant][:, S.ANGLES] - self.states[reference][:, S.ANGLES])

    def attitude_divergence(self, plant: str, reference: str = REFERENCE_PLANT) -> np.ndarray:
        """Rotation angle (n,) [rad] between the two plants' attitudes."""
        return rotation_angle(self.states[plant][:, S.ANGLES], self.states[reference][:, S.ANGLES])

    def summary(self, reference: str = REFERENCE_PLANT) -> dict:
        """Per plant (other than ``reference``): how far and how soon it drifts from it."""
        ref = self.states[reference]
        out: dict = {
            "source": self.source, "reference": reference, "duration_s": float(self.t[-1]),
            "stopped": self.stopped or None, "position_tolerance_m": POSITION_TOLERANCE,
            "flight": {
                "max_tilt_rad": float(S.tilt(ref).max()),
                "yaw_range_rad": [float(ref[:, S.GAMMA].min()), float(ref[:, S.GAMMA].max())],
                "z_range_m": [float(ref[:, S.Z].min()), float(ref[:, S.Z].max())],
            },
            "plants": {},
        }
        for name in self.states:
            if name == reference:
                continue
            pos = self.position_divergence(name, reference)
            beyond = np.flatnonzero(pos > POSITION_TOLERANCE)
            out["plants"][name] = {
                "max_position_m": float(pos.max()),
                "final_position_m": float(pos[-1]),
                "max_attitude_rad": float(self.attitude_divergence(name, reference).max()),
                "max_angle_rad": np.abs(self.angle_divergence(name, reference)).max(axis=0).tolist(),
                "time_to_tolerance_s": float(self.t[beyond[0]]) if beyond.size else None,
            }
        return out


def open_loop(
    commands: np.ndarray,
    *,
    ts: float = 0.2,
    x0: np.ndarray | None = None,
    plants: Sequence[str] = OPEN_LOOP_PLANTS,
    model: mujoco.MjModel | str | Path | None = None,
    payload: float = 0.0,
    source: str = "commands",
) -> OpenLoop:
    """Fly the thrust sequence ``commands`` open loop through each plant.

    Every plant starts at ``x0`` and holds each command for ``ts``; the comparison stops at the
    first plant fault (the floor, a non-finite state) or when any plant comes within reach of
    the Euler singularity (|beta| > EULER_LIMIT), and says so in ``stopped``.

    Args:
        commands: rotor thrusts (K, 4), as applied (a log's ``u_applied``: no bias is added).
        ts: hold period [s], a multiple of MuJoCo's timestep.
        x0: start 12-state (default: at rest at the origin).
        plants: names for :func:`quadsim.plants.make_plant`; must include ``"mujoco"``.
        model: the MJCF all plants take their parameters from.
        payload: extra mass [kg] carried by every plant (as in the run the commands came from).
        source: a label for reports.

    Raises:
        ValueError: commands not a finite (K, 4) array, or ``"mujoco"`` not among the plants.
    """
    commands = np.asarray(commands, dtype=float)
    if commands.ndim != 2 or commands.shape[1] != S.NU or len(commands) == 0:
        raise ValueError(f"commands must be a non-empty (K, {S.NU}) array of rotor thrusts, "
                         f"got shape {commands.shape}")
    if not np.all(np.isfinite(commands)):
        raise ValueError("commands contain non-finite thrusts; cut the sequence before the first NaN")
    if REFERENCE_PLANT not in plants:
        raise ValueError(f"the open-loop comparison is against {REFERENCE_PLANT!r}: include it in plants")
    model = model if isinstance(model, mujoco.MjModel) else load_model(model)
    built = {name: make_plant(name, model=model, disturbance=Disturbance(payload=payload)) for name in plants}
    x0 = np.zeros(S.NX) if x0 is None else np.asarray(x0, dtype=float)
    for plant in built.values():
        plant.reset(x0)
    times = [np.zeros(1)]
    states = {name: [plant.state()[None, :]] for name, plant in built.items()}
    stopped = ""
    for k, u in enumerate(commands):
        for name, plant in built.items():
            plant.step(u, ts)
            tr_t, tr_x = plant.trace
            states[name].append(tr_x[1:])
            if plant.fault() and not stopped:
                stopped = f"{name}: {plant.fault()} at t = {(k + 1) * ts:.1f} s"
        times.append(k * ts + tr_t[1:])
        near_singular = [n for n, s in states.items() if np.abs(s[-1][:, S.BETA]).max() > EULER_LIMIT]
        if near_singular and not stopped:
            stopped = (f"{near_singular[0]}: |beta| > {EULER_LIMIT} rad at t = {(k + 1) * ts:.1f} s "
                       "(near the Euler singularity)")
        if stopped:
            break
    return OpenLoop(
        source=source, ts=ts, t=np.concatenate(times),
        states={name: np.concatenate(parts) for name, parts in states.items()}, stopped=stopped,
    )


def excitation(
    quad: Quad,
    *,
    ts: float = 0.2,
    climb: float = 1.0,
    yaw: float = np.pi / 4,
    tilt: float = 0.1,
) -> np.ndarray:
    """The standard open-loop thrust sequence (20 s): it climbs and yaws, then pitches, then rolls.

    Bang-bang pulses on the course's subsystem inputs, sized on the hover linearization so that
    every motion comes back to rest (open loop nothing else would stop it):

    * 0-4 s: climbs ``climb`` m and turns to ``yaw`` rad (accelerate 2 s, brake 2 s);
    * 4-12 s: pitch bumps of about +-``tilt`` rad, one forward and one back so that the drift
      velocity returns to about zero;
    * 12-20 s: the same in roll. Both happen while yawed, where the course model's
      theta_dot = omega turns a pitch into a roll (by the yaw angle).

    Args:
        quad: the model the pulses are sized on (trim thrust, input gains).
        ts: control period [s]; it must divide 1 s, so that the pulses come out symmetric.
        climb: height gained [m]; yaw: heading change [rad]; tilt: peak roll and pitch [rad].

    Returns:
        Rotor thrusts (K, 4), K = 20 s / ts.

    Raises:
        ValueError: an amplitude is not finite, the tilt would leave the moderate range
            (|tilt| <= 0.3 rad keeps clear of the floor and the Euler singularity), the
            thrusts would leave the rotor limits, or ts does not divide 1 s.
    """
    if not (ts > 0 and abs(1.0 / ts - round(1.0 / ts)) < 1e-9):
        raise ValueError(f"the excitation needs a control period that divides 1 s (e.g. 0.2 s), got {ts} s")
    if not all(np.isfinite(v) for v in (climb, yaw, tilt)) or abs(tilt) > 0.3 or abs(climb) > 2.5:
        raise ValueError(f"excitation needs finite amplitudes with |tilt| <= 0.3 rad and |climb| <= 2.5 m, "
                         f"got climb={climb}, yaw={yaw}, tilt={tilt}")
    _, u_trim = quad.trim()
    subsystems = quad.decompose(ts=None)
    # Acceleration of each subsystem's first state per unit input (z_dot, gamma_dot, beta_dot, alpha_dot).
    gain = {name: float(sub.B[0, 0]) for name, sub in subsystems.items()}
    bump = np.array([1, -1, -1, 1, -1, 1, 1, -1], dtype=float)  # two angle bumps, up then down

    def pulses(t: float, start: float, unit: float, pattern) -> float:
        i = int(np.floor((t - start) / unit + 1e-9))
        return float(pattern[i]) if 0 <= i < len(pattern) else 0.0

    steps = int(round(20.0 / ts))
    u = np.empty((steps, S.NU))
    for k in range(steps):
        t = k * ts
        # Bang-bang over 2 T covers a T^2 for acceleration a; a bump pattern unit of 1 s peaks at a.
        v = {
            "z": pulses(t, 0.0, 2.0, (1, -1)) * climb / 4.0 / gain["z"],
            "yaw": pulses(t, 0.0, 2.0, (1, -1)) * yaw / 4.0 / gain["yaw"],
            "x": pulses(t, 4.0, 1.0, bump) * tilt / gain["x"],
            "y": pulses(t, 12.0, 1.0, bump) * tilt / gain["y"],
        }
        u[k] = u_trim + sum(v[name] * np.asarray(SUBSYSTEM_DIRECTIONS[name][0]) for name in v)
    p = quad.params
    if np.any(u < p.u_min) or np.any(u > p.u_max):
        raise ValueError("the excitation's thrusts leave the rotor limits; lower its amplitudes")
    return u


# --------------------------------------------------------------------------- prediction error

@dataclasses.dataclass(frozen=True)
class PredictionError:
    """Predicted trajectories (a controller's plans, or a model fed the flown thrusts) against the flight.

    Attributes:
        ts: control period [s]: prediction step j lies j * ts ahead.
        position: (K, N+1) distance [m] between the position predicted at step k for step k + j
            and the flown one; NaN where the run ended first or step k has no prediction.
        attitude: (K, N+1) rotation angle [rad] between predicted and flown attitude, likewise.
    """

    ts: float
    position: np.ndarray
    attitude: np.ndarray

    @property
    def horizon(self) -> int:
        return self.position.shape[1] - 1

    def median_position(self) -> np.ndarray:
        """Median over control steps of the position error, per prediction step (N+1,) [m]."""
        return _nanstat(np.nanmedian, self.position)

    def p90_position(self) -> np.ndarray:
        """90th percentile over control steps of the position error, per prediction step (N+1,) [m]."""
        return _nanstat(lambda a, axis: np.nanpercentile(a, 90, axis=axis), self.position)

    def median_attitude(self) -> np.ndarray:
        """Median over control steps of the attitude error, per prediction step (N+1,) [rad]."""
        return _nanstat(np.nanmedian, self.attitude)

    def trusted_steps(self, tolerance: float = PREDICTION_TOLERANCE) -> int:
        """How many steps ahead the median position error stays within ``tolerance`` [m]."""
        over = np.flatnonzero(~(self.median_position() <= tolerance))
        return max(int(over[0]) - 1, 0) if over.size else self.horizon

    def summary(self, tolerance: float = PREDICTION_TOLERANCE) -> dict:
        """The trusted horizon and the errors at a few steps ahead (JSON-ready)."""
        med, p90, att = self.median_position(), self.p90_position(), self.median_attitude()
        at = [j for j in (0, 1, 5, 10, 20, 40) if j <= self.horizon]
        trusted = self.trusted_steps(tolerance)
        return {
            "horizon_steps": self.horizon,
            "tolerance_m": tolerance,
            "trusted_steps": trusted,
            "trusted_s": trusted * self.ts,
            "at_step": {str(j): {"t_ahead_s": j * self.ts, "median_position_m": _none(med[j]),
                                 "p90_position_m": _none(p90[j]), "median_attitude_rad": _none(att[j])}
                        for j in at},
        }


def _nanstat(fun, a: np.ndarray) -> np.ndarray:
    """fun over axis 0, NaN (without numpy's warning) for all-NaN columns."""
    out = np.full(a.shape[1], np.nan)
    has = ~np.all(np.isnan(a), axis=0)
    out[has] = fun(a[:, has], axis=0)
    return out


def _none(v: float) -> float | None:
    return None if np.isnan(v) else float(v)


def prediction_error(run: Run) -> PredictionError:
    """Error of each step's predicted trajectory (``Diagnostics.predicted``) against ``run.x``.

    Prediction j of step k is compared with the state at control instant k + j. The flown
    trajectory followed re-planned commands, not the plan, so the error holds both the model's
    error and the re-planning; :func:`model_error` measures the model's part alone.

    Raises:
        ValueError: no step of the run carries a predicted trajectory.
    """
    preds = [d.predicted for d in run.diagnostics]
    horizon = max((len(p) - 1 for p in preds if p is not None), default=-1)
    if horizon < 0:
        raise ValueError("the run's controller reports no predicted trajectory (Diagnostics.predicted); "
                         "fly an MPC controller")
    steps = len(run.diagnostics)
    position = np.full((steps, horizon + 1), np.nan)
    attitude = np.full((steps, horizon + 1), np.nan)
    for k, pred in enumerate(preds):
        if pred is None:
            continue
        n = min(len(pred), len(run.x) - k)
        flown, pred = run.x[k:k + n], np.asarray(pred)[:n]
        position[k, :n] = np.linalg.norm(pred[:, S.POS] - flown[:, S.POS], axis=1)
        attitude[k, :n] = rotation_angle(pred[:, S.ANGLES], flown[:, S.ANGLES])
    return PredictionError(ts=run.ts, position=position, attitude=attitude)


# Batched one-step model: states (n, 12) and thrusts (n, 4) -> next states (n, 12).
StepModel = Callable[[np.ndarray, np.ndarray], np.ndarray]


def model_steps(quad: Quad, ts: float = 0.2) -> dict[str, StepModel]:
    """The controllers' prediction models as batched one-step maps over ``ts`` [s].

    * ``linear``: the hover linearization, zero-order hold (the merged linear MPCs' model);
    * ``course``: one RK4 step of the course model (the NMPC's model, as in the report);
    * ``rigid``: one RK4 step of the rigid model (what is left is RK4's error at Ts).
    """
    x_s, u_s = quad.trim()
    ad, bd = c2d(*quad.linearize(x_s, u_s), ts)
    xs, us = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
    models: dict[str, StepModel] = {"linear": lambda x, u: x_s + (x - x_s) @ ad.T + (u - u_s) @ bd.T}
    for kinematics in ("course", "rigid"):
        # A CasADi function called with n columns evaluates them all at once (numpy f: 0.5 ms a call).
        f = ca.Function(kinematics, [xs, us], [rk4_step(xs, us, quad.params, ts, kinematics)])
        models[kinematics] = lambda x, u, f=f: np.asarray(f(x.T, u.T)).T.reshape(np.shape(x))
    return models


def model_error(run: Run, step: StepModel, *, horizon: int = 40) -> PredictionError:
    """A model's j-step predictions from each flown state with the flown thrusts, against the run.

    Unlike :func:`prediction_error` there is no re-planning here: the model gets the thrusts
    the plant really applied (``run.u_applied``), so what remains is the model's own error.

    Args:
        run: a flown run (K steps).
        step: batched one-step model (see :func:`model_steps`).
        horizon: prediction steps j = 0..horizon.

    Raises:
        ValueError: horizon < 1 or a run without steps.
    """
    steps = len(run.u_applied)
    if horizon < 1 or steps == 0:
        raise ValueError(f"need horizon >= 1 and a run with steps, got horizon {horizon} and {steps} steps")
    position = np.full((steps, horizon + 1), np.nan)
    attitude = np.full((steps, horizon + 1), np.nan)
    position[:, 0] = attitude[:, 0] = 0.0
    x = run.x[:steps].copy()  # row k: the prediction made at step k
    for j in range(1, min(horizon, steps) + 1):
        n = steps - j + 1
        x = step(x[:n], run.u_applied[j - 1:j - 1 + n])
        flown = run.x[j:j + n]
        position[:n, j] = np.linalg.norm(x[:, S.POS] - flown[:, S.POS], axis=1)
        attitude[:n, j] = rotation_angle(x[:, S.ANGLES], flown[:, S.ANGLES])
    return PredictionError(ts=run.ts, position=position, attitude=attitude)


# ------------------------------------------------------------------------------ attitude sweep

@dataclasses.dataclass(frozen=True)
class AttitudeSweep:
    """The analytic models' error against MuJoCo over tilt and yaw rate.

    Each point is a vehicle tilted by ``alpha = beta = angle`` (the corner of the course's tilt
    box), turning its heading at ``yaw_rate`` about the world vertical (body rates
    R' (0, 0, yaw_rate)), yaw angle 0, with the collective thrust that holds its height.

    Attributes:
        angles: (na,) |alpha| = |beta| [rad].
        yaw_rates: (ny,) heading rate [rad/s].
        ts: period [s] the accelerations are propagated over.
        course_derivative_error: (na, ny, 12) f_course(x, u) - MuJoCo's x_dot (course order).
        linear_derivative_error: (na, ny, 12) the same for the hover linearization A dx + B du.
        course_accel_error: (na, ny) |translational acceleration error| [m/s^2] after ts from the
            same state and thrusts: the course kinematics' error, turned into an acceleration.
        linear_accel_error: (na, ny) the same for the hover linearization (exact ZOH over ts).
    """

    angles: np.ndarray
    yaw_rates: np.ndarray
    ts: float
    course_derivative_error: np.ndarray
    linear_derivative_error: np.ndarray
    course_accel_error: np.ndarray
    linear_accel_error: np.ndarray

    @property
    def course_rate_error(self) -> np.ndarray:
        """(na, ny) |Euler-rate error| [rad/s] of the course model (its only nonzero rows)."""
        return np.linalg.norm(self.course_derivative_error[..., S.ANGLES], axis=-1)

    def breaks_at(self, error: np.ndarray, threshold: float = ACCEL_TOLERANCE) -> list[float | None]:
        """Per yaw rate, the smallest swept angle [rad] whose ``error`` (na, ny) exceeds ``threshold``."""
        out: list[float | None] = []
        for j in range(len(self.yaw_rates)):
            over = np.flatnonzero(error[:, j] > threshold)
            out.append(float(self.angles[over[0]]) if over.size else None)
        return out

    def summary(self, threshold: float = ACCEL_TOLERANCE) -> dict:
        """Errors at the swept angle nearest the course's tilt bound, and where each model passes
        ``threshold`` [m/s^2] (JSON-ready)."""
        limit = int(np.argmin(np.abs(self.angles - TILT_LIMIT)))
        not_angles = [i for i in range(S.NX) if i not in range(S.ANGLES.start, S.ANGLES.stop)]
        return {
            "ts": self.ts,
            "angles_rad": self.angles.tolist(),
            "yaw_rates_rad_s": self.yaw_rates.tolist(),
            "threshold_m_s2": threshold,
            "course_instant_accel_error_max": float(
                np.abs(self.course_derivative_error[..., not_angles]).max()),
            "at_tilt_limit": {
                "angle_rad": float(self.angles[limit]),
                "course_rate_error_rad_s": self.course_rate_error[limit].tolist(),
                "course_accel_error_m_s2": self.course_accel_error[limit].tolist(),
                "linear_accel_error_m_s2": self.linear_accel_error[limit].tolist(),
            },
            "course_breaks_at_rad": self.breaks_at(self.course_accel_error, threshold),
            "linear_breaks_at_rad": self.breaks_at(self.linear_accel_error, threshold),
        }


def sweep_state(angle: float, yaw_rate: float) -> np.ndarray:
    """The sweep's 12-state: tilted by alpha = beta = angle [rad], turning at yaw_rate [rad/s]."""
    rot = S.euler_to_matrix(angle, angle, 0.0)
    return S.make_state(omega=rot.T @ np.array([0.0, 0.0, yaw_rate]), angles=(angle, angle, 0.0))


def attitude_sweep(
    model: mujoco.MjModel | str | Path | None = None,
    *,
    angles: np.ndarray | None = None,
    yaw_rates: np.ndarray | None = None,
    ts: float = 0.2,
) -> AttitudeSweep:
    """Sweep the course model and its hover linearization against MuJoCo (see :class:`AttitudeSweep`).

    Args:
        model: the MJCF (default models/scene.xml).
        angles: |alpha| = |beta| values [rad], default 0..0.5 in 0.01 steps and the course's
            bound 0.035; each below 1.3.
        yaw_rates: heading rates [rad/s], default (0, 0.5, 1, 2).
        ts: propagation period [s], a multiple of MuJoCo's timestep.

    Raises:
        ValueError: angles outside [0, 1.3) rad or non-finite yaw rates.
    """
    if angles is None:
        angles = np.union1d(np.linspace(0.0, 0.5, 51), [TILT_LIMIT])
    angles = np.asarray(angles, dtype=float)
    yaw_rates = np.array([0.0, 0.5, 1.0, 2.0]) if yaw_rates is None else np.asarray(yaw_rates, dtype=float)
    if angles.ndim != 1 or not np.all((angles >= 0) & (angles < EULER_LIMIT)):
        raise ValueError(f"sweep angles must lie in [0, {EULER_LIMIT}) rad (Euler singularity at pi/2)")
    if yaw_rates.ndim != 1 or not np.all(np.isfinite(yaw_rates)):
        raise ValueError("sweep yaw rates must be finite numbers [rad/s]")
    model = model if isinstance(model, mujoco.MjModel) else load_model(model)
    quad = Quad(model)
    p = quad.params
    x_trim, u_trim = quad.trim()
    a, b = quad.linearize(x_trim, u_trim)
    ad, bd = c2d(a, b, ts)
    mj = MujocoDerivative(model)
    plant = MujocoPlant(model)
    # RK4 at ts/10 (20 ms): its error, ~(0.02 s * 2 rad/s)^5, is far below the effects measured.
    substeps, h = 10, ts / 10

    shape = (len(angles), len(yaw_rates))
    course_d, linear_d = np.empty((*shape, S.NX)), np.empty((*shape, S.NX))
    course_acc, linear_acc = np.empty(shape), np.empty(shape)
    for i, angle in enumerate(angles):
        # The collective thrust that holds height at this tilt (the ratio of vertical thrust).
        u = np.clip(u_trim / (np.cos(angle) ** 2), p.u_min, p.u_max)
        for j, rate in enumerate(yaw_rates):
            x = sweep_state(angle, rate)
            truth = mj(x, u)
            course_d[i, j] = dynamics(x, u, p, "course") - truth
            dx, du = x - x_trim, u - u_trim
            linear_d[i, j] = a @ dx + b @ du - truth

            plant.reset(x)
            x_mj = plant.step(u, ts)
            acc_mj = mj(x_mj, u)[S.VEL]
            x_c = x.copy()
            for _ in range(substeps):
                x_c = rk4_step(x_c, u, p, h, "course")
            course_acc[i, j] = np.linalg.norm(dynamics(x_c, u, p, "course")[S.VEL] - acc_mj)
            dx_lin = ad @ dx + bd @ du
            linear_acc[i, j] = np.linalg.norm((a @ dx_lin + b @ du)[S.VEL] - acc_mj)
    return AttitudeSweep(angles, yaw_rates, ts, course_d, linear_d, course_acc, linear_acc)


# ------------------------------------------------------------------------------- closed loop

def closed_loop_row(run: Run, *, u_min: float | np.ndarray, u_max: float | np.ndarray) -> dict:
    """Headline numbers of one closed-loop run for the side-by-side table (JSON-ready).

    Adds to :meth:`Run.summary` the steps whose commanded thrusts left the rotor limits
    [u_min, u_max] (the plant clipped them: a constraint the controller did not keep).
    """
    s = run.summary()
    outside = (run.u < np.asarray(u_min) - 1e-9) | (run.u > np.asarray(u_max) + 1e-9)
    keys = ("status", "reason", "path_rmse_m", "path_max_m", "max_tilt_rad", "tilt_violations", "u_min",
            "u_max", "fallbacks", "solve_ms_median", "solve_ms_p99", "d_hat_final")
    row = {k: s.get(k) for k in keys}
    row["thrust_violations"] = int(np.any(outside, axis=1).sum()) if run.u.size else 0
    return row
