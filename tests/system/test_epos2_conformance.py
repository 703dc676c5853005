"""EPOS2 emulator conformance, driven only through CAN by the `canopen` library as an outside master.

The emulator runs inside the wrist world (SimWorld: MuJoCo plant, EPOS2, ATI) in the deterministic executor;
canopen joins its CAN segment through the `riglockstep` python-can interface (canbus/lockstep.py). Expected values come from
docs/reference/epos2.md (statusword table §1.8, EMCY codes §1.9, NMT §1.10, PDO defaults §1.7).
"""
from __future__ import annotations

import math
import struct

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from devices import epos2 as E
from core.component import Component
from executors.deterministic import DeterministicExecutor
from sim.world import SimWorld

NODE = 1


class FrameTap(Component):
    name = "tap"

    def __init__(self):
        self.frames = []

    def setup(self, ctx):
        ctx.can("can0", node="tap").on_frame(lambda m: self.frames.append((ctx.now_ns(), m)))

    def since(self, t_ns, cob=None):
        """Data frames (not RTRs) seen from t_ns on, optionally only those with one COB-ID."""
        return [(t, m) for t, m in list(self.frames)
                if t >= t_ns and not m.is_remote_frame and (cob is None or m.arbitration_id == cob)]


class Bench:
    def __init__(self):
        self.ex = DeterministicExecutor("conformance", seed=1)
        self.world = SimWorld()
        self.tap = FrameTap()
        self.ex.add(self.world, self.tap)
        self.epos = self.world.epos
        self.bus = can.Bus(interface="riglockstep", channel="can0", executor=self.ex, speed=5.0)
        self.net = canopen.Network(self.bus)
        self.net.connect()
        self.node = canopen.RemoteNode(NODE, str(E.EDS_PATH))
        self.net.add_node(self.node)
        assert self.wait(lambda: self.epos.nmt_state == E.NMT_STATE_PREOP, 1.0), "no boot-up"
        p = self.world.params  # the regulator tuning the driver writes for this motor (rig.scenario.axis_from_plant)
        gains = {0x60F6: E.current_gains(p.motor.inductance, p.motor.resistance, p.current_loop.bandwidth_hz),
                 0x60F9: E.velocity_gains(p.velocity_loop.kp, p.velocity_loop.ki, p.gear.ratio, p.torque_per_amp),
                 0x60FB: E.position_gains(p.position_loop.kp, p.position_loop.ki, p.position_loop.kd,
                                          p.gear.ratio, p.torque_per_amp, p.position_loop.velocity_ff,
                                          p.position_loop.acceleration_ff)}
        for index, values in gains.items():
            for sub, v in enumerate(values, start=1):
                self.node.sdo[index][sub].raw = v
        self.node.sdo[0x6067].raw = 20   # position window [qc] and time [ms]: target reached means settled
        self.node.sdo[0x6068].raw = 10

    def now(self):
        return self.ex.now_ns()

    def wait(self, cond, seconds):
        """Advance simulated time until cond() (checked every ms) or `seconds` pass; the result of cond."""
        end = self.now() + int(seconds * 1e9)
        while self.now() < end:
            with self.bus.lock:
                if cond():
                    return True
            self.bus.advance(0.001)
        with self.bus.lock:
            return cond()

    def emcy(self, code, seconds=0.5):
        """Whether the canopen EMCY consumer has logged `code` (waiting up to `seconds` of simulated time)."""
        return self.wait(lambda: any(e.code == code for e in self.node.emcy.log), seconds)

    def sw(self):
        return self.node.sdo[0x6041].raw

    def cw(self, value):
        self.node.sdo[0x6040].raw = value

    def enable(self, mode):
        self.node.sdo[0x6060].raw = mode
        for cw in (E.CW_SHUTDOWN, E.CW_SWITCH_ON, E.CW_ENABLE_OPERATION):
            self.cw(cw)
        assert self.wait(lambda: self.epos.state == E.SW_OPERATION_ENABLED, 0.1)

    def close(self):
        self.net.disconnect()


