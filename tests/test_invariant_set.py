"""Polytopes and maximal positively invariant sets: hand-derived cases and the course's terminal sets."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from controllers.invariant_set import Polytope, maximal_invariant_set
from controllers.subsystem_mpc import SubsystemMPC

BOX = Polytope(np.vstack([np.eye(2), -np.eye(2)]), np.ones(4))  # |x1|, |x2| <= 1


def _lp_max(c: np.ndarray, poly: Polytope) -> float:
    """max c'x over poly by a plain LP, independent of Polytope.support."""
    res = scipy.optimize.linprog(-c, A_ub=poly.H, b_ub=poly.h, bounds=(None, None), method="highs-ipm")
    assert res.status == 0, res.message
    return -res.fun


def test_redundant_rows_are_removed_and_the_set_kept():
    extra = Polytope(np.vstack([BOX.H, [[1.0, 1.0]], [[0.5, 0.0]]]), np.concatenate([BOX.h, [3.0], [0.25]]))
    reduced = extra.reduced()
    # x1 + x2 <= 3 is implied by the box; 0.5 x1 <= 0.25 (x1 <= 0.5) cuts it and replaces x1 <= 1.
    assert len(reduced.h) == 4
    assert reduced.support(np.array([1.0, 0.0])) == pytest.approx(0.5)
    assert reduced.support(np.array([-1.0, 0.0])) == pytest.approx(1.0)


def test_unbounded_directions_are_not_mistaken_for_redundancy():
    # A slab: each row is needed although the LP against the other one is unbounded.
    slab = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]))
    assert len(slab.reduced().h) == 2
    assert slab.support(np.array([0.0, 1.0])) == np.inf


def test_invariant_constraint_set_is_its_own_maximal_invariant_set():
    # x+ = x/2 maps [-2, 1] into [-1, 0.5]: nothing is cut.
    interval = Polytope(np.array([[1.0], [-1.0]]), np.array([1.0, 2.0]))
    result = maximal_invariant_set(np.array([[0.5]]), interval)
    assert result.support(np.array([1.0])) == pytest.approx(1.0)
    assert result.support(np.array([-1.0])) == pytest.approx(2.0)


def test_rotation_cuts_the_box_corners():
    # x+ = 0.9 R(45 deg) x inside the unit box. By hand: one step needs 0.9 sin45 |x1 +- x2| <= 1;
    # two steps (0.81 R90) and more are implied. So O_inf = box with |x1 +- x2| <= 1 / (0.9 sin45).
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    a = 0.9 * np.array([[c, -s], [s, c]])
    result = maximal_invariant_set(a, BOX)
    corner = np.array([1.0, 1.0])
    assert not result.contains(corner)  # it maps to (0, 1.27), outside the box
    assert result.support(np.array([1.0, 1.0])) == pytest.approx(1 / (0.9 * s))
    assert result.support(np.array([1.0, 0.0])) == pytest.approx(1.0)


def test_shift_register_needs_the_second_state_bounded_too():
    # x+ = (x2, 0) with only |x1| <= 1: after one step x1 = x2, so O_inf = {|x1| <= 1, |x2| <= 1}.
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    only_x1 = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.ones(2))
    result = maximal_invariant_set(a, only_x1)
    for c in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0])):
        assert result.support(c) == pytest.approx(BOX.support(c))


def test_unstable_closed_loop_is_refused():
    with pytest.raises(ValueError, match="did not converge"):
        maximal_invariant_set(np.array([[1.1]]), Polytope(np.array([[1.0], [-1.0]]), np.ones(2)), max_iter=50)


@pytest.fixture(scope="module")
def mpcs(quad):
    return {name: SubsystemMPC(sub) for name, sub in quad.decompose(0.2).items()}


@pytest.mark.parametrize("name", ["x", "y", "z", "yaw"])
def test_course_terminal_set_is_invariant_bounded_and_admissible(mpcs, name):
    mpc = mpcs[name]
    xf = mpc.terminal
    a_cl = mpc.A - mpc.B @ mpc.K
    # A_cl X_f inside X_f: max over X_f of (H A_cl) x <= h, one LP per row.
    for row, bound in zip(xf.H @ a_cl, xf.h):
        assert _lp_max(row, xf) <= bound + 1e-9
    # Bounded in every direction.
    for e in np.vstack([np.eye(mpc.sub.nx), -np.eye(mpc.sub.nx)]):
        assert np.isfinite(_lp_max(e, xf))
    # Inside the constraints: the LQR input and the bounded states.
    lim = mpc.limits
    assert _lp_max(-mpc.K[0], xf) <= lim.u_max + 1e-9
    assert _lp_max(mpc.K[0], xf) <= -lim.u_min + 1e-9
    for i, (lo, hi) in enumerate(zip(lim.x_min, lim.x_max)):
        if np.isfinite(hi):
            assert _lp_max(np.eye(mpc.sub.nx)[i], xf) <= hi + 1e-9
            assert _lp_max(-np.eye(mpc.sub.nx)[i], xf) <= -lo + 1e-9


@pytest.mark.parametrize("name", ["x", "z"])
def test_course_terminal_set_is_maximal(mpcs, name, rng):
    """Admissible points outside X_f leave the constraints under the LQR law; points inside never do."""
    mpc = mpcs[name]
    xf, adm = mpc.terminal, mpc._admissible_set()
    a_cl = mpc.A - mpc.B @ mpc.K
    scale = np.array([xf.support(e) for e in np.eye(mpc.sub.nx)]) * 1.5
    x = rng.uniform(-scale, scale, size=(4000, mpc.sub.nx))
    x = x[np.all(x @ adm.H.T <= adm.h, axis=1)]
    margin = (x @ xf.H.T - xf.h).max(axis=1)  # < 0 strictly inside X_f, > 0 outside
    left = np.zeros(len(x), dtype=bool)
    for _ in range(300):  # |eig(A_cl)| <= 0.87: 300 steps shrink any state by 1e-18
        x = x @ a_cl.T
        left |= np.any(x @ adm.H.T > adm.h + 1e-12, axis=1)
    inside, outside = margin < -1e-9, margin > 1e-9
    assert not left[inside].any()
    assert left[outside].all()
    assert inside.sum() > 20 and outside.sum() > 20  # the sample really tested both sides
