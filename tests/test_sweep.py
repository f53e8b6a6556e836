"""quadsim sweep: spec validation, expansion, the results table (resume, failures) and Dask execution.

The flights are short steps of the linear MPC (1.6 s, 8 control steps); the Dask tests share
one LocalCluster started here (given to the sweep as ``--scheduler``), and one sweep runs on the
sweep's own default LocalCluster, so both paths fly the same table.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from quadsim import state as S
from quadsim.cli import common, main
from quadsim.errors import QuadsimError
from quadsim.runner import Diagnostics, Run, RunStatus
from quadsim.cli.sweeps import execute, flight, results
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import settings as ST
from quadsim.cli.sweeps import spec as SP

STEP = """
metrics = ["success", "settling_time_s", "position_rmse_m", "final_position_error_m", "solve_ms_median"]

[fixed]
reference = "step"
target = [0, 0, 0, 0]
duration = 1.6

[grid]
r_weight = [1, 100]
start = [[0, 0, -0.3, 0], [0.2, 0, 0, 0], [30, 0, 0, 0]]

[[plot]]
x = "r_weight"
y = "position_rmse_m"
hue = "start"
"""


def _spec(tmp_path, text: str, name: str = "step"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _comparable(path) -> list[dict]:
    """The table without its timing columns, numbers to 12 significant digits.

    The flights are deterministic, but the last bits of a float can depend on which SIMD kernel
    BLAS picks for an array's memory alignment, which differs between processes; 12 digits are
    far more than any metric means and far above that noise.
    """
    rows = results.read(path)
    volatile = results.volatile_columns(M.METRICS)
    return [{k: _digits(v) for k, v in r.items() if k not in volatile} for r in rows]


def _digits(text: str) -> str:
    try:
        return f"{float(text):.12g}"
    except ValueError:
        return text


@pytest.fixture(scope="module")
def cluster():
    """One worker; a task whose worker dies is failed at once (KilledWorker), not retried elsewhere."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=":0") as c:
            yield c


@pytest.fixture(scope="module")
def swept(cluster, tmp_path_factory):
    """The step sweep flown on the separately started cluster: (spec path, table path)."""
    tmp = tmp_path_factory.mktemp("sweep")
    spec = _spec(tmp, STEP)
    out = tmp / "cluster.csv"
    assert main(["sweep", str(spec), "--scheduler", cluster.scheduler_address, "--out", str(out)]) == 0
    return spec, out


