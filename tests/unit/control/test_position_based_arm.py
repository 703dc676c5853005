"""The position-based arm's inner loop (control/arm.py, Fig. 6.1, (6.28)-(6.30)): its linear part, one matrix product
per sample, against the equations written out one by one."""
import numpy as np
import pytest

from control import model as cm
from control.arm import DerivativeFilter, PositionBasedArm
from control.interface import Obs
from control.laws import ZeroForceAdaptive


def _filter_step_by_hand(x, v, u, w, dt):
    """One step of semi-implicit Euler of x'' = w^2 (u - x) - 2 w x': x, x', x''."""
    a = w * w * (u - x) - 2.0 * w * v
    v = v + dt * a
    return x + dt * v, v, a


def _filter_by_hand(u_seq, w, dt):
    """The recursion from rest at the first sample."""
    x, v, out = np.array(u_seq[0], float), np.zeros_like(u_seq[0], dtype=float), []
    for u in u_seq:
        x, v, a = _filter_step_by_hand(x, v, u, w, dt)
        out.append((x, v, a))
    return out


def test_the_derivative_filter_is_its_semi_implicit_euler_recursion():
    rng = np.random.default_rng(3)
    u_seq = np.cumsum(rng.normal(0, 0.01, (400, 2)), axis=0) + 0.4
    f = DerivativeFilter(w=60.0)
    for got, want in zip((f.step(u, 1e-3) for u in u_seq), _filter_by_hand(u_seq, 60.0, 1e-3)):
        for g, w_ in zip(got, want):
            np.testing.assert_allclose(g, w_, rtol=1e-12, atol=1e-12)
    assert np.abs(want[2]).max() > 1.0   # the comparison is of a moving signal, not of zeros


def test_the_reference_map_gives_the_inner_loops_equations():
    """[q_d, q_d', q_d'', e, q_r', q_r'', K_D s, Gamma dt s] of one product against (6.28)-(6.30) term by term."""
    rm = cm.load("planar2_ch6")
    arm = PositionBasedArm(rm, {0: ZeroForceAdaptive(gamma=0.01, cancel_impedance=True)}, lam=30.0, k_d=5.0,
                           gamma=2.0)
    arm.start_trial(1, 10, 1e-3)
    R = arm.reference_map(DerivativeFilter(w=60.0).transition(1e-3))
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, xd, u, q, v = rng.uniform(-2, 2, (5, 2))
        q_d, dq_d, ddq_d = _filter_step_by_hand(x, xd, u, 60.0, 1e-3)
        e = q - q_d
        v_r = dq_d - 30.0 * e
        a_r = ddq_d - 30.0 * (v - dq_d)
        s = v - v_r
        got = R @ np.array([x, xd, u, q, v])
        for g, want in zip(got, (q_d, dq_d, ddq_d, e, v_r, a_r, 5.0 * s, 2.0e-3 * s)):
            np.testing.assert_allclose(g, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("leakage", [0.0, 0.5])
def test_held_still_the_arm_commands_nothing_and_a_velocity_moves_its_estimate_by_the_adaptation_law(leakage):
    """With no force the outer law holds x_d = x(0), so q_d stays at q(0): held there, s = 0 every sample, tau is
    the prediction Y theta_hat = 0 and theta_hat stays 0. A velocity q' then gives s = q' (q_d' = e = 0), so
    tau = -K_D q' and theta_hat moves by -Gamma dt Y^T q' (6.28)-(6.30)."""
    rm = cm.load("planar2_ch6")
    arm = PositionBasedArm(rm, {0: ZeroForceAdaptive(gamma=0.01, cancel_impedance=True)}, k_d=5.0, gamma=2.0)
    arm.leakage = leakage
    arm.start_trial(1, 10, 1e-3)
    q = np.array([0.3, 1.2])
    x, _, J = cm.ee_kinematics(rm, rm.data(), q)
    for i in range(5):
        tau = arm.step(Obs(i, i * 1e-3, q, np.zeros(2), x, np.zeros(2), np.zeros(2)))
        np.testing.assert_allclose(tau, 0.0, atol=1e-9)
    assert np.abs(arm.data.theta).max() < 1e-12
    np.testing.assert_allclose(arm.data.q_d, q, atol=1e-12)
    v = np.array([0.2, -0.1])
    tau = arm.step(Obs(5, 5e-3, q, v, x, J @ v, np.zeros(2)))
    np.testing.assert_allclose(tau, -5.0 * v, rtol=1e-9)
    step = -2.0 * 1e-3 * (arm.data.Y.T @ v)
    assert np.abs(step).max() > 1e-5
    np.testing.assert_allclose(arm.data.theta, step, rtol=1e-9, atol=1e-15)
    theta1 = arm.data.theta.copy()
    arm.step(Obs(6, 6e-3, q, v, x, J @ v, np.zeros(2)))   # the same state: the same Y and s = q'
    np.testing.assert_allclose(arm.data.theta, theta1 + step - leakage * 1e-3 * theta1, rtol=1e-9, atol=1e-15)
