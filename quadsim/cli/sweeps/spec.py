"""A sweep specification (TOML or ``--param`` options) and its expansion into flights.

A spec names fixed settings, a ``[grid]`` (cartesian product of value lists) and/or
``[random]`` samples (``n``, ``seed`` and one distribution per setting: ``uniform = [lo, hi]``,
``loguniform = [lo, hi]`` or ``choice = [...]``; for a multi-value setting such as ``start``,
lo and hi may be lists, drawn component by component). The flights are every grid point
combined with every random sample (the same samples at every grid point, so grid points are
compared on the same starts). Settings are ``quadsim fly`` options (see ``settings``);
the whole spec is validated before anything flies: its keys and types, and every flight with
fly's parser and the checks fly runs before it builds a controller (:func:`flight.check`). Only
a start outside the controller's feasible set is left to the flight (a ``refused`` row).
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from quadsim.errors import QuadsimError
from quadsim.cli.sweeps import flight as F
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import settings as S

TOP_LEVEL = ("out", "logs", "metrics", "fixed", "grid", "random", "plot")
DISTRIBUTIONS = ("uniform", "loguniform", "choice")
PLOT_KEYS = ("x", "y", "hue")
DEFAULT_OUT = Path("renders") / "sweeps"


@dataclasses.dataclass(frozen=True)
class Plot:
    """A summary plot of a sweep: metric ``y`` against setting ``x``, one line per ``hue`` value."""

    x: str
    y: str
    hue: str | None = None


@dataclasses.dataclass
class SweepSpec:
    """A validated sweep.

    Attributes:
        out: results table (CSV); logs go to the folder beside it named like it with ``-logs``.
        logs: write each flight's MCAP log.
        metrics: metric names collected per flight (see :mod:`quadsim.cli.sweeps.metrics`).
        fixed: settings every flight shares.
        grid: setting -> list of values (cartesian product).
        random: setting -> distribution ({"uniform": [lo, hi]} ...), with ``n`` and ``seed``.
        n, seed: random samples and their seed.
        plots: summary plots drawn after the sweep.
    """

    out: Path
    logs: bool = False
    metrics: tuple[str, ...] = tuple(M.METRICS)
    fixed: dict[str, Any] = dataclasses.field(default_factory=dict)
    grid: dict[str, list] = dataclasses.field(default_factory=dict)
    random: dict[str, dict] = dataclasses.field(default_factory=dict)
    n: int = 0
    seed: int = 0
    plots: tuple[Plot, ...] = ()

    @property
    def log_dir(self) -> Path | None:
        """Where the flights' logs go (None without ``logs``)."""
        return self.out.with_name(self.out.stem + "-logs") if self.logs else None


def load(path: str | Path) -> dict:
    """The raw TOML of a spec file; QuadsimError with the parser's line on a syntax error."""
    path = Path(path)
    if not path.is_file():
        raise QuadsimError(f"sweep spec {path} not found; pass a TOML file (see examples/sweeps/)")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise QuadsimError(f"sweep spec {path} is not valid TOML: {exc}") from None


def parse_param(text: str) -> tuple[str, list]:
    """``--param key=v1,v2,...`` -> (setting, values); a multi-value value is space separated ("0 0 1 0")."""
    key, sep, values = text.partition("=")
    if not sep or not values.strip():
        raise QuadsimError(f"--param {text!r} must look like KEY=V1,V2,... (e.g. r_weight=1,10,100)")
    name = S.normalize(key.strip())
    return name, [_value(v) for v in values.split(",")]


def _value(text: str) -> Any:
    words = text.split()
    if len(words) > 1:
        return [_scalar(w) for w in words]
    return _scalar(text.strip())


