"""``quadsim bench``: the performance targets, measured and printed (results go in BENCHMARKS.md).

Benchmarks live in the modules listed in BENCH_MODULES; each exposes
``BENCHMARKS: dict[str, Callable[[argparse.Namespace], list[dict]]]`` returning result rows.
Timings are wall-clock on whatever machine runs this: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse

import threadpoolctl

from quadsim.cli import common

BENCH_MODULES = ("quadsim.cli.bench_linear", "quadsim.cli.bench_nmpc", "quadsim.cli.bench_render")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure the performance targets")
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all); --list shows them")
    p.add_argument("--list", action="store_true", help="list the benchmark names and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    benches = common.collect(BENCH_MODULES, "BENCHMARKS")
    if args.list:
        print("\n".join(benches))
        return 0
    selected = common.select(benches, args.names, "benchmark(s)", "bench")
    results = {}
    for name in selected:
        # One BLAS thread: per-core numbers on a shared machine. (Environment variables would come
        # too late: numpy's OpenBLAS is loaded with quadsim.)
        with threadpoolctl.threadpool_limits(limits=1):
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
