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
