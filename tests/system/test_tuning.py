"""`rig tune` through an outside python-can bus (`riglockstep`) against the emulated EPOS2: the tuner sees the
drive only through the `canopen` library's SDO client, as it would see a real EPOS2. Oracles: the plant's own
values (plants/params.py and MuJoCo's mass matrix), the design's predicted responses (docs/tuning.md §3)."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

from devices import epos2 as E
from drivers.tuning import Limits, Targets, Tuner, TuningError
from rig.scenario import load
from rig.tune import emulated_session, motor_data, plant_truth

pytestmark = pytest.mark.system

SCENARIO = "wrist_point_to_point"


@pytest.fixture
def session():
    scn = load(SCENARIO)
    node_id, motor = motor_data(scn)
    s = emulated_session(scn)
    s.node = s.nodes[node_id]
    yield scn, s, motor
    s.close()


def _disabled(node) -> bool:
    """The power stage is off: disabled, ready to switch on, or in Fault."""
    return E.sw_state(node.sdo[0x6041].raw) in (E.SW_SWITCH_ON_DISABLED, E.SW_READY_TO_SWITCH_ON, E.SW_FAULT)


def test_the_tuning_identifies_the_emulated_wrist_and_its_gains_meet_the_design(session):
    scn, s, motor = session
    result = Tuner(s.node, motor, Limits(), Targets()).run()
    truth = plant_truth(scn)
    for name, true in truth.items():     # R, L, J, b, c within 10 % of the plant's (the bound); J within 3 %
        got = getattr(result.identified, name)     # (measured -0.2..+0.3 % in five runs, two of them on a loaded host)
        assert abs(got - true) <= (0.03 if name == "inertia" else 0.10) * true, (name, got, true)
    assert abs(result.identified.offset) < 0.01          # the wrist's axis is vertical: no gravity load
    # the gains are in the drive, in firmware units
    for index, values in ((0x60F6, result.gains.current), (0x60F9, result.gains.velocity),
                          (0x60FB, result.gains.position)):
        assert [s.node.sdo[index][k + 1].raw for k in range(len(values))] == list(values)
    by = {r.name: r for r in result.responses}
    cur, vel, pos = by["current step"], by["velocity step"], by["profile position move"]
    # current: 1 kHz by pole cancellation: rise 0.35 ms for the ideal first order, measured as designed
    assert 0.1e-3 <= cur.metrics["rise_s"] <= 0.5e-3
    assert abs(cur.metrics["rise_s"] - cur.predicted_metrics["rise_s"]) <= 0.1e-3
    assert cur.metrics["overshoot"] < 0.10
    # velocity: 20 Hz, rise within 30 % of the design's, overshoot within 5 points (1 rpm, 29 rpm per qc/ms)
    assert abs(vel.metrics["rise_s"] - vel.predicted_metrics["rise_s"]) <= 0.3 * vel.predicted_metrics["rise_s"]
    assert abs(vel.metrics["overshoot"] - vel.predicted_metrics["overshoot"]) < 0.05
    # position: the profile move lands on its target without overshoot and follows it within 2 mrad
    assert pos.metrics["overshoot"] < 0.02
    assert 0 < pos.metrics["max_following_error_rad"] < 2e-3
    assert abs(pos.metrics["max_following_error_rad"] - pos.predicted_metrics["max_following_error_rad"]) < 0.5e-3
    # what the session changed is back; the drive is left disabled
    assert s.node.sdo[0x1016][1].raw == 0 and s.node.sdo[0x6410][2].raw == 25000   # the EDS's 70/10 default
    assert _disabled(s.node)


def test_a_move_past_the_travel_limit_stops_the_tuning_with_the_drive_disabled(session):
    scn, s, motor = session
    with pytest.raises(TuningError, match="travel limit|0xFF09"):
        Tuner(s.node, motor, Limits(travel=0.01)).run()
    # the drive's own quick-stop ramp runs to its end: up to 2 s of drive time, in 0.1 s steps (a fresh-clone CI on a
    # host running at half its usual speed once found it still ramping after a single 0.5 s advance)
    for _ in range(20):
        s.network.bus.advance(0.1)
        if _disabled(s.node):
            break
    assert _disabled(s.node), f"statusword {s.node.sdo[0x6041].raw:#06x} after 2 s"
    assert s.node.sdo[0x607D][2].raw == 2 ** 31 - 1          # the software limits restored


def test_a_travel_beyond_the_joints_range_is_refused_before_anything_moves(session):
    """The session's software limits (start +- 1.1 x travel) must lie inside the joint's range: `rig tune --travel 100`
    on the wrist (range +-1.6 rad) tuned the emulated axis with limits at +-110 rad; a real joint would have met its
    end stop. Now the tuner refuses at its start, says how much travel there is, and leaves the drive's limits and
    its power stage as they were; `rig.tune.tune` gives it the scenario's position_min/max."""
    from rig.tune import tune
    scn, s, motor = session
    with pytest.raises(TuningError, match=r"node 1: at \+0\.000 rad a travel of 2\.0 rad \(software limits \+-2\.200 rad\) "
                                          r"leaves the joint's range \[-1\.6, 1\.6\] rad: a travel of at most 1\.455 rad"):
        Tuner(s.node, motor, Limits(travel=2.0, joint_range=(-1.6, 1.6))).run()
    assert _disabled(s.node) and s.node.sdo[0x607D][2].raw == 2 ** 31 - 1 and s.node.sdo[0x6410][2].raw == 25000
    with pytest.raises(TuningError, match=r"leaves the joint's range \[-1\.6, 1\.6\] rad"):
        tune(scn, Limits(travel=100.0), Targets(), progress=lambda text: None)


