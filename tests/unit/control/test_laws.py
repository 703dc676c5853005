"""The wrist laws of control/laws.py against closed forms and simple closed loops (an ideal position drive and the
thesis's limb), with two-sided bounds."""
from __future__ import annotations

import math

import numpy as np
import pytest

from control.interface import Observation
from control.laws import ImpedanceFilter, ImpedanceZeroStiffness, IntentionImpedance, ZeroForceAdaptive, make_law
from control.signals import low_pass, norm, smooth_sign, spectral_norm, spectral_norm_sq


def test_impedance_filter_is_the_exact_zero_order_hold_solution():
    """f' of (6.2) for a constant f: with G_x = 0, f'(t) = f/C (t - M/C (1 - e^{-C t / M})); with G_x > 0 it settles at
    f / G_x. The exact discretisation matches the closed form at every sample."""
    m, c, f, dt = 0.01, 0.8, 0.3, 1e-3
    flt = ImpedanceFilter(m, c, 0.0)
    for k in range(1, 2001):
        y = flt.step(f, dt)
        t = k * dt
        exact = f / c * (t - m / c * (1 - math.exp(-c * t / m)))
        assert y == pytest.approx(exact, rel=1e-9, abs=1e-12)
    stiff = ImpedanceFilter(m, c, 20.0)
    ys = [stiff.step(f, dt) for _ in range(3000)]
    assert ys[-1] == pytest.approx(f / 20.0, rel=1e-6)
    assert 0 < ys[10] < f / 20.0   # rises from 0 (no overshoot at this damping: C^2 > 4 M G)


def test_impedance_filter_refuses_a_model_that_is_not_passive():
    with pytest.raises(ValueError, match="M_x > 0"):
        ImpedanceFilter(0.0, 0.8, 0.0)
    with pytest.raises(ValueError, match="C_x >= 0"):
        ImpedanceFilter(0.01, -1.0, 0.0)


def test_zero_stiffness_impedance_moves_away_from_the_push():
    """x_d = x_0 - f' (6.1): a push of the human (f < 0 in the thesis's sign) moves the demand forward, at the rate
    -f / C_x once the inertial transient has passed."""
    law = ImpedanceZeroStiffness(rest_position=0.2)
    f, dt = -0.1, 1e-3
    outs = [law.step(Observation(t=k * dt, x=0.2, x_dot=0.0, f=f), dt) for k in range(1000)]
    rate = (outs[-1].x_d - outs[-2].x_d) / dt
    assert rate == pytest.approx(-f / law.C_x, rel=1e-3)
    assert outs[0].x_0 == 0.2 and outs[-1].x_d > 0.2 + 0.1
    law.reset()
    assert law.step(Observation(0.0, 0.2, 0.0, 0.0), dt).x_d == 0.2


def _closed_loop(law, k_h=5.0, c_h=0.1, x_h=0.5, seconds=20.0, dt=1e-3):
    """An ideal position drive (x = x_d one sample later) and the limb f = C_h x' + K_h (x - x_h), robot on human."""
    x, v, f_hist = 0.0, 0.0, []
    for k in range(int(seconds / dt)):
        f = c_h * v + k_h * (x - x_h)
        out = law.step(Observation(t=k * dt, x=x, x_dot=v, f=f), dt)
        v, x = (out.x_d - x) / dt, out.x_d
        f_hist.append(f)
    return x, np.array(f_hist)


def test_zero_force_regulation_brings_the_force_to_zero_and_the_wrist_to_the_intention():
    """(6.4)-(6.8) with a constant intention (Theorem 7): |f| falls to well below 1 % of its start and stays there,
    x -> x_h."""
    x, f = _closed_loop(ZeroForceAdaptive(gamma=0.06))
    assert abs(f[0]) == pytest.approx(2.5)
    assert np.abs(f[-5000:]).max() < 0.01 * abs(f[0])
    assert x == pytest.approx(0.5, abs=0.01)