@pytest.fixture
def bench():
    b = Bench()
    try:
        yield b
    finally:
        b.close()


def _sdo_abort(fn) -> int:
    with pytest.raises(SdoAbortedError) as err:
        fn()
    return err.value.code


def test_every_object_reads_with_its_type_and_writes_by_access(bench):
    sdo = bench.node.sdo
    checked = 0
    for obj in E.all_objects():
        sub = obj.sub or 0
        if obj.access == "wo":
            assert _sdo_abort(lambda: sdo.upload(obj.index, sub)) == 0x06010001
            continue
        if obj.dtype == E.DOMAIN:   # the data recorder's buffer: nothing recorded yet (tests/unit/sim/test_epos2_recorder.py)
            assert _sdo_abort(lambda: sdo.upload(obj.index, sub)) == 0x08000024
            continue
        raw = sdo.upload(obj.index, sub)
        if obj.dtype != E.VSTRING:
            assert len(raw) * 8 == E.dtype_bits(obj.dtype), f"0x{obj.index:04X}:{sub} length {len(raw)}"
        var = bench.node.object_dictionary[obj.index]
        var = var if obj.sub is None else var[sub]
        value = var.decode_raw(raw)
        if obj.access in ("ro", "const"):
            assert _sdo_abort(lambda: sdo.download(obj.index, sub, raw)) == 0x06010002, f"0x{obj.index:04X}:{sub}"
        elif (0x1600 <= obj.index <= 0x1603 or 0x1A00 <= obj.index <= 0x1A03) and sub and sdo[obj.index][0].raw:
            assert _sdo_abort(lambda: sdo.download(obj.index, sub, raw)) == 0x06010000  # sub 0 must be 0 first
        elif obj.index not in (0x6040, 0x1010, 0x1011, 0x60C4) and not (obj.index == 0x1003 and value):
            sdo.download(obj.index, sub, raw)  # writing back what was read is accepted
            assert sdo.upload(obj.index, sub) == raw
        if obj.access in ("rw", "rww") and obj.high is not None and obj.high < 2 ** (E.dtype_bits(obj.dtype) - 1) - 1:
            assert _sdo_abort(lambda: sdo.download(obj.index, sub, var.encode_raw(obj.high + 1))) == 0x06090031
        if obj.access in ("rw", "rww") and obj.low is not None and obj.low > 0:
            assert _sdo_abort(lambda: sdo.download(obj.index, sub, var.encode_raw(obj.low - 1))) == 0x06090032
        checked += 1
    assert checked > 150
    assert sdo[0x1008].raw == "EPOS2 70/10"  # a segmented upload (11 bytes)
    assert sdo[0x1018][1].raw == E.VENDOR_ID and sdo[0x1018][2].raw == E.PRODUCT_CODE
    assert _sdo_abort(lambda: sdo.upload(0x6003, 0)) == 0x06020000
    assert _sdo_abort(lambda: sdo.upload(0x60F9, 3)) == 0x06090011  # the EPOS2 has no 0x60F9:3 (docs/reference/epos2.md §1.6)
    assert _sdo_abort(lambda: sdo.download(0x6060, 0, b"\x02")) == 0x06090030  # mode 2 does not exist on an EPOS2


