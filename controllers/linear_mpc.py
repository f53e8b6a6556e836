"""Linear MPC of the course: the four subsystem MPCs merged to fly the quad.

:class:`MergedLinearMPC` runs one :class:`~controllers.subsystem_mpc.SubsystemMPC` for each
subsystem of ``Quad.decompose(ts)`` (x, y, z, yaw), each tracking its component of the reference
r = (x, y, z, yaw), and sums their inputs into rotor thrusts u = u_trim + sum_i T_i' v_i. The
QP, the steady-state targets and the terminal sets are described in
:mod:`controllers.subsystem_mpc`. A start outside a subsystem's feasible set is refused before
flying (:class:`InfeasibleStartError`); a target outside the bounds is flown on the subsystem's
fallback for up to ``patience`` steps (an estimate overshooting), after which the run stops with
:class:`InfeasibleTargetError`. :func:`from_cli` builds it for ``quadsim fly --controller linear``.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping

import numpy as np

from controllers.subsystem_mpc import Limits, MPCSettings, SubsystemMPC
from quadsim import state as S
from quadsim.errors import InfeasibleError, QuadsimError
from quadsim.quad import Quad
from quadsim.runner import Command, Diagnostics, WallClock

# Index of each subsystem's output in the reference r = (x, y, z, yaw).
REF_INDEX = {"x": 0, "y": 1, "z": 2, "yaw": 3}


class InfeasibleStartError(QuadsimError):
    """The MPC has no feasible plan from the start state."""


class InfeasibleTargetError(InfeasibleError):
    """The reference's steady state violates a bound (e.g. a payload too heavy for v_z <= 0.3)."""


