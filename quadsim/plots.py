"""Plots of a flown :class:`~quadsim.runner.Run`, controller-agnostic (linear MPC, NMPC, replayed logs).

Every function draws from the Run alone (its arrays, its reference and its diagnostics) and
returns matplotlib objects without touching pyplot's global state, so it works headless and in
notebooks alike. Units: positions [m], velocities [m/s], angles [rad], time [s], rotor thrusts
in the course's units (0..1.5).

Typical use::

    fig = plots.states_figure(run, title="linear MPC on MuJoCo")
    plots.save(fig, "renders/figures/states.png")
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from quadsim import state as S
from quadsim.runner import TILT_LIMIT, Run

ROTOR_LIMITS = (0.0, 1.5)  # the course's thrust bounds per rotor
_REF_STYLE = {"color": "0.35", "linestyle": "--", "linewidth": 1.0}
_LIMIT_STYLE = {"color": "tab:red", "linestyle": ":", "linewidth": 1.0}


def save(fig: Figure, path: str | Path, *, dpi: int = 130) -> Path:
    """Write ``fig`` as an image (format from the suffix), creating folders; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def _control_times(run: Run) -> np.ndarray:
    """Start time of each control step [s], shape (K,)."""
    return run.t[: len(run.u)]


def path_3d(run: Run, ax: Axes | None = None, *, label: str = "flown", predicted_every: float | None = None) -> Axes:
    """The flown 3-D trajectory over the reference points.

    Args:
        run: the flight.
        ax: a 3-D axes to draw into (default: a new figure's).
        label: legend entry of the flown track.
        predicted_every: draw the controller's predicted trajectory every this many seconds
            (needs ``Diagnostics.predicted``); None draws none.
    """
    if ax is None:
        ax = Figure(figsize=(7, 5.5)).add_subplot(projection="3d")
    ref = run.ref
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], label="reference", **_REF_STYLE)
    x = run.fine_x
    ax.plot(x[:, S.X], x[:, S.Y], x[:, S.Z], color="tab:blue", linewidth=1.6, label=label)
    if predicted_every:
        every = max(1, int(round(predicted_every / run.ts)))
        shown = False
        for d in run.diagnostics[::every]:
            if d.predicted is not None:
                p = d.predicted
                ax.plot(p[:, S.X], p[:, S.Y], p[:, S.Z], color="tab:orange", linewidth=0.8, alpha=0.8,
                        label=None if shown else "predicted")
                shown = True
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left")
    return ax


def _tracks_xy(ax: Axes, runs: Mapping[str, Run], styles: Mapping[str, Mapping]) -> None:
    """Reference polyline (the first run's) and each run's x-y track, with labels, grid, equal axes."""
    first = next(iter(runs.values()))
    if first.path_xy is not None:
        path = np.asarray(first.path_xy)
        ax.plot(path[:, 0], path[:, 1], marker="o", markersize=3, label="reference path", **_REF_STYLE)
    else:
        ax.plot(first.ref[:, 0], first.ref[:, 1], marker="o", markersize=3, label="reference", **_REF_STYLE)
    for label, run in runs.items():
        ax.plot(run.fine_x[:, S.X], run.fine_x[:, S.Y], label=label, **styles.get(label, {}))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)


