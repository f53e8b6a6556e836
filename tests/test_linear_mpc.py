"""Linear MPC per subsystem and merged: optimality, constraints, settling, feasibility, the path."""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given, seed, settings
from hypothesis import strategies as st

from controllers.linear_mpc import InfeasibleStartError, MergedLinearMPC
from controllers.subsystem_mpc import Limits, MPCSettings, SubsystemMPC, closed_loop
from quadsim import state as S
from quadsim.plants import make_plant
from quadsim.references import LettersPath
from quadsim.runner import RunStatus, simulate

TS = 0.2
STEP = {"x": 2.0, "y": 2.0, "z": 2.0, "yaw": np.pi / 4}  # the course's step tests [m, rad]


@pytest.fixture(scope="module")
def subs(quad):
    return quad.decompose(TS)


@pytest.fixture(scope="module")
def mpcs(subs):
    return {name: SubsystemMPC(sub) for name, sub in subs.items()}


def _riccati_by_iteration(a, b, q, r, steps=3000):
    """Infinite-horizon LQR by value iteration (independent of scipy's DARE solver)."""
    p = q.copy()
    for _ in range(steps):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    return p, k


def _plain_condensed(a, b, q, r, p, n_steps):
    """The textbook condensed cost in U: (H, F) with J = U'HU + 2 x0'F'U + const."""
    n = a.shape[0]
    gamma = np.zeros((n_steps * n, n_steps))
    phi = np.vstack([np.linalg.matrix_power(a, k + 1) for k in range(n_steps)])
    for k in range(n_steps):
        for j in range(k + 1):
            gamma[k * n:(k + 1) * n, j] = (np.linalg.matrix_power(a, k - j) @ b)[:, 0]
    q_bar = scipy.linalg.block_diag(*([q] * (n_steps - 1)), p)
    return gamma.T @ q_bar @ gamma + r * np.eye(n_steps), gamma.T @ q_bar @ phi, gamma, phi


# ---- settings validation ----------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"horizon": 0}, "horizon N must be an integer >= 1"),
    ({"horizon": 2.5}, "horizon N must be an integer >= 1"),
    ({"r": 0.0}, "R must be > 0"),
    ({"r": -1.0}, "R must be > 0"),
])
def test_meaningless_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCSettings(**kwargs)


def test_q_not_positive_semidefinite_is_refused(subs):
    with pytest.raises(ValueError, match="positive semidefinite"):
        SubsystemMPC(subs["z"], settings=MPCSettings(q=np.diag([1.0, -1.0])))
    with pytest.raises(ValueError, match="positive semidefinite"):
        SubsystemMPC(subs["z"], settings=MPCSettings(q=-10.0))
    with pytest.raises(ValueError, match="LQR closed loop is not stable"):
        SubsystemMPC(subs["x"], settings=MPCSettings(q=0.0))


def test_zero_patience_is_refused(quad):
    with pytest.raises(ValueError, match="patience must be >= 1"):
        MergedLinearMPC(quad, patience=0)


def test_bounds_with_lower_above_upper_are_refused():
    with pytest.raises(ValueError, match="lower <= upper"):
        Limits(0.3, -0.3, (-np.inf, -np.inf), (np.inf, np.inf))
    with pytest.raises(ValueError, match="strictly inside"):
        Limits(0.1, 0.3, (-np.inf, -np.inf), (np.inf, np.inf))