def test_zero_force_parameters_are_checked():
    with pytest.raises(ValueError, match="gamma must be positive"):
        ZeroForceAdaptive(gamma=0.0)
    with pytest.raises(ValueError, match="intention must be one of constant, periodic, rbf"):
        ZeroForceAdaptive(intention="psychic")


def test_intention_law_follows_the_hand():
    """(5.3)-(5.9) on the wrist: the estimated intention drives the demand toward x_h; the force falls."""
    x, f = _closed_loop(IntentionImpedance(), seconds=30.0)
    assert abs(f[-1]) < 0.2 * abs(f[0])
    assert 0.3 < x < 0.7


def test_make_law_names_what_it_knows():
    assert isinstance(make_law("zero_force", gamma=0.1), ZeroForceAdaptive)
    with pytest.raises(ValueError, match=r"unknown control law 'pid' \(known: impedance, zero_force, intention, impedance_learning\)"):
        make_law("pid")
    with pytest.raises(ValueError, match=r"law 'impedance' has no parameter\(s\) K_x"):
        make_law("impedance", K_x=1.0)


@pytest.mark.parametrize("shape", [(2, 22), (2, 3), (2, 2), (3, 2), (22, 2), (3, 3), (6, 6), (1, 5)])
def test_the_spectral_norm_equals_the_svds(shape):
    """The closed form of two rows or columns, and the SVD's path for the rest, against numpy's SVD norm: on random
    matrices over twelve decades, rank-one ones, and zero."""
    rng = np.random.default_rng(len(shape) * 100 + shape[0] * 10 + shape[1])
    cases = [rng.normal(size=shape) * 10.0 ** rng.uniform(-6, 6) for _ in range(300)]
    cases += [np.outer(rng.normal(size=shape[0]), rng.normal(size=shape[1])) for _ in range(30)]   # rank one
    for a in cases:
        ref = np.linalg.norm(a, 2)
        assert abs(spectral_norm_sq(a) - ref ** 2) <= 1e-13 * ref ** 2, a
        assert abs(spectral_norm(a) - ref) <= 1e-13 * ref, a
    assert spectral_norm_sq(np.zeros(shape)) == 0.0


@pytest.mark.parametrize("shape", [(2,), (3,), (7,), (2, 2, 5), (6, 3)])
def test_the_norm_is_numpys_to_the_bit(shape):
    """signals.norm is the float np.linalg.norm gives (the laws' results do not change with it): vectors over twelve
    decades, the NN law's 3-D tables, a transposed (non-contiguous) view, zero."""
    rng = np.random.default_rng(sum(shape))
    for _ in range(300):
        a = rng.normal(size=shape) * 10.0 ** rng.uniform(-6, 6)
        assert norm(a) == np.linalg.norm(a) and norm(a.T) == np.linalg.norm(a.T)
    assert norm(np.zeros(shape)) == 0.0


def test_smooth_sign_and_low_pass():
    assert smooth_sign(0.0, 0.1) == 0.0 and smooth_sign(1.0, 0.1) == pytest.approx(1.0, abs=1e-8)
    assert smooth_sign(-0.05, 0.1) == pytest.approx(math.tanh(-0.5))
    assert smooth_sign(-3.0, 0.0) == -1.0
    np.testing.assert_allclose(smooth_sign(np.array([-1.0, 0.0, 1.0]), np.array([0.5, 0.5, 2.0])),
                               np.tanh([-2.0, 0.0, 0.5]))
    np.testing.assert_array_equal(smooth_sign(np.array([-2.0, 3.0]), 0.0), [-1.0, 1.0])
    assert low_pass(0.0, 1.0, 0.0, 1e-3) == 1.0
    y = 0.0
    for _ in range(1000):   # one time constant of a 1/(2 pi) Hz filter per second
        y = low_pass(y, 1.0, 1.0 / (2 * math.pi), 1e-3)
    assert y == pytest.approx(1 - math.exp(-1.0), rel=1e-9)
