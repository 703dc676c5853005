"""The thesis's arm laws on the rig (deterministic executor): the planar arm in MuJoCo, one emulated EPOS2 per
joint in current mode and the ATI sensor at the handle on one CAN bus, the driver, the arm controller service.
Scored from the MCAP log against ground truth (experiments/arm_report.py)."""
import math

import numpy as np
import pytest

pytestmark = pytest.mark.slow   # every arm law through the deterministic rig, about 90 s

from control import model as cm
from core import topics
from experiments import arm_report
from experiments import cases as arm_cases
from rig.assembly import run_deterministic
from rig.placement import services_for
from core.mcaplog import read_log
from rig.scenario import ScenarioError, load, write_arm_scenario


def _scenario(tmp_path, case, laws, trials=None, trial_s=None, extra=""):
    return write_arm_scenario(tmp_path / f"{case}.toml", case, laws, trials=trials, trial_s=trial_s, seed=3,
                              name="arm_test", extra=extra)


def _run(tmp_path, scn, law):
    log = tmp_path / f"{law}.mcap"
    ex = run_deterministic(scn, law, log)
    rows, truncated = arm_report.score(log, scn)
    assert not truncated
    return rows, log, ex


LAW_CASES = [("ch2-free-rig", "learning_regressor"), ("ch2-free-rig", "learning_bound"), ("ch2-free-rig", "high_gain"),
             ("ch2-free-rig", "pd_position"), ("ch3-contact-rig", "nn_learning"), ("ch4-planar-rig", "impedance_learning"),
             ("ch5-circle-rig", "intention_impedance"), ("ch5-circle-rig", "zero_stiffness"),
             ("ch6-p2p-rig", "zero_force_p2p"), ("ch6-periodic-rig", "zero_force_periodic"),
             ("ch6-nn-rig", "zero_force_nn")]


def test_every_arm_law_has_a_rig_case():
    assert {law for _, law in LAW_CASES} == set(arm_cases.ARM_LAWS)


def _fast_path(scn, law):
    """The oracle: the same case, law and sample time on the fast path (MuJoCo with ideal torque sources and
    exact measurements, the same rotor inertia), scored the same way."""
    from experiments.fastpath import run_trials
    from sim.arm_plant import ArmSim
    case = scn.arm.arm_case
    sim = ArmSim(case.plant, dt=scn.period)
    sim.model.dof_armature[:] += scn.arm_drive.armature
    rm = cm.with_armature(cm.load(case.plant), scn.arm_drive.armature)
    env = case.environment()
    trials = run_trials(sim, arm_cases.build_law(case, law, rm, scn.period), env, case.trial_s, case.trials,
                             condition="align")
    ref = arm_cases.joint_reference(case, rm, scn.period)
    return [arm_report.trial_metrics(case, tr, ref, env) for tr in trials]


@pytest.mark.parametrize("case,law", LAW_CASES, ids=[f"{c}-{l}" for c, l in LAW_CASES])
def test_every_arm_law_runs_in_the_controller_service(tmp_path, case, law):
    """One trial of up to 2 s through CAN: every sample commanded and applied, no drive fault, and the arm where
    the fast path puts it: tracking error (max |q - q_0|, or RMS |x - x_h| where a human pushes) within 1.5 x the
    fast path's + 2 mrad / 2 mm (the rig adds CAN delay, the drives' current loops, the sensor's noise)."""
    c = arm_cases.get(case)
    scn = _scenario(tmp_path, case, [law], trials=1, trial_s=min(c.trial_s, 2.0))
    rows, log, ex = _run(tmp_path, scn, law)
    driver = next(comp for comp in ex.components if comp.name == "driver")
    ctl = next(comp for comp in ex.components if comp.name == "controller")
    assert ctl.done and ctl.steps == int(round(scn.arm.arm_case.trial_s / scn.period))
    assert driver.rejected == 0 and driver.stale == 0 and driver.missed_cycles == 0
    messages, _ = read_log(log)
    events = [m.decode() for m in messages if "/events/" in m.topic]
    assert not [e for e in events if e.code in ("emcy", "drive_fault", "non_finite_torque")], [e.text for e in events]
    (row,) = rows
    assert row.samples >= ctl.steps - 2
    assert math.isfinite(row.rms_force)
    (oracle,) = _fast_path(scn, law)
    assert row.tracking_error <= 1.5 * oracle.tracking_error + 2e-3, (row.row(), oracle.row())


