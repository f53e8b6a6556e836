"""Trim, linearization, decomposition and ZOH discretization against the course's numbers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from quadsim import state as S
from quadsim.errors import TrimError
from quadsim.quad import Quad, c2d


def test_trim_is_found_numerically(quad):
    x_s, u_s = quad.trim()
    np.testing.assert_allclose(x_s, 0.0)
    np.testing.assert_allclose(u_s, 8 * 9.81 / (4 * 28), atol=1e-10)
    assert u_s[0] == pytest.approx(0.70071, abs=5e-6)


def test_trim_at_another_position_and_yaw_has_the_same_thrust(quad):
    x = S.make_state(angles=(0, 0, 0.7), position=(1, 2, 3))
    np.testing.assert_allclose(quad.trim(x)[1], 8 * 9.81 / 112, atol=1e-10)


def test_trim_with_a_payload_too_heavy_is_refused(mj_model):
    # 4 rotors x 28 x 1.5 = 168 of thrust lift at most 168 / 9.81 = 17.1 kg.
    Quad(mj_model, payload=9.0).trim()
    with pytest.raises(TrimError, match="gravity needs"):
        Quad(mj_model, payload=9.2).trim()


def test_hover_linearization_has_the_course_entries(quad):
    a, b = quad.linearize()
    expected_a = np.zeros((12, 12))
    expected_a[3:6, 0:3] = np.eye(3)
    expected_a[S.X_DOT, S.BETA] = 9.81
    expected_a[S.Y_DOT, S.ALPHA] = -9.81
    expected_a[9:12, 6:9] = np.eye(3)
    np.testing.assert_allclose(a, expected_a, atol=1e-12)
    expected_b = np.zeros((12, 4))
    expected_b[0] = [0, 0.56, 0, -0.56]
    expected_b[1] = [-0.56, 0, 0.56, 0]
    expected_b[2] = np.array([1, -1, 1, -1]) * 11 / 15
    expected_b[S.Z_DOT] = 3.5
    np.testing.assert_allclose(b, expected_b, atol=1e-12)


def test_decomposition_matches_the_course_table(quad):
    subs = quad.decompose(ts=0.2)
    assert list(subs) == ["x", "y", "z", "yaw"]
    one_based = {name: tuple(i + 1 for i in s.states) for name, s in subs.items()}
    assert one_based == {"x": (2, 5, 7, 10), "y": (1, 4, 8, 11), "z": (9, 12), "yaw": (3, 6)}
    np.testing.assert_allclose(subs["x"].B.ravel(), [1.12, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(subs["y"].B.ravel(), [1.12, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(subs["z"].B.ravel(), [14, 0], atol=1e-12)
    np.testing.assert_allclose(subs["yaw"].B.ravel(), [-44 / 15, 0], atol=1e-12)
    np.testing.assert_allclose(subs["x"].A, [[0, 0, 0, 0], [1, 0, 0, 0], [0, 9.81, 0, 0], [0, 0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(subs["y"].A, [[0, 0, 0, 0], [1, 0, 0, 0], [0, -9.81, 0, 0], [0, 0, 1, 0]], atol=1e-12)
    # Each output row picks the tracked position / yaw.
    assert S.STATE_NAMES[subs["x"].states[int(np.argmax(subs["x"].C))]] == "x"
    assert S.STATE_NAMES[subs["yaw"].states[int(np.argmax(subs["yaw"].C))]] == "gamma"


def test_zoh_discretization_matches_the_derived_values(quad):
    subs = quad.decompose(ts=0.2)
    # ZOH of a double integrator with gain k: Bd = k (Ts, Ts^2/2).
    np.testing.assert_allclose(subs["z"].Bd.ravel(), [2.8, 0.28], atol=1e-12)
    np.testing.assert_allclose(subs["yaw"].Bd.ravel(), [-0.58667, -0.058667], atol=1e-5)
    # The x chain: 1.12 * (Ts, Ts^2/2, 9.81 Ts^3/6, 9.81 Ts^4/24).
    np.testing.assert_allclose(subs["x"].Bd.ravel(), 1.12 * np.array([0.2, 0.02, 9.81 * 0.008 / 6, 9.81 * 0.0016 / 24]),
                               rtol=1e-12)
    np.testing.assert_allclose(subs["z"].Ad, [[1, 0], [0.2, 1]], atol=1e-12)
    assert subs["x"].ts == 0.2


def test_c2d_agrees_with_scipy_signal_discretization(quad, rng):
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    ad, bd = c2d(a, b, 0.1)
    ad_ref, bd_ref, *_ = scipy.signal.cont2discrete((a, b, np.eye(3), np.zeros((3, 1))), 0.1, method="zoh")
    np.testing.assert_allclose(ad, ad_ref, atol=1e-12)
    np.testing.assert_allclose(bd, bd_ref, atol=1e-12)
    np.testing.assert_allclose(ad, scipy.linalg.expm(a * 0.1), atol=1e-12)


def test_subsystem_inputs_recompose_the_full_linear_model(quad):
    """Driving each subsystem separately equals driving the full model with u = sum T_i' v_i."""
    a, b = quad.linearize()
    subs = quad.decompose(ts=None)
    v = {"x": 0.1, "y": -0.2, "z": 0.05, "yaw": 0.15}
    x = np.linspace(-0.3, 0.3, 12)
    du = sum(subs[n].direction * v[n] for n in subs)
    full = a @ x + b @ du
    for name, s in subs.items():
        idx = list(s.states)
        np.testing.assert_allclose(full[idx], s.A @ x[idx] + s.B.ravel() * v[name], atol=1e-12)
