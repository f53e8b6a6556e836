"""Where the course's analytic model and MuJoCo agree, where they part (``quadsim compare``).

Controller-agnostic analyses on plain arrays and Runs; the CLI wires controllers and plants:

* :mod:`~quadsim.compare.drift`: :func:`open_loop` flies one thrust sequence through several
  plants and measures how far they drift apart; :func:`excitation` is the standard sequence
  (climb and yaw, then pitch, then roll);
* :mod:`~quadsim.compare.prediction`: :func:`prediction_error`, a controller's predicted
  trajectories against what the plant then did, and :func:`model_error`, the controllers'
  models fed the flown thrusts, against what the plant did;
* :mod:`~quadsim.compare.attitude`: :func:`attitude_sweep`, the course model's (and its hover
  linearization's) error against MuJoCo's own derivative, over tilt and yaw rate;
* :mod:`~quadsim.compare.closed_loop`: :func:`closed_loop_row`, the headline numbers of one
  closed-loop run, for the side-by-side table;
* :mod:`~quadsim.compare.angles`: the attitude differences all of them measure.

Why the models differ at all: the course model and the ``rigid`` model share forces, moments
and Euler's equations; only the attitude kinematics differ. The course integrates
theta_dot = omega, the rigid body (and MuJoCo, on a quaternion) theta_dot = E(theta)^-1 omega,
with E = I only at beta = gamma = 0. So the course model is exact at hover, rotates roll and
pitch responses into each other once the vehicle is yawed, and mis-integrates a tilted,
turning vehicle's attitude (an Euler-rate error of second order in the tilt, which the yaw
turned through within a control period makes first order).
"""

from quadsim.compare.angles import EULER_LIMIT, rotation_angle, wrap_angle
from quadsim.compare.attitude import ACCEL_TOLERANCE, AttitudeSweep, attitude_sweep, sweep_state
from quadsim.compare.closed_loop import closed_loop_row
from quadsim.compare.drift import (
    OPEN_LOOP_PLANTS,
    POSITION_TOLERANCE,
    REFERENCE_PLANT,
    OpenLoop,
    excitation,
    open_loop,
)
from quadsim.compare.prediction import (
    PREDICTION_TOLERANCE,
    PredictionError,
    StepModel,
    model_error,
    model_steps,
    prediction_error,
)

__all__ = [
    "ACCEL_TOLERANCE", "EULER_LIMIT", "OPEN_LOOP_PLANTS", "POSITION_TOLERANCE", "PREDICTION_TOLERANCE",
    "REFERENCE_PLANT", "AttitudeSweep", "OpenLoop", "PredictionError", "StepModel", "attitude_sweep",
    "closed_loop_row", "excitation", "model_error", "model_steps", "open_loop", "prediction_error",
    "rotation_angle", "sweep_state", "wrap_angle",
]
