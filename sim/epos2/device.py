"""The emulated EPOS2 70/10 node: its parts composed the way canopen's LocalNode composes SDO, NMT, PDO and EMCY,
plus what LocalNode lacks (docs/reference/epos2.md §2.1): the object dictionary (`od`, sim/epos2/dictionary.py)
served by canopen's own `SdoServer` (expedited and segmented transfers), `nmt`, `pdo`, `emcy`, the CiA 402 state
machine `cia402`, the modes of operation `modes` and the motor side `drive`. The node owns the CAN port, its
timers and the fault-injection hooks; parts react to frames and ticks at the time the context gives."""
from __future__ import annotations

import math

import can
from canopen.sdo import SdoServer
from canopen.sdo.exceptions import SdoAbortedError

from devices import epos2 as E
from sim.epos2.cia402 import Cia402
from sim.epos2.dictionary import PDO_COMM, PDO_MAP, Dictionary
from sim.epos2.drive import OVER_CURRENT_FACTOR, Drive, StoredValues
from sim.epos2.emcy import Emcy
from sim.epos2.modes import IPM_BUFFER, IPM_ENABLED, Modes
from sim.epos2.nmt import Nmt
from sim.epos2.pdo import Pdo
from sim.epos2.recorder import DataRecorder

REGULATOR_NS = int(E.REGULATOR_PERIOD_S["position"] * 1e9)   # velocity and position regulators: 1 ms


class _SdoLink:
    """What canopen's SdoServer sends through: the node's own send path (its delays and fault injection)."""

    def __init__(self, send):
        self._send = send

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        self._send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), sdo=True)


