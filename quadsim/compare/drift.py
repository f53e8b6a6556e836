"""Open loop: one thrust sequence flown through several plants, and how far they drift apart.

:func:`excitation` is the standard sequence (climb and yaw, then pitch, then roll);
:func:`open_loop` flies any sequence (the excitation, a log's applied thrusts) from one start.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from quadsim import state as S
from quadsim.compare.angles import EULER_LIMIT, rotation_angle, wrap_angle
from quadsim.params import load_model
from quadsim.plants import Disturbance, make_plant
from quadsim.quad import SUBSYSTEM_DIRECTIONS, Quad

REFERENCE_PLANT = "mujoco"
OPEN_LOOP_PLANTS = ("mujoco", "rigid", "analytic")
# Divergence [m] after which an open-loop model no longer tells where the vehicle is.
POSITION_TOLERANCE = 0.01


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