# ---- optimality -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["x", "z", "yaw"])
def test_unconstrained_mpc_with_dare_terminal_cost_is_lqr(subs, name, rng):
    sub = subs[name]
    limits = Limits(-np.inf, np.inf, (-np.inf,) * sub.nx, (np.inf,) * sub.nx)
    mpc = SubsystemMPC(sub, limits=limits, settings=MPCSettings(horizon=12))
    q, r = 10.0 * np.eye(sub.nx), np.array([[100.0]])
    p, k = _riccati_by_iteration(sub.Ad, sub.Bd, q, r)
    h, f, _, _ = _plain_condensed(sub.Ad, sub.Bd, q, 100.0, p, 12)
    for x0 in rng.normal(size=(5, sub.nx)) * 3:
        sol = mpc.solve(x0)
        assert not sol.fallback
        assert sol.u == pytest.approx(float(-k[0] @ x0), abs=1e-6)
        plain = np.linalg.solve(h, -f @ x0)  # the textbook QP's optimum
        np.testing.assert_allclose(sol.u_pred, plain, atol=1e-6)
        # The finite horizon with P reproduces the infinite-horizon cost x0' P x0.
        xs, us = sol.x_pred, sol.u_pred
        cost = sum(x @ q @ x for x in xs[:-1]) + 100.0 * us @ us + xs[-1] @ p @ xs[-1]
        assert cost == pytest.approx(x0 @ p @ x0, rel=1e-7)


def test_constrained_plan_matches_an_independent_solver(subs):
    """With bounds binding, an active-set solver (casadi's qrqp) on the textbook formulation agrees."""
    sub = subs["x"]
    n_steps = 15
    short = SubsystemMPC(sub, settings=MPCSettings(horizon=n_steps))
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    sol = short.solve(x0)
    h, f, gamma, phi = _plain_condensed(sub.Ad, sub.Bd, 10.0 * np.eye(4), 100.0, short.P, n_steps)
    # Rows: beta_k for k = 1..N-1, then the terminal set on x_N.
    rows = np.vstack([gamma[1:-4:4], short.terminal.H @ gamma[-4:]])
    offset = np.concatenate([phi[1:-4:4] @ x0, short.terminal.H @ phi[-4:] @ x0])
    upper = np.concatenate([np.full(n_steps - 1, 0.035), short.terminal.h]) - offset
    lower = np.concatenate([np.full(n_steps - 1, -0.035), np.full(len(short.terminal.h), -np.inf)]) - offset
    solver = ca.conic("reference", "qrqp", {"h": ca.Sparsity.dense(n_steps, n_steps),
                                            "a": ca.Sparsity.dense(*rows.shape)}, {"print_iter": False, "print_header": False})
    ref = solver(h=2 * h, g=2 * f @ x0, a=rows, lba=lower, uba=upper, lbx=-0.3, ubx=0.3)
    plan = np.asarray(ref["x"]).ravel()
    assert solver.stats()["success"]
    assert np.abs(rows[: n_steps - 1] @ plan + offset[: n_steps - 1]).max() == pytest.approx(0.035, abs=1e-6)
    np.testing.assert_allclose(sol.u_pred, plan, atol=1e-6)


# ---- the course's step tests on the linear model ----------------------------------------------

def _check_closed_loop(mpc, x, u, sols, target):
    lim = mpc.limits
    assert not any(s.fallback for s in sols), [s.status for s in sols if s.fallback]
    assert u.min() >= lim.u_min - 1e-9 and u.max() <= lim.u_max + 1e-9
    for i, (lo, hi) in enumerate(zip(lim.x_min, lim.x_max)):
        assert x[:, i].min() >= lo - 1e-6 and x[:, i].max() <= hi + 1e-6
    # Settled by 8 s: the output stays within 5 % of the step from then on.
    step = abs(target - x[0, -1])
    assert np.all(np.abs(x[int(round(8.0 / TS)):, -1] - target) <= 0.05 * step)


@pytest.mark.parametrize("name", ["x", "y", "z", "yaw"])
def test_regulation_from_the_course_step_settles_within_8_s(mpcs, name):
    mpc = mpcs[name]
    x0 = np.zeros(mpc.sub.nx)
    x0[-1] = STEP[name]
    x, u, sols = closed_loop(mpc, x0, steps=100)
    _check_closed_loop(mpc, x, u, sols, 0.0)


