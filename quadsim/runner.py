"""The closed loop: a controller every Ts, the plant's physics in between, a Run as the result."""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import signal
import threading
import time
from typing import Any, Iterator, Protocol, Sequence

import numpy as np

from quadsim import state as S
from quadsim.errors import InfeasibleError
from quadsim.references import distance_to_polyline

TILT_LIMIT = 0.035  # |alpha|, |beta| bound of the linear controllers [rad]


class RunStatus(str, enum.Enum):
    """How a run ended."""

    COMPLETE = "complete"
    COLLISION = "collision"
    OUT_OF_BOUNDS = "out_of_bounds"
    NAN_VALUE = "nan"
    INTERRUPTED = "interrupted"
    INFEASIBLE = "infeasible"
    CONTROLLER_ERROR = "controller_error"

    @property
    def message(self) -> str:
        return {
            "complete": "flew the whole duration",
            "collision": "hit the ground",
            "out_of_bounds": "left the flight volume",
            "nan": "the state became non-finite",
            "interrupted": "stopped by the user",
            "infeasible": "the controller cannot meet its constraints",
            "controller_error": "the controller raised an error",
        }[self.value]


@dataclasses.dataclass(frozen=True)
class FlightVolume:
    """The box the quad must stay in (a geofence); leaving it ends the run as OUT_OF_BOUNDS.

    Attributes:
        lower: (x, y, z) lower corner [m]; -inf for no bound.
        upper: (x, y, z) upper corner [m]; +inf for no bound.
    """

    lower: tuple[float, float, float] = (-50.0, -50.0, -50.0)
    upper: tuple[float, float, float] = (50.0, 50.0, 50.0)

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, dtype=float), np.asarray(self.upper, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo >= hi):
            raise ValueError(f"the flight volume needs lower < upper in x, y and z, got {self.lower} and {self.upper}")
        object.__setattr__(self, "lower", tuple(float(v) for v in lo))
        object.__setattr__(self, "upper", tuple(float(v) for v in hi))

    def contains(self, position: np.ndarray) -> bool:
        """Whether the (3,) position lies inside (or on) the box."""
        return bool(np.all(position >= self.lower) and np.all(position <= self.upper))

    def violation(self, position: np.ndarray) -> str:
        """Which bound the (3,) position is past, in words (for the run's reason)."""
        for axis, p, lo, hi in zip("xyz", position, self.lower, self.upper):
            if p < lo:
                return f"{axis} = {p:.3f} m < {lo:g} m"
            if p > hi:
                return f"{axis} = {p:.3f} m > {hi:g} m"
        return "inside"


class _StopRequests:
    """SIGINT and SIGTERM during a run, turned into a request the loop honours between steps.

    Raising KeyboardInterrupt wherever the signal lands could cut a log record in half; a flag
    checked once per control step ends the run cleanly instead. A second Ctrl-C raises at once,
    for a step that hangs. Only the main thread may install signal handlers: elsewhere (a worker
    thread) this does nothing and the caller's own handling applies.
    """

    def __init__(self) -> None:
        self.signal: str | None = None

    def _handle(self, signum: int, _frame) -> None:
        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name

    @contextlib.contextmanager
    def installed(self) -> Iterator["_StopRequests"]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


@dataclasses.dataclass
class Diagnostics:
    """What a controller reports about one step.

    Attributes:
        solve_ms: wall time of the optimization(s) [ms].
        status: ``"solved"``, or a short reason when a fallback was used.
        iterations: solver iterations (summed over sub-problems).
        predicted: predicted 12-state trajectory over the horizon (N+1, 12), or None.
        v: subsystem inputs (x, y, z, yaw) where the controller has them, or None.
        d_hat: disturbance estimate where an observer runs, or None.
        fallback: True when the command did not come from a successful solve.
    """

    solve_ms: float = 0.0
    status: str = "solved"
    iterations: int = 0
    predicted: np.ndarray | None = None
    v: np.ndarray | None = None
    d_hat: float | None = None
    fallback: bool = False


@dataclasses.dataclass
class Command:
    """A controller's output: rotor thrusts u (4,) and the step's diagnostics."""

    u: np.ndarray
    diagnostics: Diagnostics = dataclasses.field(default_factory=Diagnostics)


