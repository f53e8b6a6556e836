"""``quadsim fly``: fly a controller on a plant along a reference and summarize the run.

Every run is logged (renders/NAME.mcap, streamed while it flies) and, unless ``--no-video``,
rendered to renders/NAME.mp4 at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from quadsim import outputs
from quadsim.cli import common
from quadsim.gl import GLUnavailable
from quadsim.log import McapSink
from quadsim.errors import QuadsimError
from quadsim.params import load_model
from quadsim.plants import check_can_hover
from quadsim.quad import Quad
from quadsim.render import VIDEO_SUFFIXES, render_run
from quadsim.plants import Plant
from quadsim.runner import Controller, FlightVolume, Run, RunStatus, Sink, check_control_period, simulate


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
    common.add_controller_options(p)
    common.add_volume_option(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    out = p.add_argument_group("output")
    out.add_argument("--name", default=None,
                     help="outputs renders/NAME.mcap and .mp4 (default CONTROLLER-REFERENCE-PLANT)")
    out.add_argument("--log", type=Path, default=None, metavar="PATH",
                     help="MCAP log (default renders/NAME.mcap)")
    out.add_argument("--video", type=Path, default=None, metavar="PATH",
                     help="video (default: the log's path with .mp4)")
    out.add_argument("--no-video", action="store_true", help="do not render the video at the end")
    out.add_argument("--force", action="store_true",
                     help="overwrite existing outputs (default: a named output that exists is refused, "
                          "a default one gets the next free NAME-2, NAME-3, ...)")
    common.add_video_options(p)
    p.set_defaults(func=run)


@dataclasses.dataclass
class Flight:
    """Everything one ``quadsim fly`` flies, built from its options (also a sweep's flight)."""

    plant: Plant
    reference: Any
    x0: np.ndarray
    controller: Controller
    ts: float
    duration: float
    volume: FlightVolume
    info: dict

    def fly(self, sinks: Sequence[Sink] = ()) -> Run:
        """Fly it once (the controller is reset first, so a built controller can fly many)."""
        return simulate(self.plant, self.controller, self.reference, ts=self.ts, duration=self.duration,
                        x0=self.x0, info=self.info, sinks=sinks, volume=self.volume, stop_on_interrupt=True)


def build_controller(args: argparse.Namespace) -> Controller:
    """The controller the options ask for, on the nominal model (it knows no disturbance)."""
    return common.build_controller(args.controller, Quad(args.model), args)


def prepare(args: argparse.Namespace, *, controller: Controller | None = None) -> Flight:
    """The flight the options describe; ``controller`` reuses one built by :func:`build_controller`.

    Raises:
        QuadsimError, ValueError: bad settings or a start the controller cannot fly from.
    """
    plant = common.build_plant(args)
    check_settings(args, plant)  # before the controller's build, which takes a while
    reference, x0 = common.build_reference(args)
    volume = common.flight_volume(args)
    controller = controller if controller is not None else build_controller(args)
    check_start = getattr(controller, "check_start", None)
    if check_start is not None:  # a start the controller cannot fly from is a user error (exit 2)
        check_start(x0, reference(0.0))
    info = {
        "controller": {"name": args.controller, **controller.config()},
        "plant": plant.name,
        "disturbance": dataclasses.asdict(plant.disturbance),
        "reference": reference.config(),
        "volume": {"lower": volume.lower, "upper": volume.upper},
    }
    return Flight(plant, reference, x0, controller, args.ts, flight_duration(args), volume, info)


def check_settings(args: argparse.Namespace, plant) -> None:
    """Every check of a flight's settings that needs no controller (QuadsimError or ValueError).

    Options of another controller, rotors able to hover under the disturbance, Ts a multiple of
    the physics step, at least one control step, the reference and the flight volume. ``plant`` needs only ``params``,
    ``disturbance`` and ``timestep`` (a sweep checks hundreds of flights against one plant).
    """
    common.check_controller_options(args)
    check_can_hover(plant)
    check_control_period(plant, args.ts)
    if flight_duration(args) < args.ts:
        raise QuadsimError(f"--duration {flight_duration(args):g} s is shorter than one control period "
                           f"(--ts {args.ts:g} s); fly at least one step")
    common.build_reference(args)
    common.flight_volume(args)


def flight_duration(args: argparse.Namespace) -> float:
    """--duration, or the path's Tf + 5 s on the letters path and 10 s otherwise."""
    return args.duration or (args.tf + 5.0 if args.reference == "mpc" else 10.0)


def run(args: argparse.Namespace) -> int:
    flight = prepare(args)
    settings = None if args.no_video else common.video_settings(args)  # option errors before flying
    log_path, video = _output_paths(args, flight.plant.name)
    run_ = flight.fly([McapSink(log_path, model_path=args.model), common.ProgressSink(flight.duration)])
    written = {"log": str(log_path)}
    if run_.status is not RunStatus.COMPLETE:
        print(f"quadsim: the run ended early ({run_.status.value}): {run_.reason or run_.status.message}; "
              f"logged up to there in {log_path}", file=sys.stderr)
    interrupted = run_.status is RunStatus.INTERRUPTED
    if video is not None and not interrupted:
        try:
            result = render_run(run_, video, model=load_model(args.model), settings=settings)
            written["video"] = str(result.path)
        except GLUnavailable as exc:  # the flight and its log are the product; the video is optional
            print(f"quadsim: video skipped: {exc}", file=sys.stderr)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM while rendering: no partial video is left
            print("quadsim: video interrupted; render it later with quadsim render", file=sys.stderr)
            interrupted = True
    summary = {**run_.summary(), **written}
    if args.json:
        common.print_json(summary)
    else:
        common.print_table(list(summary.items()), ("quantity", "value"))
    if interrupted:
        return 130  # the shell's code for a Ctrl-C'd command
    return 0 if run_.status is RunStatus.COMPLETE else 1


def _output_paths(args: argparse.Namespace, plant_name: str) -> tuple[Path, Path | None]:
    """The log and video paths, claimed before flying (see :mod:`quadsim.outputs`)."""
    name = args.name or f"{args.controller}-{args.reference}-{plant_name}"
    log_path = args.log or Path("renders") / f"{name}.mcap"
    outputs.check_suffix(log_path, (".mcap",), option="--log")
    wanted, named = [log_path], [args.log is not None or args.name is not None]
    if not args.no_video:
        video = args.video or log_path.with_suffix(".mp4")
        outputs.check_suffix(video, VIDEO_SUFFIXES, option="--video")
        wanted.append(video)
        named.append(args.video is not None or named[0])
    claimed = outputs.claim(wanted, explicit=named, force=args.force, option="--name, --log or --video")
    return claimed[0], (claimed[1] if len(claimed) > 1 else None)
