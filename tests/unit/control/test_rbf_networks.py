"""The RBF networks of ch. 5 and 6 (control/laws.py RBFIntention) examined: with every centre mu_i the same, as the
thesis gives them, the p-node network is one node at p times the rate, an integrator of f (nothing is
approximated); the grid over the visited region is a network of 27 distinct nodes."""
from __future__ import annotations

import numpy as np
import pytest

from control.laws import RBFIntention
from experiments import cases
from experiments.fastpath import run_trials
from control import model as cm
from sim.arm_plant import ArmSim


def test_the_one_centre_network_is_one_node_at_p_times_the_rate():
    rng = np.random.default_rng(4)
    ten, one = RBFIntention(0.01, 0.3, nodes=10, width=1.0), RBFIntention(0.1, 0.3, nodes=1, width=1.0)
    for _ in range(2000):
        r = rng.normal(0.0, 0.5, 3)
        assert ten.value(0.0, r) == pytest.approx(one.value(0.0, r), abs=1e-12)
        f = rng.normal(0.0, 0.2)
        ten.update(0.0, r, f, 0.01, 1e-3)
        one.update(0.0, r, f, 0.1, 1e-3)
    assert abs(ten.value(0.0, np.zeros(3)) - 0.3) > 1e-3          # it did learn something


def test_on_the_ch5_circle_the_thesis_network_and_one_node_at_ten_times_alpha_give_the_same_force():
    forces = []
    for change in ({}, {"tuning.nodes": 1, "tuning.alpha": 0.6}):
        with cases.overrides({"ch5-circle": {"trial_s": 3.0, **change}}):
            c = cases.get("ch5-circle")
            law = cases.build_law(c, "intention_impedance", cm.load(c.plant))
            (tr,) = run_trials(ArmSim(c.plant), law, c.environment(), c.trial_s, 1)
        forces.append(tr.f)
    assert np.max(np.abs(forces[0])) > 1e-3                      # the person pushed
    assert np.max(np.abs(forces[0] - forces[1])) < 1e-9


def test_the_grid_covers_the_region_from_the_start_and_bad_spans_are_refused():
    net = RBFIntention(0.06, 0.4, spans=(0.05, 0.1, 0.01))
    assert net.mu.shape == (27, 3) and len({tuple(m) for m in net.mu}) == 27
    assert np.allclose(net.mu.min(axis=0), [-0.05, 0.3, -0.01]) and np.allclose(net.mu.max(axis=0), [0.05, 0.5, 0.01])
    assert net.value(0.0, np.array([0.0, 0.4, 0.0])) == pytest.approx(0.4)   # x_h_hat = x at the start
    assert net.value(0.0, np.array([0.03, 0.45, -0.005])) == pytest.approx(0.4)  # w(0) = 0: no jump with r
    net.update(0.0, np.array([0.0, 0.45, 0.0]), 1.0, 0.06, 1e-3)
    s = net.s(np.array([0.0, 0.45, 0.0]))
    assert net.value(0.0, np.array([0.0, 0.45, 0.0])) == pytest.approx(0.4 - 0.06e-3 * float(s @ s))
    with pytest.raises(ValueError, match=r"three positive half-ranges of \(f, x, x'\), got \[0.05, 0.0, 0.01\]"):
        RBFIntention(0.06, 0.4, spans=(0.05, 0.0, 0.01))