@pytest.mark.parametrize("name", ["x", "y", "z", "yaw"])
def test_tracking_to_the_course_step_settles_within_8_s(mpcs, name):
    mpc = mpcs[name]
    target = STEP[name] if name == "yaw" else -STEP[name]
    x, u, sols = closed_loop(mpc, np.zeros(mpc.sub.nx), r=target, steps=100)
    _check_closed_loop(mpc, x, u, sols, target)
    xs, us = sols[0].target
    assert us == 0.0 and xs[-1] == pytest.approx(target)


def test_steady_state_target_satisfies_the_steady_state_equations(mpcs):
    mpc = mpcs["z"]
    xs, us = mpc.target(1.5, d=-0.1)
    np.testing.assert_allclose(mpc.A @ xs + mpc.B[:, 0] * (us - 0.1), xs, atol=1e-12)
    assert (mpc.C @ xs)[0] == pytest.approx(1.5)
    assert us == pytest.approx(0.1)  # the input cancels the disturbance


def test_a_target_beyond_the_input_bounds_is_reported_not_tracked(mpcs):
    mpc = mpcs["z"]
    # v_z <= 0.3: lambda = (0.3 - 0.1) / 0.3 for d = -0.1; none left for d = -0.35.
    assert mpc.target_scale(1.0, -0.1) == pytest.approx(2 / 3)
    sol = mpc.solve(np.array([0.0, 1.0]), 1.0, -0.35)
    assert sol.fallback and sol.status.startswith("infeasible target")
    assert sol.u == pytest.approx(0.3)  # best effort: full thrust


# ---- recursive feasibility --------------------------------------------------------------------

class _Starts(NamedTuple):
    """Where a subsystem's random starts are drawn, and the course's bounds its loop must keep."""

    half_width: tuple[float, ...]  # start box |x_i| <= half_width[i], in the subsystem's state order
    r_max: float  # |reference| [m or rad]
    v_range: tuple[float, float]  # input bounds (deviation from trim)
    tilt: tuple[str, float] | None  # bounded tilt state and its bound [rad]


# Boxes sized so that roughly half (x, y, yaw) to a third (z) of the uniform draws are infeasible:
# z has no state bound and an 8 s horizon, so only starts tens of metres or m/s away are.
STARTS = {
    "x": _Starts((0.3, 0.035, 1.5, 6.0), 3.0, (-0.3, 0.3), ("beta", 0.035)),
    "y": _Starts((0.3, 0.035, 1.5, 6.0), 3.0, (-0.3, 0.3), ("alpha", 0.035)),
    "z": _Starts((16.0, 80.0), 3.0, (-0.2, 0.3), None),
    "yaw": _Starts((4.0, 20.0), np.pi, (-0.2, 0.2), None),
}


@pytest.mark.parametrize("name", list(STARTS))
@seed(20191219)
@settings(max_examples=100, deadline=None)  # 100 feasible starts each: infeasible draws do not count
@given(data=st.data())
def test_recursive_feasibility_from_random_feasible_starts(mpcs, name, data):
    mpc, starts = mpcs[name], STARTS[name]
    x0 = np.array(data.draw(st.tuples(*(st.floats(-h, h) for h in starts.half_width)), label="x0"))
    r = data.draw(st.floats(-starts.r_max, starts.r_max), label="r")
    assume(mpc.is_feasible(x0, r))  # the claim is for starts whose first QP is feasible
    xs, u, sols = closed_loop(mpc, x0, r=r, steps=40)
    assert not any(s.fallback for s in sols), [s.status for s in sols if s.fallback][:1]
    v_min, v_max = starts.v_range
    assert v_min - 1e-9 <= u.min() and u.max() <= v_max + 1e-9
    if starts.tilt is not None:
        state, bound = starts.tilt
        assert np.abs(xs[:, mpc.sub.state_names.index(state)]).max() <= bound + 1e-6


