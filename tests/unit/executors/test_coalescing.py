"""A `latest` subscription in the real-time runner (issue 14): a flood of messages from outside on one key is
coalesced to the newest, counted, and never queued behind the loop; other keys and in-process publishers are
delivered as always."""
from __future__ import annotations

from core import msgs
from core.component import Component
from executors.realtime import RealtimeRunner
from tests.unit.executors.fake_transport import FakeTransport


def test_a_flood_on_a_latest_subscription_is_coalesced_to_the_newest():
    tr = FakeTransport()
    runner = RealtimeRunner("r", tr, stats_period_s=None)
    got = []

    class Sink(Component):
        name = "sink"

        def setup(self, ctx):
            ctx.subscribe("nancy/r/command/wrist", lambda key, m: got.append(m.position), latest=True)
    runner.add(Sink())
    key = "nancy/r/command/wrist"
    for k in range(20_000):   # all before the runner gets to them
        tr.deliver(key, msgs.JointCommand.encode(msgs.JointCommand(stamp_ns=k + 1, position=k * 1e-5, name="wrist")))
    runner.run(until_ns=runner.clock.now_ns() + 50_000_000)
    runner.finish()
    assert got == [19_999 * 1e-5]
    assert runner.coalesced == 19_999
