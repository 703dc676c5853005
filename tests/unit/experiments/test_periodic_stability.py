"""(6.14)'s sampled limit, derived in control/laws.py `periodic_contraction` (|1 - gamma K_h| per period, converging
iff gamma K_h < 2), against the fast path's 2-DOF arm and §6.4's limb: the measured per-period ratio of the force
follows the derived factor on both sides of gamma K_h = 1, the force grows past 2, and the configurations past the
limit are refused in one line (issue 17)."""
from __future__ import annotations

import numpy as np
import pytest

from control import model as cm
from control.arm import PositionBasedArm
from control.laws import ZeroForceAdaptive, check_periodic_learning, periodic_contraction
from experiments import cases
from experiments.fastpath import run_trials
from experiments.studies import window_rms
from sim.arm_plant import ArmSim


def _periods(gamma: float, periods: int = 4) -> list[float]:
    c = cases.get("ch6-periodic")
    rm = cm.load(c.plant)
    zf = ZeroForceAdaptive(gamma=gamma, velocity_filter_hz=0.0, cancel_impedance=True, intention="periodic",
                           M_x=0.1, C_x=10.0, period=4.0)
    trial = run_trials(ArmSim(c.plant), PositionBasedArm(rm, {0: zf}, name="zf"), c.environment(), 4.0 * periods, 1)[0]
    return [window_rms(trial, 4 * j, 4 * j + 4) for j in range(periods)]


K_H = 50.0   # §6.4's limb


@pytest.mark.parametrize("gk", [0.5, 1.5])
def test_the_force_shrinks_per_period_by_the_derived_factor(gk):
    f = _periods(gk / K_H)
    ratios = [b / a for a, b in zip(f[1:], f[2:])]          # from the second period on (the first starts the table)
    want = periodic_contraction(gk / K_H, K_H)
    assert all(np.isfinite(f)) and f[-1] < f[1]
    assert all(0.75 * want <= r <= 1.35 * want for r in ratios), (ratios, want)


def test_past_the_limit_the_force_grows_period_after_period():
    # 1.3 x per slot, sign alternating: the arm cannot follow, and MuJoCo flags the step within the second period
    with pytest.raises(FloatingPointError, match=r"zf: the plant's simulation went unstable .* at trial 1, t = [4-7]\."):
        _periods(2.3 / K_H, periods=2)
    with pytest.raises(ValueError, match=r"gamma K_h = 2.3 >= 2: the force grows by 1.3 x per period; choose gamma < 0.04"):
        check_periodic_learning(2.3 / K_H, K_H, "case ch6-periodic")
    check_periodic_learning(1.9 / K_H, K_H, "case ch6-periodic")   # inside: no error


def test_a_scenario_past_the_limit_is_refused_in_one_line(tmp_path):
    from rig.scenario import ScenarioError, load
    from tests.conftest import ROOT
    src = ROOT / "rig" / "scenarios" / "nancy_ch6_periodic.toml"
    text = src.read_text()
    import re
    text = re.sub(r"(?m)^stiffness = .*$", "stiffness = 20.0", text, count=1)   # the person, [human]
    path = tmp_path / "stiff.toml"
    path.write_text(text)
    for f in src.parent.glob("*.csv"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    with pytest.raises(ScenarioError, match=r"stiff\.toml: \[controller\.params\.zero_force\]: \(6\.14\) with gamma 0\.36 .*gamma K_h = 7\.2 >= 2"):
        load(path)
