"""Offset-free tracking: a disturbance observer on the z subsystem feeding the linear MPC's target.

The z subsystem is modelled with a constant input disturbance d, x+ = A x + B (v + d), z = C x,
which covers both disturbances of the course: the input bias b added to every rotor (d = b)
and an unknown payload dm, whose weight the rotors must carry (d = -dm g / (4 kF) at hover).
A Luenberger observer in the course's predictor form estimates (z_dot, z, d) from z alone; the
wrapped :class:`~controllers.linear_mpc.MergedLinearMPC` then plans from the estimate and picks
its steady-state target with u_s = -d_hat, so the offset vanishes once d_hat has converged.
When the estimate needs an input outside the bounds (a payload too heavy for v_z <= 0.3), the
linear MPC reports the target infeasible and, if that persists, stops the run with
:class:`~controllers.linear_mpc.InfeasibleTargetError`.
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.signal

from controllers.linear_mpc import MergedLinearMPC, settings_from_cli
from controllers.subsystem_mpc import MPCSettings
from quadsim.quad import Quad, Subsystem
from quadsim.runner import Command

DEFAULT_POLES = (0.1, 0.2, 0.3)  # the report's choice


class DisturbanceObserver:
    """Observer of the augmented state (x, d) of x+ = A x + B (u + d), y = C x.

    Predictor form of the course: x_bar+ = A_bar x_bar + B_bar u + L (C_bar x_bar - y), so the
    estimation error evolves with A_bar + L C_bar, whose eigenvalues are ``poles``.

    Args:
        sub: a discretized single-input, single-output subsystem.
        poles: n + 1 eigenvalues of the error dynamics, inside the unit circle (complex ones
            in conjugate pairs).

    Raises:
        ValueError: for the wrong number of poles, poles on or outside the unit circle, or
            poles that cannot be placed (e.g. repeated beyond the output's rank).
    """

    def __init__(self, sub: Subsystem, poles=DEFAULT_POLES) -> None:
        if sub.Ad is None or sub.Bd is None:
            raise ValueError(f"subsystem {sub.name} is not discretized; use Quad.decompose(ts)")
        n = sub.nx
        poles = np.asarray(poles, dtype=complex if np.iscomplexobj(poles) else float)
        if poles.shape != (n + 1,):
            raise ValueError(f"the observer of subsystem {sub.name} needs {n + 1} poles, got {poles.size}")
        if np.any(np.abs(poles) >= 1.0):
            raise ValueError(f"observer poles must lie inside the unit circle for the estimate to converge, "
                             f"got {poles.tolist()}")
        self.sub = sub
        self.A_bar = np.block([[sub.Ad, sub.Bd], [np.zeros((1, n)), np.ones((1, 1))]])
        self.B_bar = np.vstack([sub.Bd, np.zeros((1, 1))])
        self.C_bar = np.hstack([sub.C, np.zeros((1, 1))])
        try:
            placed = scipy.signal.place_poles(self.A_bar.T, self.C_bar.T, poles)
        except ValueError as exc:
            raise ValueError(f"cannot place observer poles {poles.tolist()}: {exc}") from exc
        self.L = -placed.gain_matrix.T  # (n + 1, 1)
        self.poles = tuple(poles.tolist())
        self.reset(0.0)

    @property
    def error_matrix(self) -> np.ndarray:
        """A_bar + L C_bar: the estimation error's dynamics."""
        return self.A_bar + self.L @ self.C_bar

    def reset(self, y: float) -> None:
        """Start from the measured output, the rest of the state at rest and d = 0."""
        c = self.sub.C[0]
        self._x = np.concatenate([c * y / (c @ c), [0.0]])

    @property
    def state(self) -> np.ndarray:
        """Estimated sub-state (n,)."""
        return self._x[:-1].copy()

    @property
    def d(self) -> float:
        """Estimated input disturbance (subsystem input units)."""
        return float(self._x[-1])

    def update(self, u: float, y: float) -> None:
        """Advance one period with input u applied and output y measured at the period's start."""
        innovation = float(self.C_bar[0] @ self._x) - y
        self._x = self.A_bar @ self._x + self.B_bar[:, 0] * u + self.L[:, 0] * innovation


class OffsetFreeMPC:
    """The merged linear MPC with the z subsystem made offset-free by a disturbance observer.

    Args:
        quad: the controller's (nominal) model.
        poles: observer poles (three for z: z_dot, z, d).
        settings, ts, patience: as for :class:`~controllers.linear_mpc.MergedLinearMPC`.
    """

    name = "offset-free"
    SUBSYSTEM = "z"

    def __init__(self, quad: Quad, *, poles=DEFAULT_POLES, settings: MPCSettings = MPCSettings(),
                 ts: float = 0.2, patience: int = 5) -> None:
        # The observer first: bad poles are refused before the MPC's costly build.
        self.observer = DisturbanceObserver(quad.decompose(ts)[self.SUBSYSTEM], poles)
        self.linear = MergedLinearMPC(quad, settings=settings, ts=ts, patience=patience)
        self._mpc = self.linear.mpcs[self.SUBSYSTEM]
        self._states = list(self._mpc.sub.states)
        self._v_index = list(self.linear.mpcs).index(self.SUBSYSTEM)
        self.reset()

    def reset(self) -> None:
        self.linear.reset()
        self._started = False

    def check_start(self, x: np.ndarray, ref: np.ndarray) -> None:
        """See :meth:`MergedLinearMPC.check_start` (the estimate starts at d = 0)."""
        self.linear.check_start(x, ref)

    def step(self, x: np.ndarray, ref: np.ndarray, t: float) -> Command:
        """Rotor thrusts for the 12-state x (z_dot is not used: only z is measured in z)."""
        y = float(self._mpc.sub.C[0] @ np.asarray(x)[self._states])
        if not self._started:
            self.observer.reset(y)
            self._started = True
        estimated = np.array(x, dtype=float)
        estimated[self._states] = self.observer.state
        d_hat = self.observer.d
        command = self.linear.step(estimated, ref, t, d={self.SUBSYSTEM: d_hat})
        self.observer.update(float(command.diagnostics.v[self._v_index]), y)
        command.diagnostics.d_hat = d_hat
        return command

    def config(self) -> dict:
        """JSON-ready settings, for logs."""
        poles = [p.real if not p.imag else [p.real, p.imag] for p in map(complex, self.observer.poles)]
        return {**self.linear.config(), "name": self.name, "observer": self.SUBSYSTEM, "poles": poles}


def from_cli(quad: Quad, args: argparse.Namespace) -> OffsetFreeMPC:
    """The controller ``quadsim fly --controller offset-free`` builds (--poles, the linear MPC's options)."""
    poles = getattr(args, "poles", None) or DEFAULT_POLES
    return OffsetFreeMPC(quad, poles=tuple(poles), settings=settings_from_cli(args),
                         ts=getattr(args, "ts", 0.2))
