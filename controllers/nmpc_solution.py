"""What an NMPC solver path returns: a plan (predicted states and inputs) and its status."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Plan:
    """An optimal (or shifted) open-loop plan.

    Attributes:
        x: predicted states (N+1, 12), x[0] the measured state.
        u: rotor thrusts (N, 4) held over each step.
    """

    x: np.ndarray
    u: np.ndarray

    def shifted(self) -> "Plan":
        """The plan one step later: drop the first step, repeat the last input and state."""
        return Plan(
            x=np.concatenate([self.x[1:], self.x[-1:]]),
            u=np.concatenate([self.u[1:], self.u[-1:]]),
        )


@dataclasses.dataclass(frozen=True)
class SolveResult:
    """One control step's optimization.

    Attributes:
        plan: the solution, or None when the solver failed.
        status: ``"solved"`` or the solver's reason for failing.
        iterations: SQP iterations (fast path) or ipopt iterations (baseline).
    """

    plan: Plan | None
    status: str
    iterations: int

    @property
    def ok(self) -> bool:
        return self.plan is not None

