"""``quadsim compare``: where the course's analytic model and MuJoCo agree, where they part.

Without LOG: the standard excitation open loop through MuJoCo, the rigid and the course
(analytic) plant; every controller flown on every plant along the letters path (the table);
each run's predictions against what the plant did; the first controller's path commands
replayed open loop; the attitude sweep. With LOG: the log's commands open loop, its
predictions and its summary, and the sweep; nothing is flown.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
from pathlib import Path

import mujoco
import numpy as np
from matplotlib.figure import Figure

from quadsim import compare, outputs, plots
from quadsim.cli import common
from quadsim.errors import QuadsimError
from quadsim.log import read_log
from quadsim.params import load_model
from quadsim.plants import PLANTS, Disturbance, make_plant
from quadsim.quad import Quad
from quadsim.references import LettersPath
from quadsim.runner import TILT_LIMIT, Run, simulate

DEFAULT_OUT = Path("renders/compare")
DPI = 110
PREDICTION_STEPS = (1, 5, 10, 20, 40)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare", help="analytic models vs MuJoCo: open loop, closed loop, predictions, attitude sweep",
        description="Where the course's analytic model and MuJoCo agree, where they part, and what that "
                    "does to each controller.")
    p.add_argument("log", nargs="?", default=None, metavar="LOG",
                   help="a quadsim log (.mcap): compare its commands and predictions, fly nothing new")
    p.add_argument("--controllers", nargs="+", choices=tuple(common.CONTROLLERS), default=None,
                   help="controllers to fly (default: all)")
    p.add_argument("--plants", nargs="+", choices=PLANTS, default=None,
                   help="plants to fly them on: mujoco, analytic (the course model), rigid (default: all)")
    p.add_argument("--duration", type=common.positive_float, default=None,
                   help="seconds of each closed-loop flight (default: the path's Tf)")
    common.add_controller_options(p)
    p.add_argument("--model", default=None, metavar="MJCF", help="scene MJCF (default models/scene.xml)")
    p.add_argument("--bias", type=common.finite_float, default=0.0,
                   help="thrust bias on every rotor of the closed-loop plants (the course used -0.1)")
    p.add_argument("--payload", type=common.finite_float, default=0.0, metavar="KG",
                   help="extra mass on the closed-loop plants [kg]")
    p.add_argument("--skip-closed-loop", action="store_true",
                   help="only the open loop and the attitude sweep (seconds instead of minutes)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR", help="where the PNG plots go")
    p.add_argument("--no-plots", action="store_true", help="write no PNG files")
    p.add_argument("--json", action="store_true", help="print every result as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    flight_options = (args.controllers, args.plants, args.duration, args.skip_closed_loop, args.bias,
                      args.payload)
    if args.log is not None and any(flight_options):
        raise QuadsimError("with a LOG nothing is flown: drop --controllers, --plants, --duration, "
                           "--skip-closed-loop, --bias and --payload")
    if not args.no_plots:  # refuse an unwritable folder before the minutes of flying
        outputs.check_writable(args.out, option="--out")
    result = _from_log(args) if args.log is not None else _fly(args, load_model(args.model))
    model = result["model"]
    result["predictions"] = _predictions(result["runs"])
    # The models alone, fed the flown thrusts, on the runs whose plant is the physics (a log's
    # run whatever its plant): what is left of the prediction error without re-planning.
    physics = {k: r for k, r in result["runs"].items()
               if (k[1] == "mujoco" or args.log is not None) and len(r.u_applied)}
    steps = compare.model_steps(Quad(model), ts=next(iter(physics.values())).ts) if physics else {}
    result["models"] = {(c, p, name): compare.model_error(r, step) for (c, p), r in physics.items()
                        for name, step in steps.items()}
    result["sweep"] = compare.attitude_sweep(model, ts=args.ts)
    plots = [] if args.no_plots else _plot_all(result, args.out)
    if args.json:
        common.print_json(_as_json(result, plots))
    else:
        _print(result, plots)
    return 0


def _from_log(args: argparse.Namespace) -> dict:
    log = read_log(args.log)
    flown = log.run
    if len(flown.u_applied) == 0:
        raise QuadsimError(f"log {args.log} holds no control step; fly a longer run")
    # The vehicle the log was flown with (its attached MJCF), unless --model says otherwise.
    if args.model is None and log.model_xml:
        model = mujoco.MjModel.from_xml_string(log.model_xml)
    else:
        model = load_model(args.model)
    payload = float(log.disturbance.get("payload") or 0.0)
    label = (flown.info.get("controller") or {}).get("name", "logged"), str(flown.info.get("plant", "?"))
    ol = compare.open_loop(flown.u_applied, ts=flown.ts, x0=flown.x[0], model=model, payload=payload,
                           source=f"log {Path(args.log).name}")
    # The flight as logged, beside the replays: zero against the plant it was flown on shows
    # that the replay reproduces the log.
    at = np.clip(np.searchsorted(flown.fine_t, ol.t - 1e-6), 0, len(flown.fine_t) - 1)
    if np.all(np.abs(flown.fine_t[at] - ol.t) < 1e-6):
        ol = dataclasses.replace(ol, states={**ol.states, "log": flown.fine_x[at]})
    return {"open_loop": [ol], "runs": {label: flown}, "params": Quad(model).params, "model": model,
            "from_log": True}


def _fly(args: argparse.Namespace, model: mujoco.MjModel) -> dict:
    disturbance = Disturbance(bias=args.bias, payload=args.payload)  # checked before minutes of work
    quad = Quad(model)  # the controllers' model: nominal, it knows no disturbance
    out: dict = {"open_loop": [compare.open_loop(compare.excitation(quad, ts=args.ts), ts=args.ts,
                                                  model=model, source="excitation")],
                 "runs": {}, "params": quad.params, "model": model}
    if args.skip_closed_loop:
        return out
    reference = LettersPath(tf=args.tf)
    duration = args.duration or args.tf
    names = args.controllers or [
        # By default every controller this version has; one asked for by name must be there.
        name for name, (module, _) in common.CONTROLLERS.items() if importlib.util.find_spec(module)
    ]
    for name in names:
        controller = common.build_controller(name, quad, args)
        # The NMPC's model is the point of a comparison: say when it is not the course model.
        label = f"{name}-rigid" if name == "nmpc" and args.nmpc_kinematics == "rigid" else name
        for plant_name in args.plants or PLANTS:
            print(f"compare: flying {label} on {plant_name} for {duration:g} s", file=sys.stderr)
            plant = make_plant(plant_name, model=model, disturbance=disturbance)
            info = {"controller": {"name": label}, "plant": plant_name}
            out["runs"][label, plant_name] = simulate(plant, controller, reference, ts=args.ts,
                                                     duration=duration, info=info)
    # The path's commands as the physics turned them into thrust, replayed open loop: the issue's
    # "rigid and MuJoCo agree over the 40 s path" check on real controller commands.
    mujoco_runs = [(c, r) for (c, p), r in out["runs"].items() if p == "mujoco" and len(r.u_applied)]
    if mujoco_runs:
        name, flown = mujoco_runs[0]
        out["open_loop"].append(compare.open_loop(
            flown.u_applied, ts=args.ts, x0=flown.x[0], model=model, payload=args.payload,
            source=f"{name} path commands"))
    return out


def _predictions(runs: dict[tuple[str, str], Run]) -> dict[tuple[str, str], compare.PredictionError]:
    out = {}
    for label, flown in runs.items():
        if any(d.predicted is not None for d in flown.diagnostics):
            out[label] = compare.prediction_error(flown)
    return out


# ---------------------------------------------------------------------------------- reporting

def _as_json(result: dict, plots: list[Path]) -> dict:
    limits = {"u_min": result["params"].u_min, "u_max": result["params"].u_max}
    return {
        "open_loop": [ol.summary() for ol in result["open_loop"]],
        "closed_loop": [
            {"controller": c, "plant": p, **compare.closed_loop_row(r, **limits)}
            for (c, p), r in result["runs"].items()
        ],
        "prediction": [
            {"controller": c, "plant": p, **e.summary()} for (c, p), e in result["predictions"].items()
        ],
        "model_error": [
            {"controller": c, "plant": p, "model": m, **e.summary()}
            for (c, p, m), e in result["models"].items()
        ],
        "sweep": result["sweep"].summary(),
        "plots": [str(p) for p in plots],
    }


def _print(result: dict, plots: list[Path]) -> None:
    for ol in result["open_loop"]:
        s = ol.summary()
        f = s["flight"]
        print(f"Open loop: {s['source']}, {s['duration_s']:.1f} s against mujoco "
              f"(max tilt {f['max_tilt_rad']:.3f} rad, "
              f"yaw {f['yaw_range_rad'][0]:.2f}..{f['yaw_range_rad'][1]:.2f} rad, "
              f"z {f['z_range_m'][0]:.2f}..{f['z_range_m'][1]:.2f} m)")
        common.print_table(
            [(name, f"{d['max_position_m']:.2e}", f"{d['final_position_m']:.2e}",
              f"{d['max_attitude_rad']:.2e}", _f(d["time_to_tolerance_s"], missing="never"))
             for name, d in s["plants"].items()],
            ("plant", "max |dp| [m]", "final |dp| [m]", "max attitude [rad]",
             f"|dp| > {s['position_tolerance_m']:g} m at [s]"))
        if s["stopped"]:
            print(f"stopped early: {s['stopped']}")
        print()
    print("rigid and mujoco integrate the same rigid body: what differs is integration error. The course\n"
          "model (analytic) integrates theta_dot = omega instead of the Euler-rate map: a rotation while\n"
          "yawed acts on the wrong axes (by the yaw angle), and while pitched it misses the 1/cos(beta) and\n"
          "sin(beta) terms; open loop nothing corrects the attitude error, and the thrust tilt drifts apart.")
    if any("log" in ol.states for ol in result["open_loop"]):
        print("log: the flight as recorded; 0 against the plant it was flown on: the replay reproduces it.")
    print()

    params = result["params"]
    if result["runs"]:
        rows = []
        for (c, p), r in result["runs"].items():
            row = compare.closed_loop_row(r, u_min=params.u_min, u_max=params.u_max)
            rows.append((c, p, row["status"], _f(row["path_rmse_m"]), _f(row["max_tilt_rad"]),
                         f"{row['u_min']:.3f}..{row['u_max']:.3f}" if row["u_min"] is not None else "-",
                         row["tilt_violations"], row["thrust_violations"], row["fallbacks"],
                         _f(row["solve_ms_median"]), _f(row["solve_ms_p99"])))
        print("Closed loop: the logged run" if result.get("from_log") else
              "Closed loop along the letters path")
        common.print_table(rows, ("controller", "plant", "status", "rmse [m]", "max tilt [rad]", "thrust",
                                  f"tilt > {TILT_LIMIT}", "thrust clipped", "fallbacks", "solve ms med",
                                  "p99"))
        print(f"(the {TILT_LIMIT} rad tilt bound binds the linear controllers; the NMPC has none unless "
              "--tilt-limit)")
        for (c, p), r in result["runs"].items():
            if r.reason and r.status.value != "complete":
                print(f"{c} on {p}: {r.reason}")
        print()

    if result["predictions"]:
        print(f"Prediction error: median |predicted - flown position| [m] j steps ahead, the controller's "
              f"own plan; trusted while <= {compare.PREDICTION_TOLERANCE:g} m")
        common.print_table([(c, p, *_horizon_cells(e)) for (c, p), e in result["predictions"].items()],
                           ("controller", "plant", *(f"j={j}" for j in PREDICTION_STEPS), "trusted"))
        print()
    if result["models"]:
        print("Model error: the same, each model fed the thrusts the plant really applied (no re-planning)")
        rows = [(f"{c} on {p}", m, *_horizon_cells(e)) for (c, p, m), e in result["models"].items()]
        common.print_table(rows, ("run", "model", *(f"j={j}" for j in PREDICTION_STEPS), "trusted"))
        print()

    sw = result["sweep"]
    s = sw.summary()
    lim = s["at_tilt_limit"]
    print(f"Attitude sweep: alpha = beta = angle, turning at a yaw rate, height-holding thrust; acceleration "
          f"errors after Ts = {sw.ts:g} s\n(the course model's instantaneous accelerations are exact: "
          f"max error {s['course_instant_accel_error_max']:.1e}; only its Euler rates are wrong)")
    common.print_table(
        [(f"{w:g}", f"{lim['course_rate_error_rad_s'][j]:.2e}", f"{lim['course_accel_error_m_s2'][j]:.2e}",
          f"{lim['linear_accel_error_m_s2'][j]:.2e}", _angle(s["course_breaks_at_rad"][j], sw.angles[-1]),
          _angle(s["linear_breaks_at_rad"][j], sw.angles[-1])) for j, w in enumerate(sw.yaw_rates)],
        ("yaw rate [rad/s]", f"course rate err @{lim['angle_rad']:g} [rad/s]", "course accel err [m/s2]",
         "linear accel err [m/s2]", f"course > {s['threshold_m_s2']:g} m/s2 at",
         f"linear > {s['threshold_m_s2']:g} at"))
    if plots:
        print("\nplots: " + ", ".join(str(p) for p in plots))


def _horizon_cells(e: compare.PredictionError) -> tuple[str, ...]:
    med = e.median_position()
    trusted = e.trusted_steps()
    return (*(_f(med[j]) if j <= e.horizon else "-" for j in PREDICTION_STEPS),
            f"{trusted * e.ts:.1f} s" + (" (all)" if trusted == e.horizon else ""))


def _f(v: float | None, missing: str = "-") -> str:
    return missing if v is None or not np.isfinite(v) else f"{v:.4g}"


def _angle(v: float | None, swept: float) -> str:
    return f"> {swept:g} rad" if v is None else f"{v:.3f} rad"


# -------------------------------------------------------------------------------------- plots

def _plot_all(result: dict, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ol in result["open_loop"]:
        slug = ol.source.replace(" ", "_").replace(".", "_")
        paths.append(_plot_open_loop(ol, out / f"open_loop_{slug}.png"))
    if result["predictions"] or result["models"]:
        paths.append(_plot_predictions(result["predictions"], result["models"], out / "prediction_error.png"))
    if result["runs"]:
        paths.append(_plot_tracks(result["runs"], out / "closed_loop_tracks.png"))
    paths.append(_plot_sweep(result["sweep"], out / "attitude_sweep.png"))
    return paths


def _plot_open_loop(ol: compare.OpenLoop, path: Path) -> Path:
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax_p, ax_a = fig.subplots(2, 1, sharex=True)
    # A log axis shows 1e-13 and 10 m on one plot; exact zeros (t = 0) are lifted to the floor.
    for name in ol.states:
        if name == compare.REFERENCE_PLANT:
            continue
        ax_p.semilogy(ol.t, np.maximum(ol.position_divergence(name), 1e-16), label=f"{name} vs mujoco")
        ax_a.semilogy(ol.t, np.maximum(ol.attitude_divergence(name), 1e-16), label=f"{name} vs mujoco")
    ax_p.axhline(compare.POSITION_TOLERANCE, color="0.5", ls=":", lw=1)
    ax_p.set_ylabel("position divergence [m]")
    ax_a.set_ylabel("attitude divergence [rad]")
    ax_a.set_xlabel("t [s]")
    ax_p.legend()
    ax_p.set_title(f"Open loop: {ol.source}")
    return plots.save(fig, path, dpi=DPI)


def _plot_predictions(plans: dict, models: dict, path: Path) -> Path:
    fig = Figure(figsize=(12, 4.8), layout="constrained")
    ax_plan, ax_model = fig.subplots(1, 2, sharey=True)
    for (c, p), e in plans.items():
        ax_plan.semilogy(np.arange(1, e.horizon + 1) * e.ts, e.median_position()[1:], label=f"{c} on {p}")
    runs = list(dict.fromkeys((c, p) for c, p, _ in models))
    styles = ("-", "--", ":", "-.")
    for (c, p, m), e in models.items():
        ax_model.semilogy(np.arange(1, e.horizon + 1) * e.ts, e.median_position()[1:],
                          color={"linear": "C0", "course": "C1", "rigid": "C2"}.get(m, "C3"),
                          ls=styles[runs.index((c, p)) % len(styles)], label=f"{m} model, {c} on {p}")
    for ax in (ax_plan, ax_model):
        ax.axhline(compare.PREDICTION_TOLERANCE, color="0.5", ls=":", lw=1)
        ax.set_xlabel("time ahead [s]")
        ax.legend(fontsize=7)
    ax_plan.set_ylabel("median |predicted - flown position| [m]")
    ax_plan.set_title("the controllers' own plans (model + re-planning)", fontsize=10)
    ax_model.set_title("the models fed the flown thrusts (model alone)", fontsize=10)
    return plots.save(fig, path, dpi=DPI)


def _plot_tracks(runs: dict, path: Path) -> Path:
    controllers = list(dict.fromkeys(c for c, _ in runs))
    fig = Figure(figsize=(9, 0.4 + 2.6 * len(controllers)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(controllers), 1, sharex=True))
    for ax, c in zip(axes, controllers, strict=True):
        plots.tracks_top_view({p: r for (cc, p), r in runs.items() if cc == c}, ax)
        ax.set_title(c, fontsize=10)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
        ax.label_outer()
    return plots.save(fig, path, dpi=DPI)


def _plot_sweep(sw: compare.AttitudeSweep, path: Path) -> Path:
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax_a, ax_r = fig.subplots(1, 2, sharex=True)
    # Log-log shows the power laws (linear model ~ tilt^2, course ~ tilt at a yaw rate); exact
    # zeros (no tilt; the course model without a yaw rate) have no place there and are left out.
    def positive(v: np.ndarray) -> np.ndarray:
        return np.where(v > 1e-12, v, np.nan)

    for j, w in enumerate(sw.yaw_rates):
        color = f"C{j}"
        ax_a.loglog(sw.angles, positive(sw.course_accel_error[:, j]), color=color,
                    label=f"course, {w:g} rad/s")
        ax_a.loglog(sw.angles, positive(sw.linear_accel_error[:, j]), color=color, ls="--",
                    label=f"linear, {w:g} rad/s")
        ax_r.loglog(sw.angles, positive(sw.course_rate_error[:, j]), color=color, label=f"{w:g} rad/s")
    for ax in (ax_a, ax_r):
        ax.axvline(TILT_LIMIT, color="k", lw=1, ls=":")
        ax.set_xlabel("|alpha| = |beta| [rad]")
    ax_a.axhline(compare.ACCEL_TOLERANCE, color="0.5", lw=1, ls=":")
    ax_a.set_ylabel(f"acceleration error after {sw.ts:g} s [m/s^2]")
    ax_a.set_title("vs MuJoCo (dotted: tilt bound 0.035 rad, threshold)", fontsize=10)
    ax_r.set_ylabel("course Euler-rate error [rad/s]")
    ax_r.set_title("course theta_dot = omega vs exact Euler rates (0 rad/s: exact)", fontsize=10)
    ax_a.legend(fontsize=7, ncol=2)
    ax_r.legend(fontsize=8)
    return plots.save(fig, path, dpi=DPI)
