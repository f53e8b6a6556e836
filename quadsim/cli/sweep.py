"""``quadsim sweep SPEC`` (many flights into one results table) and ``quadsim sweep-plot RESULTS``.

A spec is a TOML file (examples/sweeps/) and/or ``--param KEY=V1,V2,...`` grid axes; its
settings are ``quadsim fly`` options. Flights run on all local cores (a Dask LocalCluster of
processes) or on an existing Dask cluster (``--scheduler``); see :mod:`quadsim.cli.sweeps`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from matplotlib.backend_bases import FigureCanvasBase

from quadsim import outputs, plots
from quadsim.cli import common
from quadsim.errors import QuadsimError
from quadsim.cli.sweeps import execute, results
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import plot as P
from quadsim.cli.sweeps import settings as S
from quadsim.cli.sweeps import spec as SP


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="fly many flights over a grid or random samples of settings",
                       description="Fly a sweep of flights (settings of quadsim fly) into one results table.")
    p.add_argument("spec", nargs="?", type=Path, default=None, metavar="SPEC", help="sweep spec (TOML)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=V1,V2",
                   help="a grid axis (repeatable; replaces the spec's axis of that name); "
                        "multi-value settings space separated, e.g. start='0 0 0 0,1 0 0 0'")
    p.add_argument("--out", type=Path, default=None, metavar="CSV",
                   help="results table (default: the spec's out, else renders/sweeps/SPEC.csv; "
                        "without a spec renders/sweeps/AXIS1-AXIS2-....csv from the --param axes)")
    p.add_argument("--fresh", action="store_true",
                   help="empty the results table first and fly every flight (default: resume it; "
                        "a table holding rows this spec does not fly is refused)")
    p.add_argument("--logs", action="store_true", default=None, help="write each flight's MCAP log")
    p.add_argument("--workers", type=common.positive_int, default=None,
                   help="local worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on this existing Dask cluster (e.g. tcp://10.0.0.5:8786), not the local cores")
    p.add_argument("--dry-run", action="store_true", help="validate the spec and count the flights, fly none")
    p.add_argument("--list", action="store_true", help="list the settings and metrics a spec can name")
    p.set_defaults(func=run)

    q = sub.add_parser("sweep-plot", help="plot a metric of a sweep against a setting",
                       description="Plot a metric of a results table against one or two settings.")
    q.add_argument("results", type=Path, metavar="RESULTS", help="results table (CSV) of quadsim sweep")
    q.add_argument("--x", required=True, metavar="SETTING", help="setting on the x axis")
    q.add_argument("--y", required=True, metavar="METRIC", help="metric on the y axis (mean per group)")
    q.add_argument("--hue", default=None, metavar="SETTING", help="one line per value of this setting")
    q.add_argument("-o", "--output", type=Path, default=None, metavar="PNG",
                   help="image file (.png, .pdf, .svg), or a folder for STEM-Y-vs-X.png "
                        "(default: that name beside RESULTS); an existing image is replaced")
    q.set_defaults(func=run_plot)


def run(args: argparse.Namespace) -> int:
    if args.list:
        common.print_table([(name, "setting", " ".join(a.option_strings)) for name, a in S.actions().items()]
                           + [(name, "metric", m.doc.splitlines()[0]) for name, m in M.METRICS.items()],
                           ("name", "kind", "what"))
        return 0
    if args.spec is None and not args.param:
        raise QuadsimError("name a sweep spec (TOML) or give --param KEY=V1,V2,... (see examples/sweeps/)")
    raw = SP.load(args.spec) if args.spec is not None else {}
    name = args.spec.stem if args.spec is not None else None
    spec = SP.build(raw, name=name, params=args.param, out=args.out, logs=args.logs)
    # Before any flight: a table or logs that cannot be written would lose the flights flown.
    if spec.out.is_dir():
        raise QuadsimError(f"--out {spec.out} is a folder; give the results table a .csv file name")
    outputs.check_writable(spec.out.parent, option="--out")
    if spec.log_dir is not None:
        outputs.check_writable(spec.log_dir, option="--out (its logs folder)")
    if args.dry_run:
        planned = execute.plan(spec)
        _, done = execute.table(spec, planned) if not args.fresh else (None, set())
        print(f"{len(planned)} flights ({len(done)} already in the table), results in {spec.out}")
        return 0
    result = execute.run(spec, workers=args.workers, scheduler=args.scheduler, fresh=args.fresh)
    rows = [("flights in the spec", result.total), ("already in the table (skipped)", result.skipped),
            ("flown now", result.flown), *((f"  {s}", n) for s, n in sorted(result.statuses.items())),
            ("wall time [s]", result.wall_s), ("flights per second", result.flights_per_s),
            ("results", str(spec.out))]
    common.print_table(rows, ("sweep", "value"))
    if result.interrupted:  # no plots of a half-flown sweep: the next run draws them
        print(f"quadsim: sweep interrupted; {result.flown} flights kept in {spec.out}, re-run to fly the rest",
              file=sys.stderr)
        return 130
    table = results.read(spec.out)
    for p in spec.plots:
        path, replaced = _save(P.figure(table, x=p.x, y=p.y, hue=p.hue, title=name or spec.out.stem),
                               P.default_path(spec.out, x=p.x, y=p.y, hue=p.hue))
        print(f"plot: {path}" + (" (replaced)" if replaced else ""))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """``quadsim sweep-plot``: draw the plot, print its path (and on stderr whether it replaced one)."""
    default = P.default_path(args.results, x=args.x, y=args.y, hue=args.hue)
    path = _plot_path(args.output, default)
    table = results.read(args.results)
    path, replaced = _save(P.figure(table, x=args.x, y=args.y, hue=args.hue, title=args.results.stem), path)
    print(path)
    if replaced:
        print(f"quadsim: replaced the existing {path}", file=sys.stderr)
    return 0


def _plot_path(output: Path | None, default: Path) -> Path:
    """Where ``-o`` puts the plot: the file it names, or the default name inside the folder it names."""
    if output is None:
        return default
    if output.is_dir():
        return output / default.name
    formats = FigureCanvasBase.get_supported_filetypes()
    if output.suffix.lstrip(".").lower() not in formats:
        raise QuadsimError(f"-o {output} is neither a folder nor an image file name; end it in .png, .pdf "
                           f"or .svg (or another of {', '.join(sorted(formats))})")
    outputs.check_writable(output.parent, option="-o")
    return output


def _save(fig, path: Path) -> tuple[Path, bool]:
    """Write a plot; its path and whether it replaced one (plots are regenerated artifacts)."""
    replaced = path.exists()
    return plots.save(fig, path), replaced
