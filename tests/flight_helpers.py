"""A small cascaded PD controller and short flights for the logging/replay/render tests.

The tests of the log, replay and video must not depend on the MPC controllers, so they fly
this one: position PD -> desired tilt (small-angle inversion of R e3) -> attitude PD -> rotor
thrusts through the model's input map. It reports a made-up "predicted" horizon (a constant-
velocity extrapolation) so that the prediction topics and overlays are exercised.
"""

from __future__ import annotations

import numpy as np

from quadsim import state as S
from quadsim.params import QuadParams
from quadsim.runner import Command, Diagnostics

HORIZON = 10


class PDController:
    """Cascaded PD: position (0.7 rad/s) over attitude (2.5 rad/s), both critically damped."""

    name = "pd"

    def __init__(self, params: QuadParams, *, ts: float = 0.2, max_tilt: float = 0.2) -> None:
        self.params = params
        self.ts = ts
        self.max_tilt = max_tilt
        self._t_inv = np.linalg.inv(params.input_map)

    def reset(self) -> None:
        pass

    def config(self) -> dict:
        return {"kind": "pd", "max_tilt": self.max_tilt}

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        p = self.params
        wp, wa = 0.7, 2.5
        acc = wp**2 * (ref[:3] - x[S.POS]) - 2 * wp * x[S.VEL]
        beta_d = np.clip(acc[0] / p.gravity, -self.max_tilt, self.max_tilt)
        alpha_d = np.clip(-acc[1] / p.gravity, -self.max_tilt, self.max_tilt)
        theta_d = np.array([alpha_d, beta_d, ref[3]])
        force = p.mass * (p.gravity + acc[2]) / (np.cos(x[S.ALPHA]) * np.cos(x[S.BETA]))
        moments = np.asarray(p.inertia) * (wa**2 * (theta_d - x[S.ANGLES]) - 2 * wa * x[S.OMEGA])
        v = np.concatenate([[force], moments])
        u = np.clip(self._t_inv @ v, p.u_min, p.u_max)
        steps = np.arange(HORIZON + 1)[:, None] * self.ts
        predicted = np.tile(x, (HORIZON + 1, 1))
        predicted[:, S.POS] = x[S.POS] + steps * x[S.VEL]
        return Command(u=u, diagnostics=Diagnostics(solve_ms=0.01, status="solved", iterations=1,
                                                    predicted=predicted, v=v))


class FailingController(PDController):
    """Raises at a chosen time, to test that a controller error is logged."""

    def __init__(self, params: QuadParams, *, fail_at: float) -> None:
        super().__init__(params)
        self.fail_at = fail_at

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        if t >= self.fail_at:
            raise RuntimeError("solver exploded")
        return super().step(x, ref, t)


def from_cli(quad, args) -> PDController:
    """Factory in the shape of quadsim.cli.common.CONTROLLERS entries (for CLI tests)."""
    return PDController(quad.params, ts=args.ts)
