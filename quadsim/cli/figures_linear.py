"""Figures 1-6 of the report: the linear MPC per subsystem and merged on the letters path."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from controllers.linear_mpc import MergedLinearMPC
from controllers.subsystem_mpc import MPCSettings, SubsystemMPC, closed_loop
from quadsim import plots
from quadsim.plants import make_plant
from quadsim.cli.common import nominal_quad
from quadsim.references import LettersPath
from quadsim.runner import Run, simulate

TS = 0.2
STEPS = 75  # 15 s of the step tests
STEP = {"x": 2.0, "y": 2.0, "z": 2.0, "yaw": np.pi / 4}  # the course's step size [m, rad]


def _unit(state_name: str) -> str:
    angle = state_name.removesuffix("_dot") in ("alpha", "beta", "gamma")
    rate = state_name.endswith("_dot")
    return ("rad" if angle else "m") + ("/s" if rate else "")


@functools.cache
def _mpcs(r: float = 100.0) -> dict[str, SubsystemMPC]:
    settings = MPCSettings(r=r)
    return {name: SubsystemMPC(sub, settings=settings) for name, sub in nominal_quad().decompose(TS).items()}


@functools.cache
def _path_run() -> Run:
    """The merged controller on MuJoCo along the letters (40 s, as in the report)."""
    return simulate(make_plant("mujoco"), MergedLinearMPC(nominal_quad()), LettersPath(), ts=TS, duration=40.0)


def inputs_vs_r(outdir: Path) -> list[Path]:
    """Figure 1: input of subsystem x regulated from 2 m, for R = 1, 10, 100."""
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, r in zip(axes, (1.0, 10.0, 100.0)):
        mpc = _mpcs(r)["x"]
        x, u, _ = closed_loop(mpc, np.array([0.0, 0.0, 0.0, STEP["x"]]), steps=STEPS)
        t = np.arange(STEPS + 1) * TS
        ax.step(t, np.append(u, u[-1]), where="post", label="v_x (input)")
        ax.axhline(mpc.limits.u_max, color="tab:red", linestyle=":", label="input bounds")
        ax.axhline(mpc.limits.u_min, color="tab:red", linestyle=":")
        ax.set_ylabel("v_x [course units]")
        twin = ax.twinx()
        twin.plot(t, x[:, 3], color="tab:green", alpha=0.7, label="x (position)")
        twin.set_ylabel("x [m]")
        ax.set_title(f"R = {r:g}")
        ax.grid(alpha=0.3)
        lines = ax.get_legend_handles_labels(), twin.get_legend_handles_labels()
        ax.legend(lines[0][0] + lines[1][0], lines[0][1] + lines[1][1], loc="center right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Subsystem x regulated from x = 2 m: a larger R smooths the input")
    return [plots.save(fig, outdir / "fig1_linear_inputs_vs_R.png")]


def terminal_sets(outdir: Path) -> list[Path]:
    """Figure 2: projections of the terminal invariant sets."""
    fig = Figure(figsize=(12, 10), layout="constrained")
    axes = fig.subplots(3, 3)
    panels = [("x", (0, 1)), ("x", (1, 2)), ("x", (2, 3)),
              ("y", (0, 1)), ("y", (1, 2)), ("y", (2, 3)),
              ("z", (0, 1)), ("yaw", (0, 1))]
    for ax, (name, dims) in zip(axes.flat, panels):
        mpc = _mpcs()[name]
        outline = mpc.terminal.projection(dims)
        closed = np.vstack([outline, outline[:1]])
        ax.fill(closed[:, 0], closed[:, 1], alpha=0.3, color="tab:blue", label="X_f projection")
        ax.plot(closed[:, 0], closed[:, 1], color="tab:blue")
        labels = [f"{mpc.sub.state_names[d]} [{_unit(mpc.sub.state_names[d])}]" for d in dims]
        for axis, d in zip("xy", dims):
            bound = mpc.limits.x_max[d]
            if np.isfinite(bound):
                line = ax.axvline if axis == "x" else ax.axhline
                line(bound, color="tab:red", linestyle=":", label="state bound")
                line(-bound, color="tab:red", linestyle=":")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(f"subsystem {name}: states {dims[0] + 1}-{dims[1] + 1}")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes.flat[-1].axis("off")
    fig.suptitle("Terminal sets: maximal invariant sets of the LQR closed loop (N = 40, Q = 10 I, R = 100)")
    return [plots.save(fig, outdir / "fig2_linear_terminal_sets.png")]


def _step_figure(title: str, tracking: bool) -> Figure:
    fig = Figure(figsize=(15, 6.5), layout="constrained")
    axes = fig.subplots(2, 4, sharex=True)
    t = np.arange(STEPS + 1) * TS
    for col, (name, mpc) in enumerate(_mpcs().items()):
        x0 = np.zeros(mpc.sub.nx)
        target = (STEP[name] if name == "yaw" else -STEP[name]) if tracking else 0.0
        if not tracking:
            x0[-1] = STEP[name]
        x, u, _ = closed_loop(mpc, x0, r=target, steps=STEPS)
        ax = axes[0, col]
        for i, state in enumerate(mpc.sub.state_names):
            ax.plot(t, x[:, i], label=f"{state} [{_unit(state)}]")
        ax.axhline(target, color="0.35", linestyle="--", label="reference")
        band = 0.05 * STEP[name]
        ax.axhspan(target - band, target + band, color="0.85", label="±5 % of the step")
        ax.axvline(8.0, color="tab:purple", linestyle=":", label="8 s")
        for i, (lo, hi) in enumerate(zip(mpc.limits.x_min, mpc.limits.x_max)):
            if np.isfinite(hi):
                ax.axhline(hi, color="tab:red", linestyle=":", label=f"|{mpc.sub.state_names[i]}| bound")
                ax.axhline(lo, color="tab:red", linestyle=":")
        ax.set_title(f"subsystem {name}")
        ax.legend(loc="best", fontsize=7)
        ax = axes[1, col]
        ax.step(t, np.append(u, u[-1]), where="post", label=f"v_{name}")
        ax.axhline(mpc.limits.u_max, color="tab:red", linestyle=":", label="input bounds")
        ax.axhline(mpc.limits.u_min, color="tab:red", linestyle=":")
        ax.set_xlabel("time [s]")
        ax.legend(loc="best", fontsize=7)
    axes[0, 0].set_ylabel("states [m, m/s, rad, rad/s]")
    axes[1, 0].set_ylabel("input v [course units]")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def regulation(outdir: Path) -> list[Path]:
    """Figure 3: each regulator from 2 m (x, y, z) or 45 degrees (yaw) to the origin."""
    fig = _step_figure("Regulation to the origin from 2 m / 45° (linear model)", tracking=False)
    return [plots.save(fig, outdir / "fig3_linear_regulation.png")]


def tracking(outdir: Path) -> list[Path]:
    """Figure 4: each tracker from the origin to -2 m (x, y, z) or 45 degrees (yaw)."""
    fig = _step_figure("Tracking from the origin to -2 m / 45° (linear model)", tracking=True)
    return [plots.save(fig, outdir / "fig4_linear_tracking.png")]


def path(outdir: Path) -> list[Path]:
    """Figure 5: the merged controller flying the letters on MuJoCo, 3-D and from above."""
    fig = plots.path_figure(_path_run(), title="Merged linear MPC on MuJoCo along the letters path (40 s)",
                            predicted_every=4.0)
    return [plots.save(fig, outdir / "fig5_linear_path.png")]


def path_states(outdir: Path) -> list[Path]:
    """Figure 6: angles, rotor thrusts, velocities and positions along the path."""
    fig = plots.states_figure(_path_run(), title="Merged linear MPC on MuJoCo along the letters path")
    return [plots.save(fig, outdir / "fig6_linear_path_states.png")]


FIGURES = {
    "linear-inputs-vs-r": inputs_vs_r,
    "linear-terminal-sets": terminal_sets,
    "linear-regulation": regulation,
    "linear-tracking": tracking,
    "linear-path": path,
    "linear-path-states": path_states,
}