# -- the spec ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "message"), [
    ("colour = 1", "unknown top-level key 'colour'; valid: out, logs"),
    ("[fixed]\nr_wieght = 1", "unknown setting 'r_wieght'; valid settings: controller, plant"),
    ("[grid]\nhorizon = [10, 0]", "argument --horizon: '0' must be >= 1"),
    ("[grid]\ncontroller = ['linear', 'pid']", "invalid choice: 'pid'"),
    ("[fixed]\nstart = [1, 2]", "setting start takes 4 numbers"),
    ("[random]\nn = 3\npayload = {uniform = [2, 1]}", "low <= high"),
    ("[random]\nn = 0\npayload = {uniform = [0, 1]}", "random.n must be a whole number >= 1"),
    ("[random]\nn = 2\npayload = {gauss = [0, 1]}", "valid: uniform, loguniform, choice"),
    ("metrics = ['success', 'happiness']", "unknown metric(s) 'happiness'; valid: success"),
    ("[fixed]\nbias = 0\n[grid]\nbias = [0, 1]", "given more than once"),
    ("[[plot]]\nx = 'payload'\ny = 'fun'", "not a collected metric"),
    ("out = 'table.parquet'", "must be a .csv file"),
    ("[fixed\n", "is not valid TOML"),
    ("out = 5", "out must be a file name (a string), got 5"),
    ("[[plot]]\nx = 5\ny = 'success'", "[[plot]] x = 5 must be a name in quotes"),
    ("[[plot]]\nx = 'payload'\ny = 'success'\nhue = 3", "[[plot]] hue = 3 must be a name in quotes"),
    ("plot = 3", "plot must be [[plot]] tables"),
    ("metrics = [['success']]", "metrics must be a non-empty list of metric names, got [['success']]"),
    ("metrics = ['success', 'success']", "names a metric twice"),
    # fly's own checks before it builds a controller, on every flight, naming the first bad one:
    ("[fixed]\ncontroller = 'linear'\n[grid]\npoles = [[0.5, 0.6, 0.7], [0.1, 0.2, 0.3]]",
     "flight 1 of 2 (quadsim fly --controller linear --poles 0.5 0.6 0.7): --poles applies only to"),
    ("[grid]\nts = [0.2, 0.203]", "flight 2 of 2 (quadsim fly --ts 0.203): Ts = 0.203 s is not a whole"),
    ("[fixed]\nreference = 'mpc'\ntarget = [0, 0, 1, 0]", "--target applies to --reference hover or step"),
    ("[grid]\nbias = [0, -1.3]", "flight 2 of 2 (quadsim fly --bias -1.3): the rotors cannot carry this"),
    ("[fixed]\nmodel = 'no-such-scene.xml'", "model file no-such-scene.xml not found"),
    ("[fixed]\nvolume = [1, 0, -1, 1, -1, 1]", "--volume needs XMIN < XMAX"),
])
def test_a_bad_spec_is_refused_in_one_line_before_any_flight(tmp_path, capsys, text, message):
    out = tmp_path / "never.csv"
    argv = ["sweep", str(_spec(tmp_path, text, "bad"))] + ([] if text.startswith("out") else ["--out", str(out)])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("quadsim: error:") and message in err, err
    assert not out.exists()


@pytest.mark.parametrize("settings", [
    {"bias": b, "payload": m, "mass_scale": s} for b in (0.0, -0.79, -0.8, 0.8) for m in (0.0, 2.0)
    for s in (1.0, 1.5)] + [{"plant": "analytic", "bias": b} for b in (-0.79, -0.8)])
def test_the_spec_checks_a_flight_as_its_plant_would(settings):
    """flight.check judges hovering on the nominal plant's parameters with the disturbance applied:
    it must refuse exactly what building the disturbed plant (fly's check) refuses."""
    args = ST.parse(settings)
    try:
        common.build_plant(args)
        expected = None
    except QuadsimError as exc:
        expected = str(exc)
    try:
        flight.check(args)
        got = None
    except QuadsimError as exc:
        got = str(exc)
    assert got == expected


def test_param_axes_parse_numbers_words_and_vectors():
    assert SP.parse_param("r-weight=1,10,100") == ("r_weight", [1, 10, 100])
    assert SP.parse_param("start=0 0 1 0,1 0 0 0.5") == ("start", [[0, 0, 1, 0], [1, 0, 0, 0.5]])
    assert SP.parse_param("controller=linear,nmpc") == ("controller", ["linear", "nmpc"])
    with pytest.raises(QuadsimError, match="KEY=V1,V2"):
        SP.parse_param("r_weight")
    # Without a spec file, the axes name the table: two --param sweeps do not share one.
    axes = SP.build({}, params=["r_weight=1,10", "reference=hover"])
    assert axes.out == Path("renders/sweeps/r_weight-reference.csv")
    assert SP.build({}, name="study", params=["r_weight=1"]).out == Path("renders/sweeps/study.csv")


