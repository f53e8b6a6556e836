"""``quadsim bench linear``: the merged linear MPC's speed on the letters path (MuJoCo, no rendering).

Measured over REPEATS fresh 40 s flights (200 control steps each):

- ``4 QPs per step``: ``Diagnostics.solve_ms``, the wall time of the four subsystem solves of one
  control step (targets, bounds, the QP or its exact unconstrained shortcut, the plan);
  targets: median <= 0.3 ms, p99 <= 1 ms.
- ``controller step``: the whole ``MergedLinearMPC.step`` (adds assembling u and the 12-state plan),
  as wall time and as this thread's CPU time: on a shared machine the difference is time spent
  waiting for a core, not work.
- ``closed loop 40 s``: wall time of ``simulate`` on MuJoCo, controller included; target < 1 s.
- ``build``: constructing the controller (DARE, four invariant sets by LPs, condensing, QP setup).

The same QPs against peers (do-mpc, OSQP, CasADi Opti): ``quadsim bench linear_mpc``
(:mod:`quadsim.cli.bench_linear_peers`).

Run with one BLAS thread (``quadsim bench`` pins it) on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers.linear_mpc import MergedLinearMPC
from quadsim.plants import make_plant
from quadsim.cli import common
from quadsim.references import LettersPath
from quadsim.runner import simulate

REPEATS = 5
DURATION = 40.0


class _TimedStep:
    """Wraps a controller and records the wall and CPU time of each ``step`` [ms]."""

    def __init__(self, controller) -> None:
        self.controller, self.name, self.step_ms, self.step_cpu_ms = controller, controller.name, [], []

    def reset(self) -> None:
        self.controller.reset()

    def config(self) -> dict:
        return self.controller.config()

    def step(self, x, ref, t):
        start, start_cpu = time.perf_counter(), time.thread_time()
        command = self.controller.step(x, ref, t)
        self.step_ms.append((time.perf_counter() - start) * 1e3)
        self.step_cpu_ms.append((time.thread_time() - start_cpu) * 1e3)
        return command


def _row(quantity: str, values: np.ndarray, target: str) -> dict:
    return {
        "quantity": quantity,
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
        "unit": "ms" if "loop" not in quantity and "build" not in quantity else "s",
        "target": target,
    }


def bench_linear(args: argparse.Namespace) -> dict[str, dict]:
    """Per-step solve times and closed-loop wall time on the letters path."""
    quad = common.nominal_quad()
    solve, step, step_cpu, loop, build, solved_by_qp = [], [], [], [], [], 0
    for _ in range(REPEATS):
        start = time.perf_counter()
        controller = _TimedStep(MergedLinearMPC(quad))
        build.append(time.perf_counter() - start)
        plant = make_plant("mujoco")
        start = time.perf_counter()
        run = simulate(plant, controller, LettersPath(), duration=DURATION)
        loop.append(time.perf_counter() - start)
        solve.extend(run.solve_ms)
        step.extend(controller.step_ms)
        step_cpu.extend(controller.step_cpu_ms)
        solved_by_qp += sum(d.iterations > 0 for d in run.diagnostics)
    rows = [
        _row("4 QPs per step", np.array(solve), "median <= 0.3, p99 <= 1"),
        _row("controller step", np.array(step), ""),
        _row("controller step, CPU time", np.array(step_cpu), ""),
        _row("closed loop 40 s (MuJoCo)", np.array(loop), "< 1"),
        _row("build", np.array(build), ""),
    ]
    steps = len(solve)
    rows.append({"quantity": "steps needing proxsuite iterations", "median": solved_by_qp / steps,
                 "p99": None, "max": None, "unit": f"fraction of {steps}", "target": ""})
    return {row.pop("quantity"): row for row in rows}


BENCHMARKS = {"linear": bench_linear}
