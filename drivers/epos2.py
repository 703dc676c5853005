"""One EPOS2 node as the driver sees it: its configuration, the boot sequence, the cyclic PDO set, unit conversion.

The boot sequence (`Axis.boot`) is a step-wise generator for `drivers.sequence.Sequence`: wait for the
boot-up frame, identify (0x1000, 0x1018), map the PDOs, write limits, regulator gains, heartbeat and the
mode of operation, optionally home. `Axis.enable_steps` is the CiA 402 path to Operation enabled with a fault
reset first when the drive is in Fault. Set-points travel in RxPDO1 (controlword + the mode's set-point
object; 0x20C1 records of the interpolated position mode in RxPDO2); TxPDO1 carries statusword, position
and current, TxPDO2 velocity and the mode display. All SYNC-synchronous (transmission type 1).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import can

from core.msgs import CommandMode
from drivers.canopen_master import CanopenMaster
from drivers.sequence import DeviceError, Timeout, Wait
from devices import epos2 as E
from canbus.bittiming import worst_case_bits


# driver mode -> (EPOS2 mode of operation, set-point object, its bits, the JointCommand mode it takes)
CYCLIC_MODES = {
    "position": (E.MODE_POSITION, 0x2062, 32, CommandMode.POSITION),
    "current": (E.MODE_CURRENT, 0x2030, 16, CommandMode.TORQUE),
    "velocity": (E.MODE_VELOCITY, 0x206B, 32, CommandMode.VELOCITY),
    "profile_position": (E.MODE_PROFILE_POSITION, 0x607A, 32, CommandMode.POSITION),
    "profile_velocity": (E.MODE_PROFILE_VELOCITY, 0x60FF, 32, CommandMode.VELOCITY),
    "interpolated_position": (E.MODE_INTERPOLATED, 0x20C1, 64, CommandMode.POSITION),
}
TPDO1 = [(0x6041, 0, 16), (0x6064, 0, 32), (0x6078, 0, 16)]
TPDO2 = [(0x606C, 0, 32), (0x6061, 0, 8)]
_TP1 = struct.Struct("<Hih")
_TP2 = struct.Struct("<ib")
_SETPOINT_FMT = {16: "<h", 32: "<i", 64: "<Q"}
CW_PPM = E.CW_ENABLE_OPERATION | 0x20  # enable operation + change set immediately
CW_NEW_SETPOINT = 0x10                # PPM new set-point / HMM start / IPM enable


def _whole(x: float, rounding=int):
    """An object's integer value from a float; one past a float's range (1e305 A in mA) stays as it is, for the check
    of the value against the object (drivers/canopen_master.py value_problem) to refuse."""
    return rounding(x) if math.isfinite(x) else x


@dataclass
class AxisConfig:
    """One EPOS2 axis: the device constants the driver needs to convert to SI, its limits and its tuning."""
    joint: str = "wrist"                 # joint name in the topics
    node_id: int = 1                     # CANopen node id 1..127
    mode: str = "position"            # a key of CYCLIC_MODES
    gear_ratio: float = 111.0            # motor turns per joint turn
    gear_efficiency: float = 0.75        # torque efficiency of the gear
    torque_constant: float = 0.0259   # N m/A
    counts_per_turn: int = 512        # encoder counts (x4 = quadcounts) per motor turn
    max_current: float = 5.0          # A: commands beyond are clamped (0x6410:2 is set to this too)
    continuous_current: float = 3.44  # A: 0x6410:1
    position_min: float = -1.6        # rad: commands are clamped to [position_min, position_max], and the drive's
    position_max: float = 1.6         # rad  software limits 0x607D sit limit_margin beyond them (it faults, EMCY 0xFF09)
    limit_margin: float = 0.1         # rad: room for the position loop's overshoot at a clamped command (5 rad/s into
                                      # the limit overshoots it by 0.05-0.1 rad with the tuned 8 Hz loop)
    max_position_step: float = 0.005  # rad per control period
    max_velocity: float = 2.0         # rad/s at the joint: velocity commands beyond are clamped
    max_following_error: int = 20000  # qc, 0x6065
    current_gains: tuple[int, int] | None = None          # 0x60F6:1-2 in firmware units (None: keep the drive's)
    velocity_gains: tuple[int, int] | None = None         # 0x60F9:1-2
    position_gains: tuple[int, ...] | None = None         # 0x60FB:1-3, and :4-5 (velocity, acceleration feed-forward)
    profile_velocity: int = 5000      # rpm, 0x6081 (profile position mode)
    profile_acceleration: int = 50000  # rpm/s, 0x6083/0x6084 (profile modes)
    homing_method: int | None = None  # 0x6098: home at boot with this method (None: no homing)
    homing_current_ma: int = 1500     # 0x2080
    homing_speeds: tuple[int, int] = (1000, 300)  # rpm, 0x6099:1 switch search (0.94 rad/s at the wrist), :2 zero search
    homing_acceleration: int = 20000  # rpm/s, 0x609A
    home_offset_qc: int = 0           # 0x607C: signed move from the reference found (stop, index) to home
    homing_window: tuple[int, int] = (50, 20)  # 0x6067 qc, 0x6068 ms: homing is attained once settled at home
    expected_vendor: int = E.VENDOR_ID   # 0x1018:1 the node must report
    expected_product: int = E.PRODUCT_CODE  # 0x1018:2 the node must report
    eds: str | None = None            # this node's EDS/DCF (None: DriverConfig.eds, else the project's 70/10 EDS)

    def __post_init__(self):
        if self.mode not in CYCLIC_MODES:
            raise ValueError(f"axis {self.joint!r}: mode {self.mode!r} is not one of {', '.join(CYCLIC_MODES)}")
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"axis {self.joint!r}: CANopen node id {self.node_id} is outside 1..127")

    @property
    def qc_per_rad(self) -> float:
        return 4 * self.counts_per_turn * self.gear_ratio / (2 * math.pi)

    def settings(self) -> list[tuple[int, int, int, str]]:
        """The drive objects the driver writes from this configuration at boot, in the order it writes them:
        (index, sub, value, the fields it comes from)."""
        qc = self.qc_per_rad
        out = [(0x6410, 1, _whole(self.continuous_current * 1000), "continuous_current"),
               (0x6410, 2, _whole(self.max_current * 1000), "max_current"),
               (0x6065, 0, self.max_following_error, "max_following_error"),
               # the drive's own software position limits: it faults (EMCY 0xFF09) past them whatever the master does
               (0x607D, 1, _whole((self.position_min - self.limit_margin) * qc, math.floor),
                "position_min, limit_margin, gear_ratio, counts_per_turn"),
               (0x607D, 2, _whole((self.position_max + self.limit_margin) * qc, math.ceil),
                "position_max, limit_margin, gear_ratio, counts_per_turn")]
        for index, key in ((0x60F6, "current_gains"), (0x60F9, "velocity_gains"), (0x60FB, "position_gains")):
            out += [(index, sub, int(value), key) for sub, value in enumerate(getattr(self, key) or (), start=1)]
        if self.mode in ("profile_position", "profile_velocity"):
            out += [(0x6081, 0, self.profile_velocity, "profile_velocity"),
                    (0x6083, 0, self.profile_acceleration, "profile_acceleration"),
                    (0x6084, 0, self.profile_acceleration, "profile_acceleration")]
        if self.mode == "interpolated_position":
            out += [(0x60C4, 6, 0, "mode"), (0x60C4, 6, 1, "mode")]
        out.append((0x6060, 0, E.MODE_HOMING if self.homing_method is not None else CYCLIC_MODES[self.mode][0], "mode"))
        if self.homing_method is not None:
            out += [(0x6098, 0, self.homing_method, "homing_method"),
                    (0x2080, 0, self.homing_current_ma, "homing_current_ma"),
                    (0x607C, 0, self.home_offset_qc, "home_offset_qc"),
                    (0x6099, 1, self.homing_speeds[0], "homing_speeds"),
                    (0x6099, 2, self.homing_speeds[1], "homing_speeds"),
                    (0x609A, 0, self.homing_acceleration, "homing_acceleration"),
                    (0x6067, 0, self.homing_window[0], "homing_window"),
                    (0x6068, 0, self.homing_window[1], "homing_window")]
        return out

    @property
    def torque_per_amp(self) -> float:
        return self.torque_constant * self.gear_ratio * self.gear_efficiency

    @property
    def rpm_per_rad_s(self) -> float:
        return self.gear_ratio * 60.0 / (2 * math.pi)

    @property
    def rpdo_maps(self) -> list[list[tuple[int, int, int]]]:
        """RxPDO1 (and RxPDO2 when the set-point does not fit beside the controlword)."""
        _, obj, bits, _ = CYCLIC_MODES[self.mode]
        if bits <= 48:
            return [[(0x6040, 0, 16), (obj, 0, bits)]]
        return [[(0x6040, 0, 16)], [(obj, 0, bits)]]


def cycle_frames(axes: list[AxisConfig], ft_exchange: tuple[int, ...] = ()) -> list[int]:
    """Payload lengths of the frames of one control cycle: SYNC, per axis RxPDOs and TxPDO1/2, the F/T poll."""
    frames = [0]
    for a in axes:
        frames += [sum(b for _, _, b in m) // 8 for m in a.rpdo_maps]
        frames += [sum(b for _, _, b in TPDO1) // 8, sum(b for _, _, b in TPDO2) // 8]
    return frames + list(ft_exchange)


def cycle_bus_time(axes: list[AxisConfig], ft_exchange: tuple[int, ...], bitrate: int, heartbeat_ms: int,
                   period_s: float) -> float:
    """Worst-case (full bit stuffing) bus time of one cycle in s, heartbeats (every node's and the driver's own)
    amortised over the cycle."""
    bits = sum(worst_case_bits(n) for n in cycle_frames(axes, ft_exchange))
    if heartbeat_ms:
        bits += (len(axes) + 1) * worst_case_bits(1) * period_s / (heartbeat_ms / 1e3)
    return bits / bitrate


@dataclass
class CycleInputs:
    """One control cycle's progress on one axis: its TxPDOs arrived, its RxPDOs went out (how many), and whether a
    command came after the last one it may send in a cycle (its set-point then goes out before the next SYNC)."""
    tpdo1: bool = False
    tpdo2: bool = False
    rpdo_sent: bool = False
    rpdos: int = 0
    pending: bool = False
    answered: bool = False   # a valid command answered this cycle's state

    @property
    def complete(self) -> bool:
        return self.tpdo1 and self.tpdo2


class Axis:
    """The driver's view of one node: last TxPDO values, the set-point it sends, its boot and enable sequences."""

    def __init__(self, cfg: AxisConfig, port, od, now_ns, sdo_timeout_s: float = 0.1):
        self.cfg = cfg
        self.port = port
        self.now_ns = now_ns
        self.master = CanopenMaster(port, cfg.node_id, od, sdo_timeout_s=sdo_timeout_s, now_ns=now_ns)
        self.epos_mode, self.setpoint_obj, self.setpoint_bits, self.command_mode = CYCLIC_MODES[cfg.mode]
        self.cw = E.CW_DISABLE_VOLTAGE
        self.setpoint = 0             # raw, in the set-point object's unit
        self.target_qc = 0            # last position target (position modes)
        self.cycle_start_qc = 0       # the target when this control period began: the step limit counts from it
        self.statusword = 0
        self.position_qc = None
        self.velocity_rpm = 0
        self.current_ma = 0
        self.mode_display = 0
        self.booted = False           # a boot-up frame was seen since the last reset
        self.lost = False             # silent: no heartbeat / TxPDO
        self.rebooted = False         # sent a boot-up frame: needs its configuration again
        self.last_heartbeat_ns = None
        self.last_tpdo_ns = None
        self.last_emcy = None         # (code, name)
        self.silent_cycles = 0
        self._ppm_edge = False
        self._ppm_bit = False
        self.got = CycleInputs()      # what this cycle brought from and sent to the node
        self.tpdo_credit: list[int] | None = None   # SYNCs not yet answered by TxPDO1 / TxPDO2 since NMT start
        self.nmt_state: int | None = None           # the NMT state its last heartbeat gave
        self.tampered = False                       # another SDO client spoke to it: configured afresh on recovery
        self.expect_bootup = False                  # the driver reset it itself: its boot-up is no news
        self.cob_tp1 = E.COB_TPDO1 + cfg.node_id
        self.cob_tp2 = E.COB_TPDO2 + cfg.node_id

    @property
    def angle(self) -> float:
        """Joint angle of the last TxPDO1, rad."""
        return self.position_qc / self.cfg.qc_per_rad

    @property
    def state(self) -> int:
        return E.sw_state(self.statusword)

    @property
    def in_fault(self) -> bool:
        return self.state in (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED)

    # -- boot -------------------------------------------------------------------------------------
    def boot(self, heartbeat_ms: int, boot_timeout_s: float, master_id: int = 0, master_timeout_ms: int = 0):
        """Identify and configure the node (pre-operational); raises DeviceError on a mismatch or silence. With a
        master id, the node's heartbeat consumer 1 (0x1016:1) watches the master's heartbeat."""
        a, m = self.cfg, self.master
        if not self.booted:
            yield from m.wait_bootup(boot_timeout_s)
            self.booted = True
        try:
            device_type = yield from m.upload(0x1000)
        except Timeout:
            # The node's power-on boot-up crossed our NMT reset on the bus: it took the reset after we heard
            # it boot, so our request reached it while it was booting again. Reset it once more, wait, ask.
            m.nmt(E.NMT_RESET_NODE)
            yield from m.wait_bootup(boot_timeout_s)
            device_type = yield from m.upload(0x1000)
        vendor = yield from m.upload(0x1018, 1)
        product = yield from m.upload(0x1018, 2)
        revision = yield from m.upload(0x1018, 3)
        if vendor != a.expected_vendor or product != a.expected_product:
            raise DeviceError(f"node {a.node_id} is vendor 0x{vendor:08X} product 0x{product:08X}, "
                              f"configured for vendor 0x{a.expected_vendor:08X} product 0x{a.expected_product:08X}")
        if device_type & 0xFFFF != 0x0192:
            raise DeviceError(f"node {a.node_id}: device type 0x{device_type:08X} is not a CiA 402 drive")
        cobs = (0x200, 0x300)
        maps = a.rpdo_maps
        for n in range(4):
            if n < len(maps):
                yield from self._map_pdo(0x1400 + n, 0x1600 + n, cobs[n] + a.node_id, maps[n])
            else:
                yield from m.download(0x1400 + n, 1, 0x80000000 | (0x200 + 0x100 * n + a.node_id))
        yield from self._map_pdo(0x1800, 0x1A00, self.cob_tp1, TPDO1)
        yield from self._map_pdo(0x1801, 0x1A01, self.cob_tp2, TPDO2)
        for idx in (0x1802, 0x1803):  # other TxPDOs off
            yield from m.download(idx, 1, 0xC0000000 | (0x180 + 0x100 * (idx - 0x1800) + a.node_id))
        for index, sub, value, _ in a.settings():
            yield from m.download(index, sub, value)
        yield from m.download(0x1017, 0, heartbeat_ms)
        if master_id:
            yield from m.download(0x1016, 1, (master_id & 0x7F) << 16 | (master_timeout_ms & 0xFFFF))
        return device_type, product, revision

    def _map_pdo(self, comm, mapping, cob, entries):
        m = self.master
        yield from m.download(comm, 1, 0x80000000 | cob)
        yield from m.download(mapping, 0, 0)
        for i, (idx, sub, bits) in enumerate(entries, start=1):
            yield from m.download(mapping, i, E.pdo_entry(idx, sub, bits))
        yield from m.download(mapping, 0, len(entries))
        yield from m.download(comm, 2, 1)
        yield from m.download(comm, 1, cob | (0x40000000 if comm >= 0x1800 else 0))

    # -- cyclic -----------------------------------------------------------------------------------
    def on_tpdo(self, msg) -> bool:
        """Take TxPDO1/2 of this node; True when the frame was one of them."""
        cob = msg.arbitration_id
        if cob == self.cob_tp1 and len(msg.data) == _TP1.size:
            self.statusword, self.position_qc, self.current_ma = _TP1.unpack(bytes(msg.data))
            self.got.tpdo1 = True
            return True
        if cob == self.cob_tp2 and len(msg.data) == _TP2.size:
            self.velocity_rpm, self.mode_display = _TP2.unpack(bytes(msg.data))
            self.got.tpdo2 = True
            return True
        return False

    def hold(self) -> None:
        """Set-point = where the axis is, at rest (on enabling and in the safe state)."""
        self.target_qc = self.cycle_start_qc = self.position_qc or 0
        if self.command_mode == CommandMode.POSITION:
            self.setpoint = self.target_qc if self.setpoint_bits != 64 else self._pvt(self.target_qc, 0, 0)
        else:
            self.setpoint = 0

    def _pvt(self, qc: int, rpm: int, ms: int) -> int:
        """An interpolated position record 0x20C1: position I32, velocity I24 (rpm), time U8 (ms)."""
        return (qc & 0xFFFFFFFF) | ((rpm & 0xFFFFFF) << 32) | ((ms & 0xFF) << 56)

    def rpdo_frames(self) -> list[can.Message]:
        cw = self.cw
        if self.cfg.mode == "profile_position" and cw == E.CW_ENABLE_OPERATION:
            # a new set-point is a rising edge of bit 4: at most every second cycle, a pending one waits
            edge = self._ppm_edge and not self._ppm_bit
            cw = CW_PPM | (CW_NEW_SETPOINT if edge else 0)
            self._ppm_bit = edge
            self._ppm_edge = self._ppm_edge and not edge
        elif self.cfg.mode == "interpolated_position" and cw == E.CW_ENABLE_OPERATION:
            cw |= CW_NEW_SETPOINT
        sp = struct.pack(_SETPOINT_FMT[self.setpoint_bits], self.setpoint & (2 ** 64 - 1) if self.setpoint_bits == 64
                         else self.setpoint)
        node = self.cfg.node_id
        if self.setpoint_bits <= 48:
            return [can.Message(arbitration_id=E.COB_RPDO1 + node, data=struct.pack("<H", cw) + sp, is_extended_id=False)]
        frames = [can.Message(arbitration_id=E.COB_RPDO1 + node, data=struct.pack("<H", cw), is_extended_id=False)]
        if self.cw == E.CW_ENABLE_OPERATION and self._ipm_new:
            frames.append(can.Message(arbitration_id=E.COB_RPDO2 + node, data=sp, is_extended_id=False))
            self._ipm_new = False
        return frames

    _ipm_new = False

    def apply_command(self, value: float, period_s: float) -> str | None:
        """Convert an SI command to the set-point, within the axis limits; returns a note when it was limited."""
        a = self.cfg
        note = None
        if self.command_mode == CommandMode.POSITION:
            start = self.cycle_start_qc / a.qc_per_rad   # per period: several commands in one cycle do not add up
            q = min(max(value, a.position_min), a.position_max)
            q = min(max(q, start - a.max_position_step), start + a.max_position_step)
            if q != value:
                note = f"position command {value:.4f} rad limited to {q:.4f} rad"
            qc = int(round(q * a.qc_per_rad))
            if self.setpoint_bits == 64:
                rpm = int(round((qc - self.target_qc) / period_s * 60.0 / (4 * a.counts_per_turn)))
                self.setpoint = self._pvt(qc, rpm, int(round(period_s * 1e3)))
                self._ipm_new = True
            else:
                self.setpoint = qc
                self._ppm_edge = self._ppm_edge or qc != self.target_qc
            self.target_qc = qc
        elif self.command_mode == CommandMode.TORQUE:
            amps = value / a.torque_per_amp
            clamped = min(max(amps, -a.max_current), a.max_current)
            if clamped != amps:
                note = f"torque command {value:.3f} N m needs {amps:.2f} A, limited to {clamped:.2f} A"
            self.setpoint = int(round(clamped * 1000))
        else:
            v = min(max(value, -a.max_velocity), a.max_velocity)
            if v != value:
                note = f"velocity command {value:.3f} rad/s limited to {v:.3f} rad/s"
            self.setpoint = int(round(v * a.rpm_per_rad_s))
        return note

    def enable_steps(self, timeout_s: float = 0.5):
        """Fault reset if needed, then Shutdown -> Switch on -> Enable operation, waiting for each statusword."""
        node = self.cfg.node_id
        if self.in_fault:
            self.cw = E.CW_DISABLE_VOLTAGE
            yield Wait(lambda msg: msg.arbitration_id == self.cob_tp1, timeout_s, f"node {node}: no TxPDO")
            self.cw = E.CW_FAULT_RESET
            yield Wait(lambda msg: not self.in_fault, timeout_s,
                       f"node {node}: fault reset did not clear the fault (statusword 0x{self.statusword:04X}, "
                       f"last EMCY {self.last_emcy})")
        for cw, want in ((E.CW_SHUTDOWN, E.SW_READY_TO_SWITCH_ON), (E.CW_SWITCH_ON, E.SW_SWITCHED_ON),
                         (E.CW_ENABLE_OPERATION, E.SW_OPERATION_ENABLED)):
            self.hold()
            self.cw = cw
            yield Wait(lambda msg, w=want: self.state == w, timeout_s,
                       f"node {node}: statusword 0x{self.statusword:04X} did not reach 0x{want:04X} after controlword 0x{cw:04X}")

    def home(self, timeout_s: float = 30.0):
        """Run the configured homing method (mode 6, controlword bit 4), then switch to the cyclic mode."""
        node = self.cfg.node_id
        self.cw = E.CW_ENABLE_OPERATION | CW_NEW_SETPOINT
        yield Wait(lambda msg: self.statusword & E.SW_SETPOINT_ACK and self.statusword & E.SW_HOMED
                   or self.statusword & E.SW_FOLLOWING_ERROR or self.in_fault, timeout_s,
                   f"node {node}: homing method {self.cfg.homing_method} did not finish within {timeout_s:.0f} s")
        if not self.statusword & E.SW_HOMED:
            raise DeviceError(f"node {node}: homing failed (statusword 0x{self.statusword:04X}, last EMCY {self.last_emcy})")
        self.cw = E.CW_ENABLE_OPERATION
        yield from self.master.download(0x6060, 0, self.epos_mode)
        self.hold()
