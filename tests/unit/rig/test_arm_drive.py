"""The arm joints' regulators come from `rig tune` on the emulated arm (plants.params.ARM_REGULATORS), per joint; they
act when the arm, which runs in current mode, is quick-stopped."""

import numpy as np
import pytest

from devices import epos2 as E
from experiments import cases
from executors.deterministic import DeterministicExecutor
from plants.params import ARM_DRIVE, ARM_REGULATORS
from rig.assembly import build
from rig.scenario import load, write_arm_scenario

HAND_SET = ("[arm.drive]\nposition_loop = { kp = 20.0, ki = 50.0, kd = 0.5, velocity_ff = 0.0, acceleration_ff = 0.0 }\n"
            "velocity_loop = { kp = 1.0, ki = 25.0 }\n")


def _firmware(drive, loops):
    position, velocity = loops
    k = drive.torque_per_amp
    return (E.position_gains(position.kp, position.ki, position.kd, drive.gear.ratio, k, position.velocity_ff,
                             position.acceleration_ff),
            E.velocity_gains(velocity.kp, velocity.ki, drive.gear.ratio, k))


@pytest.mark.parametrize("name, plant", [("arm_ch3_nn", "planar2_ch3"), ("arm_ch6_zero_force", "planar2_ch6")])
def test_the_shipped_arm_scenarios_write_each_joints_tuned_gains(name, plant):
    axes = load(name).driver.axes
    assert len(axes) == len(ARM_REGULATORS[plant]) == 2
    for ax, loops in zip(axes, ARM_REGULATORS[plant]):
        assert (ax.position_gains, ax.velocity_gains) == _firmware(ARM_DRIVE, loops)
    assert axes[0].position_gains != axes[1].position_gains          # the proximal joint is ~3 times heavier


def test_regulators_set_in_arm_drive_apply_to_every_joint(tmp_path):
    scn = write_arm_scenario(tmp_path / "a.toml", "ch3-free-rig", ["nn_learning"], trials=1, seed=3, name="arm_test",
                             extra=HAND_SET)
    gains = {(ax.position_gains, ax.velocity_gains) for ax in scn.driver.axes}
    assert gains == {_firmware(ARM_DRIVE, (ARM_DRIVE.position_loop, ARM_DRIVE.velocity_loop))}


def _quick_stop(tmp_path, extra, case="ch3-free-rig", law="nn_learning"):
    """Joint 2's drive faults at 1.5 s in a trial of `case`: the driver quick-stops both axes. Joint 1's angle and
    speed after it, 1 ms apart."""
    scn = write_arm_scenario(tmp_path / "qs.toml", case, [law], trials=3, seed=3, name="arm_test", extra=extra)
    ex = DeterministicExecutor("arm", seed=1)
    world, ctl, driver = (build(scn, n, law) for n in ("sim", "controller", "driver"))
    ex.add(world, ctl, driver)
    ex.call_at(1_500_000_000, world.drives[1].overcurrent)
    trace = []
    ex.call_every(1_000_000, lambda: trace.append((ex.now_ns(), world.sim.q[0], world.sim.v[0])))
    ex.run(2_500_000_000)
    assert driver.safe_reason
    after = np.array([(q, v) for t, q, v in trace if t >= 1_500_000_000])
    return after[:, 0] - after[0, 0], after[:, 1]


def test_the_tuned_proximal_joint_stops_where_the_quick_stop_finds_it_and_the_hand_set_one_drifts(tmp_path):
    dq, v = _quick_stop(tmp_path, "")
    assert 0.02 < abs(v[0]) < 0.2                          # it was moving (rad/s)
    assert np.max(np.abs(dq)) < 1e-3 and np.all(np.abs(v[20:]) < 0.01)   # at rest within 20 ms, < 1 mrad on
    dq_old, v_old = _quick_stop(tmp_path, HAND_SET)
    assert np.max(np.abs(dq_old)) > 0.01                   # ARM_DRIVE's hand-set gains: > 10 mrad on in 1 s


@pytest.mark.parametrize("case, plant", [("ch2-free-rig", "planar2_ch2"), ("ch5-circle-rig", "planar2_ch5")])
def test_the_arms_whose_neighbour_couples_the_joints_write_their_tuned_gains_too(tmp_path, case, plant):
    scn = write_arm_scenario(tmp_path / "g.toml", case, [cases.get(case).laws[0]], trials=1, seed=3, name="arm_test")
    for ax, loops in zip(scn.driver.axes, ARM_REGULATORS[plant]):
        assert (ax.position_gains, ax.velocity_gains) == _firmware(ARM_DRIVE, loops)
    # one position bandwidth (8 Hz) on both joints: the firmware's P gains in the ratio of the identified inertias
    (p1, _), (p2, _) = ARM_REGULATORS[plant]
    ratio = scn.driver.axes[0].position_gains[0] / scn.driver.axes[1].position_gains[0]
    assert 0.98 < ratio / (p1.acceleration_ff / p2.acceleration_ff) < 1.02 and ratio > 3
