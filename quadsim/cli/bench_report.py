"""What ``quadsim bench`` reports besides the measurements: the machine, the targets, the Markdown.

The targets (from the issues) are ratios measured in one run, or absolute goals; each is
checked against the results it needs and reported met, missed, or not measured (its comparison
was not run or a peer is missing). ``--write FILE`` replaces the block between
:data:`BEGIN` and :data:`END` in FILE (appending it when absent), so the hand-written analysis
around it stays and other sections merge independently.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import math
import operator
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quadsim import outputs

BEGIN = "<!-- quadsim bench: generated, begin -->"
END = "<!-- quadsim bench: generated, end -->"
PACKAGES = ("quadsim", "mujoco", "numpy", "scipy", "casadi", "proxsuite", "osqp", "do-mpc")
_OPS = {">=": operator.ge, "<=": operator.le}


def machine() -> dict[str, Any]:
    """CPU model, cores, load average, Python and package versions, date."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "date": datetime.date.today().isoformat(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
        "platform": platform.platform(),
        "blas_threads": 1,
        "packages": versions,
    }


def _get(results: dict, comparison: str, implementation: str, key: str) -> float | None:
    value = results.get(comparison, {}).get(implementation, {}).get(key)
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def _ratio(comparison: str, top: str, bottom: str, key: str = "median_ms") -> Callable[[dict], float | None]:
    def measure(results: dict) -> float | None:
        a, b = _get(results, comparison, top, key), _get(results, comparison, bottom, key)
        return a / b if a is not None and b else None

    return measure


def _value(comparison: str, implementation: str, key: str) -> Callable[[dict], float | None]:
    return lambda results: _get(results, comparison, implementation, key)


def _largest_du(results: dict) -> float | None:
    peers = [row.get("max_du") for name, row in results.get("linear_mpc", {}).items() if name != "quadsim"]
    if not peers or any(du is None for du in peers):
        return None  # a peer missing (not installed) leaves the equal-answers check undecided
    return max(peers)


# (comparison, what, measure, operator, goal)
TARGETS: tuple[tuple[str, str, Callable[[dict], float | None], str, float], ...] = (
    ("linear_mpc", "do-mpc / quadsim, median step", _ratio("linear_mpc", "do-mpc", "quadsim"), ">=", 100.0),
    ("linear_mpc", "osqp / quadsim, median step", _ratio("linear_mpc", "osqp", "quadsim"), ">=", 5.0),
    ("linear_mpc", "largest max_du of the peers", _largest_du, "<=", 1e-4),
    ("linear_mpc", "quadsim median step [ms]", _value("linear_mpc", "quadsim", "median_ms"), "<=", 0.3),
    ("linear_mpc", "quadsim p99 step [ms]", _value("linear_mpc", "quadsim", "p99_ms"), "<=", 1.0),
    # The same on this thread's CPU time: what the code costs when the shared machine makes it wait.
    ("linear_mpc", "quadsim p99 step, CPU time [ms]", _value("linear_mpc", "quadsim", "cpu_p99_ms"),
     "<=", 1.0),
    ("nmpc", "do-mpc / quadsim, median step", _ratio("nmpc", "do-mpc", "quadsim"), ">=", 10.0),
    ("nmpc", "quadsim RMSE / do-mpc RMSE (equal or better)", _ratio("nmpc", "quadsim", "do-mpc", "rmse_m"),
     "<=", 1.01),
    ("nmpc", "quadsim RMSE / ipopt baseline RMSE", _ratio("nmpc", "quadsim", "quadsim-ipopt", "rmse_m"),
     "<=", 1.05),
    ("nmpc", "quadsim p99 step [ms]", _value("nmpc", "quadsim", "p99_ms"), "<=", 10.0),
    ("nmpc", "quadsim max step [ms] (real time: < Ts)", _value("nmpc", "quadsim", "max_ms"), "<=", 200.0),
    ("nmpc", "quadsim final position error [m]", _value("nmpc", "quadsim", "final_error_m"),
     "<=", 0.05),
    ("end_to_end", "NMPC RMSE / linear MPC RMSE (flies the path better)",
     _ratio("end_to_end", "nmpc", "linear", "rmse_m"), "<=", 1.0),
    ("end_to_end", "linear MPC, 40 s path on MuJoCo [s]", _value("end_to_end", "linear", "wall_s"),
     "<=", 1.0),
)


