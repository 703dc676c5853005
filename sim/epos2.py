"""Emulated maxon EPOS2 70/10: a CANopen slave on the rig's CAN bus, driving the simulated motor.

Built on the `canopen` package where it is sound (the object dictionary parsed from the project's EDS, the SDO
server with expedited and segmented transfers, `LocalNode`'s data store) plus everything it lacks
(docs/reference/epos2.md §2.1):

- NMT (CiA 301): boot-up `boot_time_s` after power-on / reset node, reset communication, the NMT state gating
  SDO (pre-op, operational) and PDO (operational); heartbeat producer 0x1017 and consumer 0x1016; node
  guarding with the toggle bit when the heartbeat is off, life guarding 0x100C x 0x100D. Consumer and life
  guarding timeouts raise EMCY 0x8130 and the fault reaction.
- PDOs: four RxPDOs and TxPDOs configured by SDO: COB-ID valid bit, transmission type (synchronous every n-th
  SYNC, acyclic synchronous 0, RTR 252/253, event driven 254/255 with inhibit time), RTR-allowed bit; mapping
  changes only in pre-operational with the PDO's sub 0 at 0; PDO length error EMCY 0x8210.
- SDO: the CiA 301 aborts (canopen's server) plus limits (value too high / too low), read-only, wrong NMT
  state (maxon 0x0F00FFC0) and device state (0x08000022); a configurable response delay.
- EMCY with the error register 0x1001 and the history 0x1003 (cleared by writing 0), fault reset on the
  controlword bit-7 rising edge.
- CiA 402 with the EPOS2's statusword values, refresh and measure-init on enabling, quick stop with 0x6085,
  the fault reaction 0x605E, and all EPOS2 modes: current (-3), velocity (-2), position (-1), profile
  position (1), profile velocity (3), homing (6: current-threshold and index methods, actual position),
  interpolated position (7, PVT buffer 0x20C1).
- The drive: PI current loop at 10 kHz (0x60F6) on the winding's R-L with back-EMF and supply limit, PI
  velocity and PID position loops at 1 kHz (0x60F9, 0x60FB) in firmware units (rig.epos2.GAIN_UNITS),
  continuous and peak current limits with the winding's thermal time constant (0x6410), following error
  (0x6065, EMCY 0x8611), software position limits (0x607D, EMCY 0xFF09), the encoder in quadcounts, the
  velocity estimated from quadcount differences per 1 ms, the averaged values 0x2027/0x2028.
- Fault injection for tests: drop or delay its frames, stop answering, bus-off, boot into CAN-passive
  fault 0x8120, over-current, encoder failure.
"""
from __future__ import annotations

import math
from collections import deque

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from devices import epos2 as E

REFRESH_S = 0.002         # power-stage refresh on enabling [assumed duration]
MEASURE_INIT_S = 0.003    # offset current measurement on enabling [assumed duration]
RESET_COMM_S = 0.002      # reset communication to boot-up frame [assumed]
IPM_BUFFER = 64           # PVT records (0x60C4:1; the EDS allows buffer positions 0..64)
IMMEDIATE_DISABLE = {0x2310, 0x3210, 0x4210, 0x7320}  # power-stage and sensor faults: no ramp (gen-1 §12.2)
OVER_CURRENT_FACTOR = 1.5  # hardware over-current trip at this multiple of 0x6410:2 [assumed]

# IPM buffer status 0x20C4:1 bits [assumed layout, after CiA 402 0x60C4 semantics]
IPM_UNDERFLOW_WARNING, IPM_OVERFLOW_WARNING, IPM_UNDERFLOW_ERROR, IPM_OVERFLOW_ERROR, IPM_ENABLED = 1, 2, 256, 512, 32768

_ENABLED_STATES = (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE, E.SW_FAULT_REACTION_ENABLED)
_FAULT_STATES = (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED)
_PDO_COMM = set(range(0x1400, 0x1404)) | set(range(0x1800, 0x1804))
_PDO_MAP = set(range(0x1600, 0x1604)) | set(range(0x1A00, 0x1A04))


class _PortBus:
    """Adapter so canopen's SDO server sends through the emulator's own send path."""

    def __init__(self, send):
        self._send = send
        self.channel_info = "rig"

    def send(self, msg, timeout=None):
        self._send(msg, sdo=True)


class Profile:
    """CiA 402 trapezoidal set-point generator: demand position p [qc], velocity v [qc/s], acceleration a."""

    def __init__(self):
        self.p = 0.0
        self.v = 0.0
        self.a = 0.0

    def reset(self, p: float, v: float = 0.0) -> None:
        self.p, self.v, self.a = float(p), float(v), 0.0

    def _approach(self, v_des: float, acc: float, dec: float, dt: float) -> None:
        speeding_up = abs(v_des) > abs(self.v) and v_des * self.v >= 0
        lim = (acc if speeding_up else dec) * dt
        dv = min(max(v_des - self.v, -lim), lim)
        self.v += dv
        self.a = dv / dt
        self.p += self.v * dt

    def to_velocity(self, v_target: float, acc: float, dec: float, dt: float) -> bool:
        self._approach(v_target, acc, dec, dt)
        return self.v == v_target

    def to_position(self, target: float, v_max: float, acc: float, dec: float, dt: float) -> bool:
        """One step toward `target`; True once there at rest."""
        d = target - self.p
        if abs(d) <= 0.5 and abs(self.v) <= dec * dt:
            self.p, self.v, self.a = float(target), 0.0, 0.0
            return True
        v_stop = math.copysign(math.sqrt(2.0 * dec * max(abs(d) - 0.5 * abs(self.v) * dt, 0.0)), d)
        self._approach(min(max(v_stop, -v_max), v_max), acc, dec, dt)
        return False


VELOCITY_WINDOW_S = 1e-3  # the drive's velocity measurement window


