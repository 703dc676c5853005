"""The emulated ATI boards, talked to only over CAN by a client written here from the reference table
(docs/reference/ati.md §1A, §1B) -- not the driver's code and not rig/ati.py's constants."""
from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest

from core.component import Component

from executors.deterministic import DeterministicExecutor
from sim.ati import AtiNetCanOem, Calibration, NetFtCan

BASE = 0x7F          # the rig's default base id: requests and replies on 0x7F0 | opcode
NETFT_BASE = 0x7F0


class Client(Component):
    """A CAN node that sends requests and records every frame it sees, with its executor time."""
    name = "client"

    def setup(self, ctx):
        self.ctx = ctx
        self.port = ctx.can("can0", node="client")
        self.frames = []
        self.port.on_frame(lambda m: self.frames.append((ctx.now_ns(), m)))

    def send(self, cob, data=b""):
        self.port.send(can.Message(arbitration_id=cob, data=bytes(data), is_extended_id=False,
                                   timestamp=self.ctx.now_ns() / 1e9))


class Rig:
    def __init__(self, board, wrench=np.zeros(6), seed=5):
        self.ex = DeterministicExecutor(seed=seed)
        self.client = Client()
        self.board = board
        self.load = np.array(wrench, dtype=float)
        self.ex.add(self.client)
        board.attach(self.ex, self.ex.can("can0", node="ati"), lambda: self.load)
        self.ex.run(1_000_000)

    def ask(self, cob, data=b"", wait_s=0.005):
        """Send a request and return the frames that came back within wait_s: [(t_ns, id, data)]."""
        t0 = self.ex.now_ns()
        n0 = len(self.client.frames)
        self.client.send(cob, data)
        self.ex.run(t0 + int(wait_s * 1e9))
        return [(t - t0, m.arbitration_id, bytes(m.data)) for t, m in self.client.frames[n0:]]


def read_gauges(r, n=1):
    """Mean of n READ_SG replies, gauges in order sg0..sg5 (the reply interleaves 0, 2, 4 / 1, 3, 5)."""
    acc = []
    for _ in range(n):
        d = r.ask((BASE << 4) | 0x0, wait_s=0.001)
        _, g0, g2, g4 = struct.unpack(">Hhhh", d[0][2])
        g1, g3, g5 = struct.unpack(">hhh", d[1][2])
        acc.append([g0, g1, g2, g3, g4, g5])
    return np.mean(acc, axis=0)


def oem(base=BASE, **kw):
    return Rig(AtiNetCanOem(**kw))


def test_read_sg_two_frames_big_endian_interleaved_gauges():
    r = oem()
    reply = r.ask((BASE << 4) | 0x0)
    assert [(i, len(d)) for _, i, d in reply] == [(0x7F0, 8), (0x7F1, 6)]
    status, g0, g2, g4 = struct.unpack(">Hhhh", reply[0][2])
    g1, g3, g5 = struct.unpack(">hhh", reply[1][2])
    sg, _ = r.board.transducer.state, None
    np.testing.assert_allclose([g0, g1, g2, g3, g4, g5], np.rint(sg), atol=0)
    assert status == 0
    assert 100e3 <= reply[0][0] <= 400e3  # turnaround 150 us + one frame
    assert reply[1][0] > reply[0][0]


def test_read_matrix_three_frames_of_two_float32_per_row():
    r = oem()
    rows = []
    for row in range(6):
        reply = r.ask((BASE << 4) | 0x2, [row])
        assert [i for _, i, _ in reply] == [0x7F2, 0x7F3, 0x7F4] and all(len(d) == 8 for _, _, d in reply)
        rows.append([v for _, _, d in reply for v in struct.unpack(">ff", d)])
    M = np.array(rows)
    np.testing.assert_array_equal(M, r.board.M)
    assert np.count_nonzero(np.abs(M) > 1e-6 * np.abs(M).max()) == 36  # full coupling, not diagonal
    assert r.ask((BASE << 4) | 0x2, [6]) == []  # row 6 does not exist: no answer


