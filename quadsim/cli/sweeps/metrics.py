"""Per-flight metrics of a sweep, computed from the flown Run: one small function each, by name.

The headline numbers of :meth:`Run.summary` are metrics as they are (read with ``.get``, so a
run without a path simply has no path RMSE); the studies add success, settling time, the
largest altitude error and the position tracking error. Metrics marked ``timing`` are wall-clock
measurements: they differ from run to run and are left out when tables are compared.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from quadsim import state as S
from quadsim.errors import QuadsimError
from quadsim.runner import Run, RunStatus

# A flight succeeds when it flies its whole duration and ends this close to its final reference [m]
# (the tolerance of ``quadsim sweep-horizon``'s "feasible").
SUCCESS_TOLERANCE = 0.05
# Settling: the position stays within this distance of the reference from then on [m].
SETTLE_TOLERANCE = 0.05


@dataclasses.dataclass(frozen=True)
class Metric:
    """A named per-flight quantity: ``compute(run, summary)`` -> a plain number, bool or None.

    ``summary`` is ``run.summary()``, computed once per flight for all metrics.
    """

    compute: Callable[[Run, dict], Any]
    doc: str
    timing: bool = False


def _position_error(run: Run) -> np.ndarray:
    return np.linalg.norm(run.x[:, S.POS] - run.ref[:, :3], axis=1)


def success(run: Run, summary: dict) -> bool:
    """Flew the whole duration and ended within SUCCESS_TOLERANCE of the final reference."""
    error = summary.get("final_position_error_m")
    return run.status is RunStatus.COMPLETE and error is not None and error < SUCCESS_TOLERANCE


def settling_time(run: Run, summary: dict) -> float | None:
    """First control instant after which |position - reference| stays within SETTLE_TOLERANCE [s];
    None when the flight ends outside it."""
    outside = np.flatnonzero(_position_error(run) > SETTLE_TOLERANCE)
    if not outside.size:
        return 0.0
    last = outside[-1]
    return None if last == len(run.t) - 1 else float(run.t[last + 1] - run.t[0])


def z_error_max(run: Run, summary: dict) -> float:
    """Largest |z - z_ref| over the control instants [m] (the offset-free study's sag)."""
    return float(np.abs(run.x[:, S.Z] - run.ref[:, 2]).max())


def position_rmse(run: Run, summary: dict) -> float:
    """RMS of |position - reference| over the control instants [m]."""
    return float(np.sqrt(np.mean(_position_error(run) ** 2)))


def _summary(key: str) -> Callable[[Run, dict], Any]:
    return lambda run, summary: summary.get(key)


METRICS: dict[str, Metric] = {
    "success": Metric(success, success.__doc__),
    "settling_time_s": Metric(settling_time, settling_time.__doc__),
    "z_error_max_m": Metric(z_error_max, z_error_max.__doc__),
    "position_rmse_m": Metric(position_rmse, position_rmse.__doc__),
    **{key: Metric(_summary(key), doc) for key, doc in {
        "steps": "control steps flown",
        "duration_s": "simulated time flown [s]",
        "final_position_error_m": "distance to the final reference at the end [m]",
        "path_rmse_m": "RMS distance of the x-y track to the letters over [0, Tf] [m]",
        "path_max_m": "largest distance of the x-y track to the letters [m]",
        "max_tilt_rad": "largest |roll| or |pitch| at the physics rate [rad]",
        "tilt_violations": "control instants with |roll| or |pitch| above 0.035 rad",
        "u_min": "smallest applied rotor thrust",
        "u_max": "largest applied rotor thrust",
        "fallbacks": "steps flown on a fallback instead of a solve",
        "d_hat_final": "the observer's last disturbance estimate",
    }.items()},
    **{key: Metric(_summary(key), doc, timing=True) for key, doc in {
        "solve_ms_median": "median solve time per step [ms], wall clock",
        "solve_ms_p99": "99th percentile solve time per step [ms], wall clock",
        "solve_ms_max": "longest solve per step [ms], wall clock",
    }.items()},
}


def check(names: list[str]) -> None:
    """Refuse unknown metric names, listing the valid ones."""
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise QuadsimError(f"unknown metric(s) {', '.join(map(repr, unknown))}; valid: {', '.join(METRICS)}")


def compute(run: Run, names: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """The named metrics of a run (None where a metric does not apply or the run is empty)."""
    if not len(run.u):
        return dict.fromkeys(names)
    summary = run.summary()
    return {name: METRICS[name].compute(run, summary) for name in names}
