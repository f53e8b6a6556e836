"""``quadsim sweep-horizon``: the NMPC flying the letters path for horizons N from 1 to 40.

The report says N = 5 was the smallest feasible horizon. The NMPC's optimization problems
themselves are always feasible (only the thrusts are bounded, so every bounded input
sequence is admissible), so "feasible" can only mean that the closed loop works: here, that
the flight completes (no ground contact, finite state) and ends within 0.05 m of the final
reference. Each row also reports whether the solver succeeded on every step, the tracking
error and the solve time per step (wall clock on this machine, noisy; compare within a run).
"""

from __future__ import annotations

import argparse
from typing import Callable, Sequence

import numpy as np

from controllers.nmpc import SOLVERS, NmpcSettings, NonlinearMPC
from quadsim import state as S
from quadsim.cli import common
from quadsim.plants import Plant
from quadsim.quad import Quad
from quadsim.references import LettersPath
from quadsim.runner import RunStatus, simulate

DEFAULT_HORIZONS = (1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 30, 40)
REACH_TOLERANCE = 0.05  # [m] from the final reference (3.5, 1, 1) at the end of the run


def sweep(make_plant: Callable[[], Plant], quad: Quad, horizons: Sequence[int], *, solver: str = "fast",
          duration: float = 45.0, tf: float = 40.0) -> list[dict]:
    """Fly the letters path once per horizon; one result row (plain types) per horizon.

    Args:
        make_plant: callable returning a fresh plant for each flight.
        quad: the controller's model.
        horizons: the N to try.
        solver: ``fast`` or ``ipopt``.
        duration: seconds flown [s] (the path takes tf, then its final reference holds).
        tf: the path's duration [s].
    """
    reference = LettersPath(tf=tf)
    rows = []
    for n in horizons:
        nmpc = NonlinearMPC(quad, NmpcSettings(horizon=n, solver=solver))
        run = simulate(make_plant(), nmpc, reference, duration=duration)
        s = run.summary()
        final_error = float(np.linalg.norm(run.x[-1, S.POS] - reference.final[:3]))
        flew = run.status is RunStatus.COMPLETE
        rows.append({
            "N": n,
            "feasible": flew and final_error < REACH_TOLERANCE,
            "flight": "complete" if flew else s["reason"],
            "solved_every_step": s["fallbacks"] == 0,
            "path_rmse_m": s.get("path_rmse_m"),
            "final_error_m": final_error,
            "max_tilt_rad": s["max_tilt_rad"],
            "solve_ms_median": s.get("solve_ms_median"),
            "solve_ms_p99": s.get("solve_ms_p99"),
        })
    return rows


def smallest_feasible(rows: list[dict]) -> int | None:
    """The smallest N from which every longer horizon in the sweep is feasible too."""
    smallest = None
    for row in sorted(rows, key=lambda r: r["N"], reverse=True):
        if not row["feasible"]:
            break
        smallest = row["N"]
    return smallest


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep-horizon", help="NMPC horizon sweep on the letters path",
                       description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("--horizons", nargs="+", type=int, default=list(DEFAULT_HORIZONS), metavar="N")
    p.add_argument("--solver", choices=SOLVERS, default="fast", help="NMPC solver path")
    common.add_plant_options(p)
    p.add_argument("--duration", type=common.positive_float, default=45.0, help="seconds to fly")
    p.add_argument("--tf", type=common.positive_float, default=40.0, help="path duration Tf [s]")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if min(args.horizons) < 1:
        raise ValueError(f"horizons must be >= 1, got {min(args.horizons)}")
    rows = sweep(lambda: common.build_plant(args), Quad(args.model), args.horizons, solver=args.solver,
                 duration=args.duration, tf=args.tf)
    smallest = smallest_feasible(rows)
    if args.json:
        common.print_json({"rows": rows, "smallest_feasible_N": smallest})
    else:
        common.print_table([tuple(r.values()) for r in rows], tuple(rows[0]))
        print(f"\nsmallest feasible horizon (flies the path, ends within {REACH_TOLERANCE} m; all longer too): "
              f"N = {smallest}" if smallest is not None else "\nno horizon in the sweep is feasible")
    return 0