def test_grid_times_seeded_random_samples():
    raw = {"fixed": {"reference": "hover"}, "grid": {"r_weight": [1, 10]},
           "random": {"n": 5, "seed": 7, "payload": {"uniform": [0, 2]},
                      "start": {"uniform": [[-1, -1, -1, 0], [1, 1, 1, 0]]},
                      "q_weight": {"loguniform": [1, 100]}, "controller": {"choice": ["linear", "offset-free"]}}}
    spec = SP.build(raw)
    flights = SP.flights(spec)
    assert len(flights) == 10 and flights == SP.flights(SP.build(raw))  # reproducible
    first, second = flights[:5], flights[5:]
    assert [f["r_weight"] for f in flights] == [1] * 5 + [10] * 5
    # The same samples at every grid point (compared on the same starts and payloads).
    assert [{k: v for k, v in f.items() if k != "r_weight"} for f in first] == \
           [{k: v for k, v in f.items() if k != "r_weight"} for f in second]
    payloads = np.array([f["payload"] for f in first])
    starts = np.array([f["start"] for f in first])
    assert np.all((payloads >= 0) & (payloads <= 2)) and len(set(payloads)) == 5
    assert np.all(np.abs(starts[:, :3]) <= 1) and np.all(starts[:, 3] == 0)
    assert all(1 <= f["q_weight"] <= 100 for f in first)
    assert {f["controller"] for f in first} <= {"linear", "offset-free"}
    # numpy's generator with that seed, drawn in the settings' sorted order, is the definition.
    rng = np.random.default_rng(7)
    rng.integers(2)
    assert first[0]["payload"] == rng.uniform(0.0, 2.0)
    assert SP.flights(SP.build({**raw, "random": {**raw["random"], "seed": 8}})) != flights


def test_a_flight_is_the_fly_command_it_reproduces_with():
    flight = {"controller": "offset-free", "poles": [0.5, 0.6, 0.7], "bias": -0.1, "r_weight": 10.0,
              "mass_scale": 1.2, "nmpc_compile": False}
    argv = shlex.split(ST.command(flight))[2:]
    assert argv == ["--controller", "offset-free", "--poles", "0.5", "0.6", "0.7", "--bias", "-0.1",
                    "--r-weight", "10.0", "--mass-scale", "1.2"]
    args = ST.parse(flight)
    assert (args.controller, args.poles, args.r_weight, args.mass_scale) == ("offset-free", [0.5, 0.6, 0.7], 10.0, 1.2)
    row = ST.resolved(args)
    assert (row["poles_p1"], row["poles_p3"], row["start_x"], row["horizon"]) == (0.5, 0.7, None, None)
    assert set(row) == set(ST.columns()) and "log" not in row and "camera" not in row


# -- metrics ----------------------------------------------------------------------------------

def _run(z: list[float], z_ref: float = 0.0, status=RunStatus.COMPLETE) -> Run:
    k = len(z) - 1
    x = np.zeros((k + 1, S.NX))
    x[:, S.Z] = z
    ref = np.zeros((k + 1, 4))
    ref[:, 2] = z_ref
    return Run(t=0.2 * np.arange(k + 1), x=x, ref=ref, u=np.zeros((k, 4)), u_applied=np.zeros((k, 4)),
               diagnostics=[Diagnostics()] * k, fine_t=0.2 * np.arange(k + 1), fine_x=x, status=status,
               final_ref=np.zeros(4))


def test_metrics_of_a_hand_made_run():
    run = _run([1.0, 0.3, -0.06, 0.04, 0.01, 0.0])
    got = M.compute(run, ["settling_time_s", "z_error_max_m", "position_rmse_m", "success"])
    # Outside 5 cm last at t = 0.4 s (|-0.06|), so settled from the next instant, t = 0.6 s.
    assert got["settling_time_s"] == pytest.approx(0.6)
    assert got["z_error_max_m"] == 1.0
    assert got["position_rmse_m"] == pytest.approx(np.sqrt((1 + 0.09 + 0.0036 + 0.0016 + 0.0001) / 6))
    assert got["success"] is True
    assert M.compute(_run([1.0, 0.5, 0.2]), ["settling_time_s", "success"]) == \
           {"settling_time_s": None, "success": False}
    assert M.compute(_run([0.0, 0.0], status=RunStatus.COLLISION), ["success"]) == {"success": False}


# -- flying sweeps ------------------------------------------------------------------------------

