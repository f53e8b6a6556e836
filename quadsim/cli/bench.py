"""``quadsim bench``: the performance targets, measured and printed (results go in BENCHMARKS.md).

Benchmarks live in the modules listed in BENCH_MODULES; each exposes
``BENCHMARKS: dict[str, Callable[[argparse.Namespace], dict[str, dict]]]``: a comparison name
(``linear_mpc``, ``nmpc``, ``end_to_end``, ...) and a function returning, per implementation
(``quadsim``, ``do-mpc``, ``osqp``, ...), its measurements (``median_ms``, ``p99_ms``, ``max_ms``,
``max_du``, ``rmse_m``, ...). The report adds the machine and the targets
(:mod:`quadsim.cli.bench_report`). Timings are wall-clock on whatever machine runs this: compare
ratios measured in one run.
"""

from __future__ import annotations

import argparse

import threadpoolctl

from quadsim.cli import bench_report, common

BENCH_MODULES = ("quadsim.cli.bench_linear_peers", "quadsim.cli.bench_nmpc", "quadsim.cli.bench_e2e",
                 "quadsim.cli.bench_render", "quadsim.cli.bench_linear")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure the performance targets, against peers")
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all); --list shows them")
    p.add_argument("--list", action="store_true", help="list the benchmark names and exit")
    p.add_argument("--json", action="store_true", help="print the results, machine and targets as JSON")
    p.add_argument("--quick", action="store_true",
                   help="a tiny configuration (a few steps, N = 10) that checks the benchmarks run and agree")
    p.add_argument("--write", metavar="FILE", default=None,
                   help="replace the generated results block of FILE (e.g. BENCHMARKS.md) with this run's")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    choice = common.chosen(args, BENCH_MODULES, "BENCHMARKS", "benchmark(s)", "bench")
    if choice is None:
        return 0
    benches, selected = choice
    if args.write and args.quick:
        raise ValueError("--write records a real run; drop --quick")
    if args.write:
        bench_report.check_writable(args.write)  # before minutes of measuring, not after
    machine = {**bench_report.machine(), "quick": args.quick}
    results = {}
    for name in selected:
        # One BLAS thread: per-core numbers on a shared machine. (Environment variables would come
        # too late: numpy's OpenBLAS is loaded with quadsim.)
        with threadpoolctl.threadpool_limits(limits=1):
            results[name] = benches[name](args)
        if not args.json:
            _print_comparison(name, results[name])
    machine["load_average_end"] = bench_report.machine()["load_average"]
    report = {"machine": machine, "results": results, "targets": bench_report.targets(results)}
    if args.json:
        common.print_json({**results, "machine": machine, "targets": report["targets"]})
    else:
        _print_targets(report["targets"])
        if args.quick:
            print("(--quick: a tiny configuration that checks the benchmarks run and agree; its times "
                  "and targets are not the record)")
    if args.write:
        bench_report.write_block(args.write, bench_report.markdown(report))
    return 0


def _print_comparison(name: str, rows: dict[str, dict]) -> None:
    print(f"== {name}")
    columns = list(dict.fromkeys(key for row in rows.values() for key in row))
    common.print_table([(label, *(row.get(c) for c in columns)) for label, row in rows.items()],
                       ("implementation", *columns))
    print()


def _print_targets(targets: list[dict]) -> None:
    if targets:
        print("== targets")
        common.print_table([(t["comparison"], t["target"], t["measured"],
                             "not measured" if t["met"] is None else ("met" if t["met"] else "MISSED"))
                            for t in targets], ("comparison", "target", "measured", "met"))