def test_identity_counts_units_firmware_diagnostics():
    r = oem(serial="FT12345X", firmware=(3, 8, 2))
    assert r.ask((BASE << 4) | 0x5)[0][1:] == (0x7F5, b"FT12345X")
    ((_, i, d),) = r.ask((BASE << 4) | 0x7)
    assert i == 0x7F7 and struct.unpack(">II", d) == (1_000_000, 1_000_000)
    ((_, i, d),) = r.ask((BASE << 4) | 0x8)
    assert i == 0x7F8 and tuple(d) == (2, 3)  # N, N-m
    ((_, i, d),) = r.ask((BASE << 4) | 0xF)
    assert i == 0x7FF and struct.unpack(">BBH", d) == (3, 8, 2)
    volts = {}
    for idx in range(6):
        ((_, i, d),) = r.ask((BASE << 4) | 0x9, [idx])
        assert i == 0x7F9 and len(d) == 2
        volts[idx] = struct.unpack(">H", d)[0] / 4095 * 3.3
    assert abs(volts[0] - 1.65) < 0.01 and abs(volts[3] - 2.5) < 0.01 and volts[5] < 0.01
    assert 1.4 < volts[2] < 1.7  # thermistor divider near 25-28 degC


def test_set_calib_selects_one_of_sixteen_and_an_empty_slot_is_bad():
    cals = [Calibration("SI-20-1"), Calibration("SI-40-2"), Calibration("SI-80-4")]
    r = oem(calibrations=cals)
    ranges = []
    for idx in range(3):
        assert r.ask((BASE << 4) | 0x6, [idx])[0][1:] == (0x7F6, bytes([idx]))
        row0 = [v for _, _, d in r.ask((BASE << 4) | 0x2, [0]) for v in struct.unpack(">ff", d)]
        ranges.append(np.abs(row0).max())
    assert ranges[1] / ranges[0] == pytest.approx(2.0, rel=1e-5) and ranges[2] / ranges[1] == pytest.approx(2.0, rel=1e-5)
    assert r.ask((BASE << 4) | 0x6, [9])[0][2] == b"\x09"
    status = struct.unpack(">H", r.ask((BASE << 4) | 0x0)[0][2][:2])[0]
    assert status & (1 << 6) and status & (1 << 15)  # BAD_ACTIVE_CALIBRATION, ANY_ERROR
    assert struct.unpack(">II", r.ask((BASE << 4) | 0x7)[0][2]) == (0, 0)
    assert r.ask((BASE << 4) | 0x6, [16]) == []  # only 16 slots
    r.ask((BASE << 4) | 0x6, [1])
    assert struct.unpack(">H", r.ask((BASE << 4) | 0x0)[0][2][:2])[0] == 0


def test_reset_is_silent_and_the_board_is_back_after_10_ms():
    r = oem()
    r.board.can_bus_error()
    assert struct.unpack(">H", r.ask((BASE << 4) | 0x0)[0][2][:2])[0] == (1 << 14) | (1 << 15)
    assert r.ask((BASE << 4) | 0xC, wait_s=0.002) == []
    assert r.ask((BASE << 4) | 0x0, wait_s=0.002) == []  # still resetting
    r.ex.run(r.ex.now_ns() + 10_000_000)
    assert struct.unpack(">H", r.ask((BASE << 4) | 0x0)[0][2][:2])[0] == 0


def test_set_baseid_and_set_baud_take_effect_after_a_power_cycle():
    r = oem()
    assert r.ask((BASE << 4) | 0xD, [0x20])[0][1:] == (0x7FD, b"\x20")
    assert r.ask((BASE << 4) | 0x5)[0][1] == 0x7F5  # still at the old base id
    r.board.power_cycle()
    r.ex.run(r.ex.now_ns() + 20_000_000)
    assert r.ask((BASE << 4) | 0x5) == []
    assert r.ask((0x20 << 4) | 0x5)[0][1] == 0x205
    assert r.ask((0x20 << 4) | 0xE, [3])[0][1:] == (0x20E, b"\x03")  # 500 kbit/s
    assert r.ask((0x20 << 4) | 0xE, [2]) == []  # not a divisor of the table
    assert r.ask((0x20 << 4) | 0x5)[0][1] == 0x205
    r.board.power_cycle()
    r.ex.run(r.ex.now_ns() + 20_000_000)
    assert r.ask((0x20 << 4) | 0x5) == []  # the board talks at 500 kbit/s on a 1 Mbit/s bus: nothing


