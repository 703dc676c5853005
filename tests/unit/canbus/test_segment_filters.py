"""The segment's acceptance filters (canbus/segment.py `accept`): a node that names its identifiers hears only those,
every other node still hears everything, and a new filter takes effect from the next frame."""
from __future__ import annotations

import can

from canbus.segment import CanSegment, SegmentPort
from executors.deterministic import DeterministicExecutor


def test_a_port_with_a_filter_hears_only_its_identifiers_and_the_others_hear_all():
    ex = DeterministicExecutor("seg")
    seg = CanSegment(ex)
    sender, filtered, everything = SegmentPort(seg), SegmentPort(seg), SegmentPort(seg)
    heard = {"filtered": [], "everything": []}
    filtered.on_frame(lambda m: heard["filtered"].append(m.arbitration_id))
    everything.on_frame(lambda m: heard["everything"].append(m.arbitration_id))
    filtered.accept({0x181, 0x080})
    for cob in (0x080, 0x181, 0x281, 0x7F0):
        sender.send(can.Message(arbitration_id=cob, data=bytes(2), is_extended_id=False))
    ex.run(int(0.005e9))
    assert heard["filtered"] == [0x080, 0x181]
    assert heard["everything"] == [0x080, 0x181, 0x281, 0x7F0]
    filtered.accept(None)                              # back to all
    sender.send(can.Message(arbitration_id=0x7F0, data=bytes(2), is_extended_id=False))
    ex.run(int(0.01e9))
    assert heard["filtered"] == [0x080, 0x181, 0x7F0] and seg.frames == 5


def test_a_filter_crosses_the_hub_connection_whole():
    """rigcan's filter records: the id set the client names is the one the hub applies; None is all; ids past
    11 bits are refused."""
    import pytest
    from canbus.rigcan import _REC, REC_SIZE, _FilterReader, filter_records
    for ids in ({0x000, 0x080, 0x181, 0x7FF}, set(range(0x701, 0x780)), set(), None):
        raw, reader, out = filter_records(ids), _FilterReader(), []
        for k in range(0, len(raw), REC_SIZE):
            _, _, arb, flags, _, data = _REC.unpack(raw[k:k + REC_SIZE])
            out.append(reader.add(arb, data))
        assert [done for _, done in out] == [False] * (len(out) - 1) + [True]
        assert out[-1][0] == (None if ids is None else frozenset(ids))
    with pytest.raises(ValueError, match="11-bit"):
        filter_records({0x800})


def test_who_hears_a_frame_follows_every_change_of_the_nodes_after_frames_went_by():
    """The segment keeps each (sender, identifier)'s receivers: a second handler, a node leaving and a flood of
    identifiers all take effect from the next frame, and the kept table stays bounded."""
    from canbus.segment import TARGETS_CACHE
    ex = DeterministicExecutor("seg")
    seg = CanSegment(ex)
    sender, a, b = SegmentPort(seg), SegmentPort(seg), SegmentPort(seg)
    heard = []
    a.on_frame(lambda m: heard.append(("a", m.arbitration_id)))
    b.on_frame(lambda m: heard.append(("b", m.arbitration_id)))

    def send(cob, until_s):
        sender.send(can.Message(arbitration_id=cob, data=bytes(1), is_extended_id=False))
        ex.run(int(until_s * 1e9))
    send(0x181, 0.001)
    a.on_frame(lambda m: heard.append(("a2", m.arbitration_id)))   # a now fans out to two handlers
    send(0x181, 0.002)
    seg.detach(b.node_id)
    send(0x181, 0.003)
    assert heard == [("a", 0x181), ("b", 0x181), ("a", 0x181), ("a2", 0x181), ("b", 0x181), ("a", 0x181), ("a2", 0x181)]
    for k in range(TARGETS_CACHE + 10):          # as many identifiers as a fuzzing master sends, extended ones
        seg._deliver(sender.node_id, can.Message(arbitration_id=k, data=b"", is_extended_id=True), 0)
    assert len(seg._targets) <= TARGETS_CACHE and len(heard) == 7 + 2 * (TARGETS_CACHE + 10)