class Epos2Emulator:
    """One EPOS2 node. `attach(ctx, port)` puts it on a CAN port; `control_tick` is its motor-side step.

    `params` gives the motor behind the drive: .motor (torque_constant, resistance, inductance, supply_voltage),
    .gear.ratio, .encoder.counts_per_turn, .current_loop.rate_hz, .torque_per_amp, .quadcounts_per_rad.
    """

    def __init__(self, node_id: int, params, boot_time_s: float = E.BOOT_TIME_S, sdo_delay_s: float = 0.0,
                 serial_number: int = 0x1234, can_passive_boot: bool = False):
        self.node_id = node_id
        self.p = params
        self.qc_per_turn = 4.0 * params.encoder.counts_per_turn
        self.rad_per_qc = 2 * math.pi / self.qc_per_turn   # motor shaft radians per quadcount
        self.boot_time_s = boot_time_s
        self.sdo_delay_s = sdo_delay_s
        self.serial_number = serial_number
        self.can_passive_boot = can_passive_boot
        self.port = None
        self.od = Dictionary(node_id, self._live_value, self._check_write, self._on_write, watched=StoredValues.OBJECTS,
                             on_comm_change=self._comm_changed)
        self.sdo = SdoServer(E.COB_SDO_RX + node_id, E.COB_SDO_TX + node_id, self.od)
        self.sdo.network = _SdoLink(self._send_msg)
        self.nmt = Nmt(self)
        self.pdo = Pdo(self)
        self.emcy = Emcy(self)
        self.cia402 = Cia402(self)
        self.modes = Modes(self)
        self.drive = Drive(self)
        self.recorder = DataRecorder(self)
        self._live = self._live_map()
        self._timers: dict = {}
        # fault injection
        self._tx_drop = None          # (match(cob) -> bool, remaining count or None)
        self._tx_delay_s = 0.0
        self.muted = False
        self.is_bus_off = False
        self._overcurrent = False
        self._regulator_ns = REGULATOR_NS  # the drive's 1 ms regulator clock
        self._held_demand = 0.0
        self._index_seen = False
        self.encoder_failed = False
        self.frames_ignored = 0
        self.frames_dropped = 0

    # -- what the rest of the rig reads -----------------------------------------------------------
    state = property(lambda self: self.cia402.state, doc="the CiA 402 state (a SW_* value)")
    statusword = property(lambda self: self.cia402.statusword)
    controlword = property(lambda self: self.cia402.controlword)
    power_stage_on = property(lambda self: self.cia402.power_stage_on)
    nmt_state = property(lambda self: self.nmt.state)
    mode = property(lambda self: self.modes.mode)
    error_history = property(lambda self: self.emcy.error_history)
    error_register = property(lambda self: self.emcy.error_register)
    current = property(lambda self: self.drive.current, doc="A, the winding current")
    position_qc = property(lambda self: self.drive.position_qc)
    velocity_rpm = property(lambda self: self.drive.velocity_rpm)

    # -- CAN attachment ---------------------------------------------------------------------------
    def attach(self, ctx, port) -> None:
        self.ctx = ctx
        self.port = port
        port.on_frame(self.on_frame)
        self.power_on()

    def accepted_ids(self) -> frozenset:
        """The identifiers `on_frame` acts on, as the communication objects say now: NMT, SYNC (0x1005), its SDO
        requests, every node's heartbeat (the heartbeat consumer 0x1016; its own id for node guarding) and the
        COB-IDs of its RxPDOs and TxPDOs (remote requests), valid or not (CiA 301 §7.3)."""
        v = self.od.value
        ids = {E.COB_NMT, v(0x1005) & 0x7FF, E.COB_SDO_RX + self.node_id}
        ids.update(range(E.COB_HEARTBEAT + 1, E.COB_HEARTBEAT + 128))
        for n in range(4):
            ids.add(v(0x1400 + n, 1) & 0x7FF)
            ids.add(v(0x1800 + n, 1) & 0x7FF)
        return frozenset(ids)

    def _comm_changed(self) -> None:
        if self.port is not None:
            self.port.accept(self.accepted_ids())

    def _send_msg(self, msg: can.Message, sdo: bool = False) -> None:
        if self.muted or self.is_bus_off or self.nmt.state is None and msg.arbitration_id != E.COB_HEARTBEAT + self.node_id:
            return
        if self._tx_drop is not None:
            match, left = self._tx_drop
            if match(msg.arbitration_id):
                self.frames_dropped += 1
                if left is not None:
                    self._tx_drop = (match, left - 1) if left > 1 else None
                return
        delay = self._tx_delay_s + (self.sdo_delay_s if sdo else 0.0)

        def out(m=msg):
            m.timestamp = self.ctx.now_ns() / 1e9
            self.port.send(m)
        if delay > 0:
            self.ctx.call_at(self.ctx.now_ns() + int(delay * 1e9), out)
        else:
            out()

    def send(self, cob_id: int, data: bytes = b"") -> None:
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def timer(self, name: str, delay_s: float | None, fn) -> None:
        """(Re)arm or cancel (delay None) one named timer."""
        old = self._timers.pop(name, None)
        if old is not None:
            old.cancel()
        if delay_s is not None:
            self._timers[name] = self.ctx.call_at(self.ctx.now_ns() + int(delay_s * 1e9), fn)

    def power_on(self, can_passive: bool | None = None) -> None:
        """Power-on (or power cycle): boot-up frame after boot_time_s; a lone node may boot into fault 0x8120."""
        for name in list(self._timers):
            self.timer(name, None, None)
        self.od.clear()
        for part in (self.cia402, self.modes, self.emcy, self.pdo, self.drive, self.recorder, self.nmt):
            part.reset()
        passive = self.can_passive_boot if can_passive is None else can_passive
        self.timer("boot", self.boot_time_s, lambda: self.nmt.boot_done(passive))

    def on_frame(self, msg: can.Message) -> None:
        nmt = self.nmt.state
        if nmt is None or self.muted or self.is_bus_off or msg.is_error_frame:
            return
        cob = msg.arbitration_id
        if msg.is_remote_frame:
            if cob == E.COB_HEARTBEAT + self.node_id:
                self.nmt.guard_request()
            elif nmt == E.NMT_STATE_OPERATIONAL:
                self.pdo.on_remote(cob)
            return
        if cob == E.COB_NMT:
            if len(msg.data) == 2 and msg.data[1] in (0, self.node_id):
                self.nmt.command(msg.data[0])
            return
        if E.COB_HEARTBEAT < cob <= E.COB_HEARTBEAT + 127 and len(msg.data) == 1:
            self.nmt.heartbeat_seen(cob - E.COB_HEARTBEAT)
            return
        if cob == self.od.value(0x1005) & 0x7FF:
            if nmt == E.NMT_STATE_OPERATIONAL:
                self.pdo.on_sync()
            return
        if cob == E.COB_SDO_RX + self.node_id:
            if len(msg.data) != 8:   # an SDO request is always 8 bytes (CiA 301 7.2.4.3): a shorter one is noise
                self.frames_ignored += 1
            elif nmt in (E.NMT_STATE_PREOP, E.NMT_STATE_OPERATIONAL):
                self.sdo.on_request(cob, bytes(msg.data), msg.timestamp)
            return
        if nmt == E.NMT_STATE_OPERATIONAL:
            n = self.pdo.rpdo_number(cob)
            if n is not None:
                self.pdo.on_rpdo(n, bytes(msg.data))
                return
        self.frames_ignored += 1

    # -- the object dictionary's live values and write rules -----------------------------------------
    def _live_map(self) -> dict:
        d, m, c, emcy = self.drive, self.modes, self.cia402, self.emcy
        return {
            0x1000: lambda s: E.DEVICE_TYPE, 0x1001: lambda s: emcy.error_register,
            0x1008: lambda s: E.DEVICE_NAME, 0x6502: lambda s: E.SUPPORTED_DRIVE_MODES,
            0x1018: lambda s: {0: 4, 1: E.VENDOR_ID, 2: E.PRODUCT_CODE, 3: E.REVISION, 4: self.serial_number}[s],
            0x1003: lambda s: len(emcy.error_history) if s == 0 else
            (emcy.error_history[s - 1] if s <= len(emcy.error_history) else 0),
            0x6041: lambda s: c.statusword, 0x6061: lambda s: m.mode,
            0x6064: lambda s: d.position_qc, 0x606C: lambda s: d.velocity_rpm,
            0x6069: lambda s: d.velocity_rpm * 4 * self.p.encoder.counts_per_turn // 60_000,
            0x6062: lambda s: int(round(m.demand.p)),
            0x606B: lambda s: int(round(m.demand.v * 60.0 / self.qc_per_turn)),
            0x6078: lambda s: int(round(d.current * 1000)), 0x2031: lambda s: int(round(d.current_demand * 1000)),
            0x2027: lambda s: int(round(d.current_avg_ma)), 0x2028: lambda s: int(round(d.velocity_avg_rpm)),
            0x20F4: lambda s: d.following_error_qc, 0x2020: lambda s: d.raw_qc & 0xFFFFFFFF,
            0x20C4: lambda s: m.ipm_status | (IPM_ENABLED if m.ipm_access else 0) if s == 1 else None,
            0x60C4: lambda s: IPM_BUFFER if s == 1 else (m.ipm_level if s == 2 else None),
            **{i: (lambda s, i=i: self.recorder.live(i)) for i in range(0x2017, 0x201C)},
        }

    def _live_value(self, index: int, sub: int):
        fn = self._live.get(index)
        return fn(sub) if fn else None

    def _check_write(self, index: int, sub: int, value) -> None:
        """The EPOS2's rules beyond the object's type and limits; raise the abort the firmware answers."""
        if index in PDO_MAP:
            self._check_mapping_write(index, sub, value)
        elif index in PDO_COMM and sub == 1:
            old = self.od.value(index, 1)
            if not old & 0x80000000 and not value & 0x80000000 and (old ^ value) & 0x7FF:
                raise SdoAbortedError(0x06090030)  # CiA 301: the COB-ID may change only while the PDO is invalid
        elif index == 0x6060 and value not in E.MODES.values():
            raise SdoAbortedError(0x06090030)
        elif index == 0x1003 and value != 0:
            raise SdoAbortedError(0x06090030)
        elif index == 0x20C1 and not self.modes.ipm_access:
            raise SdoAbortedError(0x08000022)

    def _check_mapping_write(self, index: int, sub: int, value: int) -> None:
        if self.nmt.state == E.NMT_STATE_OPERATIONAL:
            raise SdoAbortedError(0x0F00FFC0)  # maxon: wrong NMT state (mapping changes in pre-operational only)
        if sub == 0:
            entries = [self.od.value(index, i) for i in range(1, value + 1)]
            if not all(entries):   # an empty entry maps nothing (CiA 301: every entry up to the count is checked)
                raise SdoAbortedError(0x06040041)
            if sum(e & 0xFF for e in entries) > 64:
                raise SdoAbortedError(0x06040042)
            return
        if self.od.value(index, 0) != 0:
            raise SdoAbortedError(0x06010000)  # CiA 301: set sub 0 to 0 before changing entries
        if value:
            obj_index, obj_sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
            try:
                obj = self.od.var(obj_index, obj_sub)
            except KeyError:
                raise SdoAbortedError(0x06020000) from None
            if not obj.pdo_mappable or len(obj) != bits:
                raise SdoAbortedError(0x06040041)
            if index < 0x1A00 and not obj.writable or index >= 0x1A00 and not obj.readable:
                raise SdoAbortedError(0x06040041)

    def _on_write(self, index: int, sub: int, value) -> None:
        """What an accepted write sets in motion."""
        if index == 0x6040:
            self.cia402.on_controlword(value)
        elif index == 0x6060:
            self.modes.set_mode(value)
        elif index == 0x1017:
            self.nmt.restart_heartbeat()
        elif index == 0x20C1:
            self.modes.ipm_push(value)
        elif index == 0x1003:
            self.emcy.error_history.clear()
        elif index == 0x60C4 and sub == 6:
            self.modes.set_ipm_access(bool(value))
        elif index == 0x1016 and not value:
            self.nmt.consumer_off(sub)
        elif index == 0x2010:
            self.recorder.control(value)

    # -- fault injection -----------------------------------------------------------------------------
    def fault(self, code: int) -> None:
        """An error event of the drive (EMCY, then the CiA 402 fault reaction)."""
        self.cia402.fault(code)

    def drop_frames(self, match=lambda cob: True, count: int | None = None) -> None:
        """Drop this node's outgoing frames whose COB-ID matches (the next `count` of them, or all)."""
        self._tx_drop = (match, count)

    def delay_frames(self, seconds: float) -> None:
        self._tx_delay_s = seconds

    def stop_answering(self, stopped: bool = True) -> None:
        """The node hangs: it neither receives nor sends (no heartbeat, no PDO, no SDO); the drive keeps going."""
        self.muted = stopped

    def bus_off(self, recover_after_s: float | None = None) -> None:
        """The CAN controller goes bus-off: silent, fault reaction; after recovery it reports EMCY 0x81FD."""
        self.is_bus_off = True
        self.cia402.fault(0x81FD)

        def recover():
            self.is_bus_off = False
            self.emcy.emergency(0x81FD)
        if recover_after_s is not None:
            self.timer("bus_off", recover_after_s, recover)

    def overcurrent(self) -> None:
        """A current spike beyond the hardware trip at the next control tick (EMCY 0x2310, immediate disable)."""
        self._overcurrent = True

    def encoder_failure(self, failed: bool = True) -> None:
        """The encoder signal is lost: the count freezes, EMCY 0x7320 and immediate disable."""
        self.encoder_failed = failed
        if failed:
            self.cia402.fault(0x7320)

    # -- the motor side, once per physics step ----------------------------------------------------
    def control_tick(self, q_joint: float, q_dot_joint: float, dt: float) -> float:
        """One physics step of the drive for the motor at joint angle q: returns the joint torque (N m).

        The velocity and position regulators (and the profile generators and the stop ramp with them) run on the
        drive's own 1 ms clock whatever the physics step, holding their demand in between; in current mode the
        set-point goes to the current regulator every step (maxon App Notes §9.3; docs/tuning.md §2)."""
        c, d, v = self.cia402, self.drive, self.od.value
        t = d.timing(dt)
        self._index_seen |= d.sense(q_joint, dt, encoder_ok=not self.encoder_failed)
        c.advance_enable()
        self._regulator_ns += t.dt_ns
        demand = 0.0
        if c.power_stage_on:
            if c.stop_ramp is None and self.modes.mode == E.MODE_CURRENT:
                demand = self.modes.current_demand(dt, False)
                self._regulator_ns = 0
            elif self._regulator_ns >= REGULATOR_NS:
                self._regulator_ns = self._regulator_ns - REGULATOR_NS if self._regulator_ns < 2 * REGULATOR_NS else 0
                period = REGULATOR_NS / 1e9
                index_crossed, self._index_seen = self._index_seen, False
                demand = c.ramp_down(period) if c.stop_ramp is not None else self.modes.current_demand(period, index_crossed)
                self._held_demand = demand
            else:
                demand = self._held_demand
        else:
            self._held_demand = 0.0
            self._regulator_ns = REGULATOR_NS   # the first step after enabling runs the regulators
        k = d.stored()
        if c.power_stage_on and self.modes.mode != E.MODE_HOMING \
                and not (k.position_min_qc <= d.position_qc <= k.position_max_qc):
            c.fault(0xFF09)   # software position limit (not while homing: the reference is not set yet)
        demand = d.limit(demand, dt)
        d.current_demand = demand
        d.current_loop(demand, q_dot_joint * t.gear_ratio, dt, enabled=c.power_stage_on)
        if self._overcurrent:
            self._overcurrent = False
            d.current = math.copysign(OVER_CURRENT_FACTOR * 1.01 * v(0x6410, 2) / 1000.0, d.current or 1.0)
        if abs(d.current) > d.stored().trip_a:
            c.fault(0x2310)
            d.trip()
        d.average_current(dt)
        if self.nmt.state == E.NMT_STATE_OPERATIONAL:
            self.pdo.event_tpdos()
        return d.current * t.torque_per_amp
