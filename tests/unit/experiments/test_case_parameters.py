"""The ch. 6 cases read every value of the person from one place (cases.Person): the law's period T of (6.14)
and the study's windows follow the case, and a study whose run fails numerically fails its claims, in words."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control import model as cm
from experiments import cases, studies
from experiments.fastpath import run_trials
from sim.arm_plant import ArmSim


def _zero_force(law):
    return law.outer[0]


def test_the_periodic_law_takes_the_persons_period_and_stiffness_from_the_case():
    c = cases.get("ch6-periodic")
    assert c.environment.period == 4.0 and c.environment().k_h == 50.0          # §6.4
    circle = cases.get("ch5-circle").environment                                 # §5.4: 0.2 + 0.1 sin 0.1t, -0.1 + 0.1 cos 0.1t
    assert np.allclose(circle.x_h(7.0), [0.2 + 0.1 * np.sin(0.7), -0.1 + 0.1 * np.cos(0.7)])
    assert np.allclose(dataclasses.replace(circle, radius=0.05).x_h(0.0), [0.2, 0.0])   # any radius: from the start
    assert np.allclose(c.environment.x_h(1.0), [0.2 + 0.1 * np.sin(np.pi / 2), 0.0])   # 0.2 + 0.1 sin(pi t / 2)
    slow = dataclasses.replace(c, environment=dataclasses.replace(c.environment, period=6.0), trial_s=30.0)
    law = cases.build_law(slow, "zero_force_periodic", cm.load(c.plant))
    assert _zero_force(law).period == 6.0
    # a stiffer person past gamma K_h = 2 is refused when the law is built, not found diverged after the run
    stiff = dataclasses.replace(c, environment=dataclasses.replace(c.environment, k_h=250.0))
    with pytest.raises(ValueError, match="gamma K_h = 2.5 >= 2"):
        cases.build_law(stiff, "zero_force_periodic", cm.load(c.plant))


def test_a_person_that_is_no_person_is_refused_in_one_line():
    with pytest.raises(ValueError, match="intention kind must be 'constant', 'periodic' or 'circle'"):
        cases.Person(kind="square")
    with pytest.raises(ValueError, match="period and K_h must be positive"):
        cases.Person(period=0.0)


def test_the_periodic_learning_converges_at_another_period():
    """T = 6 s: the table learns per 6 s period (was fixed at 4 s whatever the case's person did)."""
    c = cases.get("ch6-periodic")
    c6 = dataclasses.replace(c, environment=dataclasses.replace(c.environment, period=6.0))
    trial = run_trials(ArmSim(c.plant), cases.build_law(c6, "zero_force_periodic", cm.load(c.plant)),
                       c6.environment(), 18.0, 1)[0]
    f = [studies.window_rms(trial, 6 * j, 6 * j + 6) for j in range(3)]
    assert np.all(np.isfinite(f)) and f[2] < f[1] < f[0] and f[2] < 0.5 * f[0], f


def test_a_study_whose_run_meets_a_singularity_fails_its_claims_with_the_reason(monkeypatch):
    def singular(out=None):
        raise FloatingPointError("intention_impedance: Singular matrix at trial 1, t = 3.210 s, q = [0. 0.]")
    monkeypatch.setitem(studies.STUDIES, "ch5", singular)
    (claim,) = studies.run(["ch5"], None)
    assert not claim.holds and "Singular matrix" in claim.measured and claim.chapter == "5"


class _Law:
    """A law for run_trials that computes its torque by `step` alone."""

    def __init__(self, name, step):
        self.name, self.step = name, step

    def start_trial(self, k, n, dt):
        pass

    def end_trial(self):
        pass


def test_the_fast_path_turns_a_linear_algebra_failure_into_a_numerical_one():
    c = cases.get("ch5-circle")
    singular = _Law("singular", lambda obs: np.linalg.inv(np.zeros((2, 2))))
    with pytest.raises(FloatingPointError, match=r"singular: Singular matrix at trial 1, t = 0.000 s"):
        run_trials(ArmSim(c.plant), singular, c.environment(), 0.01, 1)


def test_overrides_vary_a_case_within_their_block_and_every_change_is_checked_first():
    with cases.overrides({"ch6-periodic": {"environment.k_h": 80, "trial_s": 30}}):
        c = cases.get("ch6-periodic")
        assert c.environment.k_h == 80.0 and isinstance(c.environment.k_h, float) and c.trial_s == 30.0
        assert cases.get("ch6-periodic-rig").environment.k_h == 50.0      # another case: untouched
    assert cases.get("ch6-periodic").environment.k_h == 50.0              # and gone after the block
    for changes, message in (({"ch6-periodic": {"environment.kh": 1.0}}, r"ch6-periodic\.environment\.kh: unknown parameter 'kh' \(known: kind, "),
                             ({"ch6-periodic": {"trials": 2.5}}, r"ch6-periodic\.trials: expected int, got 2\.5"),
                             ({"ch6-periodic": {"environment.k_h": "stiff"}}, r"expected float, got 'stiff'"),
                             ({"ch3-free": {"environment.n": 3}}, r"ch3-free\.environment\.n: environment is fixed"),
                             ({"ch9": {"trials": 1}}, r"unknown arm case 'ch9'")):
        with pytest.raises(ValueError, match=message):
            with cases.overrides(changes):
                pass
        assert cases.get("ch6-periodic").environment.k_h == 50.0


def test_a_law_gain_no_law_of_the_case_has_is_refused_and_every_shipped_gain_is_used():
    with cases.overrides({"ch3-free-rig": {"tuning.k_fb": 2.0}}):          # a gain of the learning laws
        assert cases.get("ch3-free-rig").tuning["k_fb"] == 2.0
    with pytest.raises(ValueError, match=r"ch3-free-rig\.tuning\.kfb: no law of the case has a parameter 'kfb' "
                                         r"\(laws: nn_learning, learning_bound, pd_position\)"):
        with cases.overrides({"ch3-free-rig": {"tuning.kfb": 2.0}}):
            pass
    assert {name: cases.tuning_unused(c) for name, c in cases.CASES.items() if c.tuning} == \
        {name: [] for name, c in cases.CASES.items() if c.tuning}


def test_settings_parse_as_toml_values_and_bad_ones_say_how_to_write_them():
    assert cases.parse_settings(["ch6-periodic.environment.k_h=80", "ch6-periodic.environment.kind=\"constant\"",
                                 "ch5-circle.environment.start=[0.2, -0.05]"]) == {
        "ch6-periodic": {"environment.k_h": 80, "environment.kind": "constant"},
        "ch5-circle": {"environment.start": [0.2, -0.05]}}
    with pytest.raises(ValueError, match="expected CASE.PARAMETER=VALUE"):
        cases.parse_settings(["k_h=80"])
    with pytest.raises(ValueError, match="not a TOML value"):
        cases.parse_settings(["ch6-periodic.environment.kind=constant"])


def test_rig_studies_runs_a_varied_case_and_says_so(tmp_path):
    import subprocess
    import sys
    (tmp_path / "o.toml").write_text("[ch6-periodic.environment]\nk_h = 80\nperiod = 5.0\n[ch6-periodic]\ntrial_s = 15\n")
    proc = subprocess.run([sys.executable, "-m", "rig", "studies", "--only", "ch6", "--overrides", str(tmp_path / "o.toml"),
                           "--out", str(tmp_path / "f")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "with ch6-periodic.environment.k_h = 80, ch6-periodic.environment.period = 5.0, ch6-periodic.trial_s = 15" in proc.stdout
    row = next(line for line in proc.stdout.splitlines() if "(6.14)" in line)
    per = [float(x) for x in row.split("RMS f per period ")[1].split(" N")[0].split(", ")]
    assert len(per) == 3                                    # 15 s of a 5 s period
    assert 0.1 < per[1] / per[0] < 0.35 and 0.1 < per[2] / per[1] < 0.35   # |1 - gamma K_h| = 0.2 per period
    bad = subprocess.run([sys.executable, "-m", "rig", "studies", "--set", "ch6-periodic.trials=2.5"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines()[-1] == "error: ch6-periodic.trials: expected int, got 2.5"


def test_a_plant_that_blows_up_is_a_numerical_failure_not_a_reset_arm():
    """MuJoCo resets an unstable simulation to q = 0 and goes on; the fast path stops there and says why."""
    c = cases.get("ch5-circle")
    huge = _Law("huge", lambda obs: np.array([1e30, -1e30]))
    with pytest.raises(FloatingPointError, match=r"huge: the plant's simulation went unstable .* at trial 1, t = 0.000 s"):
        run_trials(ArmSim(c.plant), huge, c.environment(), 0.05, 1)


def test_the_arm_its_model_and_the_rate_are_case_fields_checked_in_one_line():
    base = cases.get("ch6-p2p")
    heavy = cases.varied(base, {"arm.mass": 2.0, "dt": 0.002})
    q = np.array(cases._q_start(base.plant))
    m_nominal = cm.mass_matrix(cases.law_model(base), cases.law_model(base).data(), q)
    rm = cases.law_model(heavy)
    np.testing.assert_allclose(cm.mass_matrix(rm, rm.data(), q), 2.0 * m_nominal, rtol=1e-9)   # the law sees the arm
    error = cases.varied(heavy, {"law_model": "nominal"})
    np.testing.assert_allclose(cm.mass_matrix(cases.law_model(error), cases.law_model(error).data(), q), m_nominal)
    sim = cases.plant(heavy)
    assert sim.dt == 0.002 and sim.model.opt.timestep == 0.002 and sim.model.body_mass[1] == pytest.approx(4.0)
    for path, value, message in (("arm.mass", 0.0, "ch6-p2p.arm.mass: an arm variation needs mass and length factors > 0"),
                                 ("arm.damping", -1.0, "damping >= 0"),
                                 ("law_model", "thesis", "law_model must be 'plant' or 'nominal'"),
                                 ("dt", 0.05, r"dt must lie in \[0.0001, 0.01\] s"),
                                 ("arm.inertia", 2.0, "unknown parameter 'inertia' \\(known: mass, length, damping\\)")):
        with pytest.raises(ValueError, match=message):
            cases.varied(base, {path: value})


def test_a_study_runs_at_another_rate_on_a_heavier_arm_and_its_claim_still_holds():
    """(6.8) point-to-point at 2 ms on an arm twice as heavy with the law's model the thesis's: the force still goes
    to zero (the adaptive inner loop learns the arm)."""
    c = cases.varied(cases.get("ch6-p2p"), {"dt": 0.002, "arm.mass": 2.0, "law_model": "nominal"})
    tr = run_trials(cases.plant(c), cases.build_law(c, "zero_force_p2p", cases.law_model(c)), c.environment(), c.trial_s,
                    1)[0]
    f = tr.f[:, 0]
    assert len(f) == 5000                                   # 10 s at 2 ms
    ratio = np.sqrt(np.mean(f[-500:] ** 2)) / np.sqrt(np.mean(f[:500] ** 2))
    assert 0.0 < ratio < 0.05                               # the claim's bound (measured 0.0106, 1 ms: 0.0106)


def test_rig_studies_limits_prints_the_margins_and_a_gain_beyond_one(tmp_path):
    import subprocess
    import sys
    ok = subprocess.run([sys.executable, "-m", "rig", "studies", "--limits", "--only", "ch6-p2p,ch2-free-rig"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "| ch2-free-rig | learning_regressor | impedance-error feedback K z_bar | (2.22) | a dt = 0.504 (dt 1.25 ms, " \
           "delay 1) | 1 | 1.99 |" in ok.stdout
    assert ok.stdout.strip().endswith("9 loops, the smallest margin 1.99 (docs/stability.md)")
    beyond = subprocess.run([sys.executable, "-m", "rig", "studies", "--limits", "--only", "ch6-p2p", "--set",
                             "ch6-p2p.environment.k_h=3000"], capture_output=True, text=True, timeout=120)
    assert "a / a_max (a = 30 1/s, a_max = 26.95 1/s) = 1.11 (dt 1 ms, delay 0) | 1 | 0.898 |" in beyond.stdout