@seed(20191219)
@settings(max_examples=150, deadline=None)
@given(z_dot=st.floats(-4.0, 4.0), z=st.floats(-20.0, 20.0), r=st.floats(-3.0, 3.0), d=st.floats(-0.29, 0.19))
def test_recursive_feasibility_under_a_known_disturbance(mpc_z, z_dot, z, r, d):
    """The target's u_s = -d shifts the input bounds; the scaled terminal set keeps the guarantee."""
    x = np.array([z_dot, z])
    assume(mpc_z.is_feasible(x, r, d))
    mpc_z.reset()
    for _ in range(40):
        sol = mpc_z.solve(x, r, d)
        assert not sol.fallback, sol.status
        assert -0.2 - 1e-9 <= sol.u <= 0.3 + 1e-9
        x = mpc_z.A @ x + mpc_z.B[:, 0] * (sol.u + d)


@pytest.fixture(scope="module")
def mpc_z(mpcs):
    return mpcs["z"]


@pytest.mark.parametrize("name", list(STARTS))
def test_random_starts_include_infeasible_ones(mpcs, name, rng):
    """The property above is not vacuous: some drawn starts are feasible, some are not."""
    highs = np.array(STARTS[name].half_width)
    feasible = [mpcs[name].is_feasible(x0, 0.0) for x0 in rng.uniform(-highs, highs, size=(60, len(highs)))]
    assert 5 < sum(feasible) < 55


# ---- failure handling -------------------------------------------------------------------------

def test_infeasible_qp_falls_back_and_the_solver_recovers(subs):
    mpc = SubsystemMPC(subs["x"])
    good = mpc.solve(np.array([0.0, 0.0, 0.0, 0.5]))
    assert not good.fallback
    tilted = np.array([0.5, 0.035, 0.0, 0.5])  # beta_dot too fast to stop before |beta| > 0.035
    assert not mpc.is_feasible(tilted)
    bad = mpc.solve(tilted)
    assert bad.fallback and "previous plan" in bad.status
    assert bad.u == pytest.approx(good.u_pred[1])
    again = mpc.solve(np.array([0.0, 0.0, 0.0, 0.5]))
    assert not again.fallback and again.u == pytest.approx(good.u, abs=1e-7)


def test_merged_controller_refuses_an_infeasible_start(quad):
    ctrl = MergedLinearMPC(quad)
    ok = np.zeros(S.NX)
    ctrl.check_start(ok, np.array([1.0, 1.0, 1.0, 0.0]))
    with pytest.raises(InfeasibleStartError, match="subsystem.s. x .*lengthen the horizon"):
        ctrl.check_start(ok, np.array([30.0, 0.0, 0.0, 0.0]))


# ---- merged controller ------------------------------------------------------------------------

def test_merged_step_reports_a_consistent_plan(quad):
    ctrl = MergedLinearMPC(quad)
    x = S.make_state(position=(0.3, -0.2, 0.1), angles=(0.01, -0.02, 0.1))
    command = ctrl.step(x, np.array([1.0, 1.0, 0.5, 0.0]), 0.0)
    diag = command.diagnostics
    assert diag.status == "solved" and not diag.fallback
    assert diag.predicted.shape == (41, 12) and diag.v.shape == (4,)
    np.testing.assert_allclose(diag.predicted[0], x)
    t = np.array([sub.direction for sub in quad.decompose(TS).values()])
    np.testing.assert_allclose(command.u, ctrl.u_trim + t.T @ diag.v)


@pytest.mark.parametrize("name", ["x", "z"])
def test_a_reset_mpc_solves_bit_for_bit_like_a_new_one(mpcs, name):
    """A sweep flies many flights on one controller: the last flight's warm start must leave no trace."""
    mpc, n = mpcs[name], mpcs[name].sub.nx
    mpc.reset()
    far = np.zeros(n)
    far[-1] = 3.0  # 3 m (or 3 m of altitude) from the target: the bounds bind, the QP iterates
    first = mpc.solve(far, 0.0)
    for k in range(20):  # other plans, another target and disturbance
        mpc.solve(np.r_[0.1, np.zeros(n - 2), -2.0 + 0.1 * k], 1.0, 0.05)
    mpc.reset()
    again = mpc.solve(far, 0.0)
    assert first.iterations > 5 and first.status == "solved"
    # The same iterations from the same start. Warm-started from the other plans it took 39 (x) and
    # 7 (z) iterations and its plan differed by ~1e-8 (the QP tolerance); what remains after a
    # reset is at most the last bits of BLAS kernels whose rounding depends on array alignment.
    assert again.iterations == first.iterations
    np.testing.assert_allclose(again.x_pred, first.x_pred, rtol=0, atol=1e-13)
    assert again.u == pytest.approx(first.u, rel=0, abs=1e-13)


