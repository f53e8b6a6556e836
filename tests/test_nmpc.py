"""Nonlinear MPC: discretization, trim, warm start, failure handling and the letters path.

Numbers, not timings: solve times are measured by ``quadsim bench nmpc`` (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import scipy.integrate

from controllers.nmpc import NmpcSettings, NonlinearMPC
from controllers.nmpc_ipopt import IpoptSolver
from controllers.nmpc_model import Weights, discrete_model
from controllers.nmpc_solution import Plan, SolveResult
from quadsim import state as S
from quadsim.cli import main
from quadsim.cli.sweep_horizon import smallest_feasible, sweep
from quadsim.dynamics import dynamics, rk4_step
from quadsim.plants import make_plant
from quadsim.quad import c2d
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import simulate

PATH_DURATION = 45.0  # Tf = 40 s of letters, then 5 s holding the final reference
FINAL = np.array([3.5, 1.0, 1.0])

# A state far from hover (tilted, spinning, moving) and an uneven thrust inside the limits.
AWAY = S.make_state(omega=(0.4, -0.3, 0.2), angles=(0.2, -0.15, 0.5), velocity=(1.0, -0.5, 0.3),
                    position=(0.5, 1.0, 2.0))
U_UNEVEN = np.array([0.9, 0.5, 0.6, 0.8])


def _accurate_step(quad, x, u, ts, kinematics):
    sol = scipy.integrate.solve_ivp(lambda t, y: dynamics(y, u, quad.params, kinematics), (0.0, ts), x,
                                    method="DOP853", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


@pytest.mark.parametrize("kinematics", ["course", "rigid"])
def test_prediction_model_is_rk4_of_the_one_dynamics(quad, kinematics):
    model = discrete_model(quad.params, 0.2, kinematics=kinematics)
    expected = rk4_step(AWAY, U_UNEVEN, quad.params, 0.2, kinematics)
    np.testing.assert_allclose(np.asarray(model(AWAY, U_UNEVEN)).ravel(), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kinematics", ["course", "rigid"])
def test_rk4_discretization_has_fourth_order(quad, kinematics):
    exact = _accurate_step(quad, AWAY, U_UNEVEN, 0.2, kinematics)
    errors = [
        np.abs(np.asarray(discrete_model(quad.params, 0.2, kinematics=kinematics, substeps=m)(AWAY, U_UNEVEN))
               .ravel() - exact).max()
        for m in (1, 2, 4)
    ]
    # Global error O(h^4): halving the step divides it by 2^4 = 16.
    for coarse, fine in zip(errors, errors[1:]):
        assert 13 < coarse / fine < 19
    # And one step of Ts = 0.2 s is already accurate to well under a millimetre / milliradian.
    assert errors[0] < 1e-4


@pytest.mark.parametrize("solver", ["fast", "ipopt"])
@pytest.mark.parametrize("kinematics", ["course", "rigid"])
def test_first_input_at_hover_with_zero_error_is_trim(quad, solver, kinematics):
    nmpc = NonlinearMPC(quad, NmpcSettings(solver=solver, kinematics=kinematics))
    _, u_trim = quad.trim()
    for target in [(0.0, 0.0, 0.0, 0.0), (1.0, -2.0, 3.0, 0.5)]:
        nmpc.reset()
        x = S.make_state(position=target[:3], angles=(0.0, 0.0, target[3]))
        command = nmpc.step(x, np.array(target), 0.0)
        np.testing.assert_allclose(command.u, u_trim, atol=1e-6)
        assert command.diagnostics.status == "solved" and not command.diagnostics.fallback
        np.testing.assert_allclose(command.diagnostics.predicted, np.tile(x, (41, 1)), atol=1e-6)


def test_real_time_iterations_converge_to_the_ipopt_solution(quad):
    """The fast path iterated to convergence solves the same NLP as Opti + ipopt (tight tol)."""
    x = S.make_state(velocity=(0.5, 0.0, -0.2), angles=(0.05, -0.05, 0.1), position=(0.0, 0.0, 0.5))
    ref = np.array([1.0, 0.5, 1.0, 0.0])
    settings = NmpcSettings(horizon=20, sqp_iterations=30)
    fast = NonlinearMPC(quad, settings).step(x, ref, 0.0)
    _, u_trim = quad.trim()
    p = quad.params
    ipopt = IpoptSolver(discrete_model(p, 0.2), u_trim, p.u_min, p.u_max, horizon=20,
                        weights=Weights(), tol=1e-10).solve(x, ref)
    assert ipopt.ok and fast.diagnostics.status == "solved"
    np.testing.assert_allclose(fast.diagnostics.predicted, ipopt.plan.x, atol=1e-5)
    np.testing.assert_allclose(fast.u, ipopt.plan.u[0], atol=1e-5)


def test_ipopt_failure_is_reported_not_raised(quad):
    _, u_trim = quad.trim()
    p = quad.params
    solver = IpoptSolver(discrete_model(p, 0.2), u_trim, p.u_min, p.u_max, horizon=40,
                         weights=Weights(), max_iter=1)
    result = solver.solve(np.zeros(S.NX), np.array([2.0, 2.0, 2.0, 0.0]))
    assert not result.ok and "Maximum_Iterations_Exceeded" in result.status


class _FailingOn:
    """Wraps a solver so that chosen calls fail, as a solver failure would."""

    def __init__(self, solver, failing_calls: set[int]) -> None:
        self.inner, self.failing, self.calls = solver, failing_calls, 0
        self.name, self.build_s, self.compile_s = solver.name, 0.0, 0.0

    def reset(self) -> None:
        self.inner.reset()

    def solve(self, x, ref) -> SolveResult:
        self.calls += 1
        result = self.inner.solve(x, ref)
        return SolveResult(None, "forced failure", 3) if self.calls in self.failing else result


def test_solver_failure_falls_back_to_the_shifted_plan_and_is_counted(quad):
    nmpc = NonlinearMPC(quad, NmpcSettings(horizon=20))
    nmpc.solver = _FailingOn(nmpc.solver, {1, 6, 7, 8})
    plans = []

    class Recorder:
        def begin(self, info): ...
        def record(self, step): plans.append(step.command)
        def end(self, run): ...

    run = simulate(make_plant("analytic"), nmpc, LettersPath(), duration=3.0, sinks=[Recorder()])
    assert run.summary()["fallbacks"] == 4
    first = plans[0].diagnostics
    assert first.fallback and "forced failure" in first.status and "saturated LQR" in first.status
    # No plan yet: the LQR law, towards the path's first corner (0, 1) from the origin.
    np.testing.assert_allclose(plans[0].u, nmpc.lqr_input(np.zeros(S.NX), LettersPath()(0.0)))
    # Steps 6, 7, 8 (1-based calls) replay the plan of step 5, one step further each time.
    good = plans[4].diagnostics.predicted
    for j, k in enumerate((5, 6, 7), start=1):
        d = plans[k].diagnostics
        assert d.fallback and d.predicted.shape == (21, S.NX)
        np.testing.assert_allclose(d.predicted[: 21 - j], good[j:])
    assert not plans[8].diagnostics.fallback and run.status.value == "complete"


def test_lqr_fallback_gain_is_the_dare_solution_and_stabilizes(quad):
    nmpc = NonlinearMPC(quad, NmpcSettings(horizon=10))
    a, b = c2d(*quad.linearize(), 0.2)
    # Independent check of the gain: value iteration of the Riccati recursion converges to it.
    w = nmpc.settings.weights
    q = np.diag([0, 0, 0, 0, 0, w.yaw, w.velocity, w.velocity, w.velocity, w.position, w.position, w.position])
    r = w.input * np.eye(4)
    p = q.copy()
    for _ in range(3000):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    np.testing.assert_allclose(nmpc.lqr_gain, k, atol=1e-6)
    assert np.abs(np.linalg.eigvals(a - b @ nmpc.lqr_gain)).max() < 1.0


def test_persistent_solver_failure_hands_over_from_the_plan_to_the_lqr(quad):
    """Every solve from the 4th on fails: 5 steps on the shifted plan, then the saturated LQR
    flies the quad to the target on MuJoCo."""
    nmpc = NonlinearMPC(quad, NmpcSettings(horizon=20))
    nmpc.solver = _FailingOn(nmpc.solver, set(range(4, 1000)))
    target = (0.5, -0.5, 0.5, 0.3)
    run = simulate(make_plant("mujoco"), nmpc, ConstantReference(target), duration=12.0)
    statuses = [d.status for d in run.diagnostics]
    assert all(d.fallback for d in run.diagnostics[3:]) and not any(d.fallback for d in run.diagnostics[:3])
    assert all("shifted plan" in s for s in statuses[3:8])
    assert all("saturated LQR" in s for s in statuses[8:])
    assert run.status.value == "complete" and run.summary()["fallbacks"] == len(run.u) - 3
    final = run.x[-1]
    np.testing.assert_allclose(final[[S.X, S.Y, S.Z, S.GAMMA]], target, atol=0.02)


def test_plan_shift_repeats_the_tail():
    plan = Plan(x=np.arange(3 * 12, dtype=float).reshape(3, 12), u=np.arange(2 * 4, dtype=float).reshape(2, 4))
    shifted = plan.shifted()
    np.testing.assert_array_equal(shifted.x, plan.x[[1, 2, 2]])
    np.testing.assert_array_equal(shifted.u, plan.u[[1, 1]])


def test_rti_warm_start_shifts_states_inputs_and_multipliers(quad):
    solver = NonlinearMPC(quad, NmpcSettings(horizon=5)).solver
    n, ns = 5, S.NX + S.NU
    w = np.concatenate([np.r_[np.full(S.NX, k), np.full(S.NU, 100 + k)] for k in range(n)] + [np.full(S.NX, n)])
    lam_a = np.repeat(np.arange(n, dtype=float), S.NX)
    w_s, lam_a_s, lam_x_s = (np.asarray(v).ravel() for v in solver._shift(w, lam_a, w))
    stages_x = [w_s[k * ns] for k in range(n + 1)]
    stages_u = [w_s[k * ns + S.NX] for k in range(n)]
    assert stages_x == [1, 2, 3, 4, 5, 5] and stages_u == [101, 102, 103, 104, 104]
    np.testing.assert_array_equal(lam_a_s, np.repeat([1, 2, 3, 4, 4], S.NX))
    np.testing.assert_array_equal(lam_x_s, w_s)


def test_soft_tilt_limit_bounds_the_tilt_up_to_the_slack(quad):
    limit = 0.03
    nmpc = NonlinearMPC(quad, NmpcSettings(tilt_limit=limit, horizon=20))
    run = simulate(make_plant("analytic"), nmpc, LettersPath(), duration=8.0)
    summary = run.summary()
    assert summary["fallbacks"] == 0
    free = simulate(make_plant("analytic"), NonlinearMPC(quad, NmpcSettings(horizon=20)), LettersPath(),
                    duration=8.0).summary()
    # Without the limit the first corners take about 0.08 rad of tilt; with it the slack
    # penalty (1e4 per rad^2) lets the tilt exceed 0.03 rad by about a hundredth.
    assert free["max_tilt_rad"] > 0.07
    assert summary["max_tilt_rad"] < limit + 0.015


@pytest.fixture(scope="module")
def nmpc_path_run(quad):
    return simulate(make_plant("mujoco"), NonlinearMPC(quad), LettersPath(), duration=PATH_DURATION)


@pytest.fixture(scope="module")
def linear_path_run(quad):
    linear_mpc = pytest.importorskip("controllers.linear_mpc")
    controller = linear_mpc.from_cli(quad, argparse.Namespace(ts=0.2))
    return simulate(make_plant("mujoco"), controller, LettersPath(), duration=PATH_DURATION)


def test_nmpc_tracks_the_path_better_than_the_merged_linear_mpc(nmpc_path_run, linear_path_run):
    nmpc, linear = nmpc_path_run.summary(), linear_path_run.summary()
    assert nmpc["status"] == "complete" and linear["status"] == "complete"
    assert nmpc["path_rmse_m"] < linear["path_rmse_m"]


def test_nmpc_ends_at_the_final_reference(nmpc_path_run):
    assert np.linalg.norm(nmpc_path_run.x[-1, S.POS] - FINAL) < 0.05


def test_nmpc_thrusts_within_limits_and_every_solve_succeeds(nmpc_path_run, quad):
    run = nmpc_path_run
    assert len(run.u) == round(PATH_DURATION / 0.2)
    assert run.u.min() >= quad.params.u_min.min() and run.u.max() <= quad.params.u_max.max()
    assert run.summary()["fallbacks"] == 0
    assert all(d.status == "solved" for d in run.diagnostics)


def test_nmpc_diagnostics_carry_the_prediction(nmpc_path_run):
    for x, d in zip(nmpc_path_run.x, nmpc_path_run.diagnostics):
        assert d.predicted.shape == (41, S.NX)
        np.testing.assert_allclose(d.predicted[0], x, atol=1e-9)  # the plan starts at the measurement
        assert d.solve_ms > 0 and d.iterations == 1


@pytest.mark.slow
def test_fast_path_tracks_within_5_percent_of_ipopt(quad, nmpc_path_run):
    ipopt = simulate(make_plant("mujoco"), NonlinearMPC(quad, NmpcSettings(solver="ipopt")), LettersPath(),
                     duration=PATH_DURATION).summary()
    assert ipopt["fallbacks"] == 0
    assert nmpc_path_run.summary()["path_rmse_m"] <= 1.05 * ipopt["path_rmse_m"]


def test_fly_nmpc_from_the_command_line(capsys, tmp_path):
    code = main(["fly", "--controller", "nmpc", "--plant", "analytic", "--reference", "step",
                 "--target", "0.5", "0", "0.5", "0", "--duration", "2", "--horizon", "10", "--json",
                 "--no-video", "--log", str(tmp_path / "nmpc.mcap")])
    assert code == 0
    assert '"fallbacks": 0' in capsys.readouterr().out


def test_sweep_horizon_from_the_command_line(capsys):
    code = main(["sweep-horizon", "--horizons", "3", "6", "--plant", "analytic", "--duration", "2", "--json"])
    assert code == 0
    out = capsys.readouterr().out
    assert '"smallest_feasible_N"' in out and '"N": 6' in out


def test_smallest_feasible_needs_every_longer_horizon_feasible():
    rows = [{"N": n, "feasible": ok} for n, ok in [(2, True), (3, False), (5, True), (10, True)]]
    assert smallest_feasible(rows) == 5
    assert smallest_feasible([{"N": 4, "feasible": False}]) is None


@pytest.mark.slow
def test_report_claim_smallest_feasible_horizon_is_5(quad):
    """Report section 6: N = 5 was the smallest feasible horizon; on MuJoCo N = 4 crashes."""
    rows = sweep(lambda: make_plant("mujoco"), quad, [4, 5, 6])
    assert [r["feasible"] for r in rows] == [False, True, True]
    assert smallest_feasible(rows) == 5


def test_nmpc_figures_are_written(tmp_path):
    from quadsim.cli.figures_nmpc import FIGURES

    assert {"fig10", "fig11", "fig12"} <= set(FIGURES)
    (path,) = FIGURES["fig10"](tmp_path)
    assert path.suffix == ".png" and path.stat().st_size > 20_000
