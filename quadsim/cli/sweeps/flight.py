"""One sweep flight, as a worker runs it: an ordinary ``quadsim fly`` flight, set-up cached per worker.

Building a controller is the expensive part of a short flight (the linear MPC's invariant sets
and QPs ~0.6 s, the NMPC's functions ~0.1 s; a 10 s flight takes 0.1-0.5 s), so each worker
process keeps the controllers it built, keyed by the settings a controller is built from, and
flies every later flight with the same settings on the same object (``simulate`` resets it
first). The plant is cheap and built per flight, with the flight's own disturbances.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from quadsim.cli import common, fly
from quadsim.errors import QuadsimError
from quadsim.log import McapSink
from quadsim.runner import Controller
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import settings as S

# This worker's built controllers, by the settings they were built from.
_CONTROLLERS: dict[str, Controller] = {}


@functools.cache
def controller_settings() -> tuple[str, ...]:
    """The settings a controller is built from: fly's controller options, the controller and the model."""
    parser = argparse.ArgumentParser(add_help=False)
    common.add_controller_options(parser)
    return ("controller", "model", *(a.dest for a in parser._actions if a.dest != "tf"))


def _controller(args: argparse.Namespace) -> tuple[Controller, float]:
    """The cached controller for args (built on a miss) and the seconds spent building it."""
    key = json.dumps({k: getattr(args, k) for k in controller_settings()}, sort_keys=True, default=str)
    if key in _CONTROLLERS:
        return _CONTROLLERS[key], 0.0
    start = time.perf_counter()
    controller = fly.build_controller(args)
    _CONTROLLERS[key] = controller
    return controller, time.perf_counter() - start


@functools.cache
def _one_blas_thread() -> None:
    """One BLAS/OpenMP thread per worker process: the workers are the parallelism."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def fly_one(flight: dict[str, Any], metric_names: tuple[str, ...], log_path: str | None) -> dict[str, Any]:
    """Fly one flight; its status, reason, metrics and timings (never raises for a bad flight).

    A flight the settings make impossible (an infeasible start, bad poles) is ``refused``; an
    unexpected exception is ``error``; a flight that ends early has its run's status.
    """
    _one_blas_thread()
    start = time.perf_counter()
    row: dict[str, Any] = {"setup_s": 0.0, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        args = S.parse(flight)
        controller, row["setup_s"] = _controller(args)
        prepared = fly.prepare(args, controller=controller)
        sinks = []
        if log_path is not None:
            Path(log_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(McapSink(Path(log_path), model_path=args.model))
        run = prepared.fly(sinks)
        row.update(status=run.status.value, reason=run.reason or run.status.message,
                   **M.compute(run, metric_names))
    except (QuadsimError, ValueError) as exc:
        row.update(status="refused", reason=str(exc))
    except Exception as exc:  # a bug in one flight must not lose the sweep
        row.update(status="error", reason=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - start
    return row
