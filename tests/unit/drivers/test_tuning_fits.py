"""The tuning's identification fits and design (drivers/tuning.py) against the models that generate their data:
a digital P current regulator on an R-L winding, a friction law, an axis under current pulses; and the design's
closed loops against their targets (docs/tuning.md §3)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers import tuning as T


def test_the_winding_fit_recovers_r_and_l_from_a_p_only_current_step():
    r, ell, kp, h = 0.611, 0.119e-3, 0.3, 1e-4
    a = math.exp(-r / ell * h)
    demand = np.r_[np.zeros(8), np.full(100, 2.0), np.zeros(148)]
    i = np.zeros(demand.size)
    for k in range(demand.size - 1):   # the sample after step k is driven by the demand of step k + 1
        u = kp * (demand[k + 1] - i[k])
        i[k + 1] = a * i[k] + (1 - a) * u / r
    i_ma = np.round(i * 1000) / 1000       # the drive reports whole mA
    r_fit, l_fit = T.fit_winding(i_ma, demand, kp, h)
    assert abs(r_fit - r) / r < 0.01 and abs(l_fit - ell) / ell < 0.02


def test_a_current_record_that_is_no_winding_is_refused():
    with pytest.raises(T.TuningError, match="does not fit an R-L winding"):
        T.fit_winding(np.r_[0.0, -1.0, 1.0, -1.0, 1.0], np.r_[0.0, 1.0, 1.0, 1.0, 1.0], 0.3, 1e-4)


def test_the_friction_fit_separates_viscous_coulomb_and_a_constant_load():
    w = np.array([0.15, -0.15, 0.35, -0.35, 0.6, -0.6])
    tau = 0.05 * w + 0.08 * np.sign(w) + 0.01
    b, c, d = T.fit_friction(w, tau)
    assert (b, c, d) == pytest.approx((0.05, 0.08, 0.01), abs=1e-9)


def test_a_velocity_run_still_settling_gives_its_friction_torque_where_the_mean_current_does_not():
    # a PI velocity loop's slow tail: w = w0 (1 + 0.3 e^(-(t + 0.1)/0.04)) 0.1 s after its step, on J = 0.045, b = 0.05, c = 0.08 (the wrist)
    j, b, c, w0 = 0.045, 0.05, 0.08, 0.35
    t = np.arange(170) * 1e-3
    w = w0 * (1 + 0.3 * np.exp(-(t + 0.1) / 0.04))
    q = np.r_[0.0, np.cumsum(0.5 * (w[1:] + w[:-1]) * 1e-3)]
    tau = j * np.gradient(w, t) + b * w + c
    q_counts = np.round(q * 31_000) / 31_000             # one quadcount is 3.2e-5 rad at the wrist's joint
    speed, friction = T.steady_run(t, q_counts, tau, j)
    truth = float(np.mean(b * w[10:-11] + c))
    assert abs(speed - float(np.mean(w[10:-11]))) < 1e-3
    assert abs(friction - truth) < 0.004 * truth
    assert abs(float(np.mean(tau[10:-11])) - truth) > 4 * abs(friction - truth)   # what the mean torque alone reads


def test_the_inertia_fit_matches_the_position_of_the_axis_model():
    t = np.arange(170) * 1e-3
    torque = np.where(t < 0.05, 0.6, np.where(t < 0.1, -0.6, 0.0))
    q = T.simulate_axis(t, torque, 0.0448, 0.05, 0.08, 0.0)
    q_counts = np.round(q * 36180.0) / 36180.0     # quadcounts of the wrist
    j = T.fit_inertia(t, torque, q_counts, 0.05, 0.08, 0.0)
    assert abs(j - 0.0448) / 0.0448 < 0.01


def _soft_friction_axis(t, torque, inertia, viscous, coulomb, v_soft, n_sub=20):
    """An axis whose friction fades in below v_soft (c tanh(w / v_soft)): a gear's breakaway or MuJoCo's soft
    frictionloss constraint, not the ideal Coulomb the fits model."""
    q, v, out = 0.0, 0.0, np.empty_like(t)
    for k in range(t.size):
        out[k] = q
        if k + 1 < t.size:
            h = (t[k + 1] - t[k]) / n_sub
            for _ in range(n_sub):
                v += (torque[k] - viscous * v - coulomb * math.tanh(v / v_soft)) / inertia * h
                q += v * h
    return out


def test_the_moving_inertia_fit_is_blind_to_friction_near_rest_where_the_position_match_is_not():
    t = np.arange(170) * 1e-3
    torque = np.where(t < 0.05, 0.43, np.where(t < 0.1, -0.43, 0.0))    # the wrist's 0.2 A pulse pair
    q = _soft_friction_axis(t, torque, 0.0448, 0.05, 0.08, 0.1)
    q_counts = np.round(q * 36180.0) / 36180.0
    j_match = T.fit_inertia(t, torque, q_counts, 0.05, 0.08, 0.0)
    j_moving = T.fit_inertia_moving(t, torque, q_counts, 0.05, 0.08, 0.0)
    assert 0.03 < (0.0448 - j_match) / 0.0448 < 0.5        # the whole-pulse match reads soft friction as less J
    assert abs(j_moving - 0.0448) / 0.0448 < 0.02
    q_ideal = np.round(T.simulate_axis(t, torque, 0.0448, 0.05, 0.08, 0.0) * 36180.0) / 36180.0
    assert abs(T.fit_inertia_moving(t, torque, q_ideal, 0.05, 0.08, 0.0) - 0.0448) / 0.0448 < 0.02


def test_the_moving_inertia_fit_finds_coulomb_friction_with_j_from_the_two_halves_of_a_pulse_pair():
    t = np.arange(170) * 1e-3
    torque = np.where(t < 0.05, 0.43, np.where(t < 0.1, -0.43, 0.0))
    q = np.round(_soft_friction_axis(t, torque, 0.0448, 0.05, 0.08, 0.1) * 36180.0) / 36180.0
    j, c = T.fit_inertia_moving(t, torque, q, 0.05, None, 0.0)
    assert abs(j - 0.0448) / 0.0448 < 0.03 and abs(c - 0.08) / 0.08 < 0.1
    with pytest.raises(ValueError, match="separate"):         # one half only: J and c are not separable
        T.fit_inertia_moving(t[:45], torque[:45], q[:45], 0.05, None, 0.0)


def test_the_moving_inertia_fit_refuses_an_axis_that_did_not_move():
    t = np.arange(170) * 1e-3
    with pytest.raises(ValueError, match="hardly moved"):
        T.fit_inertia_moving(t, np.zeros(170), np.zeros(170), 0.05, 0.08, 0.0)


def test_an_axis_at_rest_sticks_while_the_torque_is_below_coulomb_friction():
    t = np.arange(100) * 1e-3
    q = T.simulate_axis(t, np.full(100, 0.079), 0.04, 0.05, 0.08, 0.0)
    assert np.all(q == 0.0)
    q2 = T.simulate_axis(t, np.full(100, 0.09), 0.04, 0.05, 0.08, 0.0)
    assert 0 < q2[-1] < 0.5 * 0.01 / 0.04 * 0.1 ** 2 * 1.01   # (0.09 - 0.08) / J accelerates it, no more


def test_step_metrics_of_a_known_second_order_response():
    zeta, wn = 0.5, 2 * math.pi * 10
    t = np.arange(0, 1.0, 1e-4)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    m = T.step_metrics(t, y, 0.0, 1.0)
    assert m["overshoot"] == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)), rel=1e-3)
    assert m["settling_s"] == pytest.approx(4 / (zeta * wn), rel=0.15)         # the 2 % rule of thumb
    assert 0.9 / wn < m["rise_s"] < 1.8 / wn


def test_the_design_places_the_loops_at_their_targets():
    motor = T.MotorData(torque_constant=0.0259, gear_ratio=111.0, gear_efficiency=0.75, counts_per_turn=512)
    ident = T.Identified(resistance=0.611, inductance=0.119e-3, inertia=0.0448, viscous=0.05, coulomb=0.08, offset=0.0)
    g = T.design(ident, T.Targets(position_bandwidth_hz=8.0, damping=0.7), motor)
    kp, ki, kd, kw, ka = g.si["position"]
    wn = math.sqrt(kp / ident.inertia)
    assert wn / (2 * math.pi) == pytest.approx(8.0, rel=1e-9)
    assert (kd + ident.viscous) / (2 * math.sqrt(kp * ident.inertia)) == pytest.approx(0.7, rel=1e-9)
    assert (kw, ka) == (ident.viscous, ident.inertia)
    # the designed velocity loop, simulated on the identified axis, crosses 63 % of a step near 1 / w_v
    t = np.arange(300) * 1e-3
    w = T.predict_velocity_step(t, 0.4, g, ident, motor)
    t63 = t[np.flatnonzero(w >= 0.63 * 0.4)[0]]
    assert 0.5 / (2 * math.pi * 20) < t63 < 2.0 / (2 * math.pi * 20)
    # and the current loop (pole cancellation) reaches 63 % within two samples of 1 / w_c
    i = T.predict_current_step(np.arange(100) * 1e-4, 0.0, 1.0, g, ident, 1e-4)
    t63 = np.flatnonzero(i >= 0.63)[0] * 1e-4
    assert abs(t63 - 1 / (2 * math.pi * 1000)) <= 2e-4
