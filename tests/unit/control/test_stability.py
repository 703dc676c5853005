"""The sampled-data limits of control/stability.py against independent oracles (the roots of the loops'
characteristic polynomials, the filter's own code, a transfer function with a known crossover) and against the
thesis's laws on the simulated arms: inside a limit the law converges, beyond it the run diverges; the case
builder refuses a configuration beyond it in one line; every shipped case is inside."""
import dataclasses
import math

import numpy as np
import pytest

from control import learning as L
from control import model as cm
from control import stability
from control.arm import DerivativeFilter
from experiments import cases
from experiments.fastpath import run_trials


def _spectral_radius_delayed_euler(a_dt: float, delay: int) -> float:
    """x(k+1) = x(k) - a dt x(k - d): the roots of z^(d+1) - z^d + a dt."""
    return float(np.abs(np.roots([1.0, -1.0] + [0.0] * (delay - 1) + [a_dt] if delay else [1.0, a_dt - 1.0])).max())


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_the_delayed_euler_bound_is_where_the_characteristic_roots_leave_the_unit_circle(delay):
    bound = stability.euler_bound(delay)
    assert _spectral_radius_delayed_euler(0.98 * bound, delay) < 1.0 < _spectral_radius_delayed_euler(1.02 * bound, delay)
    assert stability.euler_bound(0) == pytest.approx(2.0) and stability.euler_bound(1) == pytest.approx(1.0)


def _filter_peak(w_dt: float, steps: int = 3000) -> float:
    f = DerivativeFilter(w=w_dt / 1e-3)
    f.step(np.zeros(1), 1e-3)
    return max(float(np.abs(f.step(np.ones(1), 1e-3)[0]).max()) for _ in range(steps))


def test_the_inner_loops_derivative_filter_diverges_just_past_its_bound():
    """control/arm.py's filter itself: a unit step settles at 0.95 of w dt's bound and grows at 1.05."""
    assert _filter_peak(0.95 * stability.FILTER_BOUND) < 2.0
    assert _filter_peak(1.05 * stability.FILTER_BOUND) > 1e3


def test_the_phase_crossover_gain_of_a_known_loop():
    """a / (s (1 + s/p)^2): the phase reaches -180 deg at w = p, where |G| = 1/2, so a_max = 2 p."""
    p = 40.0
    a_max, w_c = stability.phase_crossover_gain(lambda s: 1.0 / (1.0 + s / p) ** 2)
    assert w_c == pytest.approx(p, rel=1e-6) and a_max == pytest.approx(2.0 * p, rel=1e-6)
    assert stability.phase_crossover_gain(lambda s: 1.0 / (1.0 + s / p)) == (math.inf, math.inf)


def _ch2_law_with_gain(k_fb: float):
    c = cases.get("ch2-free-rig")
    rm = cases.law_model(c)
    law = cases.build_law(c, "learning_regressor", rm, 1e-3, delay=1)
    law.k_fb = k_fb       # the law itself is not guarded: only the case builder is
    return c, law


def test_the_impedance_error_feedback_with_the_rigs_delay_converges_inside_its_bound_and_diverges_beyond():
    """(2.22)'s K z_bar on the ch. 2 arm, one sample of command delay, explicit (run_trials delay=1): K dt / m_min
    at 0.7 of the bound (m_min over the workspace) stays bounded; at 1.3 of it with the arm's own smallest inertia at
    its start (the arm does not leave it before the loop has diverged) the run diverges."""
    c = cases.get("ch2-free-rig")
    rm = cases.law_model(c)
    m_min = L.min_inertia(rm)
    m_start = float(np.linalg.eigvalsh(cm.mass_matrix(rm, rm.data(), np.array(cases._q_start(c.plant)))).min())
    bound = stability.euler_bound(1)
    _, law = _ch2_law_with_gain(0.7 * bound * m_min / 1e-3)
    tr = run_trials(cases.plant(c, 1e-3), law, c.environment(), 0.5, 1, delay=1)[0]
    stable_peak = float(np.abs(tr.tau).max())
    assert stable_peak < 1.0 and np.abs(tr.v).max() < 5.0     # the move itself peaks at ~1.3 rad/s
    _, law = _ch2_law_with_gain(1.3 * bound * m_start / 1e-3)
    try:   # it grows by ~1.14 per sample until the flailing arm's inertia changes (measured peak ~2e3 N m)
        tr = run_trials(cases.plant(c, 1e-3), law, c.environment(), 0.5, 1, delay=1)[0]
        grew = float(np.abs(tr.tau).max()) > 1e3 * stable_peak
    except FloatingPointError:
        grew = True
    assert grew