def test_a_tuner_that_dies_leaves_a_drive_that_faults_on_its_missing_heartbeat(session):
    scn, s, motor = session
    tuner = Tuner(s.node, motor, Limits(heartbeat_timeout_s=0.1))
    s.network.notifier.add_listener(tuner._clock)
    tuner._start_session({})
    tuner._enable(E.MODE_CURRENT)
    s.node.sdo[0x2030].raw = 100
    tuner._heartbeat.stop()                                   # the tuner's process is gone
    s.network.bus.advance(0.2)
    sw = s.node.sdo[0x6041].raw
    assert E.sw_state(sw) == E.SW_FAULT, hex(sw)
    assert s.node.sdo[0x1003][1].raw & 0xFFFF == 0x8130       # CAN life guard: the heartbeat consumer


def test_rig_tune_prints_the_identification_and_writes_the_plot_the_dcf_and_the_axis_gains(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rig", "tune", SCENARIO, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "R " in out and "J " in out and "profile position move" in out
    stem = tmp_path / "wrist_point_to_point-node1-tune"
    assert stem.with_suffix(".png").stat().st_size > 20_000
    import canopen
    od = canopen.import_od(str(stem.with_suffix(".dcf")), 1)     # the DCF parses, with the tuned values
    import tomllib
    gains = tomllib.loads(stem.with_suffix(".toml").read_text())["driver"]["axis"]
    assert [od[0x60FB][k + 1].value for k in range(5)] == gains["position_gains"]
    assert [od[0x60F6][k + 1].value for k in range(2)] == gains["current_gains"]
    kp = gains["position_gains"][0] * E.GAIN_UNITS["position_p"] * E.to_motor(111.0, 0.0259 * 111 * 0.75)
    assert 107 < kp < 119                # J w^2 at 8 Hz on the wrist's 0.0448 kg m^2: 113 N m/rad (J within 3 %,
                                         # the firmware's integer gain units round it by < 1 %)
    assert not math.isnan(kp)


def test_rig_tune_refuses_a_bad_limit_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "rig", "tune", "--travel", "-1"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "must be a positive finite number" in proc.stderr
