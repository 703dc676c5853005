"""maxon EPOS2 70/10 on CANopen: protocol constants and the object dictionary, defined once.

Sources: docs/reference/epos2.md (§1.1-1.9: objects, units, CiA 402 patterns, EMCY codes),
cross-checked against the maxon EPOS2 50/5 EDS beside it (index, type, access, default).
The emulator (sim/epos2.py) and the driver (drivers/epos2.py) both use this module; the shipped EDS
(`write_eds`) is generated from `OBJECTS`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

VENDOR_ID = 0x000000FB  # maxon motor ag (EDS DeviceInfo)
# Product/revision of the 70/10 are not public (epos2.md "Not confirmed"); assumed: the 50/5 scheme with
# hardware version 0x6320 and the same firmware 0x2126. The driver checks these; configure them for a real unit.
PRODUCT_CODE = 0x63200000
REVISION = 0x21260000
DEVICE_TYPE = 0x00020192  # CiA 402 servo drive (0x0192) [assumed; the EDS gives no default]
DEVICE_NAME = "EPOS2 70/10"
# CiA 402 bits pp 0, pv 2, hm 5, ip 6, plus maxon's position/velocity/current modes in bits 16-18 [assumed layout]
SUPPORTED_DRIVE_MODES = 0x00070065

# Regulator gains 0x60F6/0x60F9/0x60FB are integers in firmware units. maxon's EPOS2 Application Notes Collection
# (rel3956, April 2013, §9.3 "Controller Architecture"; docs/reference/epos2.md §1.6) give the velocity and position
# regulators' sampling period (1 ms) and the conversion of their gains to SI at the motor shaft; the current
# regulator's conversion (§9.3.1) was not available and stays assumed. One place, used by the emulator and by the
# tuning: the SI value of one unit of each gain.
GAIN_UNITS = {
    "current_p": 1e-3,        # V/A per unit             (0x60F6:1) [assumed]
    "current_i": 10.0,        # V/(A s) per unit         (0x60F6:2) [assumed]
    "velocity_p": 20e-6,      # A/(rad/s) per unit       (0x60F9:1) maxon: K_P,SI = 20 uA/(rad/s) x K_P,EPOS2
    "velocity_i": 5e-3,       # A/rad per unit           (0x60F9:2) maxon: K_I,SI = 5 (mA/s)/(rad/s) x K_I,EPOS2
    "velocity_ff": 1e-6,      # A/(rad/s) per unit       (0x60F9:4, 0x60FB:4) maxon: K_w,SI = 1 uA/(rad/s) x K_w
    "acceleration_ff": 1e-6,  # A/(rad/s^2) per unit     (0x60F9:5, 0x60FB:5) [assumed, by analogy with K_w]
    "position_p": 10e-3,      # A/rad per unit           (0x60FB:1) maxon: K_P,SI = 10 mA/rad x K_P,EPOS2
    "position_i": 78e-3,      # A/(rad s) per unit       (0x60FB:2) maxon: K_I,SI = 78 (mA/s)/rad x K_I,EPOS2
    "position_d": 80e-6,      # A s/rad per unit         (0x60FB:3) maxon: K_D,SI = 80 uA s/rad x K_D,EPOS2
}
REGULATOR_PERIOD_S = {"current": 1e-4, "velocity": 1e-3, "position": 1e-3}  # maxon §9.3; gen-1 data sheet (§1.11)
GAIN_MAX = 32767  # the gains are INTEGER16 (0x60F6, 0x60F9:1-2, 0x60FB:1-3); the feed-forward factors UNSIGNED16, kept below it too


def _units(values, names) -> tuple[int, ...]:
    out = tuple(int(round(v / GAIN_UNITS[n])) for v, n in zip(values, names))
    for v, n in zip(out, names):
        if not 0 <= v <= GAIN_MAX:
            raise ValueError(f"{n} gain {v} is outside the EPOS2's 0..{GAIN_MAX}")
    return out


def current_gains(inductance: float, resistance: float, bandwidth_hz: float) -> tuple[int, int]:
    """0x60F6:1..2 for a PI current loop of the given bandwidth on the winding's R-L (pole cancellation:
    K_P = L w_c, K_I = R w_c, so the closed loop is w_c / (s + w_c))."""
    wc = 2 * math.pi * bandwidth_hz
    return _units((inductance * wc, resistance * wc), ("current_p", "current_i"))


def to_motor(gear_ratio: float, torque_per_amp: float) -> float:
    """Joint-side gain (N m per rad of the joint, or its rate) per motor-side gain (A per rad of the motor shaft):
    tau = torque_per_amp i and phi_motor = G theta_joint, so K_joint = G torque_per_amp K_motor."""
    return gear_ratio * torque_per_amp


def position_gains(kp: float, ki: float, kd: float, gear_ratio: float, torque_per_amp: float,
                   velocity_ff: float = 0.0, acceleration_ff: float = 0.0) -> tuple[int, ...]:
    """0x60FB:1..3 for a joint-side PID in SI (N m/rad, N m/(rad s), N m s/rad), and :4..5 when feed-forward is given:
    velocity_ff in N m s/rad (the viscous friction it compensates), acceleration_ff in kg m^2 (the inertia)."""
    k = to_motor(gear_ratio, torque_per_amp)
    pid = _units((kp / k, ki / k, kd / k), ("position_p", "position_i", "position_d"))
    if not (velocity_ff or acceleration_ff):
        return pid
    return pid + _units((velocity_ff / k, acceleration_ff / k), ("velocity_ff", "acceleration_ff"))


def velocity_gains(kp: float, ki: float, gear_ratio: float, torque_per_amp: float) -> tuple[int, int]:
    """0x60F9:1..2 for a joint-side PI velocity loop in SI (N m s/rad, N m/rad)."""
    k = to_motor(gear_ratio, torque_per_amp)
    return _units((kp / k, ki / k), ("velocity_p", "velocity_i"))


def gains_si(index: int, values, gear_ratio: float, torque_per_amp: float) -> tuple[float, ...]:
    """Firmware gains of 0x60FB (P, I, D) or 0x60F9 (P, I) back in joint-side SI; 0x60F6 (P, I) in V/A, V/(A s)."""
    names = {0x60FB: ("position_p", "position_i", "position_d", "velocity_ff", "acceleration_ff"),
             0x60F9: ("velocity_p", "velocity_i"),
             0x60F6: ("current_p", "current_i")}[index]
    k = 1.0 if index == 0x60F6 else to_motor(gear_ratio, torque_per_amp)
    return tuple(v * GAIN_UNITS[n] * k for v, n in zip(values, names))

# NMT (CiA 301)
NMT_START, NMT_STOP, NMT_PREOP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_STATE_BOOTUP, NMT_STATE_STOPPED, NMT_STATE_OPERATIONAL, NMT_STATE_PREOP = 0x00, 0x04, 0x05, 0x7F
COB_NMT, COB_SYNC = 0x000, 0x080
COB_EMCY, COB_TPDO1, COB_RPDO1, COB_TPDO2, COB_RPDO2 = 0x080, 0x180, 0x200, 0x280, 0x300
COB_SDO_TX, COB_SDO_RX, COB_HEARTBEAT = 0x580, 0x600, 0x700
SUPPLY_RANGE_V = (11.0, 70.0)   # V, the power stage's supply (EPOS 70/10 data sheet, docs/reference/epos2.md §1.11)
BOOT_TIME_S = 0.262  # boot-up frame after power-on / reset node (issue 4, measured figure)

# CiA 402 as the EPOS implements it (docs/reference/epos2.md §1.8): statusword values with bit 8 (offset current measured)
SW_NOT_READY = 0x0100
SW_SWITCH_ON_DISABLED = 0x0140
SW_READY_TO_SWITCH_ON = 0x0121
SW_SWITCHED_ON = 0x0123
SW_REFRESH = 0x4123
SW_MEASURE_INIT = 0x4133
SW_OPERATION_ENABLED = 0x0137
SW_QUICK_STOP_ACTIVE = 0x0117
SW_FAULT_REACTION_DISABLED = 0x010F
SW_FAULT_REACTION_ENABLED = 0x011F
SW_FAULT = 0x0108
SW_NAMES = {SW_NOT_READY: "not ready to switch on", SW_SWITCH_ON_DISABLED: "switch on disabled",
            SW_READY_TO_SWITCH_ON: "ready to switch on", SW_SWITCHED_ON: "switched on", SW_REFRESH: "refresh",
            SW_MEASURE_INIT: "measure init", SW_OPERATION_ENABLED: "operation enabled",
            SW_QUICK_STOP_ACTIVE: "quick stop active", SW_FAULT_REACTION_DISABLED: "fault reaction active",
            SW_FAULT_REACTION_ENABLED: "fault reaction active", SW_FAULT: "fault"}
SW_STATE_MASK = 0x417F  # bits that identify the state (EPOS keeps bit 8 and bit 14 meaningful)
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_SETPOINT_ACK = 1 << 12    # PPM set-point acknowledge; PVM speed = 0; HMM homing attained; IPM active
SW_FOLLOWING_ERROR = 1 << 13  # also HMM homing error
SW_HOMED = 1 << 15            # position referenced to home

CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

MODE_CURRENT, MODE_VELOCITY, MODE_POSITION = -3, -2, -1
MODE_PROFILE_POSITION, MODE_PROFILE_VELOCITY, MODE_HOMING, MODE_INTERPOLATED = 1, 3, 6, 7
MODES = {"current": MODE_CURRENT, "velocity": MODE_VELOCITY, "position": MODE_POSITION,
         "profile_position": MODE_PROFILE_POSITION, "profile_velocity": MODE_PROFILE_VELOCITY,
         "homing": MODE_HOMING, "interpolated_position": MODE_INTERPOLATED}
# Homing methods (0x6098) the emulator implements (CiA 402 numbering as the EPOS2 uses it)
HOMING_CURRENT_POS_INDEX, HOMING_CURRENT_NEG_INDEX, HOMING_CURRENT_POS, HOMING_CURRENT_NEG = -1, -2, -3, -4
HOMING_INDEX_NEG, HOMING_INDEX_POS, HOMING_ACTUAL_POSITION = 33, 34, 35

EMCY = {  # error code -> (name, error register bit mask) (docs/reference/epos2.md §1.9)
    0x0000: ("no error", 0x00), 0x1000: ("generic error", 0x01), 0x2310: ("over current", 0x02),
    0x3210: ("over voltage", 0x04), 0x3220: ("under voltage", 0x04), 0x4210: ("over temperature", 0x08),
    0x7320: ("position sensor", 0x20), 0x8110: ("CAN overrun (objects lost)", 0x10),
    0x8120: ("CAN passive mode", 0x10), 0x8130: ("CAN life guard / heartbeat", 0x10),
    0x81FD: ("CAN bus off", 0x10), 0x8210: ("CAN PDO length", 0x10), 0x8611: ("following error", 0x20),
    0xFF09: ("software position limit", 0x80), 0xFF0B: ("system overloaded", 0x20),
    0x5113: ("+5 V supply too low", 0x04), 0x6100: ("internal software", 0x20),
    0x6320: ("software parameter", 0x20), 0x8111: ("CAN overrun", 0x10),
    0x8150: ("CAN transmit COB-ID collision", 0x10), 0x81FE: ("CAN Rx queue overrun", 0x10),
    0x81FF: ("CAN Tx queue overrun", 0x10), 0xFF01: ("hall sensor", 0x80), 0xFF02: ("index processing", 0x80),
    0xFF03: ("encoder resolution", 0x80), 0xFF04: ("hall sensor not found", 0x80),
    0xFF06: ("negative limit switch", 0x80), 0xFF07: ("positive limit switch", 0x80),
    0xFF08: ("hall angle detection", 0x80), 0xFF0A: ("position sensor breach", 0x80),
    0xFF0C: ("interpolated position mode", 0x80),
}


def emcy_name(code: int) -> str:
    return EMCY.get(code, (f"unknown error 0x{code:04X}",))[0]

SDO_ABORT = {
    0x05030000: "toggle bit not alternated", 0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid", 0x06010000: "unsupported access to an object",
    0x06040042: "PDO length exceeded", 0x06090031: "value too high", 0x06090032: "value too low",
    0x060A0023: "resource not available", 0x08000000: "general error",
    0x0F00FFBF: "illegal command (maxon)", 0x0F00FFBE: "password incorrect (maxon)",
    0x0F00FFBC: "not in service mode (maxon)", 0x06010001: "read of a write-only object",
    0x06010002: "write to a read-only object", 0x06020000: "object does not exist",
    0x06040041: "object cannot be mapped to a PDO", 0x06070010: "data type / length mismatch",
    0x06090011: "sub-index does not exist", 0x06090030: "value range exceeded",
    0x08000020: "data cannot be stored (local control)", 0x08000022: "data cannot be stored (device state)",
    0x0F00FFC0: "wrong NMT state (maxon)",
}

# EDS data types
INT8, INT16, INT32, UINT8, UINT16, UINT32, VSTRING, DOMAIN, UINT64 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x9, 0xF, 0x1B
_SIZE = {INT8: 8, INT16: 16, INT32: 32, UINT8: 8, UINT16: 16, UINT32: 32, UINT64: 64}


@dataclass(frozen=True)
class Obj:
    index: int
    sub: int | None  # None: a plain variable (ObjectType 0x7 at sub-index 0)
    name: str
    dtype: int
    access: str  # ro, rw, rww, wo, const
    default: int | str | None = None
    low: int | None = None
    high: int | None = None
    pdo: bool = False
    unit: str = ""


def _pdo_comm(index, kind, n, cob_default):
    subs = [Obj(index, 0, "Highest sub-index supported", UINT8, "ro", 2 if kind == "Rx" else 3),
            Obj(index, 1, f"COB-ID used by {kind}PDO {n}", UINT32, "rw", cob_default),
            Obj(index, 2, "Transmission Type", UINT8, "rw", 0xFF)]
    if kind == "Tx":
        subs.append(Obj(index, 3, "Inhibit Time", UINT16, "rw", 10, unit="100 us"))
    return (index, f"{'Receive' if kind == 'Rx' else 'Transmit'} PDO {n} Parameter", subs)


def _pdo_map(index, kind, n, mapped):
    subs = [Obj(index, 0, f"Number of Mapped Application Objects in {kind}PDO {n}", UINT8, "rw", len(mapped), 0, 8)]
    for i in range(8):
        subs.append(Obj(index, i + 1, f"Mapped Object {i + 1} in {kind}PDO {n}", UINT32, "rw",
                        mapped[i] if i < len(mapped) else 0))
    return (index, f"{'Receive' if kind == 'Rx' else 'Transmit'} PDO {n} Mapping", subs)


def _subs(index, entries, count_access="ro"):
    """A record: sub 0 holds the highest sub-index; `entries` are (sub, name, type, access, default, low, high, pdo, unit)."""
    out = [Obj(index, 0, "Number of Entries", UINT8, count_access, max(e[0] for e in entries))]
    for sub, name, dtype, access, *rest in entries:
        default, low, high, pdo, unit = (rest + [None, None, None, False, ""])[:5]
        out.append(Obj(index, sub, name, dtype, access, default, low, high, bool(pdo), unit or ""))
    return out


def _v(index, name, dtype, access, default=None, low=None, high=None, pdo=False, unit=""):
    return Obj(index, None, name, dtype, access, default, low, high, pdo, unit)


# Objects with no default in the maxon EDS have none here either; the emulator serves them live.
# RATING_70_10 marks the values that differ from the 50/5 EDS because the drive is a 70/10 (docs/reference/epos2.md §1.11).
VARIABLES = [
    _v(0x1000, "Device Type", UINT32, "ro"),
    _v(0x1001, "Error Register", UINT8, "ro"),
    _v(0x1005, "COB-ID SYNC", UINT32, "rw", 0x80, 0x80, 0x80),
    _v(0x1008, "Manufacturer Device Name", VSTRING, "const"),
    _v(0x100C, "Guard Time", UINT16, "rw", 0, unit="ms"),
    _v(0x100D, "Life Time Factor", UINT8, "rw", 0),
    _v(0x1014, "COB-ID EMCY", UINT32, "rw", "$NODEID+0x80"),
    _v(0x1017, "Producer Heartbeat Time", UINT16, "rw", 0, unit="ms"),
    _v(0x2000, "Node ID", UINT8, "rw", "$NODEID+0x00"),
    _v(0x2001, "CAN Bitrate", UINT16, "rw", None, 0, 7),
    _v(0x2008, "Miscellaneous Configuration", UINT16, "rw"),
    # the data recorder EPOS Studio draws its step responses from (docs/reference/epos2.md §1.6a; sim/epos2/recorder.py)
    _v(0x2010, "Internal DataRecorder Control", UINT16, "rw"),
    _v(0x2011, "Internal DataRecorder Configuration", UINT16, "rw"),
    _v(0x2012, "Internal DataRecorder Sampling Period", UINT16, "rw", unit="100 us"),
    _v(0x2013, "Internal DataRecorder Number of Preceding Samples", UINT16, "rw"),
    _v(0x2014, "Internal DataRecorder Number of Sampling Variables", UINT16, "rw"),
    _v(0x2017, "Internal DataRecorder Status", UINT16, "ro"),
    _v(0x2018, "Internal DataRecorder Max Number of Samples", UINT16, "ro"),
    _v(0x2019, "Internal DataRecorder Number of Recorded Samples", UINT16, "ro"),
    _v(0x201A, "Internal DataRecorder Vector Start Offset", UINT16, "ro"),
    _v(0x201B, "Internal DataRecorder Data Buffer", DOMAIN, "rw"),
    _v(0x2020, "Incremental Encoder 1 Counter", UINT32, "ro", pdo=True, unit="qc"),
    _v(0x2021, "Incremental Encoder 1 Counter at Index Pulse", UINT32, "ro", pdo=True, unit="qc"),
    _v(0x2027, "Current Actual Value Averaged", INT16, "ro", pdo=True, unit="mA"),
    _v(0x2028, "Velocity Actual Value Averaged", INT32, "ro", pdo=True, unit="rpm"),
    _v(0x2030, "Current Mode Setting Value", INT16, "rww", pdo=True, unit="mA"),
    _v(0x2031, "Current Demand Value", INT16, "ro", pdo=True, unit="mA"),
    _v(0x2062, "Position Mode Setting Value", INT32, "rww", pdo=True, unit="qc"),
    _v(0x206B, "Velocity Mode Setting Value", INT32, "rww", pdo=True, unit="rpm"),
    _v(0x2080, "Current Threshold for Homing Mode", UINT16, "rww", 500, pdo=True, unit="mA"),
    _v(0x2081, "Home Position", INT32, "rww", 0, pdo=True, unit="qc"),
    _v(0x20C1, "Interpolation Data Record", UINT64, "wo", 0, pdo=True),
    _v(0x20F4, "Following Error Actual Value", INT16, "ro", pdo=True, unit="qc"),
    _v(0x6040, "Controlword", UINT16, "rww", pdo=True),
    _v(0x6041, "Statusword", UINT16, "ro", pdo=True),
    _v(0x605B, "Shutdown Option Code", INT16, "rw", 0),
    _v(0x605C, "Disable Operation Option Code", INT16, "rw", 1),
    _v(0x605E, "Fault Reaction Option Code", INT16, "rw", 2),
    _v(0x6060, "Modes of Operation", INT8, "rww", 1, pdo=True),
    _v(0x6061, "Modes of Operation Display", INT8, "ro", pdo=True),
    _v(0x6062, "Position Demand Value", INT32, "ro", pdo=True, unit="qc"),
    _v(0x6064, "Position Actual Value", INT32, "ro", pdo=True, unit="qc"),
    _v(0x6065, "Max Following Error", UINT32, "rww", 2000, pdo=True, unit="qc"),
    _v(0x6067, "Position Window", UINT32, "rw", 0xFFFFFFFF, unit="qc"),
    _v(0x6068, "Position Window Time", UINT16, "rw", 0, unit="ms"),
    _v(0x6069, "Velocity Sensor Actual Value", INT32, "ro", pdo=True, unit="qc/ms"),
    _v(0x606B, "Velocity Demand Value", INT32, "ro", pdo=True, unit="rpm"),
    _v(0x606C, "Velocity Actual Value", INT32, "ro", pdo=True, unit="rpm"),
    _v(0x606D, "Velocity Window", UINT32, "rw", unit="rpm"),
    _v(0x606E, "Velocity Window Time", UINT16, "rw", 0, unit="ms"),
    _v(0x6078, "Current Actual Value", INT16, "ro", pdo=True, unit="mA"),
    _v(0x607A, "Target Position", INT32, "rww", pdo=True, unit="qc"),
    _v(0x607C, "Home Offset", INT32, "rww", 0, pdo=True, unit="qc"),
    _v(0x607F, "Max Profile Velocity", UINT32, "rw", 25000, 0, 25000, unit="rpm"),
    _v(0x6081, "Profile Velocity", UINT32, "rww", 1000, pdo=True, unit="rpm"),
    _v(0x6083, "Profile Acceleration", UINT32, "rww", 10000, pdo=True, unit="rpm/s"),
    _v(0x6084, "Profile Deceleration", UINT32, "rww", 10000, pdo=True, unit="rpm/s"),
    _v(0x6085, "QuickStop Deceleration", UINT32, "rww", 10000, pdo=True, unit="rpm/s"),
    _v(0x6086, "Motion Profile Type", INT16, "rww", 0, pdo=True),
    _v(0x6098, "Homing Method", INT8, "rww", 7, pdo=True),
    _v(0x609A, "Homing Acceleration", UINT32, "rww", 1000, pdo=True, unit="rpm/s"),
    _v(0x60C5, "Max Acceleration", UINT32, "rw", 0xFFFFFFFF, unit="rpm/s"),
    _v(0x60FF, "Target Velocity", INT32, "rww", pdo=True, unit="rpm"),
    _v(0x6402, "Motor Type", UINT16, "rw", 10),
    _v(0x6502, "Supported Drive Modes", UINT32, "ro"),
    _v(0x2002, "RS232 Baudrate", UINT16, "rw", None, 0, 5),
]

RECORDS = [
    (0x1003, "Error History", [Obj(0x1003, 0, "Number of Errors", UINT8, "rw", 0)] +
     [Obj(0x1003, i, f"Error History ({i})", UINT32, "ro") for i in range(1, 6)]),
    (0x1010, "Store Parameters", _subs(0x1010, [(1, "Save All Parameters", UINT32, "rw")])),
    (0x1011, "Restore Default Parameters", [Obj(0x1011, 0, "Number of Entries", UINT8, "ro", 5)] + _subs(0x1011, [
        (1, "Restore All Default Parameters", UINT32, "rw"),
        (4, "Restore Factory Default Parameters", UINT32, "rw"),
        (5, "Restore Default PDO COB-IDs", UINT32, "rw")])[1:]),
    (0x1016, "Consumer Heartbeat Time", _subs(0x1016, [(1, "Consumer 1 Heartbeat Time", UINT32, "rw", 0),
                                                       (2, "Consumer 2 Heartbeat Time", UINT32, "rw", 0)])),
    (0x1018, "Identity Object", _subs(0x1018, [(1, "Vendor ID", UINT32, "ro"), (2, "Product Code", UINT32, "ro"),
                                               (3, "Revision Number", UINT32, "ro"), (4, "Serial Number", UINT32, "ro")])),
    (0x1200, "SDO Server Parameter", _subs(0x1200, [(1, "SDO COB-ID Client->Server (rx)", UINT32, "ro", "$NODEID+0x600"),
                                                    (2, "SDO COB-ID Server->Client (tx)", UINT32, "ro", "$NODEID+0x580")])),
    _pdo_comm(0x1400, "Rx", 1, "$NODEID+0x200"), _pdo_comm(0x1401, "Rx", 2, "$NODEID+0x300"),
    _pdo_comm(0x1402, "Rx", 3, "$NODEID+0x400"), _pdo_comm(0x1403, "Rx", 4, "$NODEID+0x500"),
    _pdo_map(0x1600, "Rx", 1, [0x60400010]), _pdo_map(0x1601, "Rx", 2, [0x60400010, 0x60600008]),
    _pdo_map(0x1602, "Rx", 3, [0x60400010, 0x607A0020]), _pdo_map(0x1603, "Rx", 4, [0x60400010, 0x60FF0020]),
    _pdo_comm(0x1800, "Tx", 1, "$NODEID+0x40000180"), _pdo_comm(0x1801, "Tx", 2, "$NODEID+0xC0000280"),
    _pdo_comm(0x1802, "Tx", 3, "$NODEID+0xC0000380"), _pdo_comm(0x1803, "Tx", 4, "$NODEID+0xC0000480"),
    _pdo_map(0x1A00, "Tx", 1, [0x60410010]), _pdo_map(0x1A01, "Tx", 2, [0x60410010, 0x60610008]),
    _pdo_map(0x1A02, "Tx", 3, [0x60410010, 0x60640020]), _pdo_map(0x1A03, "Tx", 4, [0x60410010, 0x606C0020]),
    (0x2015, "Internal DataRecorder Index of Variables", [Obj(0x2015, 0, "Internal Number of Entries", UINT8, "ro", 4)] +
     [Obj(0x2015, i, f"Internal DataRecorder Index of Variable {i}", UINT16, "rw") for i in range(1, 5)]),
    (0x2016, "Internal DataRecorder SubIndex of Variables", [Obj(0x2016, 0, "Internal Number of Entries", UINT8, "ro", 4)] +
     [Obj(0x2016, i, f"Internal DataRecorder SubIndex of Variable {i}", UINT16, "rw") for i in range(1, 5)]),
    (0x20C4, "Interpolation Buffer", _subs(0x20C4, [(1, "Interpolation Buffer Status", UINT16, "ro", None, None, None, True),
                                                    (2, "Interpolation Buffer Underflow Warning", UINT16, "rw", 4, 0, 63),
                                                    (3, "Interpolation Buffer Overflow Warning", UINT16, "rw", 60, 1, 64)])),
    (0x2210, "Sensor Configuration", _subs(0x2210, [(1, "Pulse Number Incremental Encoder 1", UINT32, "rw", 500, 16, 2500000),
                                                    (2, "Position Sensor Type", UINT16, "rw", 1),
                                                    (3, "Internal Absolute Position Offset", UINT16, "rw", 0),
                                                    (4, "Position Sensor Polarity", UINT16, "rw", 0)])),
    (0x2230, "Gear Configuration", _subs(0x2230, [(1, "Gear Ratio Numerator", UINT32, "rw"),
                                                  (2, "Gear Ratio Denominator", UINT16, "rw"),
                                                  (3, "Gear Maximal Speed", UINT32, "rw")])),
    (0x607D, "Software Position Limit", _subs(0x607D, [(1, "Min Position Limit", INT32, "rw", -2**31),
                                                       (2, "Max Position Limit", INT32, "rw", 2**31 - 1)], "const")),
    (0x6099, "Homing Speeds", _subs(0x6099, [(1, "Speed for Switch Search", UINT32, "rww", 100, None, None, True, "rpm"),
                                             (2, "Speed for Zero Search", UINT32, "rww", 10, None, None, True, "rpm")], "const")),
    (0x60C2, "Interpolation Time Period", _subs(0x60C2, [(1, "Interpolation Time Period Value", UINT8, "rw", 1, 1, 1),
                                                         (2, "Interpolation Time Index", INT8, "rw", -3, -3, -3)], "const")),
    (0x60C4, "Interpolation Data Configuration", [Obj(0x60C4, 0, "Number of Entries", UINT8, "const", 6)] + _subs(0x60C4, [
        (1, "Maximum Buffer Size", UINT32, "ro"), (2, "Actual Buffer Size", UINT32, "ro"),
        (3, "Buffer Organisation", UINT8, "rw", 0, 0, 0), (4, "Buffer Position", UINT16, "rw", 0, 0, 64),
        (5, "Size Of Data Record", UINT8, "wo", 8, 8, 8), (6, "Buffer Clear", UINT8, "wo", 0, 0, 1, True)])[1:]),
    (0x60F6, "Current Control Parameter Set", _subs(0x60F6, [(1, "Current Regulator P-Gain", INT16, "rww", 300, None, None, True),
                                                             (2, "Current Regulator I-Gain", INT16, "rww", 100, None, None, True)], "const")),
    (0x60F9, "Velocity Control Parameter Set", [Obj(0x60F9, 0, "Number of Entries", UINT8, "const", 5)] + _subs(0x60F9, [
        (1, "Speed Regulator P-Gain", INT16, "rww", 1000, None, None, True),
        (2, "Speed Regulator I-Gain", INT16, "rww", 100, None, None, True),
        (4, "Velocity Feedforward Factor in Speed Regulator", UINT16, "rww", None, None, None, True),
        (5, "Acceleration Feedforward Factor in Speed Regulator", UINT16, "rww", None, None, None, True)])[1:]),
    (0x60FB, "Position Control Parameter Set", _subs(0x60FB, [
        (1, "Position Regulator P-Gain", INT16, "rww", 150, None, None, True),
        (2, "Position Regulator I-Gain", INT16, "rww", 10, None, None, True),
        (3, "Position Regulator D-Gain", INT16, "rww", 200, None, None, True),
        (4, "Velocity Feedforward Factor in Position Regulator", UINT16, "rww", 0, None, None, True),
        (5, "Acceleration Feedforward Factor in Position Regulator", UINT16, "rww", 0, None, None, True)], "const")),
    (0x6410, "Motor Data", _subs(0x6410, [
        (1, "Continuous Current Limit", UINT16, "rww", 10000, 0, 10000, True, "mA"),   # RATING_70_10 (50/5: 5000)
        (2, "Output Current Limit", UINT16, "rww", 25000, 0, 25000, True, "mA"),       # RATING_70_10 (50/5: 10000)
        (3, "Pole Pair Number", UINT8, "rw", 1),
        (4, "Maximal Motor Speed", UINT32, "rww", 25000, None, None, True, "rpm"),
        (5, "Thermal Time Constant Winding", UINT16, "rw", 40, 1, 5400, False, "0.1 s")], "const")),
]

# Where the emulated 70/10 knowingly differs from the maxon EPOS2 50/5 EDS: (index, sub, field) -> reason.
RATING_70_10 = {
    (0x6410, 1, "DefaultValue"): "70/10: 10 A continuous (docs/reference/epos2.md §1.11, gen-1 data sheet)",
    (0x6410, 1, "HighLimit"): "70/10: 10 A continuous",
    (0x6410, 2, "DefaultValue"): "70/10: 25 A peak (< 1 s)",
    (0x6410, 2, "HighLimit"): "70/10: 25 A peak",
}


# Multi-entry objects whose entries all share one data type are ARRAYs (ObjectType 0x8) in maxon's EDS; the others
# RECORDs (0x9) (docs/reference/epos2.md §1.7).
ARRAYS = frozenset({0x1003, 0x1010, 0x1011, 0x1016, 0x607D, 0x6099})
OBJECT_ARRAY, OBJECT_RECORD, OBJECT_VAR = 0x8, 0x9, 0x7


def all_objects() -> list[Obj]:
    out = list(VARIABLES)
    for _, _, subs in RECORDS:
        out.extend(subs)
    return out


def pdo_entry(index: int, sub: int, bits: int) -> int:
    return (index << 16) | (sub << 8) | bits


def dtype_bits(dtype: int) -> int:
    return _SIZE[dtype]


def _fmt(v):
    if isinstance(v, str):
        return v
    return f"0x{v:X}" if v > 9 else str(v)


def eds_text() -> str:
    """The project's EDS for the emulated EPOS2 70/10, generated from OBJECTS (CiA 306 layout)."""
    lines = ["[FileInfo]", "FileName=epos2_70_10.eds", "FileVersion=1", "FileRevision=0",
             "Description=EDS of the emulated maxon EPOS2 70/10 (nancy-rig), generated from devices/epos2.py",
             "EDSVersion=4.0", "CreatedBy=nancy-rig", "",
             "[DeviceInfo]", "VendorName=maxon motor ag", f"VendorNumber=0x{VENDOR_ID:08X}", "ProductName=EPOS2 70/10",
             f"ProductNumber=0x{PRODUCT_CODE:08X}", f"RevisionNumber=0x{REVISION:08X}", "OrderCode=375711",
             "BaudRate_1000=1", "BaudRate_800=1", "BaudRate_500=1", "BaudRate_250=1", "BaudRate_125=1",
             "BaudRate_50=1", "BaudRate_20=1", "BaudRate_10=0", "SimpleBootUpSlave=1", "Granularity=8",
             "NrOfRXPDO=4", "NrOfTXPDO=4", "LSS_Supported=1", ""]
    mandatory = [0x1000, 0x1001, 0x1018]
    records = {r[0] for r in RECORDS}
    indexes = sorted({o.index for o in VARIABLES} | records)
    optional = [i for i in indexes if i < 0x2000 and i not in mandatory]
    manufacturer = [i for i in indexes if 0x2000 <= i < 0x6000]
    device = [i for i in indexes if i >= 0x6000]
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional + device),
                         ("ManufacturerObjects", manufacturer)):
        lines += [f"[{title}]", f"SupportedObjects={len(group)}"]
        lines += [f"{i + 1}=0x{idx:04X}" for i, idx in enumerate(group)] + [""]
    by_index = {o.index: o for o in VARIABLES}
    rec_by_index = {r[0]: r for r in RECORDS}
    for idx in indexes:
        if idx in by_index:
            lines += [f"[{idx:04X}]"] + _var_lines(by_index[idx]) + [""]
        else:
            _, name, subs = rec_by_index[idx]
            kind = OBJECT_ARRAY if idx in ARRAYS else OBJECT_RECORD
            lines += [f"[{idx:04X}]", f"SubNumber={len(subs)}", f"ParameterName={name}", f"ObjectType=0x{kind:X}", ""]
            for o in subs:
                lines += [f"[{idx:04X}sub{o.sub:X}]"] + _var_lines(o) + [""]
    return "\n".join(lines)


