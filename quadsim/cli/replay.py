"""``quadsim replay``: feed a log's applied thrusts open-loop through a plant; report the divergence."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadsim.cli import common
from quadsim.plants import PLANTS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a log open-loop through a plant and report the divergence",
                       description="Feed the logged applied thrusts open-loop through a plant, from the "
                                   "logged start state, and compare with the logged states.")
    p.add_argument("log", type=Path, help="MCAP log written by quadsim fly")
    p.add_argument("--plant", choices=PLANTS, default="mujoco",
                   help="mujoco (default: reproduces a MuJoCo log), analytic (course model) or rigid")
    p.add_argument("--every", type=common.positive_float, default=5.0, metavar="S",
                   help="table row spacing [s]")
    p.add_argument("--json", action="store_true", help="print the summary and the divergence series as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadsim.log import read_log
    from quadsim.replay import replay_log

    log = read_log(args.log, warn=False)
    if log.recovery:
        print(f"quadsim: warning: {log.recovery}", file=sys.stderr)
    result = replay_log(log, args.plant)
    summary = result.summary()
    if args.json:
        common.print_json({**summary, "t": result.t, "position_error_m": result.position_error,
                           "angle_error_rad": result.angle_error, "state_error": result.state_error})
        return 0
    print(f"replayed {result.steps} steps of {args.log} (flown on {result.logged_plant}) through "
          f"{result.plant}: max position divergence {summary['max_position_error_m']:.3g} m "
          f"at t = {summary['at_t_s']:.2f} s")
    if result.fault:
        print(f"the replay stopped early: {result.fault}")
    common.print_table(result.rows(args.every), ("t [s]", "|dp| [m]", "max|dangle| [rad]", "max|dx|"))
    return 0
