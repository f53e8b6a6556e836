"""Prediction error: predicted trajectories against what the plant then did.

:func:`prediction_error` takes a controller's own plans (model error and re-planning together);
:func:`model_error` feeds a model (:func:`model_steps`) the thrusts the plant really applied,
which leaves the model's error alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import casadi as ca
import numpy as np

from quadsim import state as S
from quadsim.compare.angles import rotation_angle
from quadsim.dynamics import rk4_step
from quadsim.quad import Quad, c2d
from quadsim.runner import Run

# Prediction error [m] up to which a controller's plan is taken as trustworthy (a fifth of the
# letters path's 0.5 m strokes).
PREDICTION_TOLERANCE = 0.1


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


def _pose_error(predicted: np.ndarray, flown: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position distance (n,) [m] and rotation angle (n,) [rad] between 12-states (n, 12)."""
    return (np.linalg.norm(predicted[:, S.POS] - flown[:, S.POS], axis=1),
            rotation_angle(predicted[:, S.ANGLES], flown[:, S.ANGLES]))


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
        position[k, :n], attitude[k, :n] = _pose_error(pred, flown)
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
        position[:n, j], attitude[:n, j] = _pose_error(x, flown)
    return PredictionError(ts=run.ts, position=position, attitude=attitude)

