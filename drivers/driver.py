"""The driver: the only component that talks CAN. CANopen master of the EPOS2, ATI driver, SYNC producer,
safety limits and watchdogs. Publishes joint state and wrench in SI units; applies joint commands.

Per control period k (all on the same bus, in this order):
  SYNC -> the EPOS2 applies the RxPDO received during cycle k-1 and samples its TxPDOs; READ_SG to the ATI;
  TxPDO1 (statusword, position, current), TxPDO2 (velocity, mode), the two READ_SG replies -> JointState and
  Wrench stamped with the SYNC time; the controller's command for cycle k -> validated, limited -> RxPDO1
  (controlword, position setting 0x2062, current setting 0x2030), applied at SYNC k+1.

The same code runs against a real bus: the CAN channel is configuration (rigcan, socketcan, pcan, ...).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from drivers.ati import AtiBoard
from drivers.canopen_master import CanopenMaster
from drivers.sequence import DeviceError, Sequence, Sleep, Wait
from rig import epos2 as E
from rig import msgs, topics
from rig.runtime import Component


@dataclass
class AxisConfig:
    """One EPOS2 axis: the device constants the driver needs to convert to SI, and its limits."""
    joint: str = "wrist"
    node_id: int = 1
    mode: str = "position"            # "position" (EPOS2 mode -1, 0x2062) or "current" (mode -3, 0x2030)
    gear_ratio: float = 111.0
    gear_efficiency: float = 0.75
    torque_constant: float = 0.0259   # N m/A
    counts_per_turn: int = 512        # encoder counts (x4 = quadcounts) per motor turn
    max_current: float = 5.0          # A: commands beyond are clamped (0x6410:2 is set to this too)
    continuous_current: float = 3.44  # A: 0x6410:1
    position_min: float = -1.6        # rad
    position_max: float = 1.6         # rad
    max_position_step: float = 0.005  # rad per control period
    max_following_error: int = 20000  # qc, 0x6065
    current_gains: tuple[int, int] | None = None          # 0x60F6:1-2 in firmware units (None: keep the drive's)
    velocity_gains: tuple[int, int] | None = None         # 0x60F9:1-2
    position_gains: tuple[int, int, int] | None = None    # 0x60FB:1-3
    expected_vendor: int = E.VENDOR_ID
    expected_product: int = E.PRODUCT_CODE

    @property
    def qc_per_rad(self) -> float:
        return 4 * self.counts_per_turn * self.gear_ratio / (2 * math.pi)

    @property
    def torque_per_amp(self) -> float:
        return self.torque_constant * self.gear_ratio * self.gear_efficiency


@dataclass
class DriverConfig:
    axis: AxisConfig = field(default_factory=AxisConfig)
    channel: str = "can0"
    period_s: float = 0.001
    sensor: str = "wrist_ft"
    ati_base_id: int = 0x7F
    heartbeat_ms: int = 50
    heartbeat_timeout_factor: float = 3.0
    command_timeout_s: float = 0.25   # once armed: no valid command for this long -> quick stop (this VM class
                                      # stalls processes for up to ~0.25 s: ../shared/reference/control.md §1.8)
    max_command_age_s: float = 0.02   # a command answering older state is stale and rejected
    arming_timeout_s: float = 10.0    # enabled but never commanded for this long -> disable
    bias_samples: int = 200
    boot_timeout_s: float = 2.0
    status_period_s: float = 0.5
    eds: str | None = None


RPDO1 = [(0x6040, 0, 16), (0x2062, 0, 32), (0x2030, 0, 16)]
TPDO1 = [(0x6041, 0, 16), (0x6064, 0, 32), (0x6078, 0, 16)]
TPDO2 = [(0x606C, 0, 32), (0x6061, 0, 8)]
_TP1S = struct.Struct("<Hih")
_TP2 = struct.Struct("<ib")
_RP1 = struct.Struct("<Hih")

FLAG_STALE_SENSOR = 1
FLAG_SAFE_STATE = 2


class Driver(Component):
    name = "driver"

    def __init__(self, config: DriverConfig = DriverConfig()):
        self.cfg = config
        self.state = "booting"
        self.cw = E.CW_DISABLE_VOLTAGE
        self.target_qc = 0
        self.current_ma = 0
        self.statusword = 0
        self.position_qc = None
        self.velocity_rpm = 0
        self.current_actual_ma = 0
        self.mode_display = 0
        self.cycle = 0
        self.missed_cycles = 0
        self.rejected = 0
        self.limited = 0
        self.stale = 0
        self.armed = False
        self.last_command_ns = None
        self.last_heartbeat_ns = None
        self._have = set()
        self._gauges = None
        self._bias_acc = []
        self._rpdo_sent = False
        self._sync_ns = 0
        self._published = {}  # stamp -> time published
        self._latencies: list[float] = []
        self._periods: list[float] = []
        self._last_sync_send = None
        self._seq = None
        self.error: Exception | None = None

    # -- set-up ---------------------------------------------------------------------------------
    def setup(self, ctx):
        self.ctx = ctx
        a = self.cfg.axis
        self.port = ctx.can(self.cfg.channel)
        self.od = E.load_od(a.node_id, self.cfg.eds) if self.cfg.eds else E.load_od(a.node_id)
        self.master = CanopenMaster(self.port, a.node_id, self.od, now_ns=ctx.now_ns)
        self.ati = AtiBoard(self.port, self.cfg.ati_base_id, now_ns=ctx.now_ns)
        self.port.on_frame(self.on_frame)
        self.k_state = ctx.key(topics.JOINT_STATE, joint=a.joint)
        self.k_wrench = ctx.key(topics.WRENCH, sensor=self.cfg.sensor)
        self.k_status = ctx.key(topics.DRIVER_STATUS)
        ctx.subscribe(ctx.key(topics.COMMAND, joint=a.joint), self.on_command)
        self._seq = Sequence(ctx, self._boot(), on_done=lambda _: None, on_error=self._fatal)
        ctx.call_every(int(self.cfg.status_period_s * 1e9), self._publish_status)

    def _fatal(self, err: Exception):
        self.error = err
        self.state = "failed"
        self.ctx.event(2, "device_error", str(err))
        self._safe_state("device error")

    def _boot(self):
        a, m = self.cfg.axis, self.master
        m.nmt(E.NMT_RESET_NODE)
        yield from m.wait_bootup(self.cfg.boot_timeout_s)
        self.state = "configuring"
        device_type = yield from m.upload(0x1000)
        vendor = yield from m.upload(0x1018, 1)
        product = yield from m.upload(0x1018, 2)
        revision = yield from m.upload(0x1018, 3)
        if vendor != a.expected_vendor or product != a.expected_product:
            raise DeviceError(f"node {a.node_id} is vendor 0x{vendor:08X} product 0x{product:08X}, "
                              f"configured for vendor 0x{a.expected_vendor:08X} product 0x{a.expected_product:08X}")
        self.ctx.event(0, "identified", f"EPOS2 node {a.node_id}: device type 0x{device_type:08X}, "
                                        f"product 0x{product:08X}, revision 0x{revision:08X}")
        yield from self._map_pdo(0x1400, 0x1600, 0x200, RPDO1, trans=1)
        yield from self._map_pdo(0x1800, 0x1A00, 0x180, TPDO1, trans=1)
        yield from self._map_pdo(0x1801, 0x1A01, 0x280, TPDO2, trans=1)
        for idx in (0x1802, 0x1803):  # other TxPDOs off
            yield from m.download(idx, 1, 0x80000000 | (0x180 + 0x100 * (idx - 0x1800) + a.node_id))
        yield from m.download(0x6410, 1, int(a.continuous_current * 1000))
        yield from m.download(0x6410, 2, int(a.max_current * 1000))
        yield from m.download(0x6065, 0, a.max_following_error)
        for index, gains in ((0x60F6, a.current_gains), (0x60F9, a.velocity_gains), (0x60FB, a.position_gains)):
            for sub, value in enumerate(gains or (), start=1):
                yield from m.download(index, sub, int(value))
        mode = E.MODE_POSITION if a.mode == "position" else E.MODE_CURRENT
        yield from m.download(0x6060, 0, mode)
        yield from m.download(0x1017, 0, self.cfg.heartbeat_ms)
        yield from self.ati.read_calibration()
        self.ctx.event(0, "identified", f"ATI board serial {self.ati.serial!r} firmware {'.'.join(map(str, self.ati.firmware))}")
        m.nmt(E.NMT_START)
        self.state = "enabling"
        self.last_heartbeat_ns = self.ctx.now_ns()
        self.ctx.call_every(int(self.cfg.period_s * 1e9), self._cycle_start)
        yield Wait(lambda msg: self.position_qc is not None, 0.5, f"node {a.node_id}: no TxPDO after NMT start")
        if E.sw_state(self.statusword) == E.SW_FAULT:
            self.cw = E.CW_FAULT_RESET
            yield Sleep(3 * self.cfg.period_s)
        for cw, want in ((E.CW_SHUTDOWN, E.SW_READY_TO_SWITCH_ON), (E.CW_SWITCH_ON, E.SW_SWITCHED_ON),
                         (E.CW_ENABLE_OPERATION, E.SW_OPERATION_ENABLED)):
            self.target_qc = self.position_qc
            self.cw = cw
            yield Wait(lambda msg, w=want: E.sw_state(self.statusword) == w, 0.5,
                       f"node {a.node_id}: statusword 0x{self.statusword:04X} did not reach 0x{want:04X} after controlword 0x{cw:04X}")
        self.state = "biasing"
        yield Wait(lambda msg: len(self._bias_acc) >= self.cfg.bias_samples, 5.0, "ATI: no gauge data for the bias")
        self.ati.bias = np.mean(self._bias_acc, axis=0)
        self._bias_acc = []
        self.state = "ready"
        self.ready_ns = self.ctx.now_ns()
        self.ctx.event(0, "ready", f"drive enabled in {a.mode} mode, F/T bias taken from {self.cfg.bias_samples} samples")

    def _map_pdo(self, comm, mapping, cob_base, entries, trans):
        m, node = self.master, self.cfg.axis.node_id
        cob = cob_base + node
        yield from m.download(comm, 1, 0x80000000 | cob)
        yield from m.download(mapping, 0, 0)
        for i, (idx, sub, bits) in enumerate(entries, start=1):
            yield from m.download(mapping, i, E.pdo_entry(idx, sub, bits))
        yield from m.download(mapping, 0, len(entries))
        yield from m.download(comm, 2, trans)
        yield from m.download(comm, 1, cob)

    # -- cyclic ---------------------------------------------------------------------------------
    def _cycle_start(self):
        now = self.ctx.now_ns()
        if self._last_sync_send is not None:
            self._periods.append((now - self._last_sync_send) / 1e3)
            if "done" not in self._have and self.state == "running":
                self.missed_cycles += 1
        self._last_sync_send = now
        self._watchdogs(now)
        if not self._rpdo_sent:
            self._send_rpdo()
        self._rpdo_sent = False
        self.cycle += 1
        self._sync_ns = now
        self._have = set()
        self.master.send(E.COB_SYNC)
        self.ati.poll()

    def _send_rpdo(self):
        self.master.send(E.COB_RPDO1 + self.cfg.axis.node_id, _RP1.pack(self.cw, int(self.target_qc), int(self.current_ma)))
        self._rpdo_sent = True

    def on_frame(self, msg):
        node = self.cfg.axis.node_id
        cob = msg.arbitration_id
        if cob == E.COB_TPDO1 + node and len(msg.data) == 8:
            self.statusword, self.position_qc, self.current_actual_ma = _TP1S.unpack(bytes(msg.data))
            self._have.add("tp1")
        elif cob == E.COB_TPDO2 + node and len(msg.data) == 5:
            self.velocity_rpm, self.mode_display = _TP2.unpack(bytes(msg.data))
            self._have.add("tp2")
        elif cob == E.COB_HEARTBEAT + node:
            self.last_heartbeat_ns = self.ctx.now_ns()
        elif cob == E.COB_EMCY + node and len(msg.data) == 8:
            code = msg.data[0] | msg.data[1] << 8
            name = E.EMCY.get(code, ("unknown",))[0]
            self.ctx.event(2, "emcy", f"EPOS2 node {node} EMCY 0x{code:04X} ({name}), error register 0x{msg.data[2]:02X}")
        else:
            gauges = self.ati.on_frame(msg)
            if gauges is not None:
                self._gauges = gauges
                self._have.add("sg")
                if self.state == "biasing":
                    self._bias_acc.append(gauges)
        if self._have == {"tp1", "tp2", "sg"}:
            self._have.add("done")
            self._publish_sensors()
        if not self._seq.done:
            self._seq.on_frame(msg)

    def _publish_sensors(self):
        a = self.cfg.axis
        if self.state not in ("ready", "running", "safe"):
            return
        flags = FLAG_SAFE_STATE if self.state == "safe" else 0
        js = msgs.JointState(stamp_ns=self._sync_ns, name=a.joint, position=self.position_qc / a.qc_per_rad,
                             velocity=self.velocity_rpm * 2 * math.pi / 60.0 / a.gear_ratio,
                             effort=self.current_actual_ma / 1000.0 * a.torque_per_amp,
                             current=self.current_actual_ma / 1000.0, statusword=self.statusword,
                             mode=self.mode_display, flags=flags)
        w = self.ati.wrench(self._gauges)
        wr = msgs.Wrench(stamp_ns=self._sync_ns, frame_id=self.cfg.sensor, force_x=w[0], force_y=w[1], force_z=w[2],
                         torque_x=w[3], torque_y=w[4], torque_z=w[5], status=self.ati.last_status, flags=flags)
        self.ctx.publish(self.k_state, js)
        self.ctx.publish(self.k_wrench, wr)
        self._published[self._sync_ns] = self.ctx.now_ns()
        if len(self._published) > 64:  # stamps arrive in order: drop the oldest (dicts keep insertion order)
            del self._published[next(iter(self._published))]

    # -- commands and limits -----------------------------------------------------------------------
    def _reject(self, counter: str, text: str):
        setattr(self, counter, getattr(self, counter) + 1)
        n = getattr(self, counter)
        if n <= 5 or n % 100 == 0:
            self.ctx.event(1, f"command_{counter}", f"{text} (total {n})")

    def on_command(self, key, cmd):
        a = self.cfg.axis
        now = self.ctx.now_ns()
        if self.state not in ("ready", "running"):
            self._reject("rejected", f"command ignored in driver state {self.state}")
            return
        want_mode = 1 if a.mode == "position" else 2
        if cmd.mode != want_mode:
            self._reject("rejected", f"command mode {cmd.mode} but the axis runs mode {want_mode}")
            return
        value = cmd.position if want_mode == 1 else cmd.effort
        if not math.isfinite(value):
            self._reject("rejected", f"non-finite command value {value!r}")
            return
        if now - cmd.source_stamp_ns > self.cfg.max_command_age_s * 1e9 or cmd.source_stamp_ns > now:
            self._reject("stale", f"stale command: answers state of {(now - cmd.source_stamp_ns) / 1e6:.1f} ms ago")
            return
        published = self._published.get(cmd.source_stamp_ns)
        if published is not None:
            self._latencies.append((now - published) / 1e3)
        if want_mode == 1:
            last = self.target_qc / a.qc_per_rad
            q = min(max(value, a.position_min), a.position_max)
            q = min(max(q, last - a.max_position_step), last + a.max_position_step)
            if q != value:
                self._reject("limited", f"position command {value:.4f} rad limited to {q:.4f} rad")
            self.target_qc = int(round(q * a.qc_per_rad))
        else:
            amps = value / a.torque_per_amp
            clamped = min(max(amps, -a.max_current), a.max_current)
            if clamped != amps:
                self._reject("limited", f"torque command {value:.3f} N m needs {amps:.2f} A, limited to {clamped:.2f} A")
            self.current_ma = int(round(clamped * 1000))
        self.armed = True
        self.state = "running"
        self.last_command_ns = now
        self._send_rpdo()

    # -- watchdogs and safe state ------------------------------------------------------------------
    def _watchdogs(self, now):
        c = self.cfg
        if self.state in ("ready", "running", "enabling", "biasing") and self.last_heartbeat_ns is not None:
            if now - self.last_heartbeat_ns > c.heartbeat_ms * c.heartbeat_timeout_factor * 1e6:
                self.ctx.event(2, "heartbeat_lost", f"no heartbeat from node {c.axis.node_id} for "
                                                    f"{(now - self.last_heartbeat_ns) / 1e6:.0f} ms")
                self._safe_state("heartbeat lost")
                return
        if self.state == "running" and now - self.last_command_ns > c.command_timeout_s * 1e9:
            self.ctx.event(2, "command_timeout", f"no valid command for {(now - self.last_command_ns) / 1e6:.0f} ms")
            self._safe_state("command timeout")
        elif self.state == "ready" and now - self.ready_ns > c.arming_timeout_s * 1e9:
            self.ctx.event(1, "arming_timeout", f"no command within {c.arming_timeout_s:.1f} s of enabling")
            self._safe_state("never armed")

    def _safe_state(self, reason: str):
        """Quick stop now, disable the power stage once the quick-stop ramp is done (or 0.2 s later)."""
        if self.state == "safe":
            return
        self.state = "safe"
        self.safe_reason = reason
        self.cw = E.CW_QUICK_STOP
        self.current_ma = 0
        self._send_rpdo()

        def disable():
            self.cw = E.CW_DISABLE_VOLTAGE
            self._send_rpdo()
        self.ctx.call_at(self.ctx.now_ns() + 200_000_000, disable)

    def _publish_status(self):
        lat = np.array(self._latencies) if self._latencies else np.zeros(1)
        per = np.array(self._periods) if self._periods else np.zeros(1)
        self.ctx.publish(self.k_status, msgs.DriverStatus(
            cycles=self.cycle, missed_cycles=self.missed_cycles, rejected_commands=self.rejected,
            limited_commands=self.limited, stale_commands=self.stale,
            latency_p50_us=float(np.percentile(lat, 50)), latency_p99_us=float(np.percentile(lat, 99)),
            period_p50_us=float(np.percentile(per, 50)), period_p99_us=float(np.percentile(per, 99)),
            latency_samples=len(self._latencies), state=self.state))
        if len(self._latencies) > 200_000:
            self._latencies = self._latencies[-100_000:]
        if len(self._periods) > 200_000:
            self._periods = self._periods[-100_000:]
