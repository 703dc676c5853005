"""Emulated maxon EPOS2 70/10: a CANopen slave on the rig's CAN bus, driving the simulated motor.

Built on the `canopen` package where it is sound (object dictionary from the project's EDS, the SDO
server with expedited and segmented transfers, `LocalNode`'s data store) plus the logic it lacks
(../shared/reference/epos2.md §2.1): boot-up and NMT states that gate SDO and PDO, the heartbeat producer,
TPDOs sampled and sent on SYNC, synchronous RPDOs applied at the next SYNC, EMCY with the error register and
history, the CiA 402 state machine with EPOS2 statusword values (refresh and measure-init on enabling), and the
drive itself: current mode (-3, 0x2030 mA) and position mode (-1, 0x2062 qc) with a 1 kHz position loop,
a 10 kHz PI current loop on the winding's R-L with back-EMF and supply limit, peak and thermal current limits,
the encoder in quadcounts and the EPOS velocity estimate from quadcount differences.
"""
from __future__ import annotations

import math

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError

from rig import epos2 as E
from sim.params import WristParams

REFRESH_S = 0.002       # power-stage refresh on enabling [assumed duration]
MEASURE_INIT_S = 0.003  # offset current measurement on enabling [assumed duration]
QUICK_STOP_DECEL = 10000.0  # rpm/s at the motor: EDS default of 0x6085


class _PortBus:
    """Adapter so canopen's SDO server sends through the component's CAN port."""

    def __init__(self, send):
        self._send = send
        self.channel_info = "rig"

    def send(self, msg, timeout=None):
        self._send(msg)