def test_a_tiny_sweep_on_the_local_cores_and_on_a_dask_cluster_gives_the_same_table(swept, tmp_path):
    spec, on_cluster = swept
    local = tmp_path / "local.csv"
    assert main(["sweep", str(spec), "--workers", "2", "--out", str(local)]) == 0  # its own LocalCluster
    assert _comparable(local) == _comparable(on_cluster)
    rows = results.read(on_cluster)
    assert len(rows) == 6 and len({r["id"] for r in rows}) == 6
    assert sum(r["worker"] != "" for r in rows) == 6 and float(rows[0]["wall_s"]) > 0


def test_the_sweep_flies_what_the_settings_say(swept):
    rows = results.read(swept[1])
    by = {(r["r_weight"], r["start_x"], r["start_z"]): r for r in rows}
    # A cheap input (R = 1) tracks the 0.3 m altitude step more tightly than R = 100.
    assert float(by["1.0", "0.0", "-0.3"]["position_rmse_m"]) < float(by["100.0", "0.0", "-0.3"]["position_rmse_m"])
    # 30 m from the target is outside the MPC's feasible set: a refused row, not a lost sweep.
    for r_weight in ("1.0", "100.0"):
        far = by[r_weight, "30.0", "0.0"]
        assert far["status"] == "refused" and "feasible set" in far["reason"] and far["success"] == ""
    assert all(r["status"] == "complete" for r in rows if r["start_x"] != "30.0")


def test_a_row_reproduces_with_its_fly_command(swept, tmp_path, capsys):
    row = next(r for r in results.read(swept[1]) if r["r_weight"] == "1.0" and r["start_z"] == "-0.3")
    argv = shlex.split(row["command"])[1:] + ["--no-video", "--json", "--log", str(tmp_path / "again.mcap")]
    capsys.readouterr()
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert results.cell(summary["final_position_error_m"]) == row["final_position_error_m"]


def test_resume_skips_finished_rows_and_flies_interrupted_and_missing_ones(swept, cluster, tmp_path):
    spec_path, on_cluster = swept
    out = tmp_path / "resume.csv"
    lines = on_cluster.read_text().splitlines(keepends=True)
    header, body = lines[0], lines[1:]
    rows = list(csv.reader(body))
    status = header.split(",").index("status")
    rows[1][status] = "interrupted"
    with out.open("w", newline="") as f:
        f.write(header)
        csv.writer(f).writerows(rows[:2] + rows[3:])  # row 2 lost, row 1 interrupted
        f.write(body[3][:20])  # and a line a killed writer left half-written
    spec = SP.build(SP.load(spec_path), out=out)
    result = execute.run(spec, scheduler=cluster.scheduler_address)
    assert (result.total, result.skipped, result.flown) == (6, 4, 2)
    assert _comparable(out) == _comparable(on_cluster)
    again = execute.run(spec, scheduler=cluster.scheduler_address)
    assert (again.skipped, again.flown) == (6, 0)


def test_a_flight_that_crashes_is_a_row_with_its_status(cluster, tmp_path, capsys):
    out = tmp_path / "crash.csv"
    # A -0.5 bias leaves at most 0.5 of the 0.70 hover thrust: the quad falls the 3 m to the floor.
    argv = ["sweep", "--param", "bias=-0.5,0", "--param", "reference=hover", "--param", "duration=2.4",
            "--scheduler", cluster.scheduler_address, "--out", str(out), "--logs"]
    assert main(argv) == 0
    rows = {r["bias"]: r for r in results.read(out)}
    fell = rows["-0.5"]
    assert fell["status"] == "collision" and fell["success"] == "false", fell
    assert float(fell["duration_s"]) < 2.4 and rows["0.0"]["status"] == "complete"
    logs = sorted(p.name for p in (tmp_path / "crash-logs").iterdir())
    assert logs == sorted(f"{r['id']}.mcap" for r in rows.values())