def test_nn_learning_on_the_rig_learns_under_the_alignment_condition(tmp_path):
    """Law 4 through CAN, 6 trials of the out-and-back move, no reset between them: the tracking error falls to
    <= 0.5 of the first trial's (measured 0.00142 -> 0.00038 rad) and the RMS impedance error to <= 0.8
    (0.039 -> 0.025 N m); each trial starts where the last one ended."""
    scn = _scenario(tmp_path, "ch3-free-rig", ["nn_learning"], trials=6)
    rows, log, _ = _run(tmp_path, scn, "nn_learning")
    assert [r.trial for r in rows] == list(range(1, 7))
    assert rows[-1].tracking_error <= 0.5 * rows[0].tracking_error, [r.row() for r in rows]
    assert rows[-1].rms_w <= 0.8 * rows[0].rms_w, [r.row() for r in rows]
    trials, _ = arm_report.trials_from_log(log, scn)
    for prev, nxt in zip(trials, trials[1:]):
        assert np.abs(nxt.q[0] - prev.q[-1]).max() < 1e-3   # alignment: no reset, one sample apart
    starts = [m.decode() for m in read_log(log)[0] if m.topic == topics.key("arm", topics.TRIAL)]
    assert all(s.condition == "align" for s in starts)


def test_the_controller_measures_the_contact_force_through_the_handle_sensor(tmp_path):
    """The constant 0.02 N m of §3.3 on each joint acts on the handle as J^-T tau_e; the controller's tau_e =
    J^T (-R F_sensor) recovers it from the ATI readings (mean within 2e-3 N m, the sensor's noise ~4e-3)."""
    scn = _scenario(tmp_path, "ch3-contact-rig", ["pd_position"], trials=1)
    rows, log, _ = _run(tmp_path, scn, "pd_position")
    messages, _ = read_log(log)
    states = [m.decode() for m in messages if m.topic == topics.key("arm", topics.ARM_CONTROLLER)]
    f = np.array([s.f for s in states[400:]])
    np.testing.assert_allclose(f.mean(axis=0), [0.02, 0.02], atol=2e-3)
    assert 1e-3 < f.std(axis=0).max() < 1e-2


def test_zero_force_regulation_on_the_rig_brings_the_force_to_zero(tmp_path):
    """Ch. 6 point-to-point through CAN: RMS f in the 10th second <= 5 % of the first's (measured 1.96 -> 0.024 N)."""
    scn = _scenario(tmp_path, "ch6-p2p-rig", ["zero_force_p2p"])
    _, log, _ = _run(tmp_path, scn, "zero_force_p2p")
    (tr,), _ = arm_report.trials_from_log(log, scn)
    first = np.sqrt(np.mean(tr.f[tr.t < 1.0, 0] ** 2))
    last = np.sqrt(np.mean(tr.f[tr.t >= 9.0, 0] ** 2))
    assert last <= 0.05 * first, (first, last)


def test_intention_estimation_on_the_rig_needs_a_fraction_of_the_baselines_force(tmp_path):
    """Ch. 5 through CAN, 10 s of the circle: RMS |f| with intention estimation <= 0.25 x zero stiffness
    (measured 0.014 vs 0.097 N over 30 s) and closer to the intended circle."""
    rows = {}
    for law in ("intention_impedance", "zero_stiffness"):
        scn = _scenario(tmp_path, "ch5-circle-rig", [law], trial_s=10.0)
        rows[law] = _run(tmp_path, scn, law)[0][0]
    assert rows["intention_impedance"].rms_force <= 0.25 * rows["zero_stiffness"].rms_force, rows
    assert rows["intention_impedance"].tracking_error < rows["zero_stiffness"].tracking_error, rows


