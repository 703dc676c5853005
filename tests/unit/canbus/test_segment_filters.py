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
