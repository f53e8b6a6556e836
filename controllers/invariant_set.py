"""Polytopes {x : H x <= h} and the maximal positively invariant set of a linear closed loop.

All redundancy and containment questions are answered by linear programs (scipy's HiGHS).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.optimize
import scipy.spatial

# Slack [same units as h] below which a row counts as implied by the others: far above the LP
# tolerance (1e-9), far below any physically meaningful margin of the course's bounds.
REDUNDANCY_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class Polytope:
    """The set {x : H x <= h}.

    Attributes:
        H: (m, n) row normals.
        h: (m,) offsets.
    """

    H: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        H = np.atleast_2d(np.asarray(self.H, dtype=float))
        h = np.asarray(self.h, dtype=float).reshape(-1)
        if H.shape[0] != h.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but h has {h.shape[0]} entries")
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    def contains(self, x: np.ndarray, tol: float = 0.0) -> bool:
        """Whether x (n,) satisfies every row up to ``tol``."""
        return bool(np.all(self.H @ np.asarray(x, dtype=float) <= self.h + tol))

    def support(self, c: np.ndarray) -> float:
        """max c'x over the set (+inf when unbounded in direction c)."""
        return _maximize(c, self.H, self.h)

    def reduced(self) -> "Polytope":
        """The same set without redundant rows (each row tested by one LP against the others)."""
        keep = np.ones(len(self.h), dtype=bool)
        for i in range(len(self.h)):
            keep[i] = False
            if _maximize(self.H[i], self.H[keep], self.h[keep]) > self.h[i] + REDUNDANCY_TOL:
                keep[i] = True
        return Polytope(self.H[keep], self.h[keep])

    def is_subset_of(self, other: "Polytope", tol: float = 1e-9) -> bool:
        """Whether this set lies inside ``other`` (one LP per row of ``other``)."""
        return all(self.support(c) <= b + tol for c, b in zip(other.H, other.h))

    def vertices(self) -> np.ndarray:
        """Vertices (k, n) of a bounded, full-dimensional polytope with 0 in its interior."""
        if np.any(self.h <= 0):
            raise ValueError("vertex enumeration needs the origin strictly inside the polytope")
        halfspaces = np.hstack([self.H, -self.h[:, None]])
        return scipy.spatial.HalfspaceIntersection(halfspaces, np.zeros(self.dim)).intersections

    def projection(self, dims: tuple[int, int]) -> np.ndarray:
        """Outline of the projection onto two coordinates, counter-clockwise vertices (k, 2)."""
        points = self.vertices()[:, list(dims)]
        hull = scipy.spatial.ConvexHull(points)
        return points[hull.vertices]


def _maximize(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
    """max c'x s.t. H x <= h; +inf if unbounded, -inf if empty."""
    if len(h) == 0:
        return 0.0 if not np.any(c) else np.inf
    # HiGHS's presolve reports some unbounded LPs with free variables as infeasible (which would
    # mark a needed row redundant); these LPs are tiny, so skip it.
    res = scipy.optimize.linprog(
        -np.asarray(c), A_ub=H, b_ub=h, bounds=(None, None), method="highs", options={"presolve": False}
    )
    if res.status == 3:
        return np.inf
    if res.status == 2:
        return -np.inf
    if res.status != 0:
        raise RuntimeError(f"LP failed: {res.message}")
    return float(-res.fun)


def maximal_invariant_set(a_cl: np.ndarray, constraints: Polytope, *, max_iter: int = 500) -> Polytope:
    """Maximal positively invariant set of x+ = A_cl x inside ``constraints``.

    The standard iteration O_{k+1} = O_k ∩ {x : H A_cl^{k+1} x <= h}: rows that the current
    set already implies are dropped; the set is invariant once a whole new block is implied.

    Args:
        a_cl: (n, n) closed-loop matrix (Schur stable for the iteration to terminate).
        constraints: the admissible set (state and input constraints expressed in x).
        max_iter: bound on the number of predecessor steps.

    Raises:
        ValueError: if the iteration has not converged after ``max_iter`` steps (unstable
            closed loop, or constraints that do not observe the state).
    """
    base = constraints.reduced()
    H, h = base.H, base.h
    block = base.H
    for _ in range(max_iter):
        block = block @ a_cl
        new = [i for i in range(len(base.h)) if _maximize(block[i], H, h) > base.h[i] + REDUNDANCY_TOL]
        if not new:
            return Polytope(H, h).reduced()
        H = np.vstack([H, block[new]])
        h = np.concatenate([h, base.h[new]])
    raise ValueError(
        f"the invariant-set iteration did not converge in {max_iter} steps; the closed loop must be "
        "stable and the constraints must bound every state direction (check Q, R and the limits)"
    )