def test_arm_scenario_errors_name_the_key(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[arm\].*unknown arm case 'ch9'"):
        _scenario(tmp_path, "ch9", ["nn_learning"])
    with pytest.raises(ScenarioError, match="unknown law 'zero_force' for arm case ch3-free-rig"):
        _scenario(tmp_path, "ch3-free-rig", ["zero_force"])
    for key, message in (("velocity_bandwidth", r"\[arm\] velocity_bandwidth must be positive for the observer, got -1"),
                         ("max_current", r"\[arm, joint q1\] max_current must be positive, got -1"),
                         ("position_limit", r"\[arm\] position_limit must be finite and above the start pose's "
                                            r"largest \|q\| 2.094 rad \(the drive would fault at enable\), got -1")):
        bad = tmp_path / f"{key}.toml"
        bad.write_text(f'[arm]\ncase = "ch3-free-rig"\n{key} = -1\n[control]\nperiod = 0.00125\n')
        with pytest.raises(ScenarioError, match=message):
            load(bad)
    below = tmp_path / "below.toml"   # positive, but q2 starts at 2 pi / 3
    below.write_text('[arm]\ncase = "ch3-free-rig"\nposition_limit = 2.0\n[control]\nperiod = 0.00125\n')
    with pytest.raises(ScenarioError, match=r"\[arm\] position_limit .* 2.094 rad .* got 2.0"):
        load(below)
    with pytest.raises(ScenarioError, match=r"not \[\[driver.axes\]\]"):
        _scenario(tmp_path, "ch3-free-rig", ["nn_learning"], extra="[[driver.axes]]\nnode_id = 1")
    path = tmp_path / "fast.toml"
    path.write_text('[arm]\ncase = "ch3-free-rig"\n[control]\nperiod = 0.001\n')
    with pytest.raises(ScenarioError, match="2 EPOS2 nodes and the ATI board needs 1034 us"):
        load(path)


def test_an_arm_scenario_has_no_human_process(tmp_path):
    scn = _scenario(tmp_path, "ch6-p2p-rig", ["zero_force_p2p"])
    assert "human" not in services_for(scn) and {"sim", "controller", "driver", "recorder"} <= set(services_for(scn))
    assert scn.driver.sensor == "arm_ft" and [a.mode for a in scn.driver.axes] == ["current", "current"]
    assert scn.duration == pytest.approx(10.0 + 200 * 0.00125 + 0.1)  # the trial after the F/T bias


def test_hil_studies_command_writes_its_table_and_figure(tmp_path):
    """`rig studies --rig --only ch6-nn`: the NN law (6.24) through the rig against (6.8) on the same case."""
    from rig import hil_studies
    claims = hil_studies.run(["ch6-nn-rig"], tmp_path)
    (claim,) = claims
    assert claim.holds, claim.measured
    assert (tmp_path / "ch6-nn-rig.png").stat().st_size > 10_000
    assert "zero_force_nn (6.24)" in (tmp_path / "table.md").read_text()
    with pytest.raises(ValueError, match="unknown rig case ch9"):
        hil_studies.run(["ch9"], None)


def test_a_drive_fault_mid_trial_ends_the_arm_experiment(tmp_path):
    """An overcurrent on joint 2's EPOS2 in trial 1: the driver quick-stops both axes, the controller sees the
    safe-state flag, ends the experiment with an event naming the trial and sends nothing after it."""
    from rig.assembly import build
    from executors.deterministic import DeterministicExecutor
    scn = _scenario(tmp_path, "ch3-free-rig", ["nn_learning"], trials=3)
    ex = DeterministicExecutor("arm", seed=1)
    world, ctl, driver = (build(scn, n, "nn_learning") for n in ("sim", "controller", "driver"))
    ex.add(world, ctl, driver)
    commands, events = [], []
    ex.subscribe("nancy/arm/command/*", lambda k, m: commands.append(ex.now_ns()))
    ex.subscribe("nancy/arm/events/**", lambda k, m: events.append((ex.now_ns(), m)))
    ex.call_at(1_500_000_000, world.drives[1].overcurrent)
    ex.run(3_000_000_000)
    assert ctl.aborted and "trial 1" in ctl.aborted and ctl.k == 1
    (t_abort, ev), = [(t, e) for t, e in events if e.code == "experiment_aborted"]
    assert ev.level == 2 and ev.source == "controller"
    assert 1.5e9 < t_abort < 1.52e9
    assert max(commands) <= t_abort
    assert driver.state in ("safe", "recovering", "ready") and driver.safe_reason


def test_free_motion_case_rebiases_the_handle_sensor_at_rest_in_every_trial(tmp_path):
    """ch2-free-rig ends each trial at rest on q_0 and asks the driver for a fresh F/T bias there
    (arm_cases.CH2_REBIAS_AT_S): one bias at start-up and one per trial, each taken with the arm at rest."""
    scn = _scenario(tmp_path, "ch2-free-rig", ["pd_position"], trials=2)
    _, log, _ = _run(tmp_path, scn, "pd_position")
    messages, _ = read_log(log)
    events = [m.decode() for m in messages if "/events/" in m.topic]
    biased = [e for e in events if e.code == "ft_biased"]
    assert len(biased) == 3, [e.text for e in biased]
    states = [m.decode() for m in messages if m.topic == topics.key("arm", topics.ARM_CONTROLLER)]
    n = int(round(scn.arm.arm_case.trial_s / scn.period))
    i_bias = int(round(arm_cases.CH2_REBIAS_AT_S / scn.period))
    at_rest = [s for s in states if i_bias <= round(s.t / scn.period) < n]
    assert at_rest and max(np.abs(s.v).max() for s in at_rest) < 0.02   # rad/s: the arm is at rest while biased