def test_a_new_request_cuts_off_a_reply_in_progress():
    r = oem()
    t0 = r.ex.now_ns()
    r.client.send((BASE << 4) | 0x2, [0])
    r.ex.run(t0 + 200_000)
    r.client.send((BASE << 4) | 0x5)
    r.ex.run(t0 + 5_000_000)
    ids = [m.arbitration_id for t, m in r.client.frames if t >= t0]
    # the request reaches the board at ~0.25 ms: frame 1 went to its CAN controller at 0.205 ms (request end
    # + 150 us) and is sent; frames 2 and 3, due 130 us apart after it, are not; then the serial number
    assert ids == [0x7F2, 0x7F5]
    assert r.board.replies_cut == 1


def test_wrong_length_requests_are_not_answered_and_other_ids_ignored():
    r = oem()
    assert r.ask((BASE << 4) | 0x0, [1]) == []
    assert r.ask((BASE << 4) | 0x5, [0]) == []
    assert r.ask(0x201, [0] * 8) == [] and r.ask((BASE << 4) | 0xA) == []
    assert r.board.requests == 2  # the two malformed ones at 0x7F0 | op; 0x201 is not for it, 0xA not an opcode


def test_saturation_sets_the_adc_status_bits():
    r = oem()
    r.load = np.array([0, 0, 0, 0, 0, 6.0])  # 3 x the SI-40-2 rated 2 N m
    r.ex.run(r.ex.now_ns() + 5_000_000)
    d = r.ask((BASE << 4) | 0x0)
    status = struct.unpack(">H", d[0][2][:2])[0]
    gauges = list(struct.unpack(">hhh", d[0][2][2:])) + list(struct.unpack(">hhh", d[1][2]))
    assert status & ((1 << 1) | (1 << 2)) and status & (1 << 15)
    assert any(abs(g) >= 32767 for g in gauges)


def test_dropped_replies_and_stuck_gauge_and_offset_jump():
    r = oem()
    r.board.drop_replies(2)
    assert r.ask((BASE << 4) | 0x0) == [] and r.ask((BASE << 4) | 0x5) == []
    assert len(r.ask((BASE << 4) | 0x0)) == 2

    def g(reply):
        return [struct.unpack(">Hhhh", reply[0][2])[1], struct.unpack(">hhh", reply[1][2])[0]]
    before = g(r.ask((BASE << 4) | 0x0))
    r.board.transducer.offset_jump(1, 5000)
    after = g(r.ask((BASE << 4) | 0x0))
    assert abs(after[1] - before[1] - 5000) < 50 and abs(after[0] - before[0]) < 50
    r.board.transducer.stick(0, 1234)
    r.load = np.array([5.0, 0, 0, 0, 0, 0])
    r.ex.run(r.ex.now_ns() + 5_000_000)
    assert g(r.ask((BASE << 4) | 0x0))[0] == 1234


def test_gauges_follow_the_load_through_the_inverse_matrix():
    """The client inverts the matrix it read and checks counts / counts-per-unit against the load."""
    r = oem()
    M = np.array([[v for _, _, d in r.ask((BASE << 4) | 0x2, [row]) for v in struct.unpack(">ff", d)] for row in range(6)])

    zero = read_gauges(r, 200)
    load = np.array([10.0, -5.0, 30.0, 0.5, -0.3, 0.8])
    r.load = load
    r.ex.run(r.ex.now_ns() + 10_000_000)
    w = M @ (read_gauges(r, 200) - zero) / 1e6
    noise = np.array(r.board.cal.noise) * math.sqrt(2 / 200)
    assert np.all(np.abs(w - load) < 5 * noise + 1e-3 * np.abs(load))


