"""``quadsim bench``: the performance targets, measured and printed (results go in BENCHMARKS.md).

Benchmarks live in the modules listed in BENCH_MODULES; each exposes
``BENCHMARKS: dict[str, Callable[[argparse.Namespace], list[dict]]]`` returning result rows.
Timings are wall-clock on whatever machine runs this: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import os

from quadsim.cli import common

BENCH_MODULES = ("quadsim.cli.bench_linear", "quadsim.cli.bench_nmpc", "quadsim.cli.bench_render")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure the performance targets")
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all); --list shows them")
    p.add_argument("--list", action="store_true", help="list the benchmark names and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # One BLAS/OpenMP thread: the numbers are per-core on a shared 2-core machine.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    benches = common.collect(BENCH_MODULES, "BENCHMARKS")
    if args.list:
        for name in benches:
            print(name)
        return 0
    unknown = [n for n in args.names if n not in benches]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {', '.join(unknown)}; see quadsim bench --list")
    results = {}
    for name in args.names or list(benches):
        rows = benches[name](args)
        results[name] = rows
        if not args.json:
            print(f"== {name}")
            if rows:
                header = tuple(rows[0])
                common.print_table([tuple(r[h] for h in header) for r in rows], header)
            print()
    if args.json:
        common.print_json(results)
    return 0
