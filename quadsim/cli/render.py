"""``quadsim render``: an offscreen video (MP4) or a still (PNG) of a logged run."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadsim import outputs
from quadsim.cli import common


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a logged run to an MP4 video (or a PNG still)",
                       description="Render a run from its MCAP log (the log's own MJCF is used).")
    p.add_argument("log", type=Path, help="MCAP log written by quadsim fly")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="output .mp4 (or .png with --at); default: the log's name with .mp4")
    p.add_argument("--at", type=common.finite_float, default=None, metavar="T",
                   help="render only the frame at time T [s] as a PNG still")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing output (default: a named one is refused, the default "
                        "name gets the next free NAME-2, NAME-3, ...)")
    common.add_video_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadsim import render
    from quadsim.log import read_log

    settings = common.video_settings(args)
    log = read_log(args.log, warn=False)
    if log.recovery:
        print(f"quadsim: warning: {log.recovery}", file=sys.stderr)
    model = render.load_render_model(log.model_xml)
    out = args.output or args.log.with_suffix(".png" if args.at is not None else ".mp4")
    outputs.check_suffix(out, (".png", ".jpg") if args.at is not None else render.VIDEO_SUFFIXES, option="--output")
    out = outputs.claim([out], explicit=args.output is not None, force=args.force, option="--output")[0]
    if args.at is not None:
        print(render.render_still(log.run, out, args.at, model=model, settings=settings))
        return 0
    result = render.render_run(log.run, out, model=model, settings=settings)
    print(f"{result.path}: {result.frames} frames {result.width}x{result.height} at {result.fps:g} fps "
          f"({result.video_seconds:.1f} s of video) in {result.seconds:.1f} s = "
          f"{result.realtime_factor:.2f}x real time ({result.backend})")
    return 0
