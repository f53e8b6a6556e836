"""The closed loop: a controller every Ts, the plant's physics in between, a Run as the result."""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Any, Protocol, Sequence

import numpy as np

from quadsim import state as S
from quadsim.errors import InfeasibleError
from quadsim.references import distance_to_polyline

TILT_LIMIT = 0.035  # |alpha|, |beta| bound of the linear controllers [rad]


class RunStatus(str, enum.Enum):
    """How a run ended."""

    COMPLETE = "complete"
    CRASH = "crash"
    NAN_VALUE = "nan"
    INTERRUPTED = "interrupted"
    INFEASIBLE = "infeasible"
    CONTROLLER_ERROR = "controller_error"

    @property
    def message(self) -> str:
        return {
            "complete": "flew the whole duration",
            "crash": "hit the ground",
            "nan": "the state became non-finite",
            "interrupted": "stopped by the user",
            "infeasible": "the controller cannot meet its constraints",
            "controller_error": "the controller raised an error",
        }[self.value]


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
) -> Run:
    """Fly ``controller`` on ``plant`` following ``reference`` for ``duration`` seconds.

    The controller runs every ``ts`` seconds; the plant holds its thrusts in between. Faults
    (ground contact, non-finite state, a controller exception, Ctrl-C) end the run early with
    the matching :class:`RunStatus`; whatever was flown is returned and handed to the sinks.

    Raises:
        ValueError: when ts is not a whole multiple of the plant's physics step, or
            duration/ts are not positive.
    """
    if not (ts > 0 and duration > 0):
        raise ValueError(f"ts and duration must be > 0 s, got ts={ts}, duration={duration}")
    physics_dt = getattr(plant, "timestep", None)
    if physics_dt is not None:
        n = round(ts / physics_dt)
        if n < 1 or abs(n * physics_dt - ts) > 1e-9:
            raise ValueError(
                f"Ts = {ts} s is not a whole multiple of the physics step {physics_dt} s; "
                f"choose e.g. Ts = {max(n, 1) * physics_dt:g} s"
            )
    steps = int(round(duration / ts))
    x = np.zeros(S.NX) if x0 is None else np.asarray(x0, dtype=float)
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
    try:
        for k in range(steps):
            t = k * ts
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
            if fault:
                status = RunStatus.NAN_VALUE if fault.startswith("nan") else RunStatus.CRASH
                reason = f"{fault} at t = {(k + 1) * ts:.1f} s"
                if command.diagnostics.status != "solved":
                    # The controller's own word often explains the fault (an infeasible target).
                    reason += f"; the controller reported: {command.diagnostics.status}"
                break
    except KeyboardInterrupt:
        status, reason = RunStatus.INTERRUPTED, f"interrupted at t = {len(u_log) * ts:.1f} s"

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
    return run


class WallClock:
    """Context manager measuring wall time in milliseconds (for controllers' solve_ms)."""

    def __enter__(self) -> "WallClock":
        self._start = time.perf_counter()
        self.ms = 0.0
        return self

    def __exit__(self, *exc) -> None:
        self.ms = (time.perf_counter() - self._start) * 1e3