class Epos2Emulator:
    """One EPOS2 node. `attach(ctx, port)` puts it on a CAN port; `control_tick` is its motor-side step."""

    def __init__(self, node_id: int, params: WristParams, boot_time_s: float = E.BOOT_TIME_S):
        self.node_id = node_id
        self.p = params
        self.boot_time_s = boot_time_s
        self.od = E.load_od(node_id)
        self.local = canopen.LocalNode(node_id, self.od)
        # canopen's NMT slave would start a heartbeat thread on a 0x1017 write; the emulator produces its own
        self.local._write_callbacks.remove(self.local.nmt.on_write)
        self.local.add_read_callback(self._on_read)
        self.local.add_write_callback(self._on_write)
        self.nmt_state = None  # None: powered off / booting
        self.statusword = E.SW_SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = E.MODE_PROFILE_POSITION
        self.mode_display = E.MODE_PROFILE_POSITION
        self.current_setting_ma = 0
        self.position_setting_qc = 0
        self.error_register = 0
        self.error_history: list[int] = []
        self.sync_count = 0
        self._pending_rpdo: dict[int, bytes] = {}
        self._heartbeat = None
        self._enable_done_at = None
        # drive state
        self.current = 0.0            # A, winding current
        self.current_demand = 0.0     # A
        self._i_integral = 0.0
        self._pos_integral = 0.0
        self._prev_err = 0.0
        self._thermal = 0.0           # low-passed i^2
        self.position_qc = 0
        self.velocity_rpm = 0
        self.velocity_avg_rpm = 0.0
        self.current_avg_ma = 0.0
        self._prev_qc = None
        self._qs_target = None
        self._qs_vel = 0.0
        self.following_error_qc = 0
        self.frames_ignored = 0

    # -- CAN attachment and NMT ------------------------------------------------------------------
    def attach(self, ctx, port) -> None:
        self.ctx = ctx
        self.port = port
        network = canopen.Network(bus=_PortBus(self._send_msg))
        network.add_node(self.local)
        port.on_frame(self.on_frame)
        self.power_on()

    def _send_msg(self, msg: can.Message) -> None:
        msg.timestamp = self.ctx.now_ns() / 1e9
        self.port.send(msg)

    def _send(self, cob_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def power_on(self) -> None:
        self.nmt_state = None
        self.ctx.call_at(self.ctx.now_ns() + int(self.boot_time_s * 1e9), self._boot_done)

    def _boot_done(self) -> None:
        self.nmt_state = E.NMT_STATE_PREOP
        self._send(E.COB_HEARTBEAT + self.node_id, b"\x00")
        self._restart_heartbeat()

    def _reset_communication(self) -> None:
        for idx in list(self.local.data_store):
            if idx < 0x2000:
                del self.local.data_store[idx]
        self._pending_rpdo.clear()
        self._boot_done()

    def _reset_node(self) -> None:
        self.local.data_store.clear()
        self.statusword = E.SW_SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = self.mode_display = E.MODE_PROFILE_POSITION
        self._pending_rpdo.clear()
        if self._heartbeat:
            self._heartbeat.cancel()
        self.nmt_state = None
        self.ctx.call_at(self.ctx.now_ns() + int(self.boot_time_s * 1e9), self._boot_done)

    def _restart_heartbeat(self) -> None:
        if self._heartbeat:
            self._heartbeat.cancel()
            self._heartbeat = None
        period_ms = self._value(0x1017)
        if period_ms:
            self._heartbeat = self.ctx.call_every(period_ms * 1_000_000, self._send_heartbeat)

    def _send_heartbeat(self) -> None:
        if self.nmt_state is not None:
            self._send(E.COB_HEARTBEAT + self.node_id, bytes([self.nmt_state]))

    def on_frame(self, msg: can.Message) -> None:
        if self.nmt_state is None or msg.is_error_frame:
            return
        cob = msg.arbitration_id
        if cob == E.COB_NMT:
            if len(msg.data) == 2 and msg.data[1] in (0, self.node_id):
                self._nmt(msg.data[0])
            return
        if cob == E.COB_SYNC:
            if self.nmt_state == E.NMT_STATE_OPERATIONAL:
                self._on_sync()
            return
        if cob == E.COB_SDO_RX + self.node_id:
            if self.nmt_state in (E.NMT_STATE_PREOP, E.NMT_STATE_OPERATIONAL):
                self.local.sdo.on_request(cob, bytes(msg.data), msg.timestamp)
            return
        if self.nmt_state == E.NMT_STATE_OPERATIONAL:
            for n in range(4):
                if cob == self._value(0x1400 + n, 1) & 0x7FF and not self._value(0x1400 + n, 1) & 0x80000000:
                    self._on_rpdo(n, bytes(msg.data))
                    return
        self.frames_ignored += 1

    def _nmt(self, command: int) -> None:
        if command == E.NMT_START:
            self.nmt_state = E.NMT_STATE_OPERATIONAL
        elif command == E.NMT_STOP:
            self.nmt_state = E.NMT_STATE_STOPPED
        elif command == E.NMT_PREOP:
            self.nmt_state = E.NMT_STATE_PREOP
        elif command == E.NMT_RESET_NODE:
            self._reset_node()
        elif command == E.NMT_RESET_COMM:
            self._reset_communication()

    # -- PDOs ------------------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        n = self._value(map_index, 0)
        out = []
        for i in range(1, n + 1):
            entry = self._value(map_index, i)
            out.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        return out

    def _on_rpdo(self, n: int, data: bytes) -> None:
        trans = self._value(0x1400 + n, 2)
        if trans <= 240:
            self._pending_rpdo[n] = data  # synchronous: applied at the next SYNC
        else:
            self._apply_rpdo(n, data)

    def _apply_rpdo(self, n: int, data: bytes) -> None:
        mapping = self._mapping(0x1600 + n)
        need = sum(bits for _, _, bits in mapping) // 8
        if len(data) < need:
            self.emergency(0x8210)
            return
        off = 0
        for index, sub, bits in mapping:
            size = bits // 8
            try:
                self.local.set_data(index, sub, data[off:off + size])
            except SdoAbortedError:
                pass  # an out-of-range value by PDO is ignored, as by SDO
            off += size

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
                data = b"".join(self.local.get_data(i, s) for i, s, _ in self._mapping(0x1A00 + n))
                self._send(cob & 0x7FF, data)

    # -- object dictionary -----------------------------------------------------------------------
    def _value(self, index: int, sub: int = 0) -> int:
        obj = self.od[index] if sub == 0 and isinstance(self.od[index], canopen.objectdictionary.ODVariable) else self.od[index][sub]
        raw = self.local.data_store.get(index, {}).get(sub)
        if raw is None:
            return obj.default if obj.default is not None else 0
        return obj.decode_raw(raw)

    _LIVE = {0x6041: "statusword", 0x6040: "controlword", 0x6060: "mode", 0x6061: "mode_display",
             0x6064: "position_qc", 0x606C: "velocity_rpm", 0x2030: "current_setting_ma",
             0x2062: "position_setting_qc", 0x1001: "error_register", 0x20F4: "following_error_qc"}

    def _on_read(self, index, subindex, od):
        attr = self._LIVE.get(index)
        if attr is not None:
            value = getattr(self, attr)
            remote = index == 0x6041 and self.nmt_state == E.NMT_STATE_OPERATIONAL
            return value | (E.SW_REMOTE if remote else 0)
        if index == 0x6078:
            return int(round(self.current * 1000))
        if index == 0x2031:
            return int(round(self.current_demand * 1000))
        if index == 0x2027:
            return int(round(self.current_avg_ma))
        if index == 0x2028:
            return int(round(self.velocity_avg_rpm))
        if index == 0x6062:
            return self.position_setting_qc
        if index == 0x1003:
            if subindex == 0:
                return len(self.error_history)
            if subindex <= len(self.error_history):
                return self.error_history[subindex - 1]
            return 0
        return None

    def _on_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        if isinstance(value, int):
            if od.min is not None and value < od.min or od.max is not None and value > od.max:
                raise SdoAbortedError(0x06090030)
        if 0x1400 <= index <= 0x1A03 and index not in (0x1400, 0x1401, 0x1402, 0x1403, 0x1800, 0x1801, 0x1802, 0x1803):
            if self.nmt_state == E.NMT_STATE_OPERATIONAL:
                raise SdoAbortedError(0x08000022)  # mapping changes only in pre-operational
            if subindex > 0:
                obj_index, obj_sub = value >> 16, (value >> 8) & 0xFF
                if value and not self._mappable(obj_index, obj_sub, value & 0xFF):
                    raise SdoAbortedError(0x06040041)
        if index == 0x6040:
            self._on_controlword(value)
        elif index == 0x6060:
            self.mode = value
            self.mode_display = value
        elif index == 0x2030:
            self.current_setting_ma = value
        elif index == 0x2062:
            self.position_setting_qc = value
        elif index == 0x1003 and subindex == 0:
            if value != 0:
                raise SdoAbortedError(0x06090030)
            self.error_history.clear()
        elif index == 0x1017:
            self.local.data_store.setdefault(index, {})[0] = bytes(data)
            self._restart_heartbeat()

    def _mappable(self, index, sub, bits) -> bool:
        try:
            obj = self.od[index] if isinstance(self.od[index], canopen.objectdictionary.ODVariable) else self.od[index][sub]
        except KeyError:
            return False
        return bool(obj.pdo_mappable) and len(obj) == bits

    # -- EMCY and faults -------------------------------------------------------------------------
    def emergency(self, code: int) -> None:
        _, reg_bit = E.EMCY.get(code, ("unknown", 0x01))
        self.error_register |= reg_bit | 0x01
        self.error_history.insert(0, code)
        del self.error_history[5:]
        self._send(E.COB_EMCY + self.node_id, bytes([code & 0xFF, code >> 8, self.error_register, 0, 0, 0, 0, 0]))

    def fault(self, code: int) -> None:
        if E.sw_state(self.statusword) in (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED):
            return
        self.emergency(code)
        if E.sw_state(self.statusword) in (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE):
            self.statusword = E.SW_FAULT_REACTION_ENABLED
            self._start_quick_stop()
        else:
            self.statusword = E.SW_FAULT

    # -- CiA 402 -----------------------------------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        rising_reset = bool(cw & 0x80) and not (self.controlword & 0x80)
        self.controlword = cw
        st = E.sw_state(self.statusword)
        low = cw & 0x8F
        disable_voltage = not (cw & 0x02)
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x87) == 0x06
        switch_on = low == 0x07
        enable = low == 0x0F
        if st == E.SW_FAULT:
            if rising_reset:
                self.statusword = E.SW_SWITCH_ON_DISABLED
                self.error_register = 0
            return
        if st in (E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED):
            return
        if st == E.SW_SWITCH_ON_DISABLED:
            if shutdown:
                self.statusword = E.SW_READY_TO_SWITCH_ON
        elif st == E.SW_READY_TO_SWITCH_ON:
            if disable_voltage or quick_stop:
                self.statusword = E.SW_SWITCH_ON_DISABLED
            elif switch_on:
                self.statusword = E.SW_SWITCHED_ON
            elif enable:
                self.statusword = E.SW_SWITCHED_ON
                self._begin_enable()
        elif st == E.SW_SWITCHED_ON:
            if disable_voltage or quick_stop:
                self.statusword = E.SW_SWITCH_ON_DISABLED
            elif shutdown:
                self.statusword = E.SW_READY_TO_SWITCH_ON
            elif enable:
                self._begin_enable()
        elif st in (E.SW_REFRESH, E.SW_MEASURE_INIT):
            if disable_voltage or quick_stop:
                self.statusword = E.SW_SWITCH_ON_DISABLED
                self._enable_done_at = None
        elif st == E.SW_OPERATION_ENABLED:
            if disable_voltage:
                self.statusword = E.SW_SWITCH_ON_DISABLED
            elif quick_stop:
                self.statusword = E.SW_QUICK_STOP_ACTIVE
                self._start_quick_stop()
            elif shutdown:
                self.statusword = E.SW_READY_TO_SWITCH_ON
            elif switch_on:
                self.statusword = E.SW_SWITCHED_ON
        elif st == E.SW_QUICK_STOP_ACTIVE:
            if disable_voltage:
                self.statusword = E.SW_SWITCH_ON_DISABLED
            elif enable:
                self.statusword = E.SW_OPERATION_ENABLED
                self._hold_here()

    def _begin_enable(self) -> None:
        self.statusword = E.SW_REFRESH
        now = self.ctx.now_ns()
        self._enable_done_at = (now + int(REFRESH_S * 1e9), now + int((REFRESH_S + MEASURE_INIT_S) * 1e9))

    def _hold_here(self) -> None:
        self._pos_integral = 0.0
        self._prev_err = 0.0
        if self.mode == E.MODE_POSITION:
            self.position_setting_qc = self.position_qc

    def _start_quick_stop(self) -> None:
        self._qs_target = float(self.position_qc)
        self._qs_vel = self.velocity_rpm * 4 * self.p.encoder.counts_per_turn / 60.0  # qc/s

    @property
    def power_stage_on(self) -> bool:
        return E.sw_state(self.statusword) in (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE,
                                               E.SW_FAULT_REACTION_ENABLED)

    # -- the drive ---------------------------------------------------------------------------------
    def control_tick(self, q_joint: float, q_dot_joint: float, dt: float) -> float:
        """One 1 kHz step of the drive for the motor at joint angle q: returns the joint torque (N m)."""
        p = self.p
        qc_per_rad = p.quadcounts_per_rad
        qc = math.floor(q_joint * qc_per_rad + 0.5)
        self.position_qc = qc
        if self._prev_qc is not None:
            dqc = qc - self._prev_qc
            self.velocity_rpm = int(round(dqc / dt * 60.0 / (4 * p.encoder.counts_per_turn)))
        self._prev_qc = qc
        self.velocity_avg_rpm += (1 - math.exp(-2 * math.pi * 5.0 * dt)) * (self.velocity_rpm - self.velocity_avg_rpm)
        self._advance_enable()
        st = E.sw_state(self.statusword)
        demand = 0.0
        if self.power_stage_on:
            if st in (E.SW_QUICK_STOP_ACTIVE, E.SW_FAULT_REACTION_ENABLED):
                demand = self._quick_stop_demand(qc, dt)
            elif self.mode == E.MODE_CURRENT:
                demand = self.current_setting_ma / 1000.0
            elif self.mode == E.MODE_POSITION:
                demand = self._position_demand(self.position_setting_qc, qc, dt)
        demand = self._limit(demand, dt)
        self.current_demand = demand
        self._current_loop(demand, q_dot_joint * p.gear.ratio, dt, enabled=self.power_stage_on)
        self.current_avg_ma += (1 - math.exp(-2 * math.pi * 50.0 * dt)) * (self.current * 1000 - self.current_avg_ma)
        return self.current * p.torque_per_amp

    def _advance_enable(self) -> None:
        if self._enable_done_at is None:
            return
        now = self.ctx.now_ns()
        t_refresh, t_done = self._enable_done_at
        if now >= t_done:
            self.statusword = E.SW_OPERATION_ENABLED
            self._enable_done_at = None
            self._hold_here()
        elif now >= t_refresh:
            self.statusword = E.SW_MEASURE_INIT

    def _position_demand(self, target_qc: int, qc: int, dt: float) -> float:
        pl = self.p.position_loop
        err_qc = target_qc - qc
        self.following_error_qc = max(-32768, min(32767, err_qc))
        if abs(err_qc) > self._value(0x6065):
            self.fault(0x8611)
            return 0.0
        err = err_qc / self.p.quadcounts_per_rad
        self._pos_integral += err * dt
        d_err = (err - self._prev_err) / dt
        self._prev_err = err
        tau = pl.kp * err + pl.ki * self._pos_integral + pl.kd * d_err
        return tau / self.p.torque_per_amp

    def _quick_stop_demand(self, qc: int, dt: float) -> float:
        decel = QUICK_STOP_DECEL * 4 * self.p.encoder.counts_per_turn / 60.0  # qc/s^2
        if self._qs_vel > 0:
            self._qs_vel = max(0.0, self._qs_vel - decel * dt)
        else:
            self._qs_vel = min(0.0, self._qs_vel + decel * dt)
        self._qs_target += self._qs_vel * dt
        demand = self._position_demand(int(self._qs_target), qc, dt)
        if self._qs_vel == 0.0 and E.sw_state(self.statusword) == E.SW_FAULT_REACTION_ENABLED:
            self.statusword = E.SW_FAULT  # fault reaction (0x605E = 2: quick-stop ramp) done: power off
        return demand

    def _limit(self, demand: float, dt: float) -> float:
        i_peak = self._value(0x6410, 2) / 1000.0
        i_cont = self._value(0x6410, 1) / 1000.0
        tau_th = max(self._value(0x6410, 5), 1) * 0.1
        self._thermal += (self.current ** 2 - self._thermal) * dt / tau_th
        limit = i_cont if self._thermal > i_cont ** 2 else i_peak
        if abs(demand) > limit:
            self.statusword |= E.SW_INTERNAL_LIMIT
            return math.copysign(limit, demand)
        self.statusword &= ~E.SW_INTERNAL_LIMIT
        return demand

    def _current_loop(self, demand: float, omega_motor: float, dt: float, enabled: bool) -> None:
        m, cl = self.p.motor, self.p.current_loop
        if not enabled:
            self.current = 0.0
            self._i_integral = 0.0
            return
        wc = 2 * math.pi * cl.bandwidth_hz
        kp, ki = m.inductance * wc, m.resistance * wc
        n = max(1, int(round(dt * cl.rate_hz)))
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
            # exact zero-order-hold step of L di/dt = v - R i - Ke w
            i = a * i + (1 - a) * (v - back_emf) / m.resistance
        self.current = i
