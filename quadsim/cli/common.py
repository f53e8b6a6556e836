"""Pieces shared by the subcommands: building plants, references and controllers from options."""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import sys
from typing import Any

import numpy as np

from quadsim import state as S
from quadsim.errors import QuadsimError
from quadsim.plants import PLANTS, Disturbance, check_can_hover, make_plant
from quadsim.quad import Quad
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import FlightVolume

REFERENCES = ("mpc", "hover", "step")

# controller name -> (module, factory function). Each factory takes (quad, args) and returns a
# controller; it reads only the options it knows (getattr with defaults).
CONTROLLERS: dict[str, tuple[str, str]] = {
    "linear": ("controllers.linear_mpc", "from_cli"),
    "offset-free": ("controllers.offset_free", "from_cli"),
    "nmpc": ("controllers.nmpc", "from_cli"),
}


# The controller-specific options (argparse dests) each controller reads; giving one to a
# controller that ignores it is refused rather than silently dropped.
CONTROLLER_OPTIONS: dict[str, tuple[str, ...]] = {
    "linear": ("q_weight", "r_weight"),
    "offset-free": ("q_weight", "r_weight", "poles"),
    "nmpc": ("solver", "nmpc_kinematics", "tilt_limit", "nmpc_compile"),
}


@functools.cache
def controller_option_defaults() -> dict[str, Any]:
    """Every option of :func:`add_controller_options` (argparse dest) with its default."""
    parser = argparse.ArgumentParser(add_help=False)
    add_controller_options(parser)
    return {a.dest: a.default for a in parser._actions}


def check_controller_options(args: argparse.Namespace) -> None:
    """Refuse options of another controller (e.g. --poles with the linear MPC) with one line."""
    defaults = controller_option_defaults()
    specific = dict.fromkeys(sum(CONTROLLER_OPTIONS.values(), ()))
    foreign = [dest for dest in specific
               if dest not in CONTROLLER_OPTIONS.get(args.controller, ())
               and getattr(args, dest, defaults[dest]) != defaults[dest]]
    if foreign:
        options = ", ".join("--" + d.replace("_", "-") for d in foreign)
        users = sorted({c for d in foreign for c, opts in CONTROLLER_OPTIONS.items() if d in opts})
        verb = "apply" if len(foreign) > 1 else "applies"
        raise QuadsimError(f"{options} {verb} only to --controller {' or '.join(users)}, not {args.controller}; "
                           "drop it or choose that controller")


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


@functools.cache
def nominal_quad() -> Quad:
    """The controllers' model of models/scene.xml, built once per process (figures fly many runs)."""
    return Quad()


def add_plant_options(parser: argparse.ArgumentParser) -> None:
    """--plant, --model and the disturbances (--bias, --payload, --mass-scale, --inertia-scale)."""
    parser.add_argument("--plant", choices=PLANTS, default="mujoco",
                        help="mujoco (physics, default), analytic (course model) or rigid")
    parser.add_argument("--model", default=None, metavar="MJCF", help="scene MJCF (default models/scene.xml)")
    parser.add_argument("--bias", type=finite_float, default=0.0,
                        help="thrust bias added to every rotor (the course used -0.1)")
    parser.add_argument("--payload", type=finite_float, default=0.0, metavar="KG",
                        help="extra mass carried at the centre of mass [kg]")
    parser.add_argument("--mass-scale", type=positive_float, default=1.0, metavar="FACTOR",
                        help="plant perturbation: the body's mass times FACTOR (the controller keeps nominal)")
    parser.add_argument("--inertia-scale", type=positive_float, default=1.0, metavar="FACTOR",
                        help="plant perturbation: the body's moments of inertia times FACTOR")