def _ch6_run(gamma: float):
    c = cases.get("ch6-p2p")
    rm = cases.law_model(c)
    law = cases.build_law(c, "zero_force_p2p", rm)
    law.outer[0] = dataclasses.replace(law.outer[0], gamma=gamma)
    return run_trials(cases.plant(c), law, c.environment(), 3.0, 1)[0]


def test_the_intention_estimate_through_the_inner_loop_converges_inside_its_limit_and_diverges_beyond():
    """(6.8) on the ch. 6 arm: the sampled bound (gamma K_h dt < 2, gamma < 40 m/N) is far off; the loop through the
    inner loop's lag sets a_max (27 1/s, gamma 0.54 m/N). At 0.8 a_max the force goes to zero; at 1.5 a_max the run
    diverges (measured: converges at gamma 0.6, diverges at 0.7, so the model is 11-30 % conservative)."""
    c = cases.get("ch6-p2p")
    rm = cases.law_model(c)
    loop = next(lp for lp in cases.sampled_loops(c, cases.build_law(c, "zero_force_p2p", rm), rm, c.dt)
                if lp.name == "intention estimate through the inner loop")
    k_h = c.environment.k_h
    gamma_max = cases.CH6_GAMMA / loop.product          # the loop's a / a_max is linear in gamma
    assert 0.45 < gamma_max < 0.65
    tr = _ch6_run(0.8 * gamma_max)
    f = tr.f[:, 0]
    assert np.sqrt(np.mean(f[-1000:] ** 2)) < 0.01 * np.sqrt(np.mean(f[:1000] ** 2))
    with pytest.raises(FloatingPointError):
        _ch6_run(1.5 * gamma_max)
    assert 2.0 / (k_h * c.dt) > 50 * gamma_max           # the sampled bound alone would allow it


def test_the_case_builder_refuses_a_law_beyond_a_limit_in_one_line():
    c = cases.varied(cases.get("ch6-p2p"), {"environment.k_h": 3000.0})
    with pytest.raises(ValueError, match=r"case ch6-p2p, law zero_force_p2p at dt = 0.001 s: the intention estimate "
                                         r"through the inner loop of zero_force_p2p, \(6.8\), has a / a_max") as err:
        cases.build_law(c, "zero_force_p2p", cases.law_model(c))
    assert "\n" not in str(err.value) and "lower gamma below" in str(err.value)
    c = cases.varied(cases.get("ch2-free-rig"), {"tuning.k_fb": 5.0})
    with pytest.raises(ValueError, match=r"impedance-error feedback K z_bar of learning_regressor, \(2.22\), has a dt = "
                                         r"2\.\d+ >= 1"):
        cases.build_law(c, "learning_regressor", cases.law_model(c), 0.00125, delay=1)
    cases.build_law(c, "learning_regressor", cases.law_model(c))      # on the fast path the simulator integrates it


def test_every_shipped_case_is_inside_its_limits_on_the_fast_path_and_on_the_rig():
    for name, c in cases.CASES.items():
        rig = name.endswith("-rig")
        rm = cases.law_model(c)
        for law in c.laws:
            cases.build_law(c, law, rm, 0.00125 if rig else c.dt, delay=1 if rig else 0)
