"""The wrist world when the human-operator emulator dies: the hand follows the last intention rate for a bounded
time, then lets go (an event), instead of extrapolating the intention without end."""
from __future__ import annotations

from core import topics
from sim.world import INTENT_EXTRAPOLATE_S, INTENT_LOST_S
from tests.unit.drivers.test_devices_driver import run


def test_a_dead_human_emulator_lets_go_of_the_wrist_instead_of_pushing_on():
    t_dead = 2.6   # in the middle of the point-to-point move (the script starts 1 s after the driver is ready)

    def setup(ex, comps):
        human = comps["human"]
        ex.call_at(int(t_dead * 1e9), lambda: setattr(human.ctx, "publish", lambda *a, **k: None))
    scn, ex, comps, tap = run(4.5, law="impedance", keys=(topics.TRUTH,), setup=setup)
    (k_truth,) = tap.msgs
    truth = [(m.stamp_ns / 1e9, m) for m in tap.msgs[k_truth]]
    pushing = [m for t, m in truth if t_dead - 0.2 < t < t_dead]
    assert max(abs(m.tau_human) for m in pushing) > 0.01          # the hand was pushing when the emulator died
    q_h_dead = pushing[-1].q_h
    held = max(abs(m.q_h - q_h_dead) for t, m in truth if t > t_dead)
    assert 0.005 < held < 1.0 * (INTENT_EXTRAPOLATE_S + 0.01)    # it followed the last rate (< 1 rad/s), briefly
    after = [m for t, m in truth if t > t_dead + INTENT_LOST_S + 0.01]
    assert after and all(m.tau_human == 0.0 for m in after)      # then let go
    assert max(abs(m.q) for m in after) < 1.6                     # and the wrist stayed within its range
    assert comps["sim"].hand_lost
