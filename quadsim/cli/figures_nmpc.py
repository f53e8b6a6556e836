"""The NMPC's figures (report section 6): states and thrusts, predicted horizons, top view.

All come from one flight of the fast NMPC along the letters path on the MuJoCo plant (45 s),
flown once per process; the top view adds the merged linear MPC for comparison, and ``nmpc-sweep`` plots the horizon sweep of ``quadsim sweep-horizon``. The panels
common to every controller's figures come from :mod:`quadsim.plots`.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from controllers.linear_mpc import MergedLinearMPC
from controllers.nmpc import NonlinearMPC
from quadsim import plots
from quadsim import state as S
from quadsim.cli.common import nominal_quad
from quadsim.plants import make_plant
from quadsim.references import LettersPath
from quadsim.runner import Run, simulate

DURATION = 45.0
PREDICTION_TIMES = (1.0, 4.0, 7.0, 12.0, 17.0, 22.0, 27.0, 31.0, 35.0, 38.0)  # [s]


@functools.cache
def nmpc_run() -> Run:
    """The fast NMPC on MuJoCo along the letters path (cached for the process)."""
    return simulate(make_plant("mujoco"), NonlinearMPC(nominal_quad()), LettersPath(), duration=DURATION)


@functools.cache
def linear_run() -> Run:
    """The merged linear MPC on the same flight, for comparison."""
    return simulate(make_plant("mujoco"), MergedLinearMPC(nominal_quad()), LettersPath(), duration=DURATION)


def plot_predictions(ax, run: Run, times: tuple[float, ...]) -> None:
    """The predicted horizon at the control steps nearest ``times`` [s], each in its own colour."""
    for color, t in zip(colormaps["plasma"](np.linspace(0.0, 0.85, len(times))), times):
        k = min(int(round(t / run.ts)), len(run.diagnostics) - 1)
        predicted = run.diagnostics[k].predicted
        ax.plot(*predicted[:, S.POS].T, color=color, ls="--", lw=2.0)
        ax.scatter(*predicted[0, S.POS], color=color, s=30, label=f"prediction at t = {run.t[k]:.0f} s")


def figure_10(outdir: Path) -> list[Path]:
    """Figure 10: angles, rotor thrusts, velocities and positions of the NMPC along the path."""
    run = nmpc_run()
    p = nominal_quad().params
    s = run.summary()
    # The NMPC has no tilt bound by default: none is drawn.
    fig = plots.states_figure(
        run, tilt_limit=None, rotor_limits=(float(p.u_min.min()), float(p.u_max.max())),
        title=f"Figure 10: NMPC (RTI + hpipm, N = 40) on MuJoCo along the letters path; "
              f"path RMSE {s['path_rmse_m'] * 100:.2f} cm, final error {s['final_position_error_m'] * 1000:.2f} mm")
    return [plots.save(fig, outdir / "fig10_nmpc_states.png")]


def figure_11(outdir: Path) -> list[Path]:
    """Figure 11: the flown 3-D path with the NMPC's predicted trajectory at several instants."""
    run = nmpc_run()
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    ax = plots.path_3d(run, fig.add_subplot(projection="3d"))
    plot_predictions(ax, run, PREDICTION_TIMES)
    letters = LettersPath().path_xy
    ax.plot(*letters.T, np.zeros(len(letters)), color="0.6", lw=0.8, label="letters (z = 0)")
    ax.set_box_aspect((3.5, 1.2, 1.0), zoom=1.4)  # near true scale: the letters are 3.5 m x 1 m
    ax.view_init(elev=32, azim=-65)
    # A dozen entries would hide the path inside the 3-D axes: they go below it instead.
    ax.get_legend().remove()
    fig.legend(fontsize=8, loc="outside lower center", ncol=4)
    fig.suptitle("Figure 11: flown path and the NMPC's predicted trajectory (dashed, N = 40 steps = 8 s)\n"
                 "at several instants; dots mark where each prediction starts")
    return [plots.save(fig, outdir / "fig11_nmpc_predictions.png")]


def figure_12(outdir: Path) -> list[Path]:
    """Figure 12: top view of the NMPC's and the linear MPC's flown paths over the letters."""
    runs, styles = {}, {}
    linear = linear_run()
    label = f"linear MPC (RMSE {linear.summary()['path_rmse_m'] * 100:.2f} cm)"
    runs[label], styles[label] = linear, {"color": "C1", "lw": 1.0}
    nmpc = nmpc_run()
    label = f"NMPC (RMSE {nmpc.summary()['path_rmse_m'] * 100:.2f} cm)"
    runs[label], styles[label] = nmpc, {"color": "C0", "lw": 1.4}
    fig = Figure(figsize=(10, 3.9), layout="constrained")
    ax = plots.tracks_top_view(runs, fig.subplots(), styles=styles)
    ax.set_title("Figure 12: top view of the flown path over the letters (MuJoCo)")
    ax.legend(fontsize=8, loc="upper center", ncol=3, bbox_to_anchor=(0.5, -0.15))
    return [plots.save(fig, outdir / "fig12_nmpc_top_view.png")]


def figure_sweep(outdir: Path) -> list[Path]:
    """The horizon sweep: tracking error and solve time against N, smallest feasible N marked."""
    from quadsim.cli.sweep_horizon import DEFAULT_HORIZONS, smallest_feasible, sweep

    rows = sweep(lambda: make_plant("mujoco"), nominal_quad(), DEFAULT_HORIZONS)
    n = np.array([r["N"] for r in rows])
    ok = np.array([r["feasible"] for r in rows])
    rmse = np.array([r["path_rmse_m"] for r in rows])
    solve = np.array([r["solve_ms_median"] for r in rows])
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    ax1.semilogy(n[ok], rmse[ok] * 100, "o-", label="feasible")
    ax1.semilogy(n[~ok], rmse[~ok] * 100, "x", color="C3", ms=9, label="crashed / missed the end")
    ax1.set(xlabel="horizon N", ylabel="path RMSE [cm]", title="Tracking")
    ax2.plot(n, solve, "o-")
    ax2.set(xlabel="horizon N", ylabel="median solve time [ms]", title="Solve time per step (this machine)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.suptitle(f"NMPC horizon sweep on the letters path (MuJoCo): smallest feasible N = {smallest_feasible(rows)}")
    return [plots.save(fig, outdir / "nmpc_horizon_sweep.png")]


FIGURES = {"fig10": figure_10, "fig11": figure_11, "fig12": figure_12, "nmpc-sweep": figure_sweep}
