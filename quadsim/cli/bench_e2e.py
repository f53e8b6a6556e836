"""``quadsim bench end_to_end plant``: whole flights on MuJoCo, and the plant's own speed.

``end_to_end``: the course's 40 s letters path on the MuJoCo plant, no log, no video, for each
controller (the merged linear MPC, the offset-free MPC, the NMPC's fast default and its ipopt
baseline, and do-mpc's NMPC on the same problem when installed): the wall time of ``simulate``
(controller, plant and runner), the real-time factor (simulated seconds per wall second), the
per-step solve time (median, p99, max) and the distance-to-path RMSE.

``plant``: MuJoCo steps per second on models/scene.xml with the hover thrust held: the raw
``mj_step`` (one call per 5 ms physics step, as a Python loop would) and ``MujocoPlant.step``
over a 0.2 s control period (40 physics steps in chunks, plus the 50 Hz samples kept for replay
and video); per-call times (median, p99, max) in ms.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from controllers.nmpc import NmpcSettings
from quadsim.cli import common
from quadsim.cli.bench_nmpc import QUICK_DURATION, QUICK_HORIZON, fly, nmpc_controllers, timing
from quadsim.params import load_model
from quadsim.plants import MujocoPlant
from quadsim.references import LettersPath

TF = 40.0
PLANT_STEPS = 20000  # raw mj_step calls (100 s of flight)
PLANT_CONTROL_STEPS = 500  # MujocoPlant.step calls (100 s of flight)


def bench_end_to_end(args: argparse.Namespace) -> dict[str, dict]:
    """Every controller along the 40 s path on MuJoCo: wall time, real-time factor, solve time, RMSE."""
    quick = getattr(args, "quick", False)
    horizon, duration = (QUICK_HORIZON, QUICK_DURATION) if quick else (None, TF)
    quad = common.nominal_quad()
    controllers = {name: common.build_controller(name, quad, argparse.Namespace(horizon=horizon))
                   for name in ("linear", "offset-free")}
    nmpc = nmpc_controllers(quad, horizon=horizon or NmpcSettings.horizon, compiled=False)
    controllers.update({name.replace("quadsim", "nmpc"): c for name, (c, _) in nmpc.items()})
    results = {}
    for name, controller in controllers.items():
        start = time.perf_counter()
        run = fly(controller, LettersPath(tf=TF), duration)
        wall = time.perf_counter() - start
        results[name] = {"wall_s": wall, "real_time_factor": duration / wall, **timing(run)}
    return results


def _per_call_ms(call, repeats: int) -> np.ndarray:
    times = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        call()
        times[i] = time.perf_counter() - start
    return times * 1e3


def _stats(ms: np.ndarray, physics_steps_per_call: int) -> dict:
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()),
            "steps_per_s": physics_steps_per_call * len(ms) / (ms.sum() / 1e3)}


def bench_plant(args: argparse.Namespace) -> dict[str, dict]:
    """MuJoCo physics steps per second: raw ``mj_step`` and through ``MujocoPlant``."""
    scale = 10 if getattr(args, "quick", False) else 1
    model = load_model()
    data = mujoco.MjData(model)
    _, u_trim = common.nominal_quad().trim()
    data.ctrl[:] = u_trim
    raw = _per_call_ms(lambda: mujoco.mj_step(model, data), PLANT_STEPS // scale)
    plant = MujocoPlant(model)
    per_control = round(0.2 / plant.timestep)
    wrapped = _per_call_ms(lambda: plant.step(u_trim, 0.2), PLANT_CONTROL_STEPS // scale)
    return {"mj_step": _stats(raw, 1), "MujocoPlant": _stats(wrapped, per_control)}


BENCHMARKS = {"end_to_end": bench_end_to_end, "plant": bench_plant}
