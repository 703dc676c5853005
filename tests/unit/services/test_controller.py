"""The wrist's controller service around the driver's safe state: the law pauses while the joint states are flagged
safe, and restarts at the wrist's angle once the driver is armed again, so the first command after an operator's
acknowledgement is where the wrist is (docs/safety.md §1)."""
from __future__ import annotations

import numpy as np
import pytest

from control.interface import Observation
from control.laws import LAWS, make_law
from core import topics
from executors.deterministic import DeterministicExecutor
from rig.assembly import build
from rig.scenario import load
from tests.conftest import SCENARIO
from tests.unit.drivers.test_foreign_traffic import Operator


@pytest.mark.parametrize("name", sorted(LAWS))
def test_a_restarted_law_commands_where_the_wrist_is(name):
    """Each law driven away by a steady push for 3 s, then restarted at x = 0.4 rad: its next x_d is x to 1 mrad,
    where without the restart it stays where the push took it (at least 20 mrad away)."""
    dt = 1e-3
    law = make_law(name)
    t = 0.0
    for _ in range(3000):
        out = law.step(Observation(t=t, x=0.0, x_dot=0.0, f=0.5), dt)
        t += dt
    x = 0.4
    drifted = law.step(Observation(t=t, x=x, x_dot=0.0, f=0.0), dt).x_d
    assert abs(drifted - x) > 0.02, drifted
    law.restart(x)
    first = law.step(Observation(t=t + dt, x=x, x_dot=0.0, f=0.0), dt).x_d
    assert abs(first - x) < 1e-3, (out.x_d, first)


@pytest.mark.parametrize("cause", ["drive_fault", "controller_lost"])
def test_after_a_safe_state_and_an_acknowledgement_the_commands_start_at_the_wrists_angle(cause):
    """The wrist rig with the hand pushing: at 3 s an overcurrent, or the controller silent for 1 s (a hung
    process); the operator's acknowledgement at 5 s. While the driver is safe the controller sends nothing (at most
    the answer to the last unflagged state) and says once that it paused; once the driver is ready again the
    impedance law restarts at the wrist's angle, and the drive follows: every command after that stays within 5 mrad
    of the state it answers. (The law used to integrate the hand's force all through the safe state and sent the
    wrist back ~0.2 rad towards that demand at the re-arm; after the controller went silent the emulated drive kept its
    finished quick-stop ramp and ignored every set-point, while the law's demand ran to the 1.6 rad limit.)"""
    scn = load(SCENARIO)
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate, latency=scn.latency.message)
    world, ctl, human, drv = (build(scn, n, "impedance") for n in ("sim", "controller", "human", "driver"))
    ex.add(world, ctl, human, drv, Operator(5.0))
    commands, states, events = [], {}, []
    ex.subscribe(topics.key(scn.rig_id, topics.COMMAND, joint="wrist"), lambda k, m: commands.append((ex.now_ns(), m)))
    ex.subscribe(topics.key(scn.rig_id, topics.JOINT_STATE, joint="wrist"),
                 lambda k, m: states.__setitem__(m.stamp_ns, m.position))
    ex.subscribe(topics.key(scn.rig_id, topics.EVENTS, source="*"), lambda k, m: events.append((ex.now_ns(), m)))
    if cause == "drive_fault":
        ex.call_at(3_000_000_000, world.epos.overcurrent)
    else:
        step = ctl._try_step
        ctl._try_step = lambda: None if 3.0e9 <= ex.now_ns() < 4.0e9 else step()
    ex.run(8_000_000_000)
    codes = [(e.source, e.code) for _, e in events]
    assert codes.count(("controller", "controller_paused")) == 1 and codes.count(("controller", "controller_restarted")) == 1
    t_fault = next(t for t, e in events if e.code == cause)
    t_ready = next(t for t, e in events if e.code == "ready" and t > t_fault)
    assert 5.0e9 < t_ready < 6.0e9 and drv.state == "running" and ctl.restarts == 1
    assert len([t for t, _ in commands if t_fault < t <= t_ready]) <= 1
    after = [(m.position, states[m.source_stamp_ns]) for t, m in commands if t > t_ready]
    assert len(after) > 2000
    gap = np.abs(np.array([c - x for c, x in after]))
    assert gap[0] < 1e-3 and gap.max() < 5e-3, (gap[0], gap.max())
    moved = max(x for _, x in after) - min(x for _, x in after)
    assert moved > 1e-3   # the law does run after the restart (the hand still moves the wrist)
