"""Closed loop: the headline numbers of one flown run, for the side-by-side table."""

from __future__ import annotations

import numpy as np

from quadsim.runner import Run


def closed_loop_row(run: Run, *, u_min: float | np.ndarray, u_max: float | np.ndarray) -> dict:
    """Headline numbers of one closed-loop run for the side-by-side table (JSON-ready).

    Adds to :meth:`Run.summary` the steps whose commanded thrusts left the rotor limits
    [u_min, u_max] (the plant clipped them: a constraint the controller did not keep).
    """
    s = run.summary()
    outside = (run.u < np.asarray(u_min) - 1e-9) | (run.u > np.asarray(u_max) + 1e-9)
    keys = ("status", "reason", "path_rmse_m", "path_max_m", "max_tilt_rad", "tilt_violations", "u_min",
            "u_max", "fallbacks", "solve_ms_median", "solve_ms_p99", "d_hat_final")
    row = {k: s.get(k) for k in keys}
    row["thrust_violations"] = int(np.any(outside, axis=1).sum()) if run.u.size else 0
    return row
