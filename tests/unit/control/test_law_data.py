"""Every law keeps what it learns in `law.data` and nothing else changes while it runs (control/interface.py):
the same run from a fresh `data` repeats to the bit, a run that continues from the learned data does not, and a
snapshot of `data` put back reproduces the continuation. Two-sided for outer and arm laws alike."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from control import model as cm
from control.interface import Observation
from control.laws import LAWS, make_law
from experiments import cases
from experiments.fastpath import run_trials
from sim.arm_plant import ArmSim


def _outer_run(law, n=400, dt=1e-3):
    """A closed loop with an ideal position drive and a limb pulling toward 0.4 (as tests/unit/control/test_laws.py)."""
    x, v, out = 0.0, 0.0, []
    for k in range(n):
        f = 0.1 * v + 5.0 * (x - 0.4)
        o = law.step(Observation(t=k * dt, x=x, x_dot=v, f=f), dt)
        v, x = (o.x_d - x) / dt, o.x_d
        out.append(o.x_d)
    return np.array(out)


@pytest.mark.parametrize("name", list(LAWS))
def test_outer_laws_keep_their_state_in_data(name):
    law = make_law(name)
    first = _outer_run(law)
    learned = copy.deepcopy(law.data)
    second = _outer_run(law)                      # continues from what the first run learned
    law.reset()
    again = _outer_run(law)                       # from a fresh data: the first run, to the bit
    law.reset(learned)
    resumed = _outer_run(law)                     # from the snapshot: the second run, to the bit
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(resumed, second)
    assert np.abs(second - first).max() > 1e-6    # the state mattered (or the test would show nothing)
    with pytest.raises(AttributeError):           # parameters are constant
        law.M_x = 1.0


@pytest.mark.parametrize("case, law_name", [("ch2-free", "learning_regressor"), ("ch3-free", "nn_learning"),
                                            ("ch3-free", "learning_bound"), ("ch5-circle", "intention_impedance"),
                                            ("ch6-p2p", "zero_force_p2p")])
def test_arm_laws_keep_what_they_learn_in_data(case, law_name):
    c = cases.get(case)
    rm = cm.load(c.plant)

    def trial(law):
        (tr,) = run_trials(ArmSim(c.plant), law, c.environment(), 0.3, 1)
        return tr.tau
    law = cases.build_law(c, law_name, rm)
    first = trial(law)
    learned = copy.deepcopy(law.data)
    second = trial(law)
    carries = hasattr(law, "reset")               # what a law carries from trial to trial, reset() forgets
    if carries:
        law.reset()
    again = trial(law)
    if carries:
        law.reset(learned)
    else:
        law.data = learned
    resumed = trial(law)
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(resumed, second)
    if c.chapter in ("2", "3"):                   # the iterative laws learned in trial 1
        assert np.abs(second - first).max() > 1e-9
