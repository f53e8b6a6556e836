"""The analytic model: one definition for numpy and CasADi, course vs rigid kinematics."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.integrate

from quadsim import state as S
from quadsim.dynamics import dynamics, rk4_step


def _random_state(rng, scale=0.5):
    return rng.uniform(-scale, scale, S.NX)


def test_hover_is_an_equilibrium_at_mg_over_4kf(params):
    u = np.full(4, 8 * 9.81 / (4 * 28))
    np.testing.assert_allclose(dynamics(np.zeros(12), u, params), 0.0, atol=1e-12)


@pytest.mark.parametrize("kinematics", ["course", "rigid"])
def test_numpy_and_casadi_evaluate_the_same_function(params, rng, kinematics):
    x, u = ca.SX.sym("x", 12), ca.SX.sym("u", 4)
    f = ca.Function("f", [x, u], [dynamics(x, u, params, kinematics)])
    for _ in range(20):
        xv, uv = _random_state(rng), rng.uniform(0, 1.5, 4)
        np.testing.assert_allclose(np.asarray(f(xv, uv)).ravel(), dynamics(xv, uv, params, kinematics), atol=1e-12)


def test_translation_uses_body_z_of_rx_ry_rz(params, rng):
    for _ in range(10):
        x, u = _random_state(rng, 1.0), rng.uniform(0, 1.5, 4)
        r = S.euler_to_matrix(*x[S.ANGLES])
        expected = (28 * u.sum() * r[:, 2] - np.array([0, 0, 8 * 9.81])) / 8
        np.testing.assert_allclose(dynamics(x, u, params)[S.VEL], expected, atol=1e-12)


def test_inputs_are_clipped_to_the_rotor_limits_numerically(params):
    x = np.zeros(12)
    np.testing.assert_allclose(dynamics(x, np.full(4, 3.0), params), dynamics(x, np.full(4, 1.5), params))
    np.testing.assert_allclose(dynamics(x, np.full(4, -1.0), params), dynamics(x, np.zeros(4), params))


def test_rigid_euler_rates_reproduce_the_body_rates(params, rng):
    """R^T dR/dt must equal [omega]x for the rigid kinematics (checked by differentiating R)."""
    for _ in range(10):
        x = _random_state(rng, 0.8)
        theta_dot = dynamics(x, np.full(4, 0.7), params, "rigid")[S.ANGLES]
        h = 1e-6
        r_plus = S.euler_to_matrix(*(x[S.ANGLES] + h * theta_dot))
        r_minus = S.euler_to_matrix(*(x[S.ANGLES] - h * theta_dot))
        r = S.euler_to_matrix(*x[S.ANGLES])
        skew = r.T @ (r_plus - r_minus) / (2 * h)
        p, q, rr = x[S.OMEGA]
        np.testing.assert_allclose(skew, [[0, -rr, q], [rr, 0, -p], [-q, p, 0]], atol=1e-8)


def test_course_and_rigid_agree_at_level_attitude_and_differ_when_tilted(params):
    x = S.make_state(omega=(0.3, -0.2, 0.4))
    u = np.full(4, 0.7)
    np.testing.assert_allclose(dynamics(x, u, params, "course"), dynamics(x, u, params, "rigid"), atol=1e-14)
    x[S.BETA] = 0.3
    diff = dynamics(x, u, params, "course") - dynamics(x, u, params, "rigid")
    assert np.abs(diff[S.ANGLES]).max() > 0.05
    np.testing.assert_allclose(diff[[*range(0, 3), *range(6, 12)]], 0.0, atol=1e-14)


def test_euler_quaternion_roundtrip(rng):
    for _ in range(50):
        angles = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        r = S.euler_to_matrix(*angles)
        np.testing.assert_allclose(S.quat_to_matrix(S.matrix_to_quat(r)), r, atol=1e-12)
        np.testing.assert_allclose(S.matrix_to_euler(r), angles, atol=1e-10)
    x = rng.uniform(-1, 1, 12)
    np.testing.assert_allclose(S.state_from_mujoco(*S.state_to_mujoco(x)), x, atol=1e-12)


def test_rk4_is_fourth_order(params):
    x0 = S.make_state(omega=(0.2, -0.1, 0.3), angles=(0.1, -0.05, 0.2), velocity=(0.5, 0, -0.2))
    u = np.array([0.75, 0.68, 0.72, 0.7])
    exact = scipy.integrate.solve_ivp(lambda t, x: dynamics(x, u, params, "rigid"), (0, 0.2), x0,
                                      rtol=1e-12, atol=1e-13, method="DOP853").y[:, -1]

    def err(n):
        x = x0.copy()
        for _ in range(n):
            x = rk4_step(x, u, params, 0.2 / n, "rigid")
        return np.abs(x - exact).max()

    ratio = err(1) / err(2)
    assert 10 < ratio < 40  # 2**4 = 16 for a fourth-order method