def test_sweep_plot_writes_a_png(swept, tmp_path, capsys):
    _, table = swept
    assert (table.parent / "cluster-position_rmse_m-vs-r_weight-by-start.png").stat().st_size > 0  # the spec's plot
    png = tmp_path / "rate.png"
    capsys.readouterr()
    assert main(["sweep-plot", str(table), "--x", "start", "--y", "success", "-o", str(png)]) == 0
    assert png.stat().st_size > 0 and capsys.readouterr() == (f"{png}\n", "")
    # A folder gets the default name inside it; drawing it again replaces it, and says so.
    folder = tmp_path / "plots"
    folder.mkdir()
    inside = folder / "cluster-success-vs-start.png"
    for err in ("", f"quadsim: replaced the existing {inside}\n"):
        assert main(["sweep-plot", str(table), "--x", "start", "--y", "success", "-o", str(folder)]) == 0
        assert capsys.readouterr() == (f"{inside}\n", err) and inside.stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plots", "rate.png"]
    plain = str(tmp_path / "plain")
    assert main(["sweep-plot", str(table), "--x", "start", "--y", "success", "-o", plain]) == 2
    assert "neither a folder nor an image file name" in capsys.readouterr().err
    assert main(["sweep-plot", str(table), "--x", "r_weight", "--y", "happiness"]) == 2
    assert "no metric 'happiness'" in capsys.readouterr().err


def test_a_table_of_another_spec_is_refused_and_fresh_starts_it_again(swept, cluster, tmp_path, capsys):
    out = tmp_path / "shared.csv"
    out.write_bytes(swept[1].read_bytes())
    hover = STEP.split("[fixed]")[0] + "[fixed]\nreference = 'hover'\nduration = 1.6\n"
    other = _spec(tmp_path, hover, "hover")
    argv = ["sweep", str(other), "--out", str(out), "--scheduler", cluster.scheduler_address]  # same columns
    before = out.read_bytes()
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out} holds 6 rows that this spec does not fly" in err and "--fresh" in err
    assert len(err.splitlines()) == 1
    assert out.read_bytes() == before
    assert main([*argv, "--fresh"]) == 0
    rows = results.read(out)
    # fly's default R (an empty cell), the hover spec's only flight:
    assert [(r["r_weight"], r["reference"], r["status"]) for r in rows] == [("", "hover", "complete")]


def test_the_worker_lru_keeps_the_last_used():
    cache, built = flight.LRU(2), []

    def build(key):
        built.append(key)
        return key.upper()

    for key in "abacad":
        assert cache.get(key, lambda: build(key))[0] == key.upper()
    # a, b built; a used again (b is now the oldest), c built (b dropped), a used, d built (c dropped).
    assert built == ["a", "b", "c", "d"] and len(cache) == 2 and "a" in cache and "d" in cache
    assert cache.get("b", lambda: build("b")) == ("B", True)
    assert flight.CONTROLLER_CACHE == 8 and flight._CONTROLLERS.size == flight.CONTROLLER_CACHE


def test_a_cancelled_task_is_an_interrupted_row_not_a_crash(cluster):
    from distributed import Client

    with Client(cluster.scheduler_address) as c:
        future = c.submit(time.sleep, 30, pure=False)
        future.cancel()  # what a lost scheduler connection does to every pending future
        row = execute._outcome(future)
    assert row["status"] == "interrupted" and "re-run" in row["reason"]


def test_fresh_keeps_the_old_table_when_the_sweep_cannot_start(tmp_path, capsys):
    spec, out = _spec(tmp_path, STEP), tmp_path / "kept.csv"
    out.write_text("id,status\nabc,complete\n")
    argv = ["sweep", str(spec), "--out", str(out), "--fresh", "--scheduler", "tcp://127.0.0.1:1"]
    assert main(argv) == 2 and "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert out.read_text() == "id,status\nabc,complete\n" and sorted(p.name for p in tmp_path.iterdir()) == [
        "kept.csv", "step.toml"]