def test_merged_controller_on_the_linearized_full_model_equals_the_subsystems(quad, mpcs):
    """The decomposition is exact on the 12-state linear model: the merged loop reproduces each subsystem loop."""
    from quadsim.quad import c2d

    ctrl = MergedLinearMPC(quad)
    a, b = quad.linearize()
    ad, bd = c2d(a, b, TS)
    x = np.zeros(S.NX)
    x[[S.X, S.Y, S.Z, S.GAMMA]] = 2.0, 2.0, 2.0, np.pi / 4
    states = [x]
    for _ in range(30):
        u = ctrl.step(states[-1], np.zeros(4), 0.0).u
        states.append(ad @ states[-1] + bd @ (u - ctrl.u_trim))
    states = np.array(states)
    for name, mpc in mpcs.items():
        sub_x, _, _ = closed_loop(mpc, x[list(mpc.sub.states)], steps=30)
        np.testing.assert_allclose(states[:, list(mpc.sub.states)], sub_x, atol=1e-7)


@pytest.mark.parametrize("plant_name", ["mujoco", "analytic"])
def test_merged_controller_flies_the_letters_path(quad, mj_model, plant_name):
    run = simulate(make_plant(plant_name, model=mj_model), MergedLinearMPC(quad), LettersPath(), duration=50.0)
    summary = run.summary()
    assert run.status is RunStatus.COMPLETE
    assert summary["fallbacks"] == 0
    assert 0.0 <= summary["u_min"] and summary["u_max"] <= 1.5
    # The linear model's |tilt| <= 0.035 holds on the nonlinear plant up to 0.5 mrad.
    assert np.abs(run.fine_x[:, [S.ALPHA, S.BETA]]).max() <= 0.035 + 5e-4
    assert summary["final_position_error_m"] <= 0.05
    # Lag and corner cutting, measured: a few cm on average, ~13 cm at the worst corner.
    assert summary["path_rmse_m"] <= 0.04
    assert 0.05 <= summary["path_max_m"] <= 0.2


@pytest.mark.slow
def test_merged_controller_flies_the_letters_path_on_the_rigid_plant(quad, mj_model):
    run = simulate(make_plant("rigid", model=mj_model), MergedLinearMPC(quad), LettersPath(), duration=50.0)
    assert run.status is RunStatus.COMPLETE and run.summary()["final_position_error_m"] <= 0.05


# ---- command line -----------------------------------------------------------------------------

def test_fly_refuses_an_unreachable_step_with_one_line(capsys):
    from quadsim.cli import main

    code = main(["fly", "--reference", "step", "--start", "0", "0", "1", "0", "--target", "30", "0", "1", "0",
                 "--no-video"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "outside the MPC's feasible set" in err[0]


def test_fly_hover_reports_json(capsys, tmp_path):
    import json

    from quadsim.cli import main

    code = main(["fly", "--reference", "hover", "--target", "0.5", "0", "1", "0", "--start", "0", "0", "1", "0",
                 "--duration", "8", "--json", "--no-video", "--log", str(tmp_path / "hover.mcap")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["status"] == "complete"
    assert summary["final_position_error_m"] < 0.05


@pytest.mark.slow
def test_linear_figures_are_written(tmp_path):
    from quadsim.cli.figures_linear import FIGURES

    for make in FIGURES.values():
        for path in make(tmp_path):
            assert path.stat().st_size > 10_000
