"""Plots from a Run: they draw what the run holds, with units and legends, and save files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadsim import plots
from quadsim import state as S
from quadsim.references import LettersPath
from quadsim.runner import Diagnostics, Run


@pytest.fixture(scope="module")
def run() -> Run:
    """A synthetic 4 s flight along the first letter, with predictions and a disturbance estimate."""
    ts, k = 0.2, 20
    t = np.arange(k + 1) * ts
    fine_t = np.linspace(0.0, k * ts, 10 * k + 1)
    fine_x = np.zeros((len(fine_t), S.NX))
    fine_x[:, S.Y] = np.minimum(fine_t / 3.0, 1.0)
    fine_x[:, S.Z] = fine_t / 40.0
    fine_x[:, S.ALPHA] = -0.03 * np.sin(fine_t)
    x = fine_x[::10]
    ref = np.array([LettersPath()(ti) for ti in t])
    diag = [Diagnostics(solve_ms=0.2, predicted=np.repeat(x[i:i + 1], 41, axis=0), d_hat=-0.1 * (1 - 0.5 ** i))
            for i in range(k)]
    return Run(t=t, x=x, ref=ref, u=np.full((k, 4), 0.7), u_applied=np.full((k, 4), 0.7), diagnostics=diag,
               fine_t=fine_t, fine_x=fine_x, ts=ts, path_xy=LettersPath().path_xy, final_ref=ref[-1])


def _labels(ax) -> list[str]:
    return [line.get_label() for line in ax.get_lines()]


def test_states_figure_has_four_panels_with_units_and_the_reference(run):
    fig = plots.states_figure(run, title="test")
    axes = fig.axes
    assert len(axes) == 4
    assert [ax.get_ylabel() for ax in axes] == [
        "angle [rad]", "rotor thrust [course units]", "velocity [m/s]", "position [m]"]
    assert "y reference" in _labels(axes[3])
    np.testing.assert_allclose(axes[3].get_lines()[2].get_ydata(), run.fine_x[:, S.Y])
    assert all(ax.get_legend() is not None for ax in axes)


def test_top_view_draws_the_letters_and_reports_the_distance(run):
    ax = plots.top_view(run)
    assert "reference path" in _labels(ax)
    path_line = ax.get_lines()[0]
    np.testing.assert_allclose(path_line.get_xdata(), LettersPath().path_xy[:, 0])
    rmse = np.sqrt(np.mean(run.path_distance() ** 2))
    assert f"RMSE {rmse * 100:.1f} cm" in ax.get_title()


def test_path_3d_draws_predictions_when_asked(run):
    ax = plots.path_3d(run, predicted_every=1.0)
    assert _labels(ax).count("predicted") == 1
    assert len(ax.get_lines()) == 2 + len(run.diagnostics[::5])
    assert ax.get_zlabel() == "z [m]"


def test_compare_figure_adds_the_disturbance_panel(run):
    fig = plots.compare_figure({"a": run, "b": run}, states=(S.Z_DOT, S.Z), disturbance=-0.1)
    assert len(fig.axes) == 3
    assert fig.axes[1].get_ylabel() == "z [m]" and "reference" in _labels(fig.axes[1])
    assert "true d" in _labels(fig.axes[2])


def test_save_writes_a_png(run, tmp_path):
    path = plots.save(plots.path_figure(run), tmp_path / "sub" / "path.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tracks_top_view_draws_the_reference_once_and_every_track_styled(run):
    shifted = dataclasses.replace(run, fine_x=run.fine_x + 0.1)
    ax = plots.tracks_top_view({"a": run, "b": shifted}, styles={"b": {"color": "C3", "linewidth": 0.5}})
    assert _labels(ax) == ["reference path", "a", "b"]
    track = ax.get_lines()[2]
    np.testing.assert_allclose(track.get_xdata(), shifted.fine_x[:, S.X])
    assert track.get_linewidth() == 0.5 and ax.get_legend() is not None
