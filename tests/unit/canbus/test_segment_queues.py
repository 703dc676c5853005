"""The segment's transmit queues (canbus/segment.py): a node holds at most TX_QUEUE frames waiting for the bus and
loses its own past that, never anyone else's; a node that leaves still sends what it had queued."""
from __future__ import annotations

import can

from canbus.segment import TX_QUEUE, CanSegment
from executors.deterministic import DeterministicExecutor


def _bus():
    ex = DeterministicExecutor("seg")
    seg = CanSegment(ex)
    heard = []
    nodes = [seg.attach(lambda m, i=i: heard.append((i, m.arbitration_id))) for i in range(3)]
    return ex, seg, nodes, heard


def _frame(cob):
    return can.Message(arbitration_id=cob, data=bytes(8), is_extended_id=False)


def test_a_flooding_node_loses_its_own_frames_past_its_queue_and_the_others_get_through():
    ex, seg, (flood, other, listener), heard = _bus()
    accepted = sum(seg.submit(flood, _frame(0x001)) for _ in range(TX_QUEUE + 100))
    assert accepted == TX_QUEUE and seg.dropped == 100
    assert seg.submit(other, _frame(0x181))          # another node's queue is its own
    ex.run(int(0.02e9))                               # 20 ms: ~150 frames' worth of bus time, the queue drains
    got = [cob for who, cob in heard if who == listener]
    assert got.count(0x001) == TX_QUEUE and got.count(0x181) == 1
    assert seg.submit(flood, _frame(0x001))           # drained: it may send again


def test_a_node_that_leaves_still_sends_what_it_queued():
    ex, seg, (a, b, listener), heard = _bus()
    seg.submit(b, _frame(0x100))                      # on the wire first
    seg.submit(a, _frame(0x601))                      # waits behind it
    seg.detach(a)                                     # its process ends right after sending its last quick stop
    ex.run(int(0.01e9))
    assert [cob for who, cob in heard if who == listener] == [0x100, 0x601]
    assert all(who != a for who, _ in heard)          # and it hears nothing more