def _var_lines(o: Obj) -> list[str]:
    kind = 0x2 if o.dtype == DOMAIN else OBJECT_VAR   # a DOMAIN is its own object type in maxon's EDS (CiA 306)
    out = [f"ParameterName={o.name}", f"ObjectType=0x{kind:X}", f"DataType=0x{o.dtype:X}", f"AccessType={o.access}"]
    if o.default is not None:
        out.append(f"DefaultValue={_fmt(o.default)}")
    if o.low is not None:
        out.append(f"LowLimit={_fmt(o.low)}")
    if o.high is not None:
        out.append(f"HighLimit={_fmt(o.high)}")
    out.append(f"PDOMapping={int(o.pdo)}")
    return out


def dcf_text(node_id: int, values: dict[tuple[int, int], int]) -> str:
    """A DCF (CiA 306) of one node: the EDS with its node id and a ParameterValue for each configured object."""
    lines = eds_text().replace("FileName=epos2_70_10.eds", f"FileName=epos2_70_10_node{node_id}.dcf").split("\n")
    out, section = [], None
    for line in lines:
        if line.startswith("["):
            section = line
        out.append(line)
        if line.startswith("PDOMapping=") and section is not None:
            for (index, sub), value in values.items():
                names = {f"[{index:04X}sub{sub:X}]"} | ({f"[{index:04X}]"} if sub == 0 else set())
                if section in names:
                    out.append(f"ParameterValue={_fmt(value)}")
    return "\n".join(out) + f"\n[DeviceComissioning]\nNodeID=0x{node_id:02X}\nBaudrate=1000\n"