# ---- Net F/T CAN (§1B) ------------------------------------------------------------------------------
def test_netft_long_and_short_data_little_endian_with_bias_on_the_device():
    r = Rig(NetFtCan(Calibration("SI-40-2")), wrench=[2.0, -1.0, 5.0, 0.1, -0.05, 0.2])
    r.ex.run(r.ex.now_ns() + 10_000_000)
    long = r.ask(NETFT_BASE, [0x01])
    assert [(i, len(d)) for _, i, d in long] == [(NETFT_BASE + k, 8) for k in (1, 2, 3, 4)]
    (fx, tx), (fy, ty), (fz, tz), (status, sample) = (struct.unpack("<ii", d) for _, _, d in long)
    offset = r.board.transducer.offsets  # the box zeroes at its factory offsets: drift aside, counts = load
    w = np.array([fx, fy, fz, tx, ty, tz]) / 1e6
    np.testing.assert_allclose(w, [2.0, -1.0, 5.0, 0.1, -0.05, 0.2], atol=0.1)
    assert status == 0 and sample > 0 and offset is not None
    short = r.ask(NETFT_BASE, [0x02])
    assert [(i, len(d)) for _, i, d in short] == [(NETFT_BASE + 5, 8), (NETFT_BASE + 6, 8)]
    sfx, stx, sfy, sty = struct.unpack("<hhhh", short[0][2])
    sfz, stz, _, sample16 = struct.unpack("<hhhh", short[1][2])
    scale_f = math.ceil(1.5 * 120 * 1e6 / 32767)  # 1.5 x the largest rated force fits in int16
    assert abs(sfz * scale_f / 1e6 - 5.0) < 0.1
    assert r.ask(NETFT_BASE, [0x04]) == []  # bias: no reply
    (fx, tx), (fy, ty), (fz, tz), _ = (struct.unpack("<ii", d) for _, _, d in r.ask(NETFT_BASE, [0x01]))
    assert np.all(np.abs(np.array([fx, fy, fz, tx, ty, tz]) / 1e6) < 0.15)
    assert r.ask(NETFT_BASE, [0x03]) == [] and r.ask(NETFT_BASE + 1, [0x01]) == []


def test_netft_new_request_terminates_the_transmission():
    r = Rig(NetFtCan())
    t0 = r.ex.now_ns()
    r.client.send(NETFT_BASE, [0x01])
    r.ex.run(t0 + 300_000)
    r.client.send(NETFT_BASE, [0x02])
    r.ex.run(t0 + 5_000_000)
    ids = [m.arbitration_id - NETFT_BASE for t, m in r.client.frames if t >= t0]
    assert ids[:2] == [1, 2] and ids[-2:] == [5, 6] and 4 not in ids


def _status(r):
    return struct.unpack(">H", r.ask((BASE << 4) | 0x0)[0][2][:2])[0]


def test_temperature_supply_and_watchdog_status_bits():
    r = oem()
    thermistor = lambda: struct.unpack(">H", r.ask((BASE << 4) | 0x9, [2])[0][2])[0]  # noqa: E731
    cold = thermistor()
    r.board.transducer.extra_temp_K = 40.0  # 65 degC and more: above the 60 degC limit
    assert _status(r) == (1 << 11) | (1 << 15) and thermistor() < cold  # NTC: hotter, lower voltage
    r.board.transducer.extra_temp_K = -30.0
    assert _status(r) == (1 << 12) | (1 << 15)
    r.board.transducer.extra_temp_K = 0.0
    r.board.supply_V = 4.2
    assert _status(r) == (1 << 5) | (1 << 15)
    assert struct.unpack(">H", r.ask((BASE << 4) | 0x9, [3])[0][2])[0] == round(2.1 / 3.3 * 4095)
    r.board.supply_V = 5.0
    r.board.watchdog_reset()
    assert r.ask((BASE << 4) | 0x5, wait_s=0.002) == []
    r.ex.run(r.ex.now_ns() + 10_000_000)
    assert _status(r) == 1 | (1 << 15)
    r.ask((BASE << 4) | 0xC)
    r.ex.run(r.ex.now_ns() + 10_000_000)
    assert _status(r) == 0


def test_offsets_drift_and_follow_the_temperature():
    r = oem()

    g0 = read_gauges(r, 100)
    r.ex.run(r.ex.now_ns() + 120_000_000_000)  # two minutes later, unloaded, same temperature aside warm-up
    g1 = read_gauges(r, 100)
    warm = r.board.transducer.temp_coeff * (r.board.transducer.temperature_C(r.ex.now_ns()) - 25.0)
    walk = g1 - g0 - warm
    # the random walk of 0.5 counts/sqrt(s) over 120 s: ~5.5 counts per gauge; the noise of the means ~0.3
    assert 1.0 < np.sqrt(np.mean(walk ** 2)) < 20.0
    r.board.transducer.extra_temp_K = 10.0
    g2 = read_gauges(r, 100)
    np.testing.assert_allclose(g2 - g1, r.board.transducer.temp_coeff * 10.0, atol=1.5)


def test_hardware_fault_bits():
    r = oem()
    for bit in (3, 7, 8):
        r.board.hardware_fault(1 << bit)
        assert _status(r) == (1 << bit) | (1 << 15)
        r.board.hardware_fault(1 << bit, False)
    assert _status(r) == 0
    with pytest.raises(ValueError, match="EEPROM, ground or configuration"):
        r.board.hardware_fault(1 << 14)