def test_nmt_boot_states_gate_sdo_and_heartbeat(bench):
    b = bench
    t0 = b.now()
    b.node.nmt.send_command(E.NMT_RESET_NODE)
    assert b.wait(lambda: b.tap.since(t0, 0x700 + NODE), 0.5)
    (t_boot, boot), = b.tap.since(t0, 0x700 + NODE)
    t_reset = b.tap.since(t0, 0x000)[0][0]  # when the NMT frame reached the bus (the test thread runs freely)
    assert bytes(boot.data) == b"\x00" and abs((t_boot - t_reset) / 1e6 - 262) < 1
    b.node.sdo[0x1017].raw = 10
    t1 = b.now()
    b.wait(lambda: False, 0.1)
    beats = b.tap.since(t1, 0x700 + NODE)
    assert len(beats) >= 9 and all(bytes(m.data) == b"\x7f" for _, m in beats)
    assert all(abs(t_b - t_a - 10_000_000) < 200_000 for (t_a, _), (t_b, _) in zip(beats, beats[1:]))
    b.node.nmt.state = "OPERATIONAL"
    t2 = b.now()
    b.wait(lambda: False, 0.03)
    assert bytes(b.tap.since(t2, 0x700 + NODE)[-1][1].data) == b"\x05"
    assert b.sw() & E.SW_REMOTE
    b.node.nmt.state = "STOPPED"
    t3 = b.now()
    b.wait(lambda: False, 0.03)
    assert bytes(b.tap.since(t3, 0x700 + NODE)[-1][1].data) == b"\x04"
    with pytest.raises(SdoCommunicationError):
        b.node.sdo[0x6041].raw  # no SDO in Stopped
    b.node.nmt.state = "PRE-OPERATIONAL"
    assert not b.sw() & E.SW_REMOTE
    t4 = b.now()
    b.node.nmt.send_command(E.NMT_RESET_COMM)
    assert b.wait(lambda: any(bytes(m.data) == b"\x00" for _, m in b.tap.since(t4, 0x700 + NODE)), 0.05)
    assert b.node.sdo[0x1017].raw == 0  # communication objects back to their defaults


def test_node_guarding_toggle_and_life_guarding_timeout(bench):
    b = bench
    b.node.sdo[0x100C].raw = 20
    b.node.sdo[0x100D].raw = 3
    replies = []
    for _ in range(4):
        t = b.now()
        b.bus.send(canopen.network.can.Message(arbitration_id=0x700 + NODE, is_remote_frame=True, is_extended_id=False))
        assert b.wait(lambda: b.tap.since(t, 0x700 + NODE), 0.01)
        replies.append(b.tap.since(t, 0x700 + NODE)[0][1].data[0])
        b.wait(lambda: False, 0.01)
    assert replies == [0x7F, 0xFF, 0x7F, 0xFF]  # pre-operational with the toggle bit
    t_rtr = max(t for t, m in b.tap.frames if m.is_remote_frame)
    assert b.wait(lambda: b.tap.since(t_rtr, 0x80 + NODE), 0.1)  # no RTR for guard time x life time factor
    (t_emcy, emcy), = b.tap.since(t_rtr, 0x80 + NODE)
    assert struct.unpack_from("<H", emcy.data)[0] == 0x8130 and abs((t_emcy - t_rtr) / 1e6 - 60) < 0.5
    assert b.epos.state == E.SW_FAULT
    assert b.node.sdo[0x1001].raw & 0x10 and b.node.sdo[0x1003][1].raw == 0x8130


def test_heartbeat_consumer_timeout_raises_life_guard_emcy(bench):
    b = bench
    b.node.sdo[0x1016][1].raw = (5 << 16) | 30  # consume node 5's heartbeat, 30 ms
    b.enable(E.MODE_CURRENT)
    b.bus.send(canopen.network.can.Message(arbitration_id=0x705, data=b"\x05", is_extended_id=False))
    b.wait(lambda: False, 0.02)
    assert b.epos.state == E.SW_OPERATION_ENABLED
    t_hb = max(t for t, m in b.tap.frames if m.arbitration_id == 0x705)
    assert b.wait(lambda: b.tap.since(t_hb, 0x80 + NODE), 0.05)
    (t_emcy, emcy), = b.tap.since(t_hb, 0x80 + NODE)
    assert struct.unpack_from("<H", emcy.data)[0] == 0x8130 and abs((t_emcy - t_hb) / 1e6 - 30) < 0.5
    assert b.emcy(0x8130) and b.epos.state in (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED)