class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command: ...

    def config(self) -> dict: ...


class Sink(Protocol):
    """Observes a run as it happens (a log writer, a progress bar)."""

    def begin(self, info: dict) -> None: ...

    def record(self, step: "StepRecord") -> None: ...

    def end(self, run: "Run") -> None: ...


@dataclasses.dataclass
class StepRecord:
    """One control step as sinks see it: the command over [t, t + ts) and what followed."""

    k: int
    t: float
    x: np.ndarray
    ref: np.ndarray
    command: Command
    u_applied: np.ndarray
    fine_t: np.ndarray  # absolute times of the fine samples in (t, t + ts]
    fine_x: np.ndarray  # (n, 12)


@dataclasses.dataclass
class Run:
    """A flown (or replayed, or logged) closed loop.

    Shapes: K control steps; ``t``, ``x``, ``ref`` have K + 1 rows (the state at each control
    instant, the last one after the final step); ``u``, ``u_applied`` and ``diagnostics`` have
    K rows (what was held over [t_k, t_k+1)). ``fine_t``/``fine_x`` are physics-rate samples.
    ``path_xy`` is the reference polyline and ``path_tf`` the time the path ends, for
    path-following measures (both None without a path).
    """

    t: np.ndarray
    x: np.ndarray
    ref: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    diagnostics: list[Diagnostics]
    fine_t: np.ndarray
    fine_x: np.ndarray
    status: RunStatus = RunStatus.COMPLETE
    reason: str = ""
    ts: float = 0.2
    path_xy: np.ndarray | None = None
    path_tf: float | None = None
    final_ref: np.ndarray | None = None
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def solve_ms(self) -> np.ndarray:
        return np.array([d.solve_ms for d in self.diagnostics])

    @property
    def v(self) -> np.ndarray | None:
        if not self.diagnostics or self.diagnostics[0].v is None:
            return None
        return np.array([d.v for d in self.diagnostics])

    @property
    def d_hat(self) -> np.ndarray | None:
        if not self.diagnostics or self.diagnostics[0].d_hat is None:
            return None
        return np.array([d.d_hat for d in self.diagnostics])

    def path_distance(self) -> np.ndarray | None:
        """Distance of the flown x-y track (fine samples up to ``path_tf``) to the polyline [m].

        Samples after the path's end are left out: hovering at the last corner would otherwise
        make a longer run read as better tracking.
        """
        if self.path_xy is None:
            return None
        flown = self.fine_x if self.path_tf is None else self.fine_x[self.fine_t <= self.path_tf + 1e-9]
        return distance_to_polyline(flown[:, [S.X, S.Y]], np.asarray(self.path_xy))

    def summary(self) -> dict[str, Any]:
        """Headline numbers of the run (all plain Python types, JSON-ready).

        ``max_tilt_rad`` is the largest |alpha| or |beta| over the physics-rate samples;
        ``tilt_violations`` counts the control instants (where the linear MPC imposes its bound)
        at which |alpha| or |beta| exceeds 0.035 rad. ``path_rmse_m``/``path_max_m`` measure the
        distance of the flown x-y track to the letters over [0, Tf].
        """
        tilt = np.abs(self.x[:, [S.ALPHA, S.BETA]]) if len(self.x) else np.zeros((0, 2))
        fine_tilt = np.abs(self.fine_x[:, [S.ALPHA, S.BETA]])
        solve = self.solve_ms
        out: dict[str, Any] = {
            "status": self.status.value,
            "reason": self.reason or self.status.message,
            "steps": len(self.u),
            "duration_s": float(self.t[-1] - self.t[0]) if len(self.t) else 0.0,
            "max_tilt_rad": float(fine_tilt.max()) if fine_tilt.size else 0.0,
            "tilt_violations": int(np.sum(tilt.max(axis=1) > TILT_LIMIT + 1e-9)) if tilt.size else 0,
            "u_min": float(self.u_applied.min()) if self.u_applied.size else None,
            "u_max": float(self.u_applied.max()) if self.u_applied.size else None,
            "fallbacks": int(sum(d.fallback for d in self.diagnostics)),
        }
        if self.final_ref is not None and len(self.x):
            out["final_position_error_m"] = float(np.linalg.norm(self.x[-1, S.POS] - self.final_ref[:3]))
        dist = self.path_distance()
        if dist is not None and dist.size:
            out["path_rmse_m"] = float(np.sqrt(np.mean(dist ** 2)))
            out["path_max_m"] = float(dist.max())
        if solve.size:
            out["solve_ms_median"] = float(np.median(solve))
            out["solve_ms_p99"] = float(np.percentile(solve, 99))
            out["solve_ms_max"] = float(solve.max())
        if self.d_hat is not None:
            out["d_hat_final"] = float(self.d_hat[-1])
        return out


