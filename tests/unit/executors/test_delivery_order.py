"""The deterministic executor's order of delivery (executors/deterministic.py)."""
from executors.deterministic import DeterministicExecutor


def test_a_message_reaches_its_subscribers_in_order_before_what_the_first_one_scheduled_for_that_instant():
    """One event per message for all its subscribers: the same order as one event each (subscription order, then
    whatever the first handler scheduled for the same instant)."""
    ex = DeterministicExecutor("order", msg_latency_ns=1000)
    seen = []

    def first(key, payload, t):
        seen.append(("first", t))
        ex.call_at(t, lambda: seen.append(("scheduled by first", ex.now_ns())))
    ex._listen("order/x", first)
    ex._listen("order/*", lambda key, payload, t: seen.append(("second", t)))
    ex._transmit("order/x", b"p", None)
    ex.run(10_000)
    assert seen == [("first", 1000), ("second", 1000), ("scheduled by first", 1000)]