def top_view(run: Run, ax: Axes | None = None, *, label: str = "flown") -> Axes:
    """The flown x-y track seen from above, over the reference polyline (the letters) if any."""
    if ax is None:
        ax = Figure(figsize=(8, 3.6)).add_subplot()
    _tracks_xy(ax, {label: run}, {label: {"color": "tab:blue", "linewidth": 1.6}})
    x = run.fine_x
    ax.plot(x[0, S.X], x[0, S.Y], "s", color="tab:green", label="start")
    ax.plot(x[-1, S.X], x[-1, S.Y], "*", color="tab:red", markersize=10, label="end")
    dist = run.path_distance()
    if dist is not None and dist.size:
        ax.set_title(f"distance to the path: RMSE {np.sqrt(np.mean(dist ** 2)) * 100:.1f} cm, "
                     f"max {dist.max() * 100:.1f} cm", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    return ax


def tracks_top_view(runs: Mapping[str, Run], ax: Axes | None = None, *,
                    styles: Mapping[str, Mapping] | None = None) -> Axes:
    """Several flights' x-y tracks seen from above, over the first one's reference polyline.

    Args:
        runs: legend label -> run; they should share one reference (the first one's is drawn).
        ax: axes to draw into (default: a new figure's).
        styles: label -> matplotlib line keywords for that track (color, linewidth, ...);
            tracks without one take the colour cycle.
    """
    if ax is None:
        ax = Figure(figsize=(8, 3.6)).add_subplot()
    _tracks_xy(ax, runs, styles or {})
    ax.legend(loc="best", fontsize=8)
    return ax


def states_figure(run: Run, *, title: str | None = None, tilt_limit: float | None = TILT_LIMIT,
                  rotor_limits: tuple[float, float] | None = ROTOR_LIMITS) -> Figure:
    """Four panels over time: angles, rotor thrusts, velocities, positions (with the reference).

    Args:
        run: the flight.
        title: figure title.
        tilt_limit: |alpha|, |beta| bound drawn on the angle panel [rad]; None draws none.
        rotor_limits: thrust bounds drawn on the thrust panel; None draws none.
    """
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    t, x = run.fine_t, run.fine_x
    names = {S.ALPHA: "roll α", S.BETA: "pitch β", S.GAMMA: "yaw γ",
             S.X_DOT: "ẋ", S.Y_DOT: "ẏ", S.Z_DOT: "ż", S.X: "x", S.Y: "y", S.Z: "z"}

    ax = axes[0, 0]
    for i in (S.ALPHA, S.BETA, S.GAMMA):
        ax.plot(t, x[:, i], label=names[i])
    if tilt_limit is not None:
        for sign in (1, -1):
            ax.axhline(sign * tilt_limit, **_LIMIT_STYLE, label="tilt bound" if sign > 0 else None)
    ax.set_ylabel("angle [rad]")
    ax.set_title("angles")

    ax = axes[0, 1]
    tu = np.append(_control_times(run), run.t[len(run.u)] if len(run.t) > len(run.u) else run.t[-1])
    for j in range(S.NU):
        ax.step(tu, np.append(run.u_applied[:, j], run.u_applied[-1, j]), where="post", label=f"u{j + 1}")
    if rotor_limits is not None:
        for k, bound in enumerate(rotor_limits):
            ax.axhline(bound, **_LIMIT_STYLE, label="rotor bounds" if k == 0 else None)
    ax.set_ylabel("rotor thrust [course units]")
    ax.set_title("rotor thrusts (applied)")

    ax = axes[1, 0]
    for i in (S.X_DOT, S.Y_DOT, S.Z_DOT):
        ax.plot(t, x[:, i], label=names[i])
    ax.set_ylabel("velocity [m/s]")
    ax.set_title("linear velocities (world frame)")

    ax = axes[1, 1]
    for k, i in enumerate((S.X, S.Y, S.Z)):
        line, = ax.plot(t, x[:, i], label=names[i])
        ax.step(run.t, run.ref[:, k], where="post", color=line.get_color(), linestyle="--", linewidth=1.0,
                label=f"{names[i]} reference")
    ax.set_ylabel("position [m]")
    ax.set_title("positions")

    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8, ncols=2)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig


def compare_figure(runs: Mapping[str, Run], *, states: Sequence[int] = (S.Z_DOT, S.Z), title: str | None = None,
                   disturbance: float | None = None) -> Figure:
    """Selected states of several runs over time, one panel per state, plus d_hat where estimated.

    Args:
        runs: label -> run.
        states: 12-state indices to plot (see :mod:`quadsim.state`).
        title: figure title.
        disturbance: the true disturbance, drawn on the d_hat panel; None draws none.
    """
    with_d = any(r.d_hat is not None for r in runs.values())
    n = len(states) + int(with_d)
    fig = Figure(figsize=(9, 2.6 * n), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    ref_index = {S.X: 0, S.Y: 1, S.Z: 2, S.GAMMA: 3}
    unit = {**dict.fromkeys(range(0, 3), "rad/s"), **dict.fromkeys(range(3, 6), "rad"),
            **dict.fromkeys(range(6, 9), "m/s"), **dict.fromkeys(range(9, 12), "m")}
    for ax, i in zip(axes, states):
        for label, run in runs.items():
            ax.plot(run.fine_t, run.fine_x[:, i], label=label)
        if i in ref_index:
            first = next(iter(runs.values()))
            ax.step(first.t, first.ref[:, ref_index[i]], where="post", label="reference", **_REF_STYLE)
        ax.set_ylabel(f"{S.STATE_NAMES[i]} [{unit[i]}]")
    if with_d:
        ax = axes[-1]
        for label, run in runs.items():
            if run.d_hat is not None:
                ax.step(_control_times(run), run.d_hat, where="post", label=f"d̂ {label}")
        if disturbance is not None:
            ax.axhline(disturbance, label="true d", **_REF_STYLE)
        ax.set_ylabel("disturbance d [course units]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig


def path_figure(run: Run, *, title: str | None = None, predicted_every: float | None = None) -> Figure:
    """3-D path (left) and top view over the letters (right) side by side."""
    fig = Figure(figsize=(14, 5.5), layout="constrained")
    path_3d(run, fig.add_subplot(1, 2, 1, projection="3d"), predicted_every=predicted_every)
    top_view(run, fig.add_subplot(1, 2, 2))
    if title:
        fig.suptitle(title)
    return fig