def add_controller_options(parser: argparse.ArgumentParser) -> None:
    """Timing and controller settings, shared by every command that flies a controller."""
    parser.add_argument("--tf", type=positive_float, default=40.0, help="path duration Tf [s]")
    parser.add_argument("--ts", type=positive_float, default=0.2,
                        help="control period [s], a multiple of MuJoCo's 5 ms step")
    parser.add_argument("--horizon", type=positive_int, default=None, metavar="N", help="MPC horizon (steps)")
    parser.add_argument("--q-weight", type=positive_float, default=None, metavar="Q",
                        help="linear MPC: state weight, Q = q I (default 10)")
    parser.add_argument("--r-weight", type=positive_float, default=None, metavar="R",
                        help="linear MPC: input weight R (default 100; the report compares 1, 10, 100)")
    parser.add_argument("--poles", nargs=3, type=finite_float, default=None, metavar=("P1", "P2", "P3"),
                        help="offset-free: observer poles of (z_dot, z, d) (default 0.1 0.2 0.3)")
    parser.add_argument("--solver", choices=("fast", "ipopt"), default="fast",
                        help="NMPC solver path")
    parser.add_argument("--nmpc-kinematics", choices=("course", "rigid"),
                        default="course",
                        help="attitude kinematics of the NMPC's prediction model")
    parser.add_argument("--tilt-limit", type=positive_float, default=None, metavar="RAD",
                        help="NMPC: soft limit on |roll| and |pitch| (slack-penalized; default none)")
    parser.add_argument("--nmpc-compile", action="store_true",
                        help="NMPC fast path: compile its model with gcc (cached in ~/.cache/quadsim)")


def build_plant(args: argparse.Namespace):
    """The plant chosen by :func:`add_plant_options`' options, with its disturbances."""
    if args.payload < 0:
        raise QuadsimError(f"--payload must be >= 0 kg, got {args.payload}")
    plant = make_plant(args.plant, model=args.model, disturbance=disturbance(args))
    check_can_hover(plant)
    return plant


def add_volume_option(parser: argparse.ArgumentParser) -> None:
    """--volume: the flight volume (geofence) of a run."""
    lo, hi = FlightVolume().lower, FlightVolume().upper
    parser.add_argument("--volume", nargs=6, type=finite_float, default=None,
                        metavar=("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"),
                        help=f"flight volume [m]: leaving it ends the run as out_of_bounds "
                             f"(default x, y, z in [{lo[0]:g}, {hi[0]:g}])")


def flight_volume(args: argparse.Namespace) -> FlightVolume:
    """The FlightVolume of :func:`add_volume_option`'s option."""
    if args.volume is None:
        return FlightVolume()
    v = args.volume
    try:
        return FlightVolume((v[0], v[2], v[4]), (v[1], v[3], v[5]))
    except ValueError:
        raise QuadsimError(f"--volume needs XMIN < XMAX, YMIN < YMAX and ZMIN < ZMAX, got {' '.join(map(str, v))}") from None


def disturbance(args: argparse.Namespace) -> Disturbance:
    """The plant's disturbances from :func:`add_plant_options`' options."""
    return Disturbance(bias=args.bias, payload=args.payload, mass_scale=getattr(args, "mass_scale", 1.0),
                       inertia_scale=getattr(args, "inertia_scale", 1.0))


def build_reference(args: argparse.Namespace):
    """The reference and the start state (at rest) chosen by --reference/--target/--start."""
    start = np.zeros(S.NX)
    if args.start is not None:
        start[[S.X, S.Y, S.Z, S.GAMMA]] = args.start
    if args.reference == "mpc":
        if args.target is not None:
            raise QuadsimError("--target applies to --reference hover or step; the letters path has its own targets")
        return LettersPath(tf=args.tf), start
    target = tuple(args.target) if args.target is not None else (0.0, 0.0, 0.0, 0.0)
    if args.reference == "hover" and args.start is None:
        start[[S.X, S.Y, S.Z, S.GAMMA]] = target
    return ConstantReference(target, name=args.reference), start


def build_controller(name: str, quad: Quad, args: argparse.Namespace):
    """The controller ``name`` (imported only when asked for: casadi's solvers load slowly)."""
    module_name, factory = CONTROLLERS[name]
    return getattr(importlib.import_module(module_name), factory)(quad, args)