def test_unwritable_sweep_outputs_are_refused_before_any_flight(tmp_path, capsys):
    spec = _spec(tmp_path, STEP)
    blocker = tmp_path / "file"
    blocker.write_text("")
    (tmp_path / "folder.csv").mkdir()
    for argv, words in ((["sweep", str(spec), "--out", str(blocker / "t.csv")], "is a file, not a folder"),
                        (["sweep", str(spec), "--out", str(tmp_path / "folder.csv")], "is a folder"),
                        (["sweep-plot", str(spec), "--x", "r_weight", "--y", "success", "-o",
                          str(blocker / "p.png")], "is a file, not a folder")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err


def test_a_flight_whose_worker_dies_is_interrupted_and_flown_again(cluster, tmp_path):
    """A worker killed mid-flight is the infrastructure, not the flight: interrupted, and re-run flies it."""
    from distributed import Client

    fixed = {"reference": "hover", "duration": 30.0, "r_weight": 7.0}
    spec = SP.build({"fixed": fixed, "metrics": ["success"]}, out=tmp_path / "killed.csv")
    with Client(cluster) as c:
        (pid,) = c.run(os.getpid).values()

        def kill_when_busy():
            while not any(c.processing().values()):
                time.sleep(0.01)
            os.kill(pid, signal.SIGKILL)

        killer = threading.Thread(target=kill_when_busy)
        killer.start()
        result = execute.run(spec, scheduler=cluster.scheduler_address)
        killer.join()
        (row,) = results.read(spec.out)
        assert result.statuses == {"interrupted": 1} and row["status"] == "interrupted", row
        assert "KilledWorker" in row["reason"] and "re-run" in row["reason"]
        c.wait_for_workers(1, timeout=60)
    again = execute.run(spec, scheduler=cluster.scheduler_address)
    assert (again.skipped, again.flown) == (0, 1) and results.read(spec.out)[0]["status"] == "complete"


# Flights of ~0.7 s each: long enough that the other two cannot finish before the signal lands.
INTERRUPTED = """
metrics = ["success", "position_rmse_m"]
[fixed]
reference = "hover"
duration = 30
[grid]
r_weight = [1, 2, 3]
[[plot]]
x = "r_weight"
y = "success"
"""


def _workers(proc: psutil.Process) -> list[psutil.Process]:
    out = []
    for child in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if "spawn_main" in " ".join(child.cmdline()):
                out.append(child)
    return out


@pytest.mark.parametrize("when", ["starting", "flying"])
def test_ctrl_c_stops_a_real_sweep_keeping_its_rows(when, cluster, tmp_path):
    """Ctrl-C at the terminal (SIGINT to the process group) while the local cluster starts or flies."""
    spec, out = _spec(tmp_path, INTERRUPTED, "ctrl-c"), tmp_path / "ctrl-c.csv"
    code = "import sys; from quadsim.cli import main; sys.exit(main(sys.argv[1:]))"
    argv = [sys.executable, "-c", code, "sweep", str(spec), "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(argv, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline, seen = time.monotonic() + 60, []
    while time.monotonic() < deadline and proc.poll() is None:
        seen = seen or _workers(psutil.Process(proc.pid))
        rows = len(out.read_text().splitlines()) - 1 if out.exists() else 0
        if seen and (when == "starting" or rows >= 1):
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len(err.splitlines()) == 1 and "sweep interrupted" in err, err  # one line, no traceback
    assert seen and not [w for w in seen if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    statuses = [r["status"] for r in results.read(out)]
    finished = 0 if when == "starting" else 1
    assert len(statuses) == 3 and statuses.count("complete") >= finished
    assert statuses[statuses.count("complete"):] == ["interrupted"] * (3 - statuses.count("complete"))
    assert not list(tmp_path.glob("*.png"))  # no plots of a half-flown sweep
    kept = statuses.count("complete")
    again = execute.run(SP.build(SP.load(spec), out=out), scheduler=cluster.scheduler_address)
    assert (again.skipped, again.flown) == (kept, 3 - kept)
    assert [r["status"] for r in results.read(out)] == ["complete"] * 3
