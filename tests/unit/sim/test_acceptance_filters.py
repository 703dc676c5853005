"""The emulated devices' acceptance filters (`accepted_ids`, `request_ids`) against their own frame handlers: every
identifier a device leaves out is one its handler ignores (so the segment and the lockstep may skip it), and the
filter follows the communication objects and the board's base id."""
from __future__ import annotations

import can
import pytest

from devices import ati as A
from devices import epos2 as E


@pytest.fixture
def world(booted_world):
    return booted_world


def _sent(port):
    out = []
    send = port.send
    port.send = lambda m: (out.append(m.arbitration_id), send(m))
    return out


def test_every_identifier_the_epos2_leaves_out_is_one_it_ignores(world):
    epos = world.epos
    epos.on_frame(can.Message(arbitration_id=E.COB_NMT, data=bytes([0x01, 0]), is_extended_id=False))   # start
    assert epos.nmt_state == E.NMT_STATE_OPERATIONAL
    accepted = epos.accepted_ids()
    assert {E.COB_NMT, 0x080, E.COB_SDO_RX + epos.node_id, 0x200 + epos.node_id, 0x181 - 1 + epos.node_id} <= accepted
    sent = _sent(epos.port)
    left_out = [cob for cob in range(0x800) if cob not in accepted]
    assert len(left_out) > 1700
    for cob in left_out:
        for data in (bytes(8), bytes(1)):
            before = epos.frames_ignored
            epos.on_frame(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            assert epos.frames_ignored == before + 1, hex(cob)
        epos.on_frame(can.Message(arbitration_id=cob, is_remote_frame=True, is_extended_id=False))
    assert sent == [] and epos.nmt_state == E.NMT_STATE_OPERATIONAL


def test_the_epos2_filter_follows_its_pdo_cob_ids(world):
    epos = world.epos
    seg = next(iter(world.ex.segments.values()))
    mine = lambda: next(ids for _, d, _, ids in seg._receivers if d == epos.on_frame)   # noqa: E731
    assert mine() == epos.accepted_ids() and 0x321 not in mine()
    epos.od.set_data(0x1401, 1, (0x80000321).to_bytes(4, "little"))  # RxPDO2 invalid, moved to 0x321
    epos.od.set_data(0x1401, 1, (0x321).to_bytes(4, "little"))       # and valid again
    assert 0x321 in mine()
    epos.power_on()                                                  # defaults again
    assert 0x321 not in mine() and mine() == epos.accepted_ids()


def test_every_identifier_the_ati_board_leaves_out_is_one_it_ignores(world):
    board = world.ati
    ids = board.request_ids()
    assert ids == {A.can_id(board.base_id, op) for op in A.REQUEST_OPCODES}
    sent = _sent(board.port)
    for cob in range(0x800):
        if cob in ids:
            continue
        for data in (b"", bytes(1), bytes(8)):
            before = board.requests
            board.on_request(cob, data)
            assert board.requests == before, hex(cob)
    world.ex.run(world.ex.now_ns() + int(0.01e9))
    assert sent == []