EDS_PATH = Path(__file__).with_name("epos2_70_10.eds")


def write_eds(path: Path = EDS_PATH) -> Path:
    path.write_text(eds_text())
    return path


def load_od(node_id: int, path: Path | str = EDS_PATH):
    """The object dictionary as the `canopen` library parses it (import_od of the EDS)."""
    import canopen
    return canopen.import_od(str(path), node_id)


def sw_state(statusword: int) -> int:
    """The statusword reduced to its state pattern (compare with the SW_* values)."""
    return statusword & SW_STATE_MASK


def _eds_value(text: str | None, dtype: int):
    """An EDS value normalised for comparison: ints by the type's signedness, $NODEID forms upper-cased."""
    if text is None:
        return None
    t = text.strip()
    if t.upper().startswith("$NODEID"):
        rest = t[len("$NODEID"):].replace(" ", "").lstrip("+")
        return ("$NODEID", int(rest, 0) if rest else 0)
    if dtype == VSTRING:
        return t
    v = int(t, 0)
    bits = _SIZE.get(dtype)
    if dtype in (INT8, INT16, INT32) and bits and v >= 1 << (bits - 1):
        v -= 1 << bits
    return v


def eds_entries(path: Path | str) -> dict[tuple[int, int], dict]:
    """(index, sub) -> {ObjectType, DataType, AccessType, DefaultValue, LowLimit, HighLimit, PDOMapping} of an EDS
    file; an ARRAY's or RECORD's own section is (index, -1) -> {ObjectType}."""
    import configparser
    cp = configparser.RawConfigParser(strict=False)
    cp.optionxform = str
    cp.read(str(path), encoding="latin-1")
    out = {}
    for sec in cp.sections():
        head, _, sub = sec.partition("sub")
        if len(head) != 4 or not all(c in "0123456789ABCDEFabcdef" for c in head):
            continue
        d = dict(cp.items(sec))
        kind = int(d.get("ObjectType", "0x7"), 0)
        if "DataType" not in d:
            out[(int(head, 16), -1)] = {"ObjectType": kind}   # an ARRAY's or a RECORD's header
            continue
        dtype = int(d["DataType"], 0)
        out[(int(head, 16), int(sub, 16) if sub else 0)] = {
            "ObjectType": kind, "DataType": dtype, "AccessType": d.get("AccessType", "").lower(),
            "DefaultValue": _eds_value(d.get("DefaultValue") or None, dtype),
            "LowLimit": _eds_value(d.get("LowLimit") or None, dtype),
            "HighLimit": _eds_value(d.get("HighLimit") or None, dtype),
            "PDOMapping": int(d.get("PDOMapping", "0"), 0)}
    return out


def eds_differences(ours: dict, reference: dict) -> list[tuple[int, int, str, object, object]]:
    """Every difference of an EDS's entries (`eds_entries`) from a reference's, object by object over ours:
    (index, sub, field, our value, reference value); field "missing" when the reference lacks the entry."""
    a, b = ours, reference
    diffs = []
    for key in sorted(a):
        if key not in b:
            diffs.append((*key, "missing", "present", None))
            continue
        for fld, value in a[key].items():
            if value != b[key][fld]:
                diffs.append((*key, fld, value, b[key][fld]))
    return diffs
