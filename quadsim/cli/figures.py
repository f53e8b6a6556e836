"""``quadsim figures``: the report's figures as PNG files (renders/figures/ by default).

Figure makers live in the modules listed in FIGURE_MODULES; each exposes
``FIGURES: dict[str, Callable[[Path], list[Path]]]`` (name -> function(outdir) -> files written).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadsim import outputs
from quadsim.cli import common

FIGURE_MODULES = ("quadsim.cli.figures_linear", "quadsim.cli.figures_offset_free", "quadsim.cli.figures_nmpc")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("figures", help="make the report's figures (PNG)")
    p.add_argument("names", nargs="*", help="figures to make (default: all); --list shows them")
    p.add_argument("--out", type=Path, default=Path("renders/figures"), help="output folder")
    p.add_argument("--list", action="store_true", help="list the figure names and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    choice = common.chosen(args, FIGURE_MODULES, "FIGURES", "figure(s)", "figures")
    if choice is None:
        return 0
    figures, selected = choice
    outputs.check_writable(args.out, option="--out")
    args.out.mkdir(parents=True, exist_ok=True)  # figures are regenerated in place
    for name in selected:
        for path in figures[name](args.out):
            print(f"{name}: wrote {path}")
    return 0
