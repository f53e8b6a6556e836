"""One sweep flight, as a worker runs it: an ordinary ``quadsim fly`` flight, set-up cached per worker.

Building a controller is the expensive part of a short flight (the linear MPC's invariant sets
and QPs ~0.6 s, the NMPC's functions ~0.1 s; a 10 s flight takes 0.1-0.5 s), so each worker
process keeps the controllers it built, keyed by the settings a controller is built from, and
flies every later flight with the same settings on the same object (``simulate`` resets it
first; the last :data:`CONTROLLER_CACHE` used are kept). The plant is built per flight, with the
flight's own disturbances. :func:`check` runs fly's cheap checks (everything but the controller's
feasible start) on the parent for every flight of a spec, and here before a controller is built.

A LocalCluster's workers load this module as a Dask preload (:func:`dask_setup`): they ignore
Ctrl-C, which the terminal sends to the whole process group, so that the sweep alone handles it.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import signal
import socket
import threading
import time
import types
from pathlib import Path
from typing import Any

from quadsim.cli import common, fly
from quadsim.errors import QuadsimError
from quadsim.log import McapSink
from quadsim.plants import Plant
from quadsim.runner import Controller
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import settings as S

# Controllers a worker keeps (least recently used dropped first): a sweep's flights are submitted
# grid point by grid point, so a few cover its reuse while bounding the memory (an NMPC with a
# long horizon holds its CasADi functions; a linear MPC its QPs and invariant sets).
CONTROLLER_CACHE = 8


class LRU:
    """A dict of at most ``size`` values by key, the least recently used dropped first."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._values: collections.OrderedDict[str, Any] = collections.OrderedDict()

    def __contains__(self, key: str) -> bool:
        return key in self._values

    def __len__(self) -> int:
        return len(self._values)

    def get(self, key: str, build) -> tuple[Any, bool]:
        """The value of ``key`` (``build()`` on a miss, dropping the oldest beyond ``size``), and whether
        it was built."""
        if key in self._values:
            self._values.move_to_end(key)
            return self._values[key], False
        value = self._values[key] = build()
        while len(self._values) > self.size:
            self._values.popitem(last=False)
        return value, True


# This worker's built controllers, by the settings they were built from.
_CONTROLLERS = LRU(CONTROLLER_CACHE)


def dask_setup(worker) -> None:
    """Dask preload hook, run in each LocalCluster worker process: ignore SIGINT (see the module doc)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@functools.lru_cache(maxsize=4)
def _nominal_plant(plant: str, model: str | None) -> Plant:
    """The plant without disturbances (compiling the MJCF is ~40 ms: once per plant and model)."""
    return common.build_plant(argparse.Namespace(plant=plant, model=model, bias=0.0, payload=0.0,
                                                 mass_scale=1.0, inertia_scale=1.0))


def check(args: argparse.Namespace) -> None:
    """The checks ``quadsim fly`` runs before it builds the controller (QuadsimError or ValueError).

    :func:`quadsim.cli.fly.check_settings` itself, on the nominal plant (cached; the model file
    is checked by building it) with the flight's disturbance applied to its parameters: exactly
    what the plant built with it would check, in microseconds instead of an MJCF compile per
    flight (500 random payloads: 20 s).
    """
    nominal = _nominal_plant(args.plant, args.model)
    disturbance = common.disturbance(args)  # a negative payload is refused here
    fly.check_settings(args, types.SimpleNamespace(params=disturbance.apply(nominal.params),
                                                   disturbance=disturbance,
                                                   timestep=getattr(nominal, "timestep", None)))


@functools.cache
def controller_settings() -> tuple[str, ...]:
    """The settings a controller is built from: fly's controller options, the controller and the model."""
    return ("controller", "model", *(dest for dest in common.controller_option_defaults() if dest != "tf"))


def _controller(args: argparse.Namespace) -> tuple[Controller, float]:
    """The cached controller for args (built on a miss) and the seconds spent building it."""
    key = json.dumps({k: getattr(args, k) for k in controller_settings()}, sort_keys=True, default=str)
    start = time.perf_counter()
    controller, built = _CONTROLLERS.get(key, lambda: fly.build_controller(args))
    return controller, (time.perf_counter() - start) if built else 0.0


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
        check(args)  # a bad flight is refused before a controller is built for it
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