def _scalar(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def build(raw: dict, *, name: str | None = None, params: list[str] = (), out: Path | None = None,
          logs: bool | None = None) -> SweepSpec:
    """The validated spec from its TOML table, ``--param`` grid axes (added to, or replacing, the
    file's) and command-line overrides. Every flight is parsed and checked here (:func:`check_flights`),
    so a bad value fails before the first flight.

    ``name`` (the spec file's stem) names the default table; without it, the grid's axes do
    (``renders/sweeps/r_weight-reference.csv``), so two ``--param`` sweeps keep separate tables.
    """
    _known(raw, TOP_LEVEL, "top-level key")
    fixed = {S.normalize(k): v for k, v in _table(raw, "fixed").items()}
    grid = {S.normalize(k): _list(v, f"grid.{k}") for k, v in _table(raw, "grid").items()}
    for text in params:
        key, values = parse_param(text)
        grid[key] = values
    random_table = dict(_table(raw, "random"))
    n, seed = random_table.pop("n", 0), random_table.pop("seed", 0)
    random = {S.normalize(k): _distribution(k, v) for k, v in random_table.items()}
    if random and not (isinstance(n, int) and n >= 1):
        raise QuadsimError(f"random.n must be a whole number >= 1 of samples, got {n!r}")
    if not isinstance(seed, int):
        raise QuadsimError(f"random.seed must be a whole number, got {seed!r}")
    clash = (set(fixed) & set(grid)) | (set(fixed) & set(random)) | (set(grid) & set(random))
    if clash:
        raise QuadsimError(f"setting(s) {', '.join(sorted(clash))} given more than once (fixed, grid, random)")
    metrics = raw.get("metrics", list(M.METRICS))
    if not (isinstance(metrics, list) and metrics and all(isinstance(m, str) for m in metrics)):
        raise QuadsimError(f"metrics must be a non-empty list of metric names, got {metrics!r}")
    if len(set(metrics)) < len(metrics):
        raise QuadsimError(f"metrics names a metric twice: {metrics!r}")
    M.check(metrics)
    logs_value = raw.get("logs", False) if logs is None else logs
    if not isinstance(logs_value, bool):
        raise QuadsimError(f"logs must be true or false, got {logs_value!r}")
    if not isinstance(raw.get("out", ""), str):
        raise QuadsimError(f"out must be a file name (a string), got {raw['out']!r}")
    default = DEFAULT_OUT / f"{name or '-'.join(grid) or 'sweep'}.csv"
    out_path = out or Path(raw.get("out", default))
    if out_path.suffix != ".csv":
        raise QuadsimError(f"the results table must be a .csv file, got {out_path}")
    plots = raw.get("plot", [])
    if not isinstance(plots, list):
        raise QuadsimError("plot must be [[plot]] tables with x, y and optionally hue")
    spec = SweepSpec(out=out_path, logs=logs_value, metrics=tuple(metrics), fixed=fixed, grid=grid,
                     random=random, n=n if random else 0, seed=seed,
                     plots=tuple(_plot(p, metrics) for p in plots))
    check_flights(flights(spec))
    return spec


def check_flights(specified: list[dict[str, Any]]) -> None:
    """Parse every flight with fly's parser and run fly's checks; QuadsimError naming the first bad one."""
    for i, flight in enumerate(specified, 1):
        args = S.parse(flight)
        try:
            F.check(args)
        except (QuadsimError, ValueError, FileNotFoundError) as exc:
            raise QuadsimError(f"flight {i} of {len(specified)} ({S.command(flight)}): {exc}") from None


def _known(table: dict, valid: tuple[str, ...], what: str) -> None:
    unknown = [k for k in table if k not in valid]
    if unknown:
        raise QuadsimError(f"unknown {what} {', '.join(map(repr, unknown))}; valid: {', '.join(valid)}")


def _table(raw: dict, key: str) -> dict:
    value = raw.get(key, {})
    if not isinstance(value, dict):
        raise QuadsimError(f"[{key}] must be a table of settings")
    return value


def _list(value: Any, where: str) -> list:
    if not isinstance(value, list) or not value:
        raise QuadsimError(f"{where} must be a non-empty list of values, got {value!r}")
    return value


def _distribution(key: str, value: Any) -> dict:
    if not isinstance(value, dict) or len(value) != 1:
        raise QuadsimError(f"random.{key} must name one distribution: {', '.join(DISTRIBUTIONS)}")
    (kind, args), = value.items()
    _known(value, DISTRIBUTIONS, f"distribution of random.{key}:")
    if kind == "choice":
        return {kind: _list(args, f"random.{key}.choice")}
    if not (isinstance(args, list) and len(args) == 2):
        raise QuadsimError(f"random.{key}.{kind} must be [low, high], got {args!r}")
    lo, hi = (np.atleast_1d(np.asarray(a, dtype=float)) for a in args)
    if lo.shape != hi.shape or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
        raise QuadsimError(f"random.{key}.{kind} must be finite [low, high] with low <= high, got {args!r}")
    if kind == "loguniform" and np.any(lo <= 0):
        raise QuadsimError(f"random.{key}.loguniform needs low > 0, got {args!r}")
    return {kind: args}


def _plot(raw: Any, metrics: list[str]) -> Plot:
    if not isinstance(raw, dict):
        raise QuadsimError("each [[plot]] must be a table with x, y and optionally hue")
    _known(raw, PLOT_KEYS, "[[plot]] key")
    if "x" not in raw or "y" not in raw:
        raise QuadsimError("each [[plot]] needs x (a setting) and y (a metric)")
    wrong = [f"{k} = {v!r}" for k, v in raw.items() if not isinstance(v, str)]
    if wrong:
        raise QuadsimError(f"[[plot]] {wrong[0]} must be a name in quotes (x and hue a setting, y a metric)")
    if raw["y"] not in metrics:
        raise QuadsimError(f"[[plot]] y = {raw['y']!r} is not a collected metric; "
                           f"choose one of {', '.join(metrics)}")
    return Plot(x=S.normalize(raw["x"]), y=raw["y"], hue=S.normalize(raw["hue"]) if raw.get("hue") else None)


def samples(spec: SweepSpec) -> list[dict[str, Any]]:
    """The random samples, drawn in a fixed order from ``seed`` (the same spec gives the same flights)."""
    rng = np.random.default_rng(spec.seed)
    out = []
    for _ in range(spec.n):
        sample = {}
        for name in sorted(spec.random):
            (kind, args), = spec.random[name].items()
            sample[name] = _draw(rng, kind, args)
        out.append(sample)
    return out


def _draw(rng: np.random.Generator, kind: str, args: list) -> Any:
    if kind == "choice":
        return args[int(rng.integers(len(args)))]
    lo, hi = (np.asarray(a, dtype=float) for a in args)
    if kind == "uniform":
        value = rng.uniform(lo, hi)
    else:
        value = np.exp(rng.uniform(np.log(lo), np.log(hi)))
    value = np.asarray(value)
    return value.tolist() if value.ndim else float(value)


def flights(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every flight of the sweep: fixed settings, one grid point, one random sample."""
    names = list(spec.grid)
    points = [dict(zip(names, combo)) for combo in itertools.product(*(spec.grid[n] for n in names))]
    draws = samples(spec) or [{}]
    return [{**spec.fixed, **point, **draw} for point in points for draw in draws]