def check_control_period(plant, ts: float) -> None:
    """Raise ValueError unless ts > 0 is a whole multiple of the plant's physics step (if it has one)."""
    if not ts > 0:
        raise ValueError(f"Ts must be > 0 s, got {ts}")
    physics_dt = getattr(plant, "timestep", None)
    if physics_dt is not None:
        n = round(ts / physics_dt)
        if n < 1 or abs(n * physics_dt - ts) > 1e-9:
            raise ValueError(
                f"Ts = {ts} s is not a whole multiple of the physics step {physics_dt} s; "
                f"choose e.g. Ts = {max(n, 1) * physics_dt:g} s"
            )


def simulate(
    plant,
    controller: Controller,
    reference,
    *,
    ts: float = 0.2,
    duration: float = 40.0,
    x0: np.ndarray | None = None,
    sinks: Sequence[Sink] = (),
    info: dict | None = None,
    volume: FlightVolume | None = None,
    stop_on_interrupt: bool = False,
) -> Run:
    """Fly ``controller`` on ``plant`` following ``reference`` for ``duration`` seconds.

    The controller runs every ``ts`` seconds; the plant holds its thrusts in between. Faults
    end the run early with the matching :class:`RunStatus`: ground contact (COLLISION), leaving
    ``volume`` (OUT_OF_BOUNDS, checked at every physics sample; None: no bound), a non-finite
    state or command (NAN_VALUE), an unmeetable target (INFEASIBLE), a controller exception
    (CONTROLLER_ERROR). Whatever was flown is returned and handed to the sinks, whose ``end``
    always runs.

    Ctrl-C and SIGTERM are honoured between control steps (when called from the main thread),
    so the sinks see whole steps and a log is finished with status INTERRUPTED. Then, with
    ``stop_on_interrupt`` the run is returned (``quadsim fly``: one run, its summary printed);
    without it KeyboardInterrupt is raised again, so that a caller flying many runs stops
    instead of going on with the next one.

    Raises:
        ValueError: when ts is not a whole multiple of the plant's physics step, duration is
            shorter than ts, or the start lies outside ``volume``.
        KeyboardInterrupt: after an interrupted run, unless ``stop_on_interrupt``.
    """
    check_control_period(plant, ts)
    if not duration >= ts:
        raise ValueError(f"duration must be at least one control period (Ts = {ts:g} s), got {duration:g} s")
    steps = int(round(duration / ts))
    x = np.zeros(S.NX) if x0 is None else np.asarray(x0, dtype=float)
    if volume is not None and not volume.contains(x[S.POS]):
        raise ValueError(f"the start {x[S.POS].tolist()} is outside the flight volume "
                         f"({volume.violation(x[S.POS])}); start inside it or widen the volume")
    plant.reset(x)
    controller.reset()
    info = dict(info or {})
    info.setdefault("ts", ts)
    info.setdefault("duration", duration)
    info.setdefault("x0", x.tolist())
    for sink in sinks:
        sink.begin(info)

    t_log, x_log, ref_log = [0.0], [plant.state()], [np.asarray(reference(0.0), dtype=float)]
    u_log, ua_log, diag_log = [], [], []
    fine_t, fine_x = [0.0], [x_log[0]]
    status, reason = RunStatus.COMPLETE, ""
    stop = _StopRequests()
    with stop.installed():
        try:
            for k in range(steps):
                t = k * ts
                if stop.signal:
                    status, reason = RunStatus.INTERRUPTED, f"stopped by {stop.signal} at t = {t:.1f} s"
                    break
                x, ref = x_log[-1], ref_log[-1]
                try:
                    command = controller.step(x, ref, t)
                except InfeasibleError as exc:
                    status, reason = RunStatus.INFEASIBLE, f"{exc} (at t = {t:.1f} s)"
                    break
                except Exception as exc:  # a controller bug must not lose the flight so far
                    status, reason = RunStatus.CONTROLLER_ERROR, f"{type(exc).__name__}: {exc}"
                    break
                u = np.asarray(command.u, dtype=float)
                if u.shape != (S.NU,) or not np.all(np.isfinite(u)):
                    # Never hand such a command to the physics: MuJoCo would reset itself silently.
                    status, reason = RunStatus.NAN_VALUE, f"the controller returned thrusts {u} at t = {t:.1f} s"
                    break
                u_applied = plant.applied(u)
                x_next = plant.step(u, ts)
                tr_t, tr_x = plant.trace
                u_log.append(u)
                ua_log.append(u_applied)
                diag_log.append(command.diagnostics)
                t_log.append((k + 1) * ts)
                x_log.append(x_next)
                ref_log.append(np.asarray(reference((k + 1) * ts), dtype=float))
                fine_t.extend(t + tr_t[1:])
                fine_x.extend(tr_x[1:])
                record = StepRecord(k, t, x, ref, command, u_applied, t + tr_t[1:], tr_x[1:])
                for sink in sinks:
                    sink.record(record)
                fault = plant.fault()
                if fault is None and volume is not None:
                    outside = [p for p in tr_x[1:, S.POS] if not volume.contains(p)]
                    if outside:
                        fault = f"out_of_bounds: left the flight volume ({volume.violation(outside[0])})"
                if fault:
                    kind, what = fault.split(":", 1)
                    status, reason = RunStatus(kind), f"{what.strip()} at t = {(k + 1) * ts:.1f} s"
                    if command.diagnostics.status != "solved":
                        # The controller's own word often explains the fault (an infeasible target).
                        reason += f"; the controller reported: {command.diagnostics.status}"
                    break
        except KeyboardInterrupt:  # a second Ctrl-C, or a caller's own SIGINT handling off the main thread
            status, reason = RunStatus.INTERRUPTED, f"interrupted at t = {len(u_log) * ts:.1f} s"
        if stop.signal and status is RunStatus.COMPLETE:  # it came during the last step
            status, reason = RunStatus.INTERRUPTED, f"stopped by {stop.signal} during the last step"

    # A step interrupted half-way may have appended to some lists only: cut to a consistent length.
    k = min(len(u_log), len(ua_log), len(diag_log), len(x_log) - 1, len(ref_log) - 1)
    run = Run(
        t=np.asarray(t_log[: k + 1]),
        x=np.asarray(x_log[: k + 1]),
        ref=np.asarray(ref_log[: k + 1]),
        u=np.asarray(u_log[:k]).reshape(k, S.NU),
        u_applied=np.asarray(ua_log[:k]).reshape(k, S.NU),
        diagnostics=list(diag_log[:k]),
        fine_t=np.asarray(fine_t),
        fine_x=np.asarray(fine_x).reshape(-1, S.NX),
        status=status,
        reason=reason,
        ts=ts,
        path_xy=getattr(reference, "path_xy", None),
        path_tf=getattr(reference, "tf", None),
        final_ref=np.asarray(getattr(reference, "final", reference(duration)), dtype=float),
        info=info,
    )
    for sink in sinks:
        sink.end(run)
    if status is RunStatus.INTERRUPTED and not stop_on_interrupt:
        raise KeyboardInterrupt(reason)
    return run


class WallClock:
    """Context manager measuring wall time in milliseconds (for controllers' solve_ms)."""

    def __enter__(self) -> "WallClock":
        self._start = time.perf_counter()
        self.ms = 0.0
        return self

    def __exit__(self, *exc) -> None:
        self.ms = (time.perf_counter() - self._start) * 1e3
