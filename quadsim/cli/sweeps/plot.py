"""Summary plots of a results table: a metric against one swept setting, one line per value of another.

Rows are grouped by the x setting (a multi-value setting such as ``poles`` is one category per
distinct value, "0.1 0.2 0.3"); a numeric x with more than :data:`MAX_POINTS` distinct values
(random samples) is binned into :data:`BINS` equal-width bins. Each group shows the mean of the
metric over the rows where it has a value (a true/false metric such as ``success`` becomes a
rate) and its min-max range; the number of rows behind the first group is in the legend.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from quadsim.errors import QuadsimError
from quadsim.cli.sweeps import settings as S

MAX_POINTS = 12
BINS = 10


def _setting_value(row: dict[str, str], name: str) -> str:
    return " ".join(row[c] for c in S.components(name))


def _number(text: str) -> float | None:
    if text in ("true", "false"):
        return float(text == "true")
    try:
        return float(text)
    except ValueError:
        return None


def _check(rows: list[dict[str, str]], y: str) -> None:
    if not rows:
        raise QuadsimError("the results table has no rows to plot")
    if y not in rows[0]:
        raise QuadsimError(f"the table has no metric {y!r}; its columns: {', '.join(rows[0])}")


def _positions(labels: list[str]) -> tuple[dict[str, float], list[str] | None]:
    """x position of each label: the number itself, a bin centre, or a category index (with tick labels)."""
    values = {label: _number(label) for label in labels}
    if all(v is not None for v in values.values()):
        distinct = sorted(set(values.values()))
        if len(distinct) <= MAX_POINTS:
            return values, None
        edges = np.linspace(distinct[0], distinct[-1], BINS + 1)
        index = {lab: min(int(np.searchsorted(edges, v, side="right")) - 1, BINS - 1)
                 for lab, v in values.items()}
        return {lab: float((edges[i] + edges[i + 1]) / 2) for lab, i in index.items()}, None
    categories = sorted(set(labels))
    return {lab: float(categories.index(lab)) for lab in labels}, categories


def figure(rows: list[dict[str, str]], *, x: str, y: str, hue: str | None = None,
           title: str | None = None) -> Figure:
    """Metric ``y`` (mean and min-max per group) against setting ``x``, one line per ``hue`` value."""
    x, hue = S.normalize(x), S.normalize(hue) if hue else None
    _check(rows, y)
    labels = [_setting_value(r, x) for r in rows]
    positions, categories = _positions(labels)
    series: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row, label in zip(rows, labels):
        value = _number(row[y])
        if value is not None and np.isfinite(value):
            series[_setting_value(row, hue) if hue else y][positions[label]].append(value)
    if not series:
        raise QuadsimError(f"no row has a value of {y!r} (did every flight fail? see the status column)")
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.add_subplot()
    for name in sorted(series):
        xs = sorted(series[name])
        groups = [series[name][p] for p in xs]
        mean = [np.mean(g) for g in groups]
        label = f"{hue} = {name}" if hue else f"mean ({sum(map(len, groups))} rows)"
        line, = ax.plot(xs, mean, marker="o", label=label)
        ax.fill_between(xs, [min(g) for g in groups], [max(g) for g in groups], color=line.get_color(),
                        alpha=0.15)
    if categories is not None:
        ax.set_xticks(range(len(categories)), categories)
    elif min(positions.values()) > 0 and max(positions.values()) >= 50 * min(positions.values()):
        ax.set_xscale("log")  # weights swept by decades (R = 1, 10, 100) read evenly on a log axis
    ax.set_xlabel(x)
    ax.set_ylabel(f"{y} (rate)" if all(r[y] in ("true", "false", "") for r in rows) else y)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    return fig


def default_path(results: Path, *, x: str, y: str, hue: str | None = None) -> Path:
    """renders/sweeps/STEM-Y-vs-X[-by-HUE].png beside the results table."""
    name = f"{results.stem}-{y}-vs-{x}" + (f"-by-{hue}" if hue else "")
    return results.with_name(name + ".png")
