"""quadsim: a MuJoCo quadcopter with model predictive controllers.

The model layer (parameters, state layout, dynamics, trim/linearization), the plants, the
references and the closed-loop runner live here; controllers live in the ``controllers``
package, and only ``quadsim.cli`` wires the two together.
"""

from quadsim.dynamics import dynamics, rk4_step
from quadsim.errors import ModelError, QuadsimError, TrimError
from quadsim.log import McapSink, read_run
from quadsim.params import QuadParams, load_model, params_from_model
from quadsim.plants import AnalyticPlant, Disturbance, MujocoPlant, make_plant
from quadsim.quad import Quad, Subsystem, c2d
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import Command, Diagnostics, Run, RunStatus, simulate

__all__ = [
    "AnalyticPlant", "Command", "ConstantReference", "Diagnostics", "Disturbance", "LettersPath",
    "McapSink", "ModelError", "MujocoPlant", "Quad", "QuadParams", "QuadsimError", "Run", "RunStatus",
    "Subsystem", "TrimError", "c2d", "dynamics", "load_model", "make_plant", "params_from_model",
    "read_run", "rk4_step", "simulate",
]
