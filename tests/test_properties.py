"""Property-based tests (hypothesis, derandomized so that every run tries the same cases).

- Random feasible starts: the linear closed loop keeps every constraint and stays feasible.
- Random plant perturbations (mass and inertia +-30 %, a bias the rotors can carry): the
  offset-free controller reaches the held reference, or the run ends with a clear status.
- Random byte damage to a log: the reader recovers what is complete or raises LogError.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from controllers.offset_free import OffsetFreeMPC
from controllers.subsystem_mpc import SubsystemMPC, closed_loop
from quadsim import state as S
from quadsim.cli.common import nominal_quad
from quadsim.errors import QuadsimError
from quadsim.log import LogError, read_log, write_run
from quadsim.plants import Disturbance, MujocoPlant, check_can_hover
from quadsim.references import ConstantReference
from quadsim.runner import RunStatus, simulate

# Bounded time: derandomized (the same examples every run), no per-example deadline (the machine
# is shared), a fixed number of examples per property.
PROPERTY = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def examples(n: int) -> settings:
    """PROPERTY with n examples."""
    return settings(PROPERTY, max_examples=n)


@functools.cache
def _subsystem_mpc(name: str) -> SubsystemMPC:
    return SubsystemMPC(nominal_quad().decompose(0.2)[name])


# Start boxes wide enough that some draws are infeasible (those are discarded, not flown).
START_BOX = {"x": (0.3, 0.035, 1.0, 3.0), "y": (0.3, 0.035, 1.0, 3.0), "z": (1.0, 3.0), "yaw": (1.0, 3.14)}


@pytest.mark.parametrize("name", ["x", "y", "z", "yaw"])
@examples(25)
@given(data=st.data())
def test_linear_closed_loop_from_any_feasible_start_keeps_every_constraint(name, data):
    mpc = _subsystem_mpc(name)
    box = START_BOX[name]
    x0 = np.array([data.draw(st.floats(-b, b, allow_nan=False), label=f"x0[{i}]") for i, b in enumerate(box)])
    reference = data.draw(st.floats(-2.0, 2.0), label="reference")
    assume(mpc.is_feasible(x0, reference))
    xs, us, sols = closed_loop(mpc, x0, r=reference, steps=30)
    lim = mpc.limits
    assert not any(s.fallback for s in sols), [s.status for s in sols if s.fallback]
    assert np.all(us >= lim.u_min - 1e-9) and np.all(us <= lim.u_max + 1e-9)
    assert np.all(xs >= np.array(lim.x_min) - 1e-8) and np.all(xs <= np.array(lim.x_max) + 1e-8)


@functools.cache
def _offset_free() -> OffsetFreeMPC:
    return OffsetFreeMPC(nominal_quad())


TARGET = (0.5, -0.5, 0.5, 0.2)


@examples(12)
@given(mass=st.floats(0.7, 1.3), inertia=st.floats(0.7, 1.3), bias=st.floats(-0.15, 0.15))
def test_offset_free_reaches_the_held_reference_on_a_perturbed_plant_or_says_why(mass, inertia, bias):
    plant = MujocoPlant(disturbance=Disturbance(bias=bias, mass_scale=mass, inertia_scale=inertia))
    try:
        check_can_hover(plant)
    except QuadsimError:
        assume(False)  # refused before flying, as quadsim fly would (tested elsewhere)
    run = simulate(plant, _offset_free(), ConstantReference(TARGET), duration=25.0)
    event(run.status.value)
    if run.status is RunStatus.COMPLETE:
        final = run.x[-1][[S.X, S.Y, S.Z, S.GAMMA]]
        np.testing.assert_allclose(final, TARGET, atol=2e-3)
        # The estimate explains the offset: the bias plus the weight change, in z-input units
        # (thrust per rotor): hovering needs u_trim + v + bias = s m g / sum(kF), and the model
        # holds height with v + d = 0, so d = bias - (s - 1) m g / sum(kF).
        p = nominal_quad().params
        expected = bias - (mass - 1.0) * p.mass * p.gravity / float(np.sum(p.thrust_gain))
        assert run.d_hat[-1] == pytest.approx(expected, abs=1e-3)
    else:
        # A heavier or weaker quad may need more than the z input bound: a clear status.
        assert run.status is RunStatus.INFEASIBLE and "target" in run.reason, run.reason


@functools.cache
def _log_bytes(tmp_root: str) -> bytes:
    from pathlib import Path

    run = simulate(MujocoPlant(), _offset_free(), ConstantReference(TARGET), duration=2.0)
    return write_run(run, Path(tmp_root) / "intact.mcap").read_bytes()


@examples(60)
@given(data=st.data())
def test_damaged_logs_are_recovered_or_refused_with_a_log_error(data, tmp_path_factory):
    root = tmp_path_factory.getbasetemp()
    intact = _log_bytes(str(root))
    damaged = bytearray(intact)
    kind = data.draw(st.sampled_from(["flip bytes", "truncate", "zero a block"]), label="damage")
    if kind == "flip bytes":
        for _ in range(data.draw(st.integers(1, 8), label="bytes")):
            i = data.draw(st.integers(0, len(damaged) - 1), label="offset")
            damaged[i] ^= data.draw(st.integers(1, 255), label="xor")
    elif kind == "truncate":
        damaged = damaged[: data.draw(st.integers(0, len(damaged) - 1), label="length")]
    else:
        start = data.draw(st.integers(0, len(damaged) - 1), label="start")
        length = data.draw(st.integers(1, 4096), label="length")
        damaged[start:start + length] = bytes(len(damaged[start:start + length]))
    path = root / "damaged.mcap"
    path.write_bytes(bytes(damaged))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = read_log(path)
    except LogError as exc:
        assert str(exc).strip() and "\n" not in str(exc)
        return
    run = log.run
    # Whatever is returned is a consistent, possibly shorter, flight.
    assert len(run.x) == len(run.u) + 1 == len(run.t) or (len(run.t) == 0 and len(run.u) == 0)
    assert len(run.diagnostics) == len(run.u)
    if bytes(damaged) != intact and not log.complete:
        assert log.recovery
