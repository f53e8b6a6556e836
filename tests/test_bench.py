"""``quadsim bench``: the peer comparisons run on a tiny configuration and solve the same problems.

Numbers, not timings: the times are recorded by ``quadsim bench --write BENCHMARKS.md``.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from controllers.subsystem_mpc import SubsystemMPC
from quadsim.cli import bench_linear_peers, bench_report, main

pytest.importorskip("do_mpc")
pytest.importorskip("osqp")


@pytest.fixture(scope="module")
def quick_report():
    """One ``quadsim bench linear_mpc nmpc --quick --json`` run, parsed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["bench", "linear_mpc", "nmpc", "--quick", "--json"])
    assert code == 0
    return json.loads(out.getvalue())


def test_quick_problems_have_active_constraints():
    # Agreement on unconstrained steps would only compare LQR gains: the quick flight's first
    # steps must need the QP (proxsuite iterations > 0 on some subsystem).
    controller, problems = bench_linear_peers.record_problems(bench_linear_peers.QUICK_HORIZON,
                                                              bench_linear_peers.QUICK_DURATION)
    fresh = {name: SubsystemMPC(mpc.sub, limits=mpc.limits, settings=mpc.settings)
             for name, mpc in controller.mpcs.items()}
    active = sum(any(fresh[name].solve(x, r).iterations > 0 for name, (x, r) in step.items())
                 for step in problems)
    assert len(problems) == 15 and active >= 3


def test_linear_mpc_peers_agree_with_quadsim(quick_report):
    linear = quick_report["linear_mpc"]
    assert set(linear) == {"quadsim", "proxsuite-textbook", "osqp", "do-mpc", "casadi-opti"}
    for name, row in linear.items():
        assert row["steps"] == 15 and row["horizon"] == 10
        assert 0 < row["median_ms"] <= row["p99_ms"] <= row["max_ms"]
        assert row["max_du"] <= 1e-4, name
        assert row["max_tilt_violation_rad"] <= 1e-6, name
    # The generic NLP solvers (ipopt, tol 1e-8) agree far better than the 1e-4 requirement.
    assert linear["do-mpc"]["max_du"] < 1e-5 and linear["casadi-opti"]["max_du"] < 1e-5


def test_nmpc_do_mpc_solves_the_same_problem(quick_report):
    nmpc = quick_report["nmpc"]
    assert {"quadsim", "quadsim-ipopt", "do-mpc"} <= set(nmpc)
    assert all(row["status"] == "complete" and row["fallbacks"] == 0 for row in nmpc.values())
    # Same NLP, same solver and tolerance: the two ipopt flights track alike.
    ipopt, do_mpc = nmpc["quadsim-ipopt"]["rmse_m"], nmpc["do-mpc"]["rmse_m"]
    assert do_mpc == pytest.approx(ipopt, rel=0.02)


def test_report_has_machine_and_targets(quick_report):
    machine = quick_report["machine"]
    assert machine["cores"] >= 1 and len(machine["load_average"]) == 3
    assert machine["packages"]["do-mpc"] and machine["packages"]["osqp"]
    targets = {t["target"]: t for t in quick_report["targets"]}
    du = targets["largest max_du of the peers <= 0.0001"]
    assert du["met"] is True and du["measured"] == max(
        row["max_du"] for name, row in quick_report["linear_mpc"].items() if name != "quadsim")
    ratio = targets["do-mpc / quadsim, median step >= 100"]
    linear = quick_report["linear_mpc"]
    assert ratio["measured"] == pytest.approx(linear["do-mpc"]["median_ms"] / linear["quadsim"]["median_ms"])
    assert ratio["met"] == (ratio["measured"] >= 100)


def test_write_replaces_only_the_generated_block(tmp_path):
    path = tmp_path / "BENCHMARKS.md"
    path.write_text("# Benchmarks\n\nhand-written analysis\n")
    for run in ("first", "second"):
        bench_report.write_block(path, f"{bench_report.BEGIN}\n{run} run\n{bench_report.END}")
    path.write_text(path.read_text() + "\n## Sweeps\n\nanother section\n")
    bench_report.write_block(path, f"{bench_report.BEGIN}\nthird run\n{bench_report.END}")
    text = path.read_text()
    assert text.startswith("# Benchmarks\n\nhand-written analysis\n\n")
    assert "third run" in text and "first run" not in text and "second run" not in text
    assert text.count(bench_report.BEGIN) == 1 and text.endswith("## Sweeps\n\nanother section\n")


def test_write_refuses_damaged_markers_before_measuring(tmp_path, capsys):
    path = tmp_path / "BENCHMARKS.md"
    original = f"# Benchmarks\n{bench_report.BEGIN}\nno end marker\n"
    path.write_text(original)
    assert main(["bench", "plant", "--write", str(path)]) == 2
    err = capsys.readouterr()
    assert err.out == "" and err.err.count("\n") == 1 and "markers are damaged" in err.err
    assert path.read_text() == original
    assert main(["bench", "plant", "--quick", "--write", str(path)]) == 2