class MergedLinearMPC:
    """The four subsystem MPCs flying the full quad: u = u_trim + sum_i T_i' v_i.

    Args:
        quad: the controller's (nominal) model; trim and decomposition come from it.
        settings: horizon and weights, shared by the four subsystems.
        ts: control period [s] the subsystems are discretized at.
        limits: per-subsystem bounds overriding the course's.
        patience: control steps a subsystem's target may stay infeasible before the run is
            stopped with :class:`InfeasibleTargetError`; short transients (an estimate
            overshooting) are ridden out with the fallback.
    """

    name = "linear"

    def __init__(
        self,
        quad: Quad,
        *,
        settings: MPCSettings = MPCSettings(),
        ts: float = 0.2,
        limits: Mapping[str, Limits] | None = None,
        patience: int = 5,
    ) -> None:
        if patience < 1:
            raise ValueError(f"patience must be >= 1 control step, got {patience}")
        self.settings, self.ts, self.patience = settings, ts, patience
        _, self.u_trim = quad.trim()
        limits = dict(limits or {})
        self.mpcs = {
            name: SubsystemMPC(sub, limits=limits.get(name), settings=settings)
            for name, sub in quad.decompose(ts).items()
        }
        self.reset()

    def reset(self) -> None:
        for mpc in self.mpcs.values():
            mpc.reset()
        self._infeasible_steps = dict.fromkeys(self.mpcs, 0)

    def check_start(self, x: np.ndarray, ref: np.ndarray, d: Mapping[str, float] | None = None) -> None:
        """Raise :class:`InfeasibleStartError` unless every subsystem has a feasible first plan."""
        d = d or {}
        bad = [
            name for name, mpc in self.mpcs.items()
            if not mpc.is_feasible(np.asarray(x)[list(mpc.sub.states)], ref[REF_INDEX[name]], d.get(name, 0.0))
        ]
        if bad:
            raise InfeasibleStartError(
                f"the start is outside the MPC's feasible set for subsystem(s) {', '.join(bad)} "
                f"(bounds {', '.join(self._describe(n) for n in bad)}, terminal set within "
                f"N = {self.settings.horizon} steps); start at rest, closer to the reference, or "
                "lengthen the horizon"
            )

    def _describe(self, name: str) -> str:
        lim = self.mpcs[name].limits
        return f"v_{name} in [{lim.u_min:g}, {lim.u_max:g}]" + "".join(
            f", |{s}| <= {hi:g}" for s, hi in zip(self.mpcs[name].sub.state_names, lim.x_max) if np.isfinite(hi)
        )

    def step(self, x: np.ndarray, ref: np.ndarray, t: float, *, d: Mapping[str, float] | None = None) -> Command:
        """Rotor thrusts (4,) for the 12-state x towards ref = (x, y, z, yaw).

        Args:
            d: estimated input disturbance per subsystem name (offset-free tracking).

        Raises:
            InfeasibleTargetError: a target stayed outside the bounds for ``patience`` steps.
        """
        x, d = np.asarray(x, dtype=float), d or {}
        predicted = np.zeros((self.settings.horizon + 1, S.NX))
        v = np.zeros(len(self.mpcs))
        statuses, iterations, fallback = [], 0, False
        with WallClock() as clock:
            sols = {
                name: mpc.solve(x[list(mpc.sub.states)], ref[REF_INDEX[name]], d.get(name, 0.0))
                for name, mpc in self.mpcs.items()
            }
        u = self.u_trim.copy()
        for i, (name, sol) in enumerate(sols.items()):
            mpc = self.mpcs[name]
            v[i] = sol.u
            u += mpc.sub.direction * sol.u
            predicted[:, list(mpc.sub.states)] = sol.x_pred
            iterations += sol.iterations
            fallback |= sol.fallback
            if sol.fallback:
                statuses.append(f"{name}: {sol.status}")
            infeasible = sol.status.startswith("infeasible target")
            self._infeasible_steps[name] = self._infeasible_steps[name] + 1 if infeasible else 0
            if self._infeasible_steps[name] >= self.patience:
                raise InfeasibleTargetError(
                    f"subsystem {name} cannot hold the reference {ref[REF_INDEX[name]]:g}: {sol.status.split(';')[0]}"
                    + (f" (estimated input disturbance d = {d[name]:.3g}: payload too heavy or bias too large)"
                       if d.get(name) else "")
                )
        diagnostics = Diagnostics(
            solve_ms=clock.ms, status="; ".join(statuses) or "solved", iterations=iterations,
            predicted=predicted, v=v, fallback=fallback,
        )
        return Command(u, diagnostics)

    def config(self) -> dict:
        """JSON-ready settings, for logs."""
        q = np.asarray(self.settings.q)
        return {
            "name": self.name,
            "horizon": self.settings.horizon,
            "q": q.tolist(),
            "r": self.settings.r,
            "ts": self.ts,
            "terminal_set": self.settings.terminal_set,
            "fallback_plan_steps": self.settings.fallback_plan_steps,
            "limits": {name: _json_limits(mpc.limits) for name, mpc in self.mpcs.items()},
        }


def _json_limits(limits: Limits) -> dict:
    """Limits with absent bounds as None (JSON has no infinity)."""
    def clean(v):
        return [clean(e) for e in v] if isinstance(v, (tuple, list)) else (float(v) if np.isfinite(v) else None)
    return {k: clean(v) for k, v in dataclasses.asdict(limits).items()}


def settings_from_cli(args: argparse.Namespace) -> MPCSettings:
    """MPCSettings from --horizon, --q-weight and --r-weight (the report's defaults where absent)."""
    def given(name: str, default):
        value = getattr(args, name, None)
        return default if value is None else value

    return MPCSettings(horizon=given("horizon", MPCSettings.horizon), q=given("q_weight", MPCSettings.q),
                       r=given("r_weight", MPCSettings.r))


def from_cli(quad: Quad, args: argparse.Namespace) -> MergedLinearMPC:
    """The controller ``quadsim fly --controller linear`` builds (--horizon, --q-weight, --r-weight, --ts)."""
    return MergedLinearMPC(quad, settings=settings_from_cli(args), ts=getattr(args, "ts", 0.2))
