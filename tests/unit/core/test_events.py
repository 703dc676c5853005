"""Events are rate limited per source and code: a flood of bad input cannot flood the log, and what was suppressed
is counted and said."""
from core import msgs, topics
from core.component import EVENT_BURST, EVENT_RATE_HZ, Component
from executors.deterministic import DeterministicExecutor


class _Flood(Component):
    """1000 'bad_payload' events in 1 s (one per ms), and one 'other' event at 0.5 s."""
    name = "flood"

    def setup(self, ctx):
        self.ctx = ctx
        ctx.call_every(1_000_000, lambda: ctx.event(1, "bad_payload", "dropped a message"))
        ctx.call_at(500_000_000, lambda: ctx.event(0, "other", "something else"))


def test_a_flood_of_one_event_code_is_limited_and_counted():
    ex = DeterministicExecutor("t")
    got = []
    ex.subscribe(ex.key(topics.EVENTS, source="flood"), lambda k, m: got.append(m))
    ex.add(_Flood())
    ex.run(1_000_500_000)     # events at 0, 1, ..., 1000 ms: 1001 of them, each delivered 0.1 ms later
    bad = [e for e in got if e.code == "bad_payload"]
    assert EVENT_BURST + 0.9 * EVENT_RATE_HZ <= len(bad) <= EVENT_BURST + EVENT_RATE_HZ + 1   # 10 at once, ~10 per s
    assert [e.code for e in got].count("other") == 1            # another code has its own budget
    said = sum(int(e.text.split("(")[1].split(" ")[0]) for e in bad if "suppressed" in e.text)
    assert ex.events_suppressed == 1001 - len(bad) and 0 < said <= ex.events_suppressed
    assert all(isinstance(e, msgs.Event.cls) for e in got)