def targets(results: dict) -> list[dict[str, Any]]:
    """Each target with its measured value and ``met`` (True, False, or None: not measured)."""
    out = []
    for comparison, what, measure, op, goal in TARGETS:
        if comparison not in results:
            continue
        value = measure(results)
        met = None if value is None else bool(_OPS[op](value, goal))
        out.append({"comparison": comparison, "target": f"{what} {op} {goal:g}", "measured": value,
                    "met": met})
    return out


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e5 else f"{value:.3e}"
    return str(value).replace("|", "\\|")


def _table(rows: dict[str, dict]) -> list[str]:
    columns = list(dict.fromkeys(key for row in rows.values() for key in row))
    lines = ["| implementation | " + " | ".join(columns) + " |", "|" + " --- |" * (len(columns) + 1)]
    lines += [f"| {name} | " + " | ".join(_cell(row.get(c)) for c in columns) + " |"
              for name, row in rows.items()]
    return lines


def _loads(loads: list[float] | None) -> str:
    return " / ".join(str(x) for x in loads) if loads else "-"


def markdown(report: dict) -> str:
    """The generated block: the machine, each comparison's table and the targets."""
    m = report["machine"]
    versions = ", ".join(f"{k} {v}" for k, v in m["packages"].items() if v)
    summary = (f"Measured {m['date']} on {m['cpu']} ({m['cores']} cores), load average (1 / 5 / 15 min) "
               f"{_loads(m['load_average'])} at the start and {_loads(m.get('load_average_end'))} "
               "at the end, "
               f"Python {m['python']}, one BLAS thread; {versions}. Times are wall clock: compare ratios "
               "within this run.")
    lines = [BEGIN, "", "## Results of the last recorded run", "",
             "Generated by `quadsim bench --write BENCHMARKS.md`; do not edit between the markers.", "",
             summary, ""]
    for comparison, rows in report["results"].items():
        lines += [f"### `{comparison}`", "", *_table(rows), ""]
    lines += ["### Targets", "", "| comparison | target | measured | met |", "| --- | --- | --- | --- |"]
    lines += [f"| {t['comparison']} | {t['target']} | {_cell(t['measured'])} | "
              f"{'not measured' if t['met'] is None else _cell(t['met'])} |" for t in report["targets"]]
    return "\n".join([*lines, "", END])


def _existing(path: Path) -> str:
    """The file's text ('' when new); raises ValueError when its markers are damaged."""
    text = path.read_text() if path.exists() else ""
    if text.count(BEGIN) != text.count(END) or text.count(BEGIN) > 1 or text.find(END) < text.find(BEGIN):
        raise ValueError(f"{path}: its generated-block markers are damaged; keep exactly one "
                         f"'{BEGIN}' ... '{END}' pair, in that order")
    return text


def check_writable(path: str | Path) -> None:
    """Raise (OutputError, ValueError) unless ``write_block`` will be able to update ``path``.

    Updating the block in place is what ``--write`` is for, so an existing file needs no --force.
    """
    path = Path(path)
    outputs.check_writable(path.parent, option="--write")
    if path.is_dir():
        raise outputs.OutputError(f"{path} is a folder; give --write a file name")
    _existing(path)


def write_block(path: str | Path, block: str) -> None:
    """Replace the generated block in ``path`` (or append it); the rest of the file is kept."""
    path = Path(path)
    text = _existing(path)
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + block + "\n"
    with outputs.replaced_atomically(path) as partial:  # never a half-written file
        partial.write_text(text)
