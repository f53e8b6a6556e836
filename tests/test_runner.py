"""The closed-loop runner: statuses, shapes, summaries, faults."""

from __future__ import annotations

import dataclasses

import os
import signal

import numpy as np
import pytest

from quadsim import state as S
from quadsim.plants import MujocoPlant
from quadsim.references import ConstantReference, LettersPath, distance_to_polyline
from quadsim.runner import Command, Diagnostics, RunStatus, simulate

U_TRIM = np.full(4, 8 * 9.81 / 112)


@dataclasses.dataclass
class _Const:
    """A test controller that always commands the same thrusts (optionally failing)."""

    u: np.ndarray
    fail_at: float | None = None
    interrupt_at: float | None = None
    name: str = "const"

    def reset(self) -> None:
        pass

    def step(self, x, ref, t) -> Command:
        if self.fail_at is not None and t >= self.fail_at:
            raise RuntimeError("boom")
        if self.interrupt_at is not None and t >= self.interrupt_at:
            raise KeyboardInterrupt
        return Command(self.u, Diagnostics(solve_ms=1.0, v=np.zeros(4)))

    def config(self) -> dict:
        return {}


def test_hover_run_shapes_and_summary(mj_model):
    run = simulate(MujocoPlant(mj_model), _Const(U_TRIM), ConstantReference((0, 0, 0, 0)), duration=2.0)
    assert run.status is RunStatus.COMPLETE
    assert run.x.shape == (11, 12) and run.u.shape == (10, 4) and run.t[-1] == pytest.approx(2.0)
    assert run.fine_x.shape == (1 + 10 * 10, 12)  # 50 Hz samples
    np.testing.assert_allclose(run.fine_t[-1], 2.0)
    s = run.summary()
    assert s["final_position_error_m"] < 1e-4
    assert s["u_min"] == pytest.approx(U_TRIM[0]) and s["solve_ms_median"] == 1.0
    assert run.v.shape == (10, 4)


def test_crash_ends_the_run_with_its_status(mj_model):
    run = simulate(MujocoPlant(mj_model), _Const(np.zeros(4)), ConstantReference(), duration=5.0)
    assert run.status is RunStatus.COLLISION and "ground" in run.reason
    assert run.t[-1] < 1.0 and len(run.u) == len(run.x) - 1


def test_controller_errors_and_interrupts_keep_the_flight_so_far(mj_model):
    run = simulate(MujocoPlant(mj_model), _Const(U_TRIM, fail_at=1.0), ConstantReference(), duration=3.0)
    assert run.status is RunStatus.CONTROLLER_ERROR and "boom" in run.reason and len(run.u) == 5
    run = simulate(MujocoPlant(mj_model), _Const(U_TRIM, interrupt_at=0.6), ConstantReference(), duration=3.0,
                   stop_on_interrupt=True)
    assert run.status is RunStatus.INTERRUPTED and len(run.u) == 3


def test_an_interrupt_ends_the_sinks_then_stops_a_caller_that_flies_many_runs(mj_model):
    ended = []

    class Sink:
        def begin(self, info): ...
        def record(self, step): ...
        def end(self, run): ended.append(run)

    with pytest.raises(KeyboardInterrupt):
        for _ in range(3):  # a sweep-like loop: the first interrupt must end the loop, not one run
            simulate(MujocoPlant(mj_model), _Const(U_TRIM, interrupt_at=0.6), ConstantReference(), duration=3.0,
                     sinks=[Sink()])
    assert len(ended) == 1 and ended[0].status is RunStatus.INTERRUPTED and len(ended[0].u) == 3


def test_a_ctrl_c_during_the_last_step_still_stops_the_caller(mj_model):
    class CtrlCAt(_Const):
        def step(self, x, ref, t):
            if abs(t - 0.8) < 1e-9:  # the last of five steps
                os.kill(os.getpid(), signal.SIGINT)
            return super().step(x, ref, t)

    with pytest.raises(KeyboardInterrupt):
        simulate(MujocoPlant(mj_model), CtrlCAt(U_TRIM), ConstantReference(), duration=1.0)
    run = simulate(MujocoPlant(mj_model), CtrlCAt(U_TRIM), ConstantReference(), duration=1.0,
                   stop_on_interrupt=True)
    assert run.status is RunStatus.INTERRUPTED and "last step" in run.reason and len(run.u) == 5


def test_a_duration_shorter_than_one_control_period_is_refused(mj_model):
    with pytest.raises(ValueError, match="at least one control period"):
        simulate(MujocoPlant(mj_model), _Const(U_TRIM), ConstantReference(), duration=0.1)


def test_a_non_finite_command_ends_the_run_before_it_reaches_the_physics(mj_model):
    run = simulate(MujocoPlant(mj_model), _Const(np.array([0.7, np.nan, 0.7, 0.7])), ConstantReference(),
                   duration=1.0)
    assert run.status is RunStatus.NAN_VALUE and "thrusts" in run.reason
    assert len(run.u) == 0 and np.all(np.isfinite(run.x))


def test_ts_must_be_a_multiple_of_the_physics_step(mj_model):
    with pytest.raises(ValueError, match="whole multiple"):
        simulate(MujocoPlant(mj_model), _Const(U_TRIM), ConstantReference(), ts=0.123, duration=1.0)


def test_letters_path_matches_the_course_step_times():
    path = LettersPath()
    np.testing.assert_allclose(path.step_times[1:], [3.357, 5.731, 8.105, 11.463, 13.141, 16.499, 18.177,
                                                      19.856, 21.535, 23.213, 29.928, 33.285, 36.643], atol=1e-3)
    np.testing.assert_allclose(path(0.0), [0, 1, 0, 0])
    np.testing.assert_allclose(path(20.0), [1.5, 0.5, 0.5, 0])
    np.testing.assert_allclose(path(50.0), [3.5, 1, 1, 0])


def test_distance_to_polyline():
    poly = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    d = distance_to_polyline(np.array([[0.5, 0.2], [2.0, 0.5], [-1.0, 0.0], [1.0, 0.5]]), poly)
    np.testing.assert_allclose(d, [0.2, 1.0, 1.0, 0.0])


def test_path_summary_measures_distance_to_the_letters(mj_model):
    x0 = np.zeros(12)
    x0[S.X] = 0.1  # hovering 0.1 m beside the first stroke of the M, which runs along x = 0
    run = simulate(MujocoPlant(mj_model), _Const(U_TRIM), LettersPath(), duration=1.0, x0=x0)
    assert run.summary()["path_rmse_m"] == pytest.approx(0.1, abs=1e-6)