class Epos2Emulator:
    """One EPOS2 node. `attach(ctx, port)` puts it on a CAN port; `control_tick` is its motor-side 1 kHz step.

    `params` gives the motor behind the drive: .motor (torque_constant, resistance, inductance, supply_voltage),
    .gear.ratio, .encoder.counts_per_turn, .current_loop.rate_hz, .torque_per_amp, .quadcounts_per_rad.
    """

    def __init__(self, node_id: int, params, boot_time_s: float = E.BOOT_TIME_S, sdo_delay_s: float = 0.0,
                 serial_number: int = 0x1234, can_passive_boot: bool = False):
        self.node_id = node_id
        self.p = params
        self.boot_time_s = boot_time_s
        self.sdo_delay_s = sdo_delay_s
        self.serial_number = serial_number
        self.can_passive_boot = can_passive_boot
        self.od = E.load_od(node_id)
        self.local = canopen.LocalNode(node_id, self.od)
        # canopen's NMT slave would start a heartbeat thread on a 0x1017 write; the emulator produces its own
        self.local._write_callbacks.remove(self.local.nmt.on_write)
        self.local.add_read_callback(self._on_read)
        self.local.add_write_callback(self._on_write)
        self._cache: dict = {}
        self._timers: dict = {}
        # fault injection
        self._tx_drop = None          # (match(cob) -> bool, remaining count or None)
        self._tx_delay_s = 0.0
        self.muted = False
        self.is_bus_off = False
        self._overcurrent = False
        self.encoder_failed = False
        self.frames_ignored = 0
        self.frames_dropped = 0
        self._power_state()
        self.nmt_state = None

    def _power_state(self) -> None:
        """Application state after power-on / reset node."""
        self.state = E.SW_SWITCH_ON_DISABLED
        self.status_bits = 0          # mode-specific statusword bits (10, 12, 13) and 11, 15
        self.controlword = 0
        self.mode = E.MODE_PROFILE_POSITION
        self.error_register = 0
        self.error_history: list[int] = []
        self.sync_count = 0
        self._pending_rpdo: dict[int, bytes] = {}
        self._tpdo_last: dict[int, bytes] = {}
        self._tpdo_sent_ns: dict[int, int] = {}
        self._tpdo_sampled: dict[int, bytes] = {}
        self._enable_done_at = None
        self._guard_toggle = 0
        self._hb_seen: dict[int, int] = {}
        # drive state
        self.current = 0.0            # A, winding current
        self.current_demand = 0.0     # A
        self._i_integral = 0.0
        self._pos_integral = 0.0
        self._vel_integral = 0.0
        self._prev_err = 0.0
        self._thermal = 0.0           # low-passed i^2
        self._raw_qc = 0              # encoder counter
        self._offset_qc = 0           # position actual = raw - offset (set by homing)
        self.position_qc = 0
        self.velocity_rpm = 0
        self.velocity_avg_rpm = 0.0
        self.current_avg_ma = 0.0
        self._prev_raw = None
        self._raw_history: list[int] = []   # encoder counts of the last VELOCITY_WINDOW_S
        self.following_error_qc = 0
        self.demand = Profile()       # position demand 0x6062 / velocity demand 0x606B
        self._stop_ramp = None        # deceleration (qc/s^2) while a quick stop / fault reaction / halt ramps down
        self._ramp_then = None        # the state a shutdown / disable operation ramp (0x605B/0x605C = 1) ends in
        self._ppm_target = None
        self._ppm_next = None
        self._window_since = None
        self._homing = None
        self._ipm: deque = deque()
        self._ipm_seg = None
        self._ipm_status = 0
        self._ipm_access = False
        self._cache.clear()

    # -- CAN attachment and NMT ------------------------------------------------------------------
    def attach(self, ctx, port) -> None:
        self.ctx = ctx
        self.port = port
        network = canopen.Network(bus=_PortBus(self._send_msg))
        network.add_node(self.local)
        port.on_frame(self.on_frame)
        self.power_on()

    def _send_msg(self, msg: can.Message, sdo: bool = False) -> None:
        if self.muted or self.is_bus_off or self.nmt_state is None and msg.arbitration_id != E.COB_HEARTBEAT + self.node_id:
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

    def _send(self, cob_id: int, data: bytes = b"") -> None:
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _timer(self, name: str, delay_s: float | None, fn) -> None:
        """(Re)arm or cancel (delay None) one named timer."""
        old = self._timers.pop(name, None)
        if old is not None:
            old.cancel()
        if delay_s is not None:
            self._timers[name] = self.ctx.call_at(self.ctx.now_ns() + int(delay_s * 1e9), fn)

    def power_on(self, can_passive: bool | None = None) -> None:
        """Power-on (or power cycle): boot-up frame after boot_time_s; a lone node may boot into fault 0x8120."""
        for name in list(self._timers):
            self._timer(name, None, None)
        self.local.data_store.clear()
        self._power_state()
        self.nmt_state = None
        passive = self.can_passive_boot if can_passive is None else can_passive
        self._timer("boot", self.boot_time_s, lambda: self._boot_done(passive))

    def _boot_done(self, can_passive: bool = False) -> None:
        self.nmt_state = E.NMT_STATE_BOOTUP
        self._send(E.COB_HEARTBEAT + self.node_id, b"\x00")
        self.nmt_state = E.NMT_STATE_PREOP
        self._restart_heartbeat()
        if can_passive:
            self.fault(0x8120)

    def _reset_communication(self) -> None:
        for idx in list(self.local.data_store):
            if idx < 0x2000:
                del self.local.data_store[idx]
        self._cache.clear()
        self._pending_rpdo.clear()
        self._hb_seen.clear()
        for name in ("heartbeat", "life_guard", "hb_consumer_1", "hb_consumer_2"):
            self._timer(name, None, None)
        self.nmt_state = None
        self._timer("boot", RESET_COMM_S, self._boot_done)

    def _restart_heartbeat(self) -> None:
        period_ms = self._value(0x1017)
        self._timer("heartbeat", period_ms / 1e3 if period_ms else None, self._send_heartbeat)

    def _send_heartbeat(self) -> None:
        if self.nmt_state is not None:
            self._send(E.COB_HEARTBEAT + self.node_id, bytes([self.nmt_state]))
        self._restart_heartbeat()

    def on_frame(self, msg: can.Message) -> None:
        if self.nmt_state is None or self.muted or self.is_bus_off or msg.is_error_frame:
            return
        cob = msg.arbitration_id
        if msg.is_remote_frame:
            self._on_remote(cob)
            return
        if cob == E.COB_NMT:
            if len(msg.data) == 2 and msg.data[1] in (0, self.node_id):
                self._nmt(msg.data[0])
            return
        if E.COB_HEARTBEAT < cob <= E.COB_HEARTBEAT + 127 and len(msg.data) == 1:
            self._on_heartbeat(cob - E.COB_HEARTBEAT)
            return
        if cob == self._value(0x1005) & 0x7FF:
            if self.nmt_state == E.NMT_STATE_OPERATIONAL:
                self._on_sync()
            return
        if cob == E.COB_SDO_RX + self.node_id:
            if self.nmt_state in (E.NMT_STATE_PREOP, E.NMT_STATE_OPERATIONAL):
                self.local.sdo.on_request(cob, bytes(msg.data), msg.timestamp)
            return
        if self.nmt_state == E.NMT_STATE_OPERATIONAL:
            for n in range(4):
                cob_id = self._value(0x1400 + n, 1)
                if cob == cob_id & 0x7FF and not cob_id & 0x80000000:
                    self._on_rpdo(n, bytes(msg.data))
                    return
        self.frames_ignored += 1

    def _nmt(self, command: int) -> None:
        entering_op = command == E.NMT_START and self.nmt_state != E.NMT_STATE_OPERATIONAL
        if command == E.NMT_START:
            self.nmt_state = E.NMT_STATE_OPERATIONAL
        elif command == E.NMT_STOP:
            self.nmt_state = E.NMT_STATE_STOPPED
        elif command == E.NMT_PREOP:
            self.nmt_state = E.NMT_STATE_PREOP
        elif command == E.NMT_RESET_NODE:
            self.power_on(can_passive=False)
        elif command == E.NMT_RESET_COMM:
            self._reset_communication()
        if entering_op:
            self._tpdo_last.clear()  # event-driven TxPDOs are sent once on entering operational

    def _on_remote(self, cob: int) -> None:
        if cob == E.COB_HEARTBEAT + self.node_id:
            if self._value(0x1017):
                return  # heartbeat on: node guarding is not served (docs/reference/epos2.md §1.10)
            self._send(cob, bytes([(self.nmt_state & 0x7F) | (self._guard_toggle << 7)]))
            self._guard_toggle ^= 1
            life_ms = self._value(0x100C) * self._value(0x100D)
            self._timer("life_guard", life_ms / 1e3 if life_ms else None, lambda: self.fault(0x8130))
            return
        if self.nmt_state != E.NMT_STATE_OPERATIONAL:
            return
        for n in range(4):
            cob_id = self._value(0x1800 + n, 1)
            if cob == cob_id & 0x7FF and not cob_id & 0xC0000000:
                trans = self._value(0x1800 + n, 2)
                data = self._tpdo_sampled.get(n) if trans == 252 else None
                self._send(cob, data if data is not None else self._tpdo_data(n))

    def _on_heartbeat(self, node: int) -> None:
        for sub in (1, 2):
            entry = self._value(0x1016, sub)
            if entry and (entry >> 16) & 0x7F == node and entry & 0xFFFF:
                self._timer(f"hb_consumer_{sub}", (entry & 0xFFFF) / 1e3, lambda: self.fault(0x8130))

    # -- PDOs ------------------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        out = []
        for i in range(1, self._value(map_index, 0) + 1):
            entry = self._value(map_index, i)
            out.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        return out

    def _on_rpdo(self, n: int, data: bytes) -> None:
        need = sum(bits for _, _, bits in self._mapping(0x1600 + n)) // 8
        if len(data) < need:
            self.emergency(0x8210)  # PDO length error: the frame is not applied
            return
        if self._value(0x1400 + n, 2) <= 240:
            self._pending_rpdo[n] = data  # synchronous: applied at the next SYNC
        else:
            self._apply_rpdo(n, data)

    def _apply_rpdo(self, n: int, data: bytes) -> None:
        off = 0
        for index, sub, bits in self._mapping(0x1600 + n):
            size = bits // 8
            try:
                self.local.set_data(index, sub, data[off:off + size])
            except SdoAbortedError:
                pass  # an out-of-range value by PDO is ignored, as it would be refused by SDO
            off += size

    def _tpdo_data(self, n: int) -> bytes:
        return b"".join(self.local.get_data(i, s) for i, s, _ in self._mapping(0x1A00 + n))

    def _on_sync(self) -> None:
        self.sync_count += 1
        for n, data in sorted(self._pending_rpdo.items()):
            self._apply_rpdo(n, data)
        self._pending_rpdo.clear()
        for n in range(4):
            cob = self._value(0x1800 + n, 1)
            if cob & 0x80000000:
                continue
            trans = self._value(0x1800 + n, 2)
            if 1 <= trans <= 240 and self.sync_count % trans == 0:
                self._send(cob & 0x7FF, self._tpdo_data(n))
            elif trans == 0:
                data = self._tpdo_data(n)
                if data != self._tpdo_last.get(n):
                    self._tpdo_last[n] = data
                    self._send(cob & 0x7FF, data)
            elif trans == 252:
                self._tpdo_sampled[n] = self._tpdo_data(n)

    def _event_tpdos(self) -> None:
        """Event-driven TxPDOs (254/255): sent on a change of their data, not sooner than the inhibit time."""
        now = self.ctx.now_ns()
        for n in range(4):
            cob = self._value(0x1800 + n, 1)
            if cob & 0x80000000 or self._value(0x1800 + n, 2) < 254:
                continue
            data = self._tpdo_data(n)
            if data == self._tpdo_last.get(n):
                continue
            inhibit_ns = self._value(0x1800 + n, 3) * 100_000
            if now - self._tpdo_sent_ns.get(n, -inhibit_ns) < inhibit_ns:
                continue
            self._tpdo_last[n] = data
            self._tpdo_sent_ns[n] = now
            self._send(cob & 0x7FF, data)

    # -- object dictionary -----------------------------------------------------------------------
    def _var(self, index: int, sub: int = 0):
        obj = self.od[index]
        return obj if isinstance(obj, ODVariable) else obj[sub]

    def _value(self, index: int, sub: int = 0) -> int:
        """The stored value of an object (its EDS default, or 0 for none). Cached: invalidated on writes."""
        key = (index, sub)
        v = self._cache.get(key)
        if v is None:
            obj = self._var(index, sub)
            raw = self.local.data_store.get(index, {}).get(sub)
            if raw is not None:
                v = obj.decode_raw(raw)
            else:
                v = obj.default if isinstance(obj.default, int) else 0
            self._cache[key] = v
        return v

    def _live(self):
        return {
            0x1000: lambda s: E.DEVICE_TYPE, 0x1001: lambda s: self.error_register,
            0x1008: lambda s: E.DEVICE_NAME, 0x6502: lambda s: E.SUPPORTED_DRIVE_MODES,
            0x1018: lambda s: {0: 4, 1: E.VENDOR_ID, 2: E.PRODUCT_CODE, 3: E.REVISION, 4: self.serial_number}[s],
            0x1003: lambda s: len(self.error_history) if s == 0 else
            (self.error_history[s - 1] if s <= len(self.error_history) else 0),
            0x6041: lambda s: self.statusword, 0x6061: lambda s: self.mode,
            0x6064: lambda s: self.position_qc, 0x606C: lambda s: self.velocity_rpm,
            0x6069: lambda s: self.velocity_rpm * 4 * self.p.encoder.counts_per_turn // 60_000,
            0x6062: lambda s: int(round(self.demand.p)),
            0x606B: lambda s: int(round(self.demand.v * 60.0 / self._qc_per_turn)),
            0x6078: lambda s: int(round(self.current * 1000)), 0x2031: lambda s: int(round(self.current_demand * 1000)),
            0x2027: lambda s: int(round(self.current_avg_ma)), 0x2028: lambda s: int(round(self.velocity_avg_rpm)),
            0x20F4: lambda s: self.following_error_qc, 0x2020: lambda s: self._raw_qc & 0xFFFFFFFF,
            0x20C4: lambda s: self._ipm_status | (IPM_ENABLED if self._ipm_access else 0) if s == 1 else None,
            0x60C4: lambda s: IPM_BUFFER if s == 1 else (len(self._ipm) if s == 2 else None),
        }

    def _on_read(self, index, subindex, od):
        if not hasattr(self, "_live_map"):
            self._live_map = self._live()
        fn = self._live_map.get(index)
        value = fn(subindex) if fn else None
        if value is None and od.default is None and subindex not in self.local.data_store.get(index, {}):
            return "" if od.data_type == E.VSTRING else 0  # no EDS default: the firmware's power-on value is 0
        return value

    def _on_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        if isinstance(value, int):
            if od.max is not None and value > od.max:
                raise SdoAbortedError(0x06090031)
            if od.min is not None and value < od.min:
                raise SdoAbortedError(0x06090032)
        if index in _PDO_MAP:
            self._check_mapping_write(index, subindex, value)
        elif index in _PDO_COMM and subindex == 1:
            old = self._value(index, 1)
            if not old & 0x80000000 and not value & 0x80000000 and (old ^ value) & 0x7FF:
                raise SdoAbortedError(0x06090030)  # CiA 301: the COB-ID may change only while the PDO is invalid
        elif index == 0x6060:
            if value not in E.MODES.values():
                raise SdoAbortedError(0x06090030)
        elif index == 0x1003:
            if value != 0:
                raise SdoAbortedError(0x06090030)
            self.error_history.clear()
        elif index == 0x20C1:
            if not self._ipm_access:
                raise SdoAbortedError(0x08000022)
        elif index == 0x60C4 and subindex == 6:
            self._ipm_access = bool(value)
            if not value:
                self._ipm.clear()
                self._ipm_status = 0
        self._cache.pop((index, subindex), None)
        self.local.data_store.setdefault(index, {})[subindex] = bytes(data)
        if index == 0x6040:
            self._on_controlword(value)
        elif index == 0x6060:
            self._set_mode(value)
        elif index == 0x1017:
            self._restart_heartbeat()
        elif index == 0x20C1:
            self._ipm_push(value)
        elif index == 0x1016 and not value:
            self._timer(f"hb_consumer_{subindex}", None, None)

    def _check_mapping_write(self, index: int, sub: int, value: int) -> None:
        if self.nmt_state == E.NMT_STATE_OPERATIONAL:
            raise SdoAbortedError(0x0F00FFC0)  # maxon: wrong NMT state (mapping changes in pre-operational only)
        if sub == 0:
            bits = sum(self._value(index, i) & 0xFF for i in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(0x06040042)
            return
        if self._value(index, 0) != 0:
            raise SdoAbortedError(0x06010000)  # CiA 301: set sub 0 to 0 before changing entries
        if value:
            obj_index, obj_sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
            try:
                obj = self._var(obj_index, obj_sub)
            except KeyError:
                raise SdoAbortedError(0x06020000) from None
            if not obj.pdo_mappable or len(obj) != bits:
                raise SdoAbortedError(0x06040041)
            if index < 0x1A00 and not obj.writable or index >= 0x1A00 and not obj.readable:
                raise SdoAbortedError(0x06040041)

    # -- EMCY and faults -------------------------------------------------------------------------
    def emergency(self, code: int) -> None:
        """Send EMCY (bytes 0-1 code, 2 error register, 3-7 zero: docs/reference/epos2.md §1.9) and log it in 0x1003."""
        _, reg_bit = E.EMCY.get(code, ("unknown", 0x01))
        self.error_register |= reg_bit | 0x01
        self.error_history.insert(0, code)
        del self.error_history[5:]
        self._send(self._value(0x1014) & 0x7FF or E.COB_EMCY + self.node_id,
                   bytes([code & 0xFF, code >> 8, self.error_register, 0, 0, 0, 0, 0]))

    def fault(self, code: int) -> None:
        """An error event: EMCY, then the fault reaction (0x605E) from an enabled state, or Fault at once."""
        if self.state in _FAULT_STATES:
            return
        self.emergency(code)
        self._homing = None
        self._ramp_then = None
        reaction = self._value(0x605E)
        if self.state in (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE) and code not in IMMEDIATE_DISABLE \
                and reaction in (1, 2):
            self.state = E.SW_FAULT_REACTION_ENABLED
            self._start_ramp(self._value(0x6084 if reaction == 1 else 0x6085))
        else:
            self.state = E.SW_FAULT

    # -- CiA 402 -----------------------------------------------------------------------------------
    @property
    def statusword(self) -> int:
        sw = self.state | self.status_bits
        if self.nmt_state == E.NMT_STATE_OPERATIONAL:
            sw |= E.SW_REMOTE
        return sw

    def _on_controlword(self, cw: int) -> None:
        prev = self.controlword
        self.controlword = cw
        rising = cw & ~prev
        st = self.state
        low = cw & 0x8F
        disable_voltage = not (cw & 0x02)
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x87) == 0x06
        switch_on = low == 0x07
        enable = low == 0x0F
        if st == E.SW_FAULT:
            if rising & 0x80:
                self.state = E.SW_SWITCH_ON_DISABLED
                self.error_register = 0
            return
        if st in (E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED):
            return
        if st == E.SW_SWITCH_ON_DISABLED:
            if shutdown:
                self.state = E.SW_READY_TO_SWITCH_ON
        elif st == E.SW_READY_TO_SWITCH_ON:
            if disable_voltage or quick_stop:
                self.state = E.SW_SWITCH_ON_DISABLED
            elif switch_on:
                self.state = E.SW_SWITCHED_ON
            elif enable:
                self.state = E.SW_SWITCHED_ON
                self._begin_enable()
        elif st == E.SW_SWITCHED_ON:
            if disable_voltage or quick_stop:
                self.state = E.SW_SWITCH_ON_DISABLED
            elif shutdown:
                self.state = E.SW_READY_TO_SWITCH_ON
            elif enable:
                self._begin_enable()
        elif st in (E.SW_REFRESH, E.SW_MEASURE_INIT):
            if disable_voltage or quick_stop:
                self.state = E.SW_SWITCH_ON_DISABLED
                self._enable_done_at = None
        elif st == E.SW_OPERATION_ENABLED:
            if self._ramp_then is not None and (disable_voltage or quick_stop or enable):
                self._ramp_then = self._stop_ramp = None  # a new command ends the slow-down
                if enable:
                    self._hold_here()
            if disable_voltage:
                self.state = E.SW_SWITCH_ON_DISABLED
            elif quick_stop:
                self.state = E.SW_QUICK_STOP_ACTIVE
                self._start_ramp(self._value(0x6085))
            elif shutdown or switch_on:
                # 0x605B (shutdown) / 0x605C (disable operation): 0 power stage off at once, 1 slow down with
                # the profile deceleration 0x6084 first (still operation enabled meanwhile)
                then = E.SW_READY_TO_SWITCH_ON if shutdown else E.SW_SWITCHED_ON
                if self._value(0x605B if shutdown else 0x605C) == 1:
                    if self._ramp_then is None:
                        self._ramp_then = then
                        self._start_ramp(self._value(0x6084))
                else:
                    self.state = then
            elif self._ramp_then is None:
                self._mode_bits(cw, rising)
        elif st == E.SW_QUICK_STOP_ACTIVE:
            if disable_voltage:
                self.state = E.SW_SWITCH_ON_DISABLED
            elif enable:
                self.state = E.SW_OPERATION_ENABLED
                self._hold_here()

    def _mode_bits(self, cw: int, rising: int) -> None:
        """Operation-mode controlword bits 4-6 and 8 in operation enabled."""
        if self.mode == E.MODE_PROFILE_POSITION:
            if rising & 0x10:
                target = self._value(0x607A)
                if cw & 0x40:  # relative to the current target (CiA 402)
                    base = self._ppm_target if self._ppm_target is not None else self.demand.p
                    target = int(base) + target
                target = min(max(target, self._value(0x607D, 1)), self._value(0x607D, 2))
                if cw & 0x20 or self._ppm_target is None:
                    self._ppm_target, self._ppm_next = target, None
                else:
                    self._ppm_next = target  # single set-point buffer: runs when the present move ends
                self.status_bits = (self.status_bits | E.SW_SETPOINT_ACK) & ~E.SW_TARGET_REACHED
                self._window_since = None
            elif not cw & 0x10:
                self.status_bits &= ~E.SW_SETPOINT_ACK
        elif self.mode == E.MODE_HOMING:
            if rising & 0x10:
                self._start_homing()
            elif not cw & 0x10 and self._homing is not None:
                self._homing = None  # homing interrupted
                self.status_bits &= ~(E.SW_SETPOINT_ACK | E.SW_TARGET_REACHED)
        elif self.mode == E.MODE_INTERPOLATED:
            if rising & 0x10:
                self._ipm_seg = None
                self.status_bits = (self.status_bits | E.SW_SETPOINT_ACK) & ~E.SW_TARGET_REACHED
            elif not cw & 0x10:
                self.status_bits &= ~E.SW_SETPOINT_ACK

    def _set_mode(self, mode: int) -> None:
        self.mode = mode
        self.status_bits &= E.SW_HOMED | E.SW_INTERNAL_LIMIT
        self._ppm_target = self._ppm_next = None
        self._homing = None
        self._hold_here()

    def _begin_enable(self) -> None:
        self.state = E.SW_REFRESH
        now = self.ctx.now_ns()
        self._enable_done_at = (now + int(REFRESH_S * 1e9), now + int((REFRESH_S + MEASURE_INIT_S) * 1e9))

    def _hold_here(self) -> None:
        """Demand = actual position at rest; regulator memories cleared (on enabling and on mode changes)."""
        self._pos_integral = self._vel_integral = 0.0
        self._prev_err = 0.0
        self._stop_ramp = None
        self.demand.reset(self.position_qc)
        if self.mode == E.MODE_POSITION:
            self.local.data_store.setdefault(0x2062, {})[0] = self._var(0x2062).encode_raw(self.position_qc)
            self._cache.pop((0x2062, 0), None)

    def _start_ramp(self, decel_rpm_s: int) -> None:
        self.demand.reset(self.position_qc, self.velocity_rpm * self._qc_per_turn / 60.0)
        self._stop_ramp = max(decel_rpm_s, 1) * self._qc_per_turn / 60.0

    @property
    def power_stage_on(self) -> bool:
        return self.state in _ENABLED_STATES

    @property
    def _qc_per_turn(self) -> float:
        return 4.0 * self.p.encoder.counts_per_turn

    # -- fault injection -----------------------------------------------------------------------------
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
        self.fault(0x81FD)

        def recover():
            self.is_bus_off = False
            self.emergency(0x81FD)
        if recover_after_s is not None:
            self._timer("bus_off", recover_after_s, recover)

    def overcurrent(self) -> None:
        """A current spike beyond the hardware trip at the next control tick (EMCY 0x2310, immediate disable)."""
        self._overcurrent = True

    def encoder_failure(self, failed: bool = True) -> None:
        """The encoder signal is lost: the count freezes, EMCY 0x7320 and immediate disable."""
        self.encoder_failed = failed
        if failed:
            self.fault(0x7320)

    # -- the drive ---------------------------------------------------------------------------------
    def control_tick(self, q_joint: float, q_dot_joint: float, dt: float) -> float:
        """One 1 kHz step of the drive for the motor at joint angle q: returns the joint torque (N m)."""
        p = self.p
        if not self.encoder_failed:
            self._raw_qc = math.floor(q_joint * p.quadcounts_per_rad + 0.5)
        raw = self._raw_qc
        index_crossed = self._prev_raw is not None and raw // self._qc_per_turn != self._prev_raw // self._qc_per_turn
        # velocity actual: the count difference over 1 ms, whatever the physics step (ref. §1.4: 1 qc/ms resolution)
        hist = self._raw_history
        hist.append(raw)
        span = max(1, int(round(VELOCITY_WINDOW_S / dt)))
        if len(hist) > span + 1:
            del hist[0]
        if len(hist) > 1:
            self.velocity_rpm = int(round((raw - hist[0]) / ((len(hist) - 1) * dt) * 60.0 / self._qc_per_turn))
        self._prev_raw = raw
        self.position_qc = raw - self._offset_qc
        self.velocity_avg_rpm += (1 - math.exp(-2 * math.pi * 5.0 * dt)) * (self.velocity_rpm - self.velocity_avg_rpm)
        self._advance_enable()
        demand = 0.0
        if self.power_stage_on:
            if self._stop_ramp is not None:
                demand = self._ramp_down(dt)
            else:
                demand = self._mode_demand(dt, index_crossed)
        if self.power_stage_on and not (self._value(0x607D, 1) <= self.position_qc <= self._value(0x607D, 2)):
            self.fault(0xFF09)
        demand = self._limit(demand, dt)
        self.current_demand = demand
        self._current_loop(demand, q_dot_joint * p.gear.ratio, dt, enabled=self.power_stage_on)
        if self._overcurrent:
            self._overcurrent = False
            self.current = math.copysign(OVER_CURRENT_FACTOR * 1.01 * self._value(0x6410, 2) / 1000.0, self.current or 1.0)
        if abs(self.current) > OVER_CURRENT_FACTOR * self._value(0x6410, 2) / 1000.0:
            self.fault(0x2310)
            self.current = 0.0
            self._i_integral = 0.0
        self.current_avg_ma += (1 - math.exp(-2 * math.pi * 50.0 * dt)) * (self.current * 1000 - self.current_avg_ma)
        if self.nmt_state == E.NMT_STATE_OPERATIONAL:
            self._event_tpdos()
        return self.current * p.torque_per_amp

    def _advance_enable(self) -> None:
        if self._enable_done_at is None:
            return
        now = self.ctx.now_ns()
        t_refresh, t_done = self._enable_done_at
        if now >= t_done:
            self.state = E.SW_OPERATION_ENABLED
            self._enable_done_at = None
            self._set_mode(self.mode)
        elif now >= t_refresh:
            self.state = E.SW_MEASURE_INIT

    def _qc_s2(self, index: int, sub: int = 0) -> float:
        """An rpm/s (or rpm) object in qc/s^2 (or qc/s)."""
        return self._value(index, sub) * self._qc_per_turn / 60.0

    def _mode_demand(self, dt: float, index_crossed: bool) -> float:
        m = self.mode
        if m == E.MODE_CURRENT:
            return self._value(0x2030) / 1000.0
        if m == E.MODE_VELOCITY:
            return self._velocity_loop(self._value(0x206B), 0.0, dt)
        if m == E.MODE_PROFILE_VELOCITY:
            v_max = min(self._value(0x60FF), self._value(0x607F)) if self._value(0x60FF) >= 0 else \
                max(self._value(0x60FF), -self._value(0x607F))
            target = 0.0 if self.controlword & 0x100 else v_max * self._qc_per_turn / 60.0
            self.demand.to_velocity(target, self._qc_s2(0x6083), self._qc_s2(0x6084), dt)
            self._velocity_window(target)
            rpm = self.demand.v * 60.0 / self._qc_per_turn
            return self._velocity_loop(rpm, self.demand.a * 60.0 / self._qc_per_turn, dt)
        if m == E.MODE_POSITION:
            self.demand.reset(self._value(0x2062))
            return self._position_loop(dt)
        if m == E.MODE_PROFILE_POSITION:
            self._ppm_step(dt)
        elif m == E.MODE_HOMING:
            self._homing_step(dt, index_crossed)
        elif m == E.MODE_INTERPOLATED:
            self._ipm_step(dt)
        return self._position_loop(dt)

    def _position_loop(self, dt: float) -> float:
        """PID on the following error (0x60FB:1-3) with velocity/acceleration feed-forward (0x60FB:4-5)."""
        u = E.GAIN_UNITS
        err = self.demand.p - self.position_qc
        self.following_error_qc = max(-32768, min(32767, int(round(err))))
        if abs(err) > self._value(0x6065):
            self.fault(0x8611)
            self.status_bits |= E.SW_FOLLOWING_ERROR
            return 0.0
        self._pos_integral += err * dt
        d_err = (err - self._prev_err) / dt
        self._prev_err = err
        rpm = self.demand.v * 60.0 / self._qc_per_turn
        rpm_s = self.demand.a * 60.0 / self._qc_per_turn
        return (self._value(0x60FB, 1) * u["position_p"] * err + self._value(0x60FB, 2) * u["position_i"] * self._pos_integral
                + self._value(0x60FB, 3) * u["position_d"] * d_err
                + self._value(0x60FB, 4) * u["velocity_ff"] * rpm + self._value(0x60FB, 5) * u["acceleration_ff"] * rpm_s)

    def _velocity_loop(self, rpm_demand: float, rpm_s_demand: float, dt: float) -> float:
        """PI on the velocity error in rpm (0x60F9:1-2) with feed-forward (0x60F9:4-5); demand limited by 0x6410:4."""
        u = E.GAIN_UNITS
        v_max = self._value(0x6410, 4)
        rpm_demand = min(max(rpm_demand, -v_max), v_max)
        err = rpm_demand - self.velocity_rpm
        self._vel_integral += err * dt
        return (self._value(0x60F9, 1) * u["velocity_p"] * err + self._value(0x60F9, 2) * u["velocity_i"] * self._vel_integral
                + self._value(0x60F9, 4) * u["velocity_ff"] * rpm_demand
                + self._value(0x60F9, 5) * u["acceleration_ff"] * rpm_s_demand)

    def _ramp_down(self, dt: float) -> float:
        """Quick stop / fault reaction / halt: the demand decelerates to rest, held by the position loop."""
        self.demand.to_velocity(0.0, self._stop_ramp, self._stop_ramp, dt)
        demand = self._position_loop(dt)
        if self.demand.v == 0.0 and self.state == E.SW_FAULT_REACTION_ENABLED:
            self.state = E.SW_FAULT  # fault reaction done: power stage off
            self._stop_ramp = None
        elif self.demand.v == 0.0 and self._ramp_then is not None:
            self.state, self._ramp_then, self._stop_ramp = self._ramp_then, None, None
        return demand

    def _velocity_window(self, target_qc_s: float) -> None:
        window = self._value(0x606D)
        err_rpm = abs(self.velocity_rpm - target_qc_s * 60.0 / self._qc_per_turn)
        self._window_bit(err_rpm <= window if window else self.demand.v == target_qc_s, self._value(0x606E))
        self.status_bits = self.status_bits | E.SW_SETPOINT_ACK if self.velocity_rpm == 0 else \
            self.status_bits & ~E.SW_SETPOINT_ACK  # PVM bit 12: speed = 0

    def _window_bit(self, inside: bool, window_ms: int) -> None:
        """Statusword bit 10 once `inside` has held for the window time."""
        now = self.ctx.now_ns()
        if not inside:
            self._window_since = None
            self.status_bits &= ~E.SW_TARGET_REACHED
            return
        if self._window_since is None:
            self._window_since = now
        if now - self._window_since >= window_ms * 1_000_000:
            self.status_bits |= E.SW_TARGET_REACHED

    def _ppm_step(self, dt: float) -> None:
        if self._ppm_target is None:
            return
        halt = bool(self.controlword & 0x100)
        v_max = min(self._value(0x6081), self._value(0x607F)) * self._qc_per_turn / 60.0
        acc, dec = self._qc_s2(0x6083), self._qc_s2(0x6084)
        if halt:
            self.demand.to_velocity(0.0, dec, dec, dt)
            return
        done = self.demand.to_position(self._ppm_target, v_max, acc, dec, dt)
        if done and self._ppm_next is not None:
            self._ppm_target, self._ppm_next = self._ppm_next, None
            done = False
        window = self._value(0x6067)
        inside = done and (window == 0xFFFFFFFF or abs(self._ppm_target - self.position_qc) <= window)
        self._window_bit(inside, self._value(0x6068) if window != 0xFFFFFFFF else 0)

    # homing: a small state machine, one phase per tick
    def _start_homing(self) -> None:
        method = self._value(0x6098)
        self.status_bits &= ~(E.SW_SETPOINT_ACK | E.SW_FOLLOWING_ERROR | E.SW_TARGET_REACHED | E.SW_HOMED)
        if method == E.HOMING_ACTUAL_POSITION:
            self._set_home(self._raw_qc)
            return
        if method not in (E.HOMING_CURRENT_POS_INDEX, E.HOMING_CURRENT_NEG_INDEX, E.HOMING_CURRENT_POS,
                          E.HOMING_CURRENT_NEG, E.HOMING_INDEX_NEG, E.HOMING_INDEX_POS):
            self.status_bits |= E.SW_FOLLOWING_ERROR  # homing error: method not implemented
            return
        positive = method in (E.HOMING_CURRENT_POS_INDEX, E.HOMING_CURRENT_POS, E.HOMING_INDEX_POS)
        phase = "index" if method in (E.HOMING_INDEX_NEG, E.HOMING_INDEX_POS) else "stop"
        self.demand.reset(self.position_qc)
        self._homing = {"phase": phase, "dir": 1.0 if positive else -1.0, "method": method}

    def _set_home(self, raw_ref: int) -> None:
        """The reference point raw_ref becomes Home Position (0x2081) minus Home Offset (0x607C)."""
        self._offset_qc = raw_ref + self._value(0x607C) - self._value(0x2081)
        self.position_qc = self._raw_qc - self._offset_qc
        self._homing = {"phase": "offset", "target": float(self._value(0x2081))}
        self.demand.reset(self.position_qc, self.demand.v)

    def _homing_step(self, dt: float, index_crossed: bool) -> None:
        h = self._homing
        if h is None:
            return
        acc = self._qc_s2(0x609A)
        if h["phase"] == "stop":  # search the mechanical stop at switch-search speed until the current threshold
            self.demand.to_velocity(h["dir"] * self._qc_s2(0x6099, 1), acc, acc, dt)
            if abs(self.current) * 1000.0 >= self._value(0x2080):
                if h["method"] in (E.HOMING_CURRENT_POS, E.HOMING_CURRENT_NEG):
                    self.demand.reset(self.position_qc)
                    self._set_home(self._raw_qc)
                else:  # then back off to the next index pulse
                    self.demand.reset(self.position_qc)
                    h.update(phase="index", dir=-h["dir"])
        elif h["phase"] == "index":  # zero-search speed until the encoder's index pulse
            self.demand.to_velocity(h["dir"] * self._qc_s2(0x6099, 2), acc, acc, dt)
            if index_crossed:
                turn = self._qc_per_turn
                ref = (self._raw_qc // turn + (1 if h["dir"] < 0 else 0)) * turn
                self._set_home(int(ref))
        elif h["phase"] == "offset":  # move to the home position and settle there (position window 0x6067/8)
            done = self.demand.to_position(h["target"], self._qc_s2(0x6099, 1), acc, acc, dt)
            window = self._value(0x6067)
            self._window_bit(done and (window == 0xFFFFFFFF or abs(h["target"] - self.position_qc) <= window),
                             self._value(0x6068) if window != 0xFFFFFFFF else 0)
            if self.status_bits & E.SW_TARGET_REACHED:
                self._homing = None
                self.status_bits |= E.SW_SETPOINT_ACK | E.SW_HOMED

    # interpolated position mode: PVT records (0x20C1), cubic Hermite segments
    def _ipm_push(self, record: int) -> None:
        """0x20C1: bits 0-31 position (I32, qc), 32-55 velocity (I24, rpm), 56-63 time to reach it (U8, ms)."""
        if len(self._ipm) >= IPM_BUFFER:
            self._ipm_status |= IPM_OVERFLOW_ERROR
            self.fault(0xFF0C)
            return
        pos = record & 0xFFFFFFFF
        pos -= (1 << 32) if pos >= 1 << 31 else 0
        vel = (record >> 32) & 0xFFFFFF
        vel -= (1 << 24) if vel >= 1 << 23 else 0
        self._ipm.append((pos, vel * self._qc_per_turn / 60.0, ((record >> 56) & 0xFF) / 1000.0))
        self._ipm_flags()

    def _ipm_flags(self) -> None:
        n = len(self._ipm)
        st = self._ipm_status & (IPM_UNDERFLOW_ERROR | IPM_OVERFLOW_ERROR)
        if n <= self._value(0x20C4, 2):
            st |= IPM_UNDERFLOW_WARNING
        if n >= self._value(0x20C4, 3):
            st |= IPM_OVERFLOW_WARNING
        self._ipm_status = st

    def _ipm_step(self, dt: float) -> None:
        if not self.controlword & 0x10:
            self.demand.v = self.demand.a = 0.0
            return
        seg = self._ipm_seg
        if seg is None or seg["t"] >= seg["T"]:
            if seg is not None and seg["T"] == 0.0:  # end of motion (a record with time 0): settle in the window
                self.demand.v = self.demand.a = 0.0
                window = self._value(0x6067)
                self._window_bit(window == 0xFFFFFFFF or abs(seg["p1"] - self.position_qc) <= window,
                                 self._value(0x6068) if window != 0xFFFFFFFF else 0)
                return
            if not self._ipm:
                if seg is None:
                    return  # enabled, nothing buffered yet
                self._ipm_status |= IPM_UNDERFLOW_ERROR
                self.fault(0xFF0C)
                return
            p1, v1, T = self._ipm.popleft()
            self._ipm_flags()
            p0, v0 = (self.demand.p, self.demand.v) if seg is None else (seg["p1"], seg["v1"])
            seg = self._ipm_seg = {"p0": p0, "v0": v0, "p1": float(p1), "v1": v1, "T": T, "t": 0.0}
            if T == 0.0:
                self.demand.reset(p1)
                return
        seg["t"] = min(seg["t"] + dt, seg["T"])
        T, s = seg["T"], seg["t"] / seg["T"]
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        self.demand.p = h00 * seg["p0"] + h10 * T * seg["v0"] + h01 * seg["p1"] + h11 * T * seg["v1"]
        v = (d00 * seg["p0"] + d10 * T * seg["v0"] + d01 * seg["p1"] + d11 * T * seg["v1"]) / T
        self.demand.a = (v - self.demand.v) / dt
        self.demand.v = v

    def _limit(self, demand: float, dt: float) -> float:
        """Peak limit 0x6410:2, reduced to the continuous limit 0x6410:1 while the winding's I^2 (low-passed with
        0x6410:5) is above Icont^2."""
        i_peak = self._value(0x6410, 2) / 1000.0
        i_cont = self._value(0x6410, 1) / 1000.0
        tau_th = max(self._value(0x6410, 5), 1) * 0.1
        self._thermal += (self.current ** 2 - self._thermal) * dt / tau_th
        limit = i_cont if self._thermal > i_cont ** 2 else i_peak
        if abs(demand) > limit:
            self.status_bits |= E.SW_INTERNAL_LIMIT
            return math.copysign(limit, demand)
        self.status_bits &= ~E.SW_INTERNAL_LIMIT
        return demand

    def _current_loop(self, demand: float, omega_motor: float, dt: float, enabled: bool) -> None:
        """PI (0x60F6) at current_loop.rate_hz on L di/dt = v - R i - Ke w, exact zero-order-hold per step."""
        m = self.p.motor
        if not enabled:
            self.current = 0.0
            self._i_integral = 0.0
            return
        kp = self._value(0x60F6, 1) * E.GAIN_UNITS["current_p"]
        ki = self._value(0x60F6, 2) * E.GAIN_UNITS["current_i"]
        n = max(1, int(round(dt * self.p.current_loop.rate_hz)))
        h = dt / n
        back_emf = m.torque_constant * omega_motor  # Ke = Kt in SI
        i = self.current
        a = math.exp(-m.resistance / m.inductance * h)
        for _ in range(n):
            err = demand - i
            v = kp * err + self._i_integral + back_emf
            if abs(v) > m.supply_voltage:
                v = math.copysign(m.supply_voltage, v)
            else:
                self._i_integral += ki * err * h
            i = a * i + (1 - a) * (v - back_emf) / m.resistance
        self.current = i