def test_pdo_configuration_transmission_types_rtr_and_errors(bench):
    b = bench
    tp = b.node.tpdo
    tp.read()
    tp[1].clear()
    tp[1].add_variable(0x6041)
    tp[1].add_variable(0x6064)
    tp[1].trans_type = 2  # every second SYNC
    tp[1].enabled = True
    tp[3].clear()
    tp[3].add_variable(0x6041)
    tp[3].trans_type = 255  # event driven
    tp[3].inhibit_time = 50  # 5 ms
    tp[3].enabled = True
    tp.save()
    b.node.nmt.state = "OPERATIONAL"
    t = b.now()
    for _ in range(6):
        b.net.sync.transmit()
        b.wait(lambda: False, 0.001)
    assert len(b.tap.since(t, 0x180 + NODE)) == 3
    assert len(b.tap.since(t, 0x380 + NODE)) == 1  # the event TxPDO's first transmission on entering operational
    t = b.now()
    b.cw(E.CW_SHUTDOWN)
    b.wait(lambda: False, 0.002)  # the change goes out at the drive's next 1 ms tick ...
    b.cw(E.CW_SWITCH_ON)          # ... and a second change within the 5 ms inhibit time waits for it
    b.wait(lambda: False, 0.01)
    sent = b.tap.since(t, 0x380 + NODE)
    assert len(sent) == 2 and sent[1][0] - sent[0][0] >= 5e6
    assert struct.unpack_from("<H", sent[-1][1].data)[0] & E.SW_STATE_MASK == E.SW_SWITCHED_ON
    # the mapping of a PDO can change only in pre-operational (maxon abort "wrong NMT state")
    assert _sdo_abort(lambda: b.node.sdo.download(0x1A00, 0, b"\x00")) == 0x0F00FFC0
    # RTR on a TxPDO whose COB-ID allows it (bit 30 clear)
    b.node.nmt.state = "PRE-OPERATIONAL"
    b.node.sdo[0x1801][1].raw = 0x280 + NODE
    b.node.sdo[0x1801][2].raw = 253
    b.node.nmt.state = "OPERATIONAL"
    t = b.now()
    b.bus.send(canopen.network.can.Message(arbitration_id=0x280 + NODE, is_remote_frame=True, is_extended_id=False))
    assert b.wait(lambda: b.tap.since(t, 0x280 + NODE), 0.01)
    # a RxPDO shorter than its mapping: EMCY 0x8210, not applied
    b.bus.send(canopen.network.can.Message(arbitration_id=0x400 + NODE, data=b"\x0f\x00", is_extended_id=False))
    assert b.emcy(0x8210)
    # synchronous RxPDO applied at the next SYNC only
    b.node.nmt.state = "PRE-OPERATIONAL"
    b.node.sdo[0x1400][2].raw = 1
    b.node.nmt.state = "OPERATIONAL"
    b.bus.send(canopen.network.can.Message(arbitration_id=0x200 + NODE, data=struct.pack("<H", 0x06), is_extended_id=False))
    b.wait(lambda: False, 0.005)
    assert b.epos.controlword != 0x06
    b.net.sync.transmit()
    b.wait(lambda: False, 0.002)
    assert b.epos.controlword == 0x06


