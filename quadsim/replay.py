"""Open-loop replay of a log: the logged applied thrusts fed through a plant from the logged start.

The logged ``u_applied`` already contain the input bias (and the rotor limits), so the replay
plant gets no bias; the payload and the body's mass and inertia scales are properties of the
vehicle and are applied again, from the log's metadata. The plant is built from the log's attached MJCF, so a log alone is enough.

Replaying a MuJoCo log through MuJoCo reproduces it (MuJoCo is deterministic); through the
analytic models the divergence measures how far the course model is from the physics along
that flight, with no controller to correct it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from quadsim import state as S
from quadsim.log import Log, read_log
from quadsim.params import DEFAULT_SCENE, load_model
from quadsim.plants import PLANTS, Disturbance, make_plant


@dataclasses.dataclass
class Replay:
    """A replay and its divergence from the log.

    Shapes: K replayed control steps; per-instant arrays have K + 1 rows (t = 0 included).

    Attributes:
        plant: the replay plant's name; logged_plant: the plant the log was flown on.
        t: control instants [s]; x: replayed 12-states at those instants.
        position_error: |p_replay - p_log| [m]; angle_error: max |angle difference| [rad];
        state_error: max |x_replay - x_log| over all 12 components (mixed units).
        fine_t, fine_position_error: the same position divergence at the physics samples.
        fault: why the replay plant stopped early ("" if it replayed every step).
    """

    plant: str
    logged_plant: str
    t: np.ndarray
    x: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    state_error: np.ndarray
    fine_t: np.ndarray
    fine_position_error: np.ndarray
    fault: str = ""

    @property
    def steps(self) -> int:
        return len(self.t) - 1

    def rows(self, every_s: float = 5.0) -> list[tuple[float, float, float, float]]:
        """Table rows (t, position, angle, state error) every ``every_s`` seconds and at the end."""
        if not len(self.t):
            return []
        marks = np.arange(self.t[0], self.t[-1] + 1e-9, every_s)
        idx = sorted({int(np.argmin(np.abs(self.t - m))) for m in marks} | {len(self.t) - 1})
        return [(float(self.t[i]), float(self.position_error[i]), float(self.angle_error[i]),
                 float(self.state_error[i])) for i in idx]

    def summary(self) -> dict:
        """Headline divergence numbers (JSON-ready): maxima, where they occur, at the end."""
        i = int(np.argmax(self.fine_position_error)) if len(self.fine_position_error) else 0
        return {
            "plant": self.plant,
            "logged_plant": self.logged_plant,
            "steps": self.steps,
            "duration_s": float(self.t[-1] - self.t[0]) if len(self.t) else 0.0,
            "max_position_error_m": float(self.fine_position_error.max()) if len(self.fine_t) else 0.0,
            "at_t_s": float(self.fine_t[i]) if len(self.fine_t) else 0.0,
            "final_position_error_m": float(self.position_error[-1]) if len(self.t) else 0.0,
            "max_angle_error_rad": float(self.angle_error.max()) if len(self.t) else 0.0,
            "max_state_error": float(self.state_error.max()) if len(self.t) else 0.0,
            "fault": self.fault,
        }


def _model(log: Log) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(log.model_xml) if log.model_xml else load_model(DEFAULT_SCENE)


def replay_log(log: Log | str | Path, plant: str = "mujoco") -> Replay:
    """Replay a log's applied thrusts open-loop through ``plant`` (mujoco, analytic or rigid)."""
    if plant not in PLANTS:
        raise ValueError(f"unknown plant {plant!r}; choose one of {', '.join(PLANTS)}")
    log = log if isinstance(log, Log) else read_log(log)
    run = log.run
    if not len(run.t):
        raise ValueError("the log holds no flight to replay")
    sim = make_plant(plant, model=_model(log), disturbance=Disturbance.of_body(log.disturbance))
    # The exact start state given to the run (a 12-state round trip through MuJoCo's quaternion
    # could differ from it in the last bit), else the first logged state.
    x0 = np.asarray(run.info.get("x0", run.x[0]), dtype=float)
    sim.reset(x0)
    xs, fine_t, fine_x = [sim.state()], [float(run.t[0])], [sim.state()]
    fault = ""
    for k, u in enumerate(run.u_applied):
        xs.append(sim.step(u, run.ts))
        tr_t, tr_x = sim.trace
        fine_t.extend(run.t[k] + tr_t[1:])
        fine_x.extend(tr_x[1:])
        fault = sim.fault() or ""
        if fault:
            break
    xs, fine_t, fine_x = np.array(xs), np.array(fine_t), np.array(fine_x)
    k = len(xs)
    logged = run.x[:k]
    diff = xs - logged
    angle = np.abs(np.angle(np.exp(1j * diff[:, S.ANGLES]))).max(axis=1)  # wrapped to [-pi, pi]
    n_fine = min(len(fine_t), len(run.fine_t))
    fine_err = np.linalg.norm(fine_x[:n_fine, S.POS] - run.fine_x[:n_fine, S.POS], axis=1)
    return Replay(
        plant=plant,
        logged_plant=str(log.metadata.get("plant") or "?"),
        t=run.t[:k],
        x=xs,
        position_error=np.linalg.norm(diff[:, S.POS], axis=1),
        angle_error=angle,
        state_error=np.abs(diff).max(axis=1),
        fine_t=fine_t[:n_fine],
        fine_position_error=fine_err,
        fault=fault,
    )