def chosen(args: argparse.Namespace, module_names: tuple[str, ...], attribute: str, what: str,
           command: str) -> tuple[dict, list[str]] | None:
    """A registry command's table (see :func:`collect`) and the entries ``args.names`` asks for.

    None when ``args.list`` was given: the names are printed instead.
    """
    registry = collect(module_names, attribute)
    if args.list:
        print("\n".join(registry))
        return None
    return registry, select(registry, args.names, what, command)


def select(registry: dict, names: list[str], what: str, command: str) -> list[str]:
    """The requested registry entries (all when none are named); unknown names are refused."""
    unknown = [n for n in names if n not in registry]
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(unknown)}; choose from {', '.join(registry)} "
                         f"(quadsim {command} --list)")
    return list(names) or list(registry)


def collect(module_names: tuple[str, ...], attribute: str) -> dict:
    """Merge the dicts named ``attribute`` of the given modules (figure and benchmark tables)."""
    merged: dict = {}
    for name in module_names:
        merged.update(getattr(importlib.import_module(name), attribute))
    return merged


def add_video_options(parser: argparse.ArgumentParser) -> None:
    """Options of the offscreen video (``quadsim render`` and the video at the end of ``fly``)."""
    from quadsim.render import CAMERAS, VideoSettings

    default = VideoSettings()
    group = parser.add_argument_group("video")
    group.add_argument("--camera", choices=CAMERAS, default=default.camera,
                       help="chase (follows the quad, default) or overview (fixed, whole path)")
    group.add_argument("--width", type=int, default=None,
                       help=f"frame width [px] (default {default.width})")
    group.add_argument("--height", type=int, default=None,
                       help=f"frame height [px] (default {default.height})")
    group.add_argument("--fps", type=positive_float, default=default.fps, help="video frame rate [1/s]")
    group.add_argument("--crf", type=int, default=default.crf,
                       help=f"H.264 quality: lower is better and bigger (default {default.crf})")
    group.add_argument("--hd", action="store_true",
                       help="1920x1080 with shadows, reflections and anti-aliasing "
                            "(slower than real time on a CPU)")


def video_settings(args: argparse.Namespace):
    """VideoSettings from the options of :func:`add_video_options`."""
    from quadsim.render import VideoSettings

    default = VideoSettings()
    width = args.width or (1920 if args.hd else default.width)
    height = args.height or (1080 if args.hd else default.height)
    return VideoSettings(width=width, height=height, fps=args.fps, camera=args.camera,
                         quality="high" if args.hd else "fast", crf=args.crf)


class ProgressSink:
    """Runner sink showing a tqdm progress bar of the simulated time on stderr (only on a terminal)."""

    def __init__(self, duration: float, *, desc: str = "fly") -> None:
        self.duration, self.desc = duration, desc
        self._bar = None

    def begin(self, info: dict) -> None:
        from tqdm import tqdm

        fmt = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]"
        self._bar = tqdm(total=round(self.duration, 2), unit="s", desc=self.desc, disable=None, leave=False,
                         bar_format=fmt)

    def record(self, step) -> None:
        self._bar.n = round(float(step.fine_t[-1]) if len(step.fine_t) else step.t, 2)
        self._bar.refresh()

    def end(self, run) -> None:
        self._bar.close()


def print_json(obj: Any) -> None:
    """Print obj as indented JSON on stdout (numpy arrays and scalars included)."""
    json.dump(obj, sys.stdout, indent=2, default=_json_default)
    sys.stdout.write("\n")


def _json_default(obj: Any):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def print_table(rows: list[tuple], header: tuple) -> None:
    """Print rows as an aligned text table under header (floats to 4 significant digits)."""
    cells = [tuple(str(c) for c in header)] + [tuple(_fmt(c) for c in r) for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    for j, row in enumerate(cells):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
        if j == 0:
            print("  ".join("-" * w for w in widths))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
