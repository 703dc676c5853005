"""The emulated EPOS2's regulators in maxon's units (docs/tuning.md §2; docs/reference/epos2.md §1.6): a firmware
gain of one unit is maxon's SI value at the motor shaft, the loops sample at 1 ms, and the integrators hold while
the output is at the current limit (anti-windup)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from devices import epos2 as E


@pytest.fixture
def drive(booted_world):
    return booted_world.epos


def _set(epos, index, sub, value):
    epos.od.set_data(index, sub, epos.od.var(index, sub).encode_raw(value))


def test_one_unit_of_each_position_gain_is_maxons_si_value(drive):
    d = drive.drive
    rad_per_qc = 2 * math.pi / (4 * drive.p.encoder.counts_per_turn)
    for sub, unit in ((1, 10e-3), (3, 80e-6)):        # P: 10 mA/rad, D: 80 uA s/rad (maxon App Notes §9.3.3)
        for s in (1, 2, 3, 4, 5):
            _set(drive, 0x60FB, s, 0)
        _set(drive, 0x60FB, sub, 1000)
        d.clear_regulators()
        d.position_qc = 0
        err_qc = 100
        out = d.position_loop(SimpleNamespace(p=err_qc, v=0.0, a=0.0), 1e-3)
        rate = 1.0 if sub == 1 else 1.0 / 1e-3         # the D part sees the error's change over one 1 ms sample
        assert out == pytest.approx(1000 * unit * err_qc * rad_per_qc * rate, rel=1e-9)


def test_one_unit_of_each_velocity_gain_is_maxons_si_value(drive):
    d = drive.drive
    _set(drive, 0x60F9, 1, 1000)
    _set(drive, 0x60F9, 2, 0)
    d.clear_regulators()
    d.velocity_rpm = 0
    out = d.velocity_loop(600.0, 0.0, 1e-3)            # 600 rpm = 62.8 rad/s at the motor
    assert out == pytest.approx(1000 * 20e-6 * 600 * 2 * math.pi / 60, rel=1e-9)   # 20 uA/(rad/s) per unit


def test_joint_gains_round_trip_through_firmware_units():
    g, k = 111.0, 0.0259 * 111 * 0.75
    units = E.position_gains(110.7, 556.5, 3.032, g, k, 0.0515, 0.04382)
    back = E.gains_si(0x60FB, units, g, k)
    for want, got, unit in zip((110.7, 556.5, 3.032, 0.0515, 0.04382), back,
                               ("position_p", "position_i", "position_d", "velocity_ff", "acceleration_ff")):
        assert abs(got - want) <= 0.5 * E.GAIN_UNITS[unit] * E.to_motor(g, k)   # within half a unit
    with pytest.raises(ValueError, match="outside the EPOS2's 0..32767"):
        E.position_gains(1e6, 0, 0, g, k)


def test_the_position_integrator_holds_while_the_output_is_at_the_current_limit(drive):
    d = drive.drive
    _set(drive, 0x60FB, 1, 100)
    _set(drive, 0x60FB, 2, 1000)
    _set(drive, 0x60FB, 3, 0)
    _set(drive, 0x6410, 2, 1000)                       # 1 A
    d.clear_regulators()
    d.position_qc = 0
    big = SimpleNamespace(p=1900.0, v=0.0, a=0.0)       # 1.9 A of P alone: past the limit
    for _ in range(50):
        d.position_loop(big, 1e-3)
    assert d._pos_integral == 0.0
    small = SimpleNamespace(p=100.0, v=0.0, a=0.0)      # 0.1 A: the integrator runs again
    d.position_loop(small, 1e-3)
    assert d._pos_integral > 0.0


def test_the_values_the_drive_converts_once_are_the_stored_ones_after_every_write(drive):
    """StoredValues reads exactly the objects whose writes renew it, and a write through SDO or by the drive is
    seen at the next step (the current limit, the trip and the current gains)."""
    from sim.epos2.drive import StoredValues
    read = set()
    value = drive.od.value
    drive.od.value = lambda index, sub=0: read.add(index) or value(index, sub)
    try:
        StoredValues(drive.od)
    finally:
        del drive.od.value
    assert read == StoredValues.OBJECTS
    d = drive.drive
    before = d.stored()
    assert d.stored() is before                        # unchanged objects: converted once
    _set(drive, 0x6410, 2, 1500)
    assert d.stored().peak_a == 1.5 and d.stored().trip_a == pytest.approx(2.25, rel=1e-12)
    drive.od.store(0x60F6, 1, 321)
    assert d.stored().kp == 321 * E.GAIN_UNITS["current_p"]
    kept = d.stored()
    _set(drive, 0x2030, 0, 100)                        # the current set-point is not one of them: kept
    assert d.stored() is kept


@pytest.mark.parametrize("mode", [E.MODE_CURRENT, E.MODE_PROFILE_VELOCITY, E.MODE_POSITION])
def test_a_mode_written_during_the_fault_reaction_lets_the_reaction_end_in_fault(booted_world, mode):
    """A master that changes the mode of operation while the drive decelerates after a fault (a tuner cleaning up
    after a software position limit) must not stop that deceleration half-way: the drive reaches Fault."""
    epos, ex = booted_world.epos, booted_world.ex
    for cw in (0x06, 0x07, 0x0F):
        _set(epos, 0x6040, 0, cw)
    ex.run(ex.now_ns() + 200_000_000)
    assert E.sw_state(epos.statusword) == E.SW_OPERATION_ENABLED
    epos.fault(0xFF09)
    assert E.sw_state(epos.statusword) == E.SW_FAULT_REACTION_ENABLED
    _set(epos, 0x6060, 0, mode)
    ex.run(ex.now_ns() + 300_000_000)
    assert E.sw_state(epos.statusword) == E.SW_FAULT, hex(epos.statusword)


def test_after_a_quick_stop_and_disable_voltage_a_new_enabling_follows_the_set_point_again(booted_world):
    """What the driver's safe state does to a drive that is not in fault (quick stop 0x0002, then disable voltage
    0x0000 once at rest) and its recovery (shutdown, switch on, enable): the drive must follow position set-points
    again. It used to keep the finished quick-stop ramp and hold where the ramp ended, whatever the set-point."""
    epos, ex = booted_world.epos, booted_world.ex
    _set(epos, 0x6060, 0, E.MODE_POSITION)

    def enable():
        for cw in (0x06, 0x07, 0x0F):
            _set(epos, 0x6040, 0, cw)
        ex.run(ex.now_ns() + 200_000_000)
        assert E.sw_state(epos.statusword) == E.SW_OPERATION_ENABLED, hex(epos.statusword)

    def move_to(qc):
        _set(epos, 0x2062, 0, qc)
        ex.run(ex.now_ns() + 500_000_000)
        return epos.drive.position_qc

    enable()
    assert abs(move_to(1000) - 1000) <= 20
    _set(epos, 0x6040, 0, E.CW_QUICK_STOP)
    ex.run(ex.now_ns() + 200_000_000)
    assert E.sw_state(epos.statusword) == E.SW_QUICK_STOP_ACTIVE
    _set(epos, 0x6040, 0, E.CW_DISABLE_VOLTAGE)
    ex.run(ex.now_ns() + 50_000_000)
    assert E.sw_state(epos.statusword) == E.SW_SWITCH_ON_DISABLED
    enable()
    assert abs(move_to(2000) - 2000) <= 20   # a step below the following-error limit (0x6065, 2000 qc)


def test_a_register_past_its_range_wraps_as_the_firmwares_does(drive):
    """Position actual (0x6064, INTEGER32) is a counter: past 2^31 quadcounts it wraps in two's complement, as the
    drive's 32-bit register does, instead of failing the TxPDO that reads it (a diverged plant spun the wrist
    60 000 rad and the emulator raised on the next SYNC); within range a value is its own."""
    d = drive.drive
    for qc, held in ((2 ** 31 + 5, -(2 ** 31) + 5), (-(2 ** 31) - 1, 2 ** 31 - 1), (123_456, 123_456), (-7, -7)):
        d.position_qc = qc
        data = drive.od.get_data(0x6064, 0)
        assert len(data) == 4 and int.from_bytes(data, "little", signed=True) == held
    d.velocity_rpm = 2 ** 32 + 3                         # velocity actual (0x606C, INTEGER32) the same way
    assert int.from_bytes(drive.od.get_data(0x606C, 0), "little", signed=True) == 3


def test_a_pdo_mapping_count_over_empty_entries_is_refused(booted_world):
    """0x1A00:0 = 8 over TxPDO1's one default entry (an outside master's mistake, found by writing every object's edge
    values): the emulator accepted it, then raised out of its next SYNC building TxPDO1 from entry 0x0000:00. Now
    the write is refused with CiA 301's 0x06040041 (object cannot be mapped), the mapping is as it was, and the
    drive goes on answering SYNCs with the statusword its one entry maps."""
    import struct
    import can
    ex = booted_world.ex
    port = ex.can("can0", node="master")
    sdo, tpdo1 = [], []
    port.on_frame(lambda m: (sdo if m.arbitration_id == 0x581 else tpdo1 if m.arbitration_id == 0x181 else []).append(
        bytes(m.data)))

    def download(index, sub, value):
        port.send(can.Message(arbitration_id=0x601, is_extended_id=False,
                              data=struct.pack("<BHBB", 0x2F, index, sub, value) + b"\x00\x00\x00"))
        ex.run(ex.now_ns() + 2_000_000)
        return sdo[-1]

    od = booted_world.epos.od
    assert od.value(0x1A00, 0) == 1 and od.value(0x1A00, 2) == 0          # the EPOS2's default: the statusword
    assert download(0x1A00, 0, 0)[0] == 0x60                               # accepted: the mapping may now change
    for count in (8, 2):
        abort = download(0x1A00, 0, count)
        assert abort[0] == 0x80 and struct.unpack_from("<I", abort, 4)[0] == 0x06040041, (count, abort.hex())
    assert download(0x1A00, 0, 1)[0] == 0x60 and od.value(0x1A00, 1) == 0x60410010
    assert download(0x1800, 2, 1)[0] == 0x60                               # TxPDO1 on every SYNC
    port.send(can.Message(arbitration_id=0x000, data=bytes([1, 1]), is_extended_id=False))   # NMT start
    for _ in range(3):
        port.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))          # SYNC
        ex.run(ex.now_ns() + 1_000_000)
    assert len(tpdo1) == 3 and all(len(d) == 2 for d in tpdo1), tpdo1
