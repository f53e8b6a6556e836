"""``quadsim fly``: fly a controller on a plant along a reference and summarize the run."""

from __future__ import annotations

import argparse

from quadsim.cli import common
from quadsim.quad import Quad
from quadsim.runner import RunStatus, simulate


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly a controller along a reference (the main job)",
                       description="Fly a controller on a plant along a reference.")
    p.add_argument("--controller", choices=tuple(common.CONTROLLERS), default="linear")
    common.add_plant_options(p)
    p.add_argument("--reference", choices=common.REFERENCES, default="mpc",
                   help="mpc (the letters path), hover (hold --target), step (--start to --target)")
    p.add_argument("--target", nargs=4, type=common.finite_float, metavar=("X", "Y", "Z", "YAW"))
    p.add_argument("--start", nargs=4, type=common.finite_float, metavar=("X", "Y", "Z", "YAW"),
                   help="start at rest at this position and yaw [m, m, m, rad]")
    p.add_argument("--duration", type=common.positive_float, default=None,
                   help="seconds to fly (default: 45 on the path, 10 otherwise)")
    p.add_argument("--tf", type=common.positive_float, default=40.0, help="path duration Tf [s]")
    p.add_argument("--ts", type=common.positive_float, default=0.2, help="control period [s]")
    p.add_argument("--horizon", type=int, default=None, metavar="N", help="MPC horizon (steps)")
    p.add_argument("--solver", choices=("fast", "ipopt"), default="fast", help="NMPC solver path")
    p.add_argument("--nmpc-kinematics", choices=("course", "rigid"), default="course",
                   help="attitude kinematics of the NMPC's prediction model")
    p.add_argument("--tilt-limit", type=common.positive_float, default=None, metavar="RAD",
                   help="NMPC: soft limit on |roll| and |pitch| (slack-penalized; default none)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.horizon is not None and args.horizon < 1:
        raise ValueError(f"--horizon must be >= 1, got {args.horizon}")
    plant = common.build_plant(args)
    reference, x0 = common.build_reference(args)
    quad = Quad(args.model)  # the controller's model: nominal, it knows no disturbance
    controller = common.build_controller(args.controller, quad, args)
    duration = args.duration or (args.tf + 5.0 if args.reference == "mpc" else 10.0)
    info = {
        "controller": {"name": args.controller, **controller.config()},
        "plant": plant.name,
        "disturbance": {"bias": args.bias, "payload": args.payload},
        "reference": reference.config(),
    }
    run_ = simulate(plant, controller, reference, ts=args.ts, duration=duration, x0=x0, info=info)
    summary = run_.summary()
    if args.json:
        common.print_json(summary)
    else:
        common.print_table(list(summary.items()), ("quantity", "value"))
    return 0 if run_.status is RunStatus.COMPLETE else 1