def test_state_machine_statusword_at_each_step(bench):
    b = bench
    m = E.SW_STATE_MASK
    assert b.sw() & m == 0x0140
    b.node.sdo[0x6060].raw = E.MODE_POSITION
    seen = []
    for cw, want in ((0x06, 0x0121), (0x07, 0x0123)):
        b.cw(cw)
        seen.append(b.sw())
        assert seen[-1] & m == want
    b.node.nmt.state = "OPERATIONAL"  # TxPDO1 (statusword, event driven) shows every state change
    t = b.now()
    b.cw(0x0F)
    b.wait(lambda: b.epos.state == E.SW_OPERATION_ENABLED, 0.05)
    b.wait(lambda: False, 0.003)
    states = [struct.unpack_from("<H", msg.data)[0] & m for _, msg in b.tap.since(t, 0x180 + NODE)]
    if states[0] == 0x0123:  # the event TxPDO's first transmission on entering operational may fall after t
        states = states[1:]
    assert states == [0x4123, 0x4133, 0x0137]  # refresh, measure init, operation enabled (docs/reference/epos2.md §1.8)
    assert b.sw() & m == 0x0137 and b.sw() & 0x0100
    b.cw(0x02)
    assert b.sw() & m == 0x0117  # quick stop active
    b.cw(0x0F)
    assert b.sw() & m == 0x0137  # transition 16
    b.cw(0x07)
    # disable operation with 0x605C = 1 (the default) slows down first and switches at the end of the ramp, one
    # control tick at rest: the SDO read right after the write may land in the same tick
    assert b.wait(lambda: b.epos.state == E.SW_SWITCHED_ON, 0.02)
    assert b.sw() & m == 0x0123  # disable operation
    b.cw(0x00)
    assert b.sw() & m == 0x0140  # disable voltage
    b.enable(E.MODE_POSITION)
    b.node.sdo[0x6065].raw = 100
    b.node.sdo[0x2062].raw = b.node.sdo[0x6064].raw + 5000  # a step far beyond the max following error
    assert b.wait(lambda: b.epos.state == E.SW_FAULT, 0.5)
    assert b.sw() & m == 0x0108 and b.emcy(0x8611)
    b.cw(0x00)
    b.cw(0x80)  # fault reset on the rising edge of bit 7
    assert b.sw() & m == 0x0140 and b.node.sdo[0x1001].raw == 0
    assert b.node.sdo[0x1003][0].raw >= 1
    b.node.sdo[0x1003][0].raw = 0
    assert b.node.sdo[0x1003][0].raw == 0
    assert _sdo_abort(lambda: b.node.sdo.download(0x1003, 0, b"\x01")) == 0x06090030


def _rad(b, qc):
    return qc / b.world.params.quadcounts_per_rad


