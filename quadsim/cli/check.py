"""``quadsim check``: the linearization checked three ways; exits 1 when any check fails."""

from __future__ import annotations

import argparse

from quadsim.check import run_checks
from quadsim.cli import common
from quadsim.params import load_model


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="check the linearization: AD vs finite differences vs MuJoCo")
    p.add_argument("--model", default=None, metavar="MJCF", help="scene MJCF (default models/scene.xml)")
    p.add_argument("--json", action="store_true", help="print the results (and hover A, B) as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rows, hover = run_checks(load_model(args.model))
    ok = all(r.passed for r in rows)
    if args.json:
        common.print_json({
            "passed": ok,
            "checks": [
                {"pair": r.pair, "point": r.point, "quantity": r.quantity, "max_abs_error": r.error,
                 "tolerance": r.tolerance, "passed": r.passed} for r in rows
            ],
            "hover": {k: v.tolist() for k, v in hover.items()},
        })
    else:
        table = [
            (r.pair, r.point, r.quantity, f"{r.error:.2e}",
             "report" if r.tolerance is None else f"{r.tolerance:.0e}",
             "info" if r.tolerance is None else ("pass" if r.passed else "FAIL"))
            for r in rows
        ]
        common.print_table(table, ("pair", "state", "quantity", "max abs error", "tolerance", "pass"))
        print(f"\n{'all checks passed' if ok else 'SOME CHECKS FAILED'}")
    return 0 if ok else 1
