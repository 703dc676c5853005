"""A process's batches across a router outage (core/transport.py): numbered, kept, held while no subscriber matches
and sent again in order; a receiver delivers each batch once and counts the ones that never came."""
from __future__ import annotations

from core import msgs, topics
from core.component import Component
from core.transport import BatchExport, BatchReceipt, BatchWriter, Matching, decode_batch
from executors.realtime import RealtimeRunner
from tests.unit.executors.fake_transport import FakeTransport, JointSource


def _writer(i: int, size: int = 10) -> BatchWriter:
    w = BatchWriter()
    w.add("nancy/t/x", i, bytes(size))
    return w


def _received(puts: list, receipt: BatchReceipt) -> list[int]:
    """The first entry's time of every batch the receiver delivers, in arrival order."""
    out = []
    for data in puts:
        b = decode_batch(data)
        take, _ = receipt.accept("nancy/t/@batch/loop", b)
        if take:
            out.append(b.entries[0][1])
    return out


def test_an_outage_holds_the_batches_and_sends_them_again_in_order_each_arriving_once():
    puts, m = [], Matching(True)
    ex = BatchExport(puts.append, m, keep=5, epoch=42, burst=3)
    notes = [ex.push(_writer(i), i * 0.02) for i in range(1, 11)]          # batches 1-10 sent as they come
    assert len(puts) == 10 and notes == [None] * 10
    m.update(False)                                                        # the router is gone (seen after the lease)
    notes = [ex.push(_writer(i), i * 0.02) for i in range(11, 21)]
    assert len(puts) == 10 and ex.unsent == 5 + 10                         # the last 5 sent are kept to send again
    assert notes[0][0] == "batches_held" and notes[1:] == [None] * 9
    m.update(True)
    notes = [ex.push(_writer(i), i * 0.02) for i in range(21, 27)]
    sent = [decode_batch(d).seq for d in puts[10:]]
    assert sent == list(range(6, 27))                                     # in order, from the kept ones on
    assert [len(puts)] == [10 + 21] and ex.unsent == 0
    assert [n[0] if n else None for n in notes] == [None] * 4 + ["batches_resent", None]   # 4 per period: 21 in 5
    assert "held for 0.3 s" in notes[4][1]                                 # from 0.22 s (batch 11) to 0.50 s
    receipt = BatchReceipt()
    assert _received(puts, receipt) == list(range(1, 27))                  # each batch once, in order
    assert receipt.duplicates == 5 and receipt.lost == 0


def test_a_loss_and_a_return_between_two_looks_still_sends_the_kept_batches_again():
    puts, m = [], Matching(True)
    ex = BatchExport(puts.append, m, keep=4, epoch=1)
    for i in range(1, 7):
        ex.push(_writer(i), 0.0)
    m.update(False)
    m.update(True)
    ex.push(_writer(7), 0.1)
    assert [decode_batch(d).seq for d in puts] == [1, 2, 3, 4, 5, 6, 3, 4, 5, 6, 7]


def test_past_the_bound_the_oldest_held_batches_are_dropped_and_the_receiver_counts_them_lost():
    puts, m = [], Matching(True)
    one = len(_writer(0, 1000).take())
    ex = BatchExport(puts.append, m, keep=2, epoch=9, max_held_bytes=5 * one, burst=100)
    for i in range(1, 4):
        ex.push(_writer(i, 1000), 0.0)
    m.update(False)
    for i in range(4, 14):                                                 # 2 kept + 10 held, 5 fit
        ex.push(_writer(i, 1000), 0.0)
    assert ex.unsent == 5 and ex.dropped == 7
    m.update(True)
    note = ex.push(BatchWriter(), 1.0)
    assert note[0] == "batches_resent" and "7 dropped past the" in note[1]
    receipt = BatchReceipt()
    assert _received(puts, receipt) == [1, 2, 3, 9, 10, 11, 12, 13]
    assert receipt.lost == 5 and receipt.duplicates == 0                   # batches 4-8 never came


def test_before_the_first_subscriber_the_last_batches_wait_for_it_without_an_event():
    puts, m = [], Matching(False)
    ex = BatchExport(puts.append, m, keep=3, epoch=5, burst=2)
    assert [ex.push(_writer(i), 0.0) for i in range(1, 6)] == [None] * 5 and puts == []
    assert ex.unsent == 3 and ex.dropped == 0        # the last `keep`: nobody has missed the others yet
    m.update(True)
    assert [ex.push(BatchWriter(), 0.0) for _ in range(2)] == [None, None]
    assert [decode_batch(d).seq for d in puts] == [3, 4, 5]


def test_a_receiver_starts_each_senders_sequence_at_its_first_batch_and_a_new_epoch_at_its_own():
    r = BatchReceipt()
    w = BatchWriter()
    assert r.accept("a", decode_batch(w.take(epoch=1, seq=40))) == (True, 0)   # joined late: nothing counted
    assert r.accept("a", decode_batch(w.take(epoch=1, seq=43))) == (True, 2)
    assert r.accept("a", decode_batch(w.take(epoch=1, seq=43))) == (False, 0)
    assert r.accept("a", decode_batch(w.take(epoch=2, seq=1))) == (True, 0)    # the sender restarted
    assert r.accept("b", decode_batch(w.take(epoch=1, seq=2))) == (True, 0)    # another sender, its own sequence
    assert (r.lost, r.duplicates) == (2, 1)


def test_a_runner_holds_its_batches_while_unmatched_and_reports_a_gap_it_receives():
    tr = FakeTransport()
    runner = RealtimeRunner("t", tr, process="loop", stats_period_s=None, batch_s=0.02, view_s=0.1, lead_s=0.0)

    class Events(Component):
        name = "watch"

        def setup(self, ctx):
            self.got = []
            ctx.subscribe(ctx.key(topics.JOINT_STATE, joint="b"), lambda k, m: None)   # listens: imports batches
            ctx.subscribe(ctx.key(topics.EVENTS, source="*"), lambda k, e: self.got.append((e.code, e.text)))
    src, watch = JointSource(), Events()
    runner.add(src, watch)
    key = topics.batch_key("t", "loop")
    runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
    tr.matching(key).update(False)
    runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
    held = len(tr.puts)
    tr.matching(key).update(True)
    runner.run(until_ns=runner.clock.now_ns() + 300_000_000)
    runner.finish()
    batches = [decode_batch(p) for k, p, a in tr.puts if k == key]
    receipt, positions = BatchReceipt(), []
    for b in batches:
        if receipt.accept(key, b)[0]:
            positions += [msgs.JointState.decode(e[2]).position for e in b.entries if e[0].endswith("/a/state")]
    assert positions == list(range(1, src.n + 1)) and receipt.lost == 0 and receipt.duplicates > 0
    assert held < len(tr.puts)
    assert [c for c, _ in watch.got if c.startswith("batches_")] == ["batches_held", "batches_resent"]
    # another process's batches with one missing: delivered, and the gap reported
    other = topics.batch_key("t", "human")
    for seq in (1, 2, 4):
        w = BatchWriter()
        w.add(topics.key("t", topics.JOINT_STATE, joint="b"), 0, msgs.JointState.encode(msgs.JointState(name="b")))
        tr.deliver(other, w.take(epoch=3, seq=seq))
    runner.run(until_ns=runner.clock.now_ns() + 20_000_000)
    lost = [t for c, t in watch.got if c == "batches_lost"]
    assert len(lost) == 1 and lost[0].startswith("1 batch(es) of 'human' before its batch 4 never came")