def test_current_velocity_and_position_modes_move_the_plant(bench):
    b = bench
    b.enable(E.MODE_CURRENT)
    with b.bus.lock:
        q0 = b.world.plant.q
    b.node.sdo[0x2030].raw = 300
    b.wait(lambda: False, 0.1)
    # displacement, not speed: simulated time runs on while this thread is descheduled (paced to the wall
    # clock), so the wrist may already rest on its end stop; the current loop holds 300 mA either way
    with b.bus.lock:
        assert b.world.plant.q - q0 > 0.01
    assert abs(b.node.sdo[0x6078].raw - 300) < 30
    b.node.sdo[0x2030].raw = 0
    b.cw(0)
    b.enable(E.MODE_VELOCITY)
    b.node.sdo[0x206B].raw = -1000  # rpm at the motor, back toward 0 (the end stops are at +-2 rad)
    w_expected = -1000 * 2 * math.pi / 60 / b.world.params.gear.ratio  # 0.94 rad/s: > 3.5 s from stop to stop
    with b.bus.lock:
        t_cmd = b.now()
    samples = []

    def settled_and_free():
        """The plant's speed once the loop has settled (0.3 s) and while the wrist is clear of its end stops:
        simulated time runs on while this thread is descheduled, so the window is found, not assumed."""
        if b.now() - t_cmd > 0.3e9 and abs(b.world.plant.q) < 1.8:
            samples.append(b.world.plant.q_dot)
        return len(samples) >= 50

    assert b.wait(settled_and_free, 4.0), f"{len(samples)} samples clear of the end stops"
    assert abs(b.node.sdo[0x2028].raw + 1000) < 100
    samples.sort()
    assert abs(samples[len(samples) // 2] - w_expected) < 0.02
    b.node.sdo[0x206B].raw = 0
    assert b.wait(lambda: abs(b.world.plant.q_dot) < 1e-3, 0.5)
    b.cw(0)
    b.enable(E.MODE_POSITION)
    target = b.node.sdo[0x6064].raw - 3000
    b.node.sdo[0x6065].raw = 10000  # the default 2000 qc would fault this step (0x8611)
    b.node.sdo[0x2062].raw = target
    b.wait(lambda: False, 1.0)
    assert abs(b.node.sdo[0x6064].raw - target) < 50


@pytest.mark.parametrize("index, cw, final", [(0x605C, 0x07, E.SW_SWITCHED_ON), (0x605B, 0x06, E.SW_READY_TO_SWITCH_ON)])
def test_disable_operation_and_shutdown_option_codes(bench, index, cw, final):
    """0x605C / 0x605B = 1: slow down with the profile deceleration 0x6084, then leave operation enabled;
    = 0: the power stage goes off at once (docs/reference/epos2.md §1.1: defaults 1 and 0)."""
    b = bench
    b.node.sdo[0x6084].raw = 5000  # rpm/s: from -1000 rpm, 0.2 s to rest
    for code in (1, 0):
        b.node.sdo[index].raw = code
        b.enable(E.MODE_VELOCITY)
        b.node.sdo[0x206B].raw = -1000
        assert b.wait(lambda: abs(b.epos.velocity_rpm + 1000) < 100, 0.5)
        with b.bus.lock:
            t0 = b.now()
        b.cw(cw)
        assert b.wait(lambda: b.epos.state == final, 0.6)
        with b.bus.lock:
            t_off, v_off = b.now() - t0, b.epos.velocity_rpm
        if code == 1:
            assert 0.15e9 < t_off < 0.35e9 and abs(v_off) < 100  # the 0.2 s ramp, at rest when it switched
        else:
            assert t_off < 0.05e9
        b.node.sdo[0x206B].raw = 0
        b.cw(0)
        b.wait(lambda: abs(b.world.plant.q_dot) < 1e-3, 1.0)


def test_profile_position_reaches_target_with_the_configured_profile(bench):
    b = bench
    b.enable(E.MODE_PROFILE_POSITION)
    sdo = b.node.sdo
    sdo[0x6081].raw = 3000   # rpm
    sdo[0x6083].raw = 20000  # rpm/s
    sdo[0x6084].raw = 20000
    start = sdo[0x6064].raw
    sdo[0x607A].raw = 40000  # relative: bit 6
    velocities = []
    t_req = b.now()
    b.cw(0x0F | 0x10 | 0x40)
    t0 = b.tap.since(t_req, 0x600 + NODE)[0][0]  # the controlword download's request on the bus
    assert sdo[0x6041].raw & E.SW_SETPOINT_ACK
    b.cw(0x0F | 0x40)
    done = b.wait(lambda: velocities.append(b.epos.velocity_rpm) or b.epos.statusword & E.SW_TARGET_REACHED, 3.0)
    t_move = (b.now() - t0) / 1e9
    assert done and abs(sdo[0x6064].raw - (start + 40000)) < 30
    assert abs(max(velocities) - 3000) < 200
    # trapezoid: 40000 qc = 19.5 turns; ramps of 3000 rpm at 20000 rpm/s take 0.15 s each; then the 10 ms window
    turns = 40000 / (4 * b.world.params.encoder.counts_per_turn)
    expect = turns / (3000 / 60) + 3000 / 20000 + 0.01
    assert expect - 0.002 <= t_move < expect + 0.03  # plus settling into the 20 qc window (t_move starts when the SDO
    # write returned, up to ~1 ms after the drive took the set-point)
    sdo[0x607A].raw = start
    b.cw(0x0F | 0x10)  # absolute
    b.cw(0x0F)
    assert b.wait(lambda: b.epos.statusword & E.SW_TARGET_REACHED, 3.0)
    assert abs(sdo[0x6064].raw - start) < 30


def test_profile_velocity_reaches_speed_and_halts(bench):
    b = bench
    b.enable(E.MODE_PROFILE_VELOCITY)
    b.node.sdo[0x606D].raw = 100
    b.node.sdo[0x606E].raw = 10
    b.node.sdo[0x6083].raw = 10000
    b.node.sdo[0x60FF].raw = -1500
    # first the drive takes the new target (its target-reached bit, set at rest, drops), then it reaches it
    assert b.wait(lambda: b.epos.velocity_rpm < -100, 1.0)
    assert b.wait(lambda: b.epos.statusword & E.SW_TARGET_REACHED, 1.0)
    assert abs(b.node.sdo[0x606C].raw + 1500) < 100
    b.cw(0x0F | 0x100)  # halt
    assert b.wait(lambda: b.epos.velocity_rpm == 0 and b.epos.statusword & E.SW_SETPOINT_ACK, 1.0)


@pytest.mark.parametrize("method", [E.HOMING_CURRENT_POS, E.HOMING_CURRENT_NEG_INDEX, E.HOMING_INDEX_POS])
def test_homing_finds_home(bench, method):
    b = bench
    p = b.world.params
    sdo = b.node.sdo
    b.enable(E.MODE_HOMING)
    sdo[0x6098].raw = method
    sdo[0x6099][1].raw = 1000   # rpm: at 3000 the wrist's 8 Hz position loop reaches the current threshold 0.013 rad
    sdo[0x6099][2].raw = 300    # into the (soft) end stop
    sdo[0x609A].raw = 20000
    sdo[0x2080].raw = 1500
    sdo[0x607C].raw = -2000 if method == E.HOMING_CURRENT_POS else 2000  # back off the stop
    sdo[0x2081].raw = 1000
    sdo[0x6065].raw = 50000
    b.cw(0x1F)
    assert b.wait(lambda: b.epos.statusword & E.SW_SETPOINT_ACK, 15.0), f"statusword 0x{b.epos.statusword:04X}"
    sw = sdo[0x6041].raw
    assert sw & E.SW_HOMED and sw & E.SW_TARGET_REACHED and not sw & E.SW_FOLLOWING_ERROR
    assert abs(sdo[0x6064].raw - 1000) < 30
    q = b.world.plant.q
    turn = 2 * math.pi / p.gear.ratio
    if method == E.HOMING_CURRENT_POS:  # 2000 qc from the positive end stop
        assert abs(q - (p.link.stop_angle - _rad(b, 2000))) < 0.01
    elif method == E.HOMING_CURRENT_NEG_INDEX:  # the first index pulse after the negative stop, + 2000 qc
        ref = q - _rad(b, 2000)
        assert -p.link.stop_angle < ref < -p.link.stop_angle + turn + 0.005
        assert abs(ref / turn - round(ref / turn)) < 0.01
    else:  # index pulse in the positive direction from 0
        ref = q - _rad(b, 2000)
        assert 0 < ref <= turn + 0.001 and abs(ref / turn - round(ref / turn)) < 0.01


def test_interpolated_position_follows_pvt_records(bench):
    b = bench
    b.enable(E.MODE_INTERPOLATED)
    sdo = b.node.sdo
    assert _sdo_abort(lambda: sdo.download(0x20C1, 0, bytes(8))) == 0x08000022  # buffer access not enabled
    sdo[0x60C4][6].raw = 1
    start = sdo[0x6064].raw

    def rec(pos, rpm, ms):
        return struct.pack("<iI", pos, (rpm & 0xFFFFFF) | (ms << 24))
    points = [(start + 2000, 1000, 100), (start + 6000, 1000, 100), (start + 8000, 0, 100), (start + 8000, 0, 0)]
    for pos, rpm, ms in points:
        sdo.download(0x20C1, 0, rec(pos, rpm, ms))  # 8 bytes: a segmented download
    assert sdo[0x60C4][2].raw == 4
    b.cw(0x1F)
    assert b.wait(lambda: b.epos.statusword & E.SW_TARGET_REACHED, 1.0)
    assert abs(sdo[0x6064].raw - (start + 8000)) < 30
    sdo[0x20C1].raw = int.from_bytes(rec(start, 0, 100), "little")
    b.wait(lambda: False, 0.02)
    assert b.epos.state == E.SW_OPERATION_ENABLED  # the end record holds: no underflow after it
    # underflow: a move whose buffer runs dry raises the IPM error
    b.cw(0x0F)
    sdo[0x60C4][6].raw = 0
    sdo[0x60C4][6].raw = 1
    sdo.download(0x20C1, 0, rec(start + 1000, 0, 50))
    b.cw(0x1F)
    assert b.emcy(0xFF0C)


@pytest.mark.parametrize("fault, code", [("overcurrent", 0x2310), ("encoder_failure", 0x7320),
                                         ("position_limit", 0xFF09), ("bus_off", 0x81FD)])
def test_faults_raise_their_emcy_and_reaction(bench, fault, code):
    b = bench
    b.enable(E.MODE_CURRENT)
    with b.bus.lock:
        t = b.now()
        if fault == "position_limit":
            pass
        elif fault == "bus_off":
            b.epos.bus_off(recover_after_s=0.05)
        else:
            getattr(b.epos, fault)()
    if fault == "position_limit":
        b.node.sdo[0x607D][2].raw = b.node.sdo[0x6064].raw + 500
        b.node.sdo[0x2030].raw = 400
    assert b.wait(lambda: b.epos.state == E.SW_FAULT and b.tap.since(t, 0x80 + NODE), 1.0)
    frames = [m for _, m in b.tap.since(t, 0x80 + NODE)]
    assert frames and struct.unpack_from("<H", frames[0].data)[0] == code
    assert frames[0].data[2] == E.EMCY[code][1] | 0x01
    assert b.epos.current == 0.0 and b.node.sdo[0x1003][1].raw == code
    if code in (0x2310, 0x7320):  # immediate disable: no ramp
        t_fault = b.tap.since(t, 0x80 + NODE)[0][0]
        # immediate: within a few control ticks (seen up to 14 ms of simulated time with two CPU-bound
        # processes beside the suite, unexplained; see the issue notes)
        assert t_fault - t < 20e6


def test_lone_node_boots_into_can_passive_fault_and_resets(bench):
    b = bench
    t = b.now()
    with b.bus.lock:
        b.epos.power_on(can_passive=True)
    assert b.wait(lambda: b.epos.state == E.SW_FAULT and b.tap.since(t, 0x80 + NODE), 0.5)
    assert [struct.unpack_from("<H", m.data)[0] for _, m in b.tap.since(t, 0x80 + NODE)] == [0x8120]
    b.cw(0x80)
    assert b.sw() & E.SW_STATE_MASK == 0x0140


def test_sdo_response_delay_and_dropped_frames(bench):
    b = bench
    b.epos.sdo_delay_s = 0.004
    t = b.now()
    b.node.sdo[0x6041].raw
    replies = b.tap.since(t, 0x580 + NODE)
    requests = b.tap.since(t, 0x600 + NODE)
    assert replies[0][0] - requests[0][0] >= 4e6
    b.epos.sdo_delay_s = 0.0
    with b.bus.lock:
        b.epos.drop_frames(lambda cob: cob == 0x580 + NODE, count=1)
    b.node.sdo.MAX_RETRIES = 1  # canopen 2.4.1 counts attempts: 1 = no retry (0 would retry forever)
    with pytest.raises(SdoCommunicationError):
        b.node.sdo[0x6041].raw
    assert b.node.sdo[0x6041].raw & E.SW_STATE_MASK == 0x0140  # the next one is answered
    with b.bus.lock:
        b.epos.stop_answering()
    with pytest.raises(SdoCommunicationError):
        b.node.sdo[0x6041].raw
