"""The NMPC's figures (report section 6): states and thrusts, predicted horizons, top view.

All come from one flight of the fast NMPC along the letters path on the MuJoCo plant (45 s),
flown once per process; the top view adds the merged linear MPC for comparison when it is
available, and ``nmpc-sweep`` plots the horizon sweep of ``quadsim sweep-horizon``.
Plot helpers take a Run and an Axes, so that they can move to a shared plotting module.
"""

from __future__ import annotations

import argparse
import functools
import importlib
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from controllers.nmpc import NonlinearMPC
from quadsim import state as S
from quadsim.plants import make_plant
from quadsim.quad import Quad
from quadsim.references import LettersPath
from quadsim.runner import Run, simulate

DURATION = 45.0
PREDICTION_TIMES = (1.0, 4.0, 7.0, 12.0, 17.0, 22.0, 27.0, 31.0, 35.0, 38.0)  # [s]
DPI = 130


@functools.cache
def nmpc_run() -> Run:
    """The fast NMPC on MuJoCo along the letters path (cached for the process)."""
    return simulate(make_plant("mujoco"), NonlinearMPC(Quad()), LettersPath(), duration=DURATION)


@functools.cache
def linear_run() -> Run | None:
    """The merged linear MPC on the same flight, or None when it is not available."""
    try:
        linear_mpc = importlib.import_module("controllers.linear_mpc")
    except ModuleNotFoundError:
        return None
    controller = linear_mpc.from_cli(Quad(), argparse.Namespace(ts=0.2))
    return simulate(make_plant("mujoco"), controller, LettersPath(), duration=DURATION)


def _stairs(ax, t: np.ndarray, values: np.ndarray, labels: list[str]) -> None:
    """Piecewise-constant values (K, m) held over [t_k, t_k+1)."""
    for j, label in enumerate(labels):
        ax.stairs(values[:, j], t, baseline=None, label=label)


def plot_angles(ax, run: Run) -> None:
    for i, label in zip(range(S.ALPHA, S.GAMMA + 1), ("roll alpha", "pitch beta", "yaw gamma")):
        ax.plot(run.fine_t, np.degrees(run.fine_x[:, i]), label=label)
    ax.set(ylabel="angle [deg]", title="Angles")


def plot_thrusts(ax, run: Run, u_min: float, u_max: float) -> None:
    _stairs(ax, run.t, run.u_applied, [f"u{i + 1}" for i in range(S.NU)])
    for bound in (u_min, u_max):
        ax.axhline(bound, color="k", lw=0.8, ls=":")
    ax.set(ylabel="rotor thrust [-]", title="Thrusts (limits 0 and 1.5 dotted)")


def plot_velocities(ax, run: Run) -> None:
    for i, label in zip(range(S.X_DOT, S.Z_DOT + 1), ("x_dot", "y_dot", "z_dot")):
        ax.plot(run.fine_t, run.fine_x[:, i], label=label)
    ax.set(ylabel="velocity [m/s]", title="Linear velocities")


def plot_positions(ax, run: Run) -> None:
    for j, (i, label) in enumerate(zip(range(S.X, S.Z + 1), "xyz")):
        (line,) = ax.plot(run.fine_t, run.fine_x[:, i], label=label)
        ax.step(run.t, run.ref[:, j], where="post", color=line.get_color(), ls="--", lw=0.9,
                label=f"{label} ref")
    ax.set(ylabel="position [m]", title="Position (references dashed)")


def plot_path_3d(ax, run: Run, times: tuple[float, ...]) -> None:
    """Flown path, the reference corners and the predicted horizon at the given instants."""
    ax.plot(*run.fine_x[:, S.POS].T, color="C0", lw=1.5, label="flown")
    ax.scatter(*run.ref[:, :3].T, color="0.35", s=4, label="reference (corner held, z ramp)")
    for color, t in zip(colormaps["plasma"](np.linspace(0.0, 0.85, len(times))), times):
        k = min(int(round(t / run.ts)), len(run.diagnostics) - 1)
        predicted = run.diagnostics[k].predicted
        ax.plot(*predicted[:, S.POS].T, color=color, ls="--", lw=2.0)
        ax.scatter(*predicted[0, S.POS], color=color, s=30, label=f"prediction at t = {run.t[k]:.0f} s")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")


def plot_top_view(ax, run: Run, label: str, **style) -> None:
    ax.plot(run.fine_x[:, S.X], run.fine_x[:, S.Y], label=label, **style)


def figure_10(outdir: Path) -> list[Path]:
    run = nmpc_run()
    p = Quad().params
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    plot_angles(axes[0, 0], run)
    plot_thrusts(axes[0, 1], run, float(p.u_min.min()), float(p.u_max.max()))
    plot_velocities(axes[1, 0], run)
    plot_positions(axes[1, 1], run)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="best")
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    s = run.summary()
    fig.suptitle(f"Figure 10: NMPC (RTI + hpipm, N = 40) on MuJoCo along the letters path; "
                 f"path RMSE {s['path_rmse_m'] * 100:.2f} cm, final error {s['final_position_error_m'] * 1000:.2f} mm")
    return [_save(fig, outdir / "fig10_nmpc_states.png")]


def figure_11(outdir: Path) -> list[Path]:
    run = nmpc_run()
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    plot_path_3d(ax, run, PREDICTION_TIMES)
    ax.plot(*LettersPath().path_xy.T, np.zeros(len(LettersPath().path_xy)), color="0.6", lw=0.8,
            label="letters (z = 0)")
    ax.set_box_aspect((3.5, 1.2, 1.0), zoom=1.4)  # near true scale: the letters are 3.5 m x 1 m
    ax.view_init(elev=32, azim=-65)
    fig.legend(fontsize=8, loc="outside lower center", ncol=4)
    fig.suptitle("Figure 11: flown path and the NMPC's predicted trajectory (dashed, N = 40 steps = 8 s)\n"
                 "at several instants; dots mark where each prediction starts")
    return [_save(fig, outdir / "fig11_nmpc_predictions.png")]


def figure_12(outdir: Path) -> list[Path]:
    run = nmpc_run()
    fig = Figure(figsize=(10, 3.9), layout="constrained")
    ax = fig.subplots()
    path = LettersPath().path_xy
    ax.plot(*path.T, color="k", lw=3, alpha=0.25, label="letters path")
    linear = linear_run()
    if linear is not None:
        plot_top_view(ax, linear, f"linear MPC (RMSE {linear.summary()['path_rmse_m'] * 100:.2f} cm)",
                      color="C1", lw=1.0)
    plot_top_view(ax, run, f"NMPC (RMSE {run.summary()['path_rmse_m'] * 100:.2f} cm)", color="C0", lw=1.4)
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title="Figure 12: top view of the flown path over the letters (MuJoCo)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", ncol=3, bbox_to_anchor=(0.5, -0.15))
    return [_save(fig, outdir / "fig12_nmpc_top_view.png")]


def figure_sweep(outdir: Path) -> list[Path]:
    from quadsim.cli.sweep_horizon import DEFAULT_HORIZONS, smallest_feasible, sweep

    rows = sweep(lambda: make_plant("mujoco"), Quad(), DEFAULT_HORIZONS)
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
    return [_save(fig, outdir / "nmpc_horizon_sweep.png")]


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


FIGURES = {"fig10": figure_10, "fig11": figure_11, "fig12": figure_12, "nmpc-sweep": figure_sweep}
