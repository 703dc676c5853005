"""ATI Mini40 F/T sensor on CAN: both protocols and the sensor's ranges, defined once (docs/reference/ati.md).

(A) F/T CAN OEM board ("NETCANOEM", §1A): request and reply identifiers are (base_id << 4) | opcode; replies
are big-endian. READ_SG answers with two frames (opcode 0: status u16 + gauges 0, 2, 4 as int16; opcode 1:
gauges 1, 3, 5), READ_MATRIX with three frames of two IEEE-754 float32 each (opcodes 2, 3, 4). The host
applies the matrix and the bias.

(B) Net F/T box "basic CAN protocol" (§1B): a one-byte request on the base identifier, calibrated counts back on
base + 1..4 (long, int32) or base + 5..6 (short, int16), little-endian; bias on the device.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

# ---- (A) NETCANOEM ------------------------------------------------------------------------------------
READ_SG, READ_SG_B = 0x0, 0x1
READ_MATRIX, READ_MATRIX_B, READ_MATRIX_C = 0x2, 0x3, 0x4
READ_SERIALNR, SET_CALIB, READ_COUNTSPERU, READ_UNITCODE, READ_DIAGNOV = 0x5, 0x6, 0x7, 0x8, 0x9
RESET, SET_BASEID, SET_BAUD, READ_FIRMWARE = 0xC, 0xD, 0xE, 0xF
REQUEST_OPCODES = (READ_SG, READ_MATRIX, READ_SERIALNR, SET_CALIB, READ_COUNTSPERU, READ_UNITCODE, READ_DIAGNOV,
                   RESET, SET_BASEID, SET_BAUD, READ_FIRMWARE)
MAX_CALIBRATIONS = 16

# Status word bits (TRI / griloHBG list, docs/reference/ati.md §1A)
ST_WATCHDOG_RESET = 1 << 0
ST_ADC_TOO_HIGH = 1 << 1           # "DAC/ADC check too high": a gauge at the top of its ADC range
ST_ADC_TOO_LOW = 1 << 2            # ... at the bottom
ST_GND_OUT_OF_RANGE = 1 << 3
ST_SUPPLY_TOO_HIGH = 1 << 4
ST_SUPPLY_TOO_LOW = 1 << 5
ST_BAD_ACTIVE_CALIBRATION = 1 << 6
ST_EEPROM_FAILURE = 1 << 7
ST_INVALID_CONFIGURATION = 1 << 8
ST_TEMP_TOO_HIGH = 1 << 11
ST_TEMP_TOO_LOW = 1 << 12
ST_CAN_BUS_ERROR = 1 << 14
ST_ANY_ERROR = 1 << 15
STATUS_BITS = {ST_WATCHDOG_RESET: "watchdog reset", ST_ADC_TOO_HIGH: "gauge ADC too high",
               ST_ADC_TOO_LOW: "gauge ADC too low", ST_GND_OUT_OF_RANGE: "artificial ground out of range",
               ST_SUPPLY_TOO_HIGH: "supply voltage too high", ST_SUPPLY_TOO_LOW: "supply voltage too low",
               ST_BAD_ACTIVE_CALIBRATION: "bad active calibration", ST_EEPROM_FAILURE: "EEPROM failure",
               ST_INVALID_CONFIGURATION: "invalid configuration", ST_TEMP_TOO_HIGH: "temperature too high",
               ST_TEMP_TOO_LOW: "temperature too low", ST_CAN_BUS_ERROR: "CAN bus error", ST_ANY_ERROR: "any error"}


def status_names(status: int) -> list[str]:
    return [name for bit, name in STATUS_BITS.items() if status & bit]


# Unit codes of READ_UNITCODE (griloHBG utils.hpp) -> SI factor (N or N m per unit)
LBF = 4.4482216152605
FORCE_UNITS = {1: ("lbf", LBF), 2: ("N", 1.0), 3: ("klbf", 1000 * LBF), 4: ("kN", 1000.0), 5: ("kgf", 9.80665),
               6: ("gf", 0.00980665)}
TORQUE_UNITS = {1: ("lbf-in", LBF * 0.0254), 2: ("lbf-ft", LBF * 0.3048), 3: ("N-m", 1.0), 4: ("N-mm", 1e-3),
                5: ("kgf-cm", 0.0980665), 6: ("kN-m", 1000.0)}
UNIT_FORCE_N, UNIT_TORQUE_NM = 2, 3

# SET_BAUD divisors: bit rate = 2 Mbit/s / (divisor + 1) (docs/reference/ati.md §1A [calc, inferred])
BAUD_DIVISORS = {2_000_000: 0, 1_000_000: 1, 500_000: 3, 250_000: 7, 125_000: 15}


def bitrate_of_divisor(divisor: int) -> int:
    return 2_000_000 // (divisor + 1)


# READ_DIAGNOV indices (docs/reference/ati.md §1A)
DIAG_MID_VSG, DIAG_UNUSED, DIAG_THERMISTOR, DIAG_POWER, DIAG_DAC, DIAG_GROUND = range(6)

# Base id 0x7F (replies 0x7F0-0x7FF): the ids (0x20 << 4) | op of the KIT example would collide with the
# EPOS2's RxPDO1 0x201 on the same bus, and 0x7F0+ is clear of every CANopen id of nodes 1-127 and of LSS.
DEFAULT_BASE_ID = 0x7F

SG_A = struct.Struct(">Hhhh")   # status, sg0, sg2, sg4
SG_B = struct.Struct(">hhh")    # sg1, sg3, sg5
MATRIX_FRAME = struct.Struct(">ff")
COUNTS = struct.Struct(">II")
FIRMWARE = struct.Struct(">BBH")
DIAG = struct.Struct(">H")


READ_SG_EXCHANGE = (0, 8, 6)  # payload lengths of one poll: request, the two reply frames


def can_id(base_id: int, opcode: int) -> int:
    if not 0 <= base_id <= 0x7F:
        raise ValueError(f"ATI base id must be 7 bits (0..0x7F), got {base_id:#x}")
    return (base_id << 4) | opcode


def opcode_of(base_id: int, arbitration_id: int) -> int | None:
    """The opcode if the identifier belongs to this board, else None."""
    return arbitration_id & 0xF if arbitration_id >> 4 == base_id else None


NETCANOEM_FRAMES = {READ_SG: "READ_SG, SG frame 1", READ_SG_B: "SG frame 2", READ_MATRIX: "READ_MATRIX, row frame 1",
                    READ_MATRIX_B: "matrix frame 2", READ_MATRIX_C: "matrix frame 3", READ_SERIALNR: "READ_SERIALNR",
                    SET_CALIB: "SET_CALIB", READ_COUNTSPERU: "READ_COUNTSPERU", READ_UNITCODE: "READ_UNITCODE",
                    READ_DIAGNOV: "READ_DIAGNOV", RESET: "RESET", SET_BASEID: "SET_BASEID", SET_BAUD: "SET_BAUD",
                    READ_FIRMWARE: "READ_FIRMWARE"}   # a request and its reply share the opcode's identifier


# ---- (B) Net F/T CAN ------------------------------------------------------------------------------------
NETFT_LONG, NETFT_SHORT, NETFT_BIAS, NETFT_CLEAR_THRESHOLD = 0x01, 0x02, 0x04, 0x08
NETFT_LONG_FRAMES = (1, 2, 3, 4)    # base + k: (Fx, Tx), (Fy, Ty), (Fz, Tz), (status, sample) as int32 pairs
NETFT_SHORT_FRAMES = (5, 6)         # base + 5: Fx, Tx, Fy, Ty; base + 6: Fz, Tz, status, sample (int16)
NETFT_LONG_PAIR = struct.Struct("<ii")
NETFT_SHORT_4 = struct.Struct("<hhhh")
NETFT_LONG_EXCHANGE = (1, 8, 8, 8, 8)
NETFT_SHORT_EXCHANGE = (1, 8, 8)
DEFAULT_NETFT_BASE = 0x7F0          # replies up to 0x7F6: clear of the CANopen ids of nodes 1-127


def netft_scale16(rated: tuple, counts_per_force: int, counts_per_torque: int) -> tuple[int, int]:
    """Net F/T short data: long counts per 16-bit count for force and torque, so that 1.5 x the rated range fits
    an int16 (the TCP/Axia manuals' "16-bit scaling factor"; the CAN wording is not confirmed, docs/reference/ati.md §1B)."""
    import math
    return (max(1, math.ceil(1.5 * max(rated[:3]) * counts_per_force / 32767)),
            max(1, math.ceil(1.5 * max(rated[3:]) * counts_per_torque / 32767)))


# ---- The Mini40 calibrations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Mini40Range:
    """Rated range of one Mini40 calibration (docs/reference/ati.md §2) and the noise of its output at rest."""
    name: str
    rated: tuple        # Fx, Fy, Fz [N], Tx, Ty, Tz [N m]
    noise_std: tuple    # per axis, at the board's output [N, N m]
    fz_confirmed: bool = True


# SI-40-2 noise: measured static noise (NI DAQ 1 kHz, docs/reference/ati.md §2). SI-20-1 / SI-80-4: the same share of the rated
# range [assumed: no measurement in the notes]. SI-20-1 Fz = 60 N: the 1:3 ratio of the other two [assumed].
_N40 = (0.015, 0.014, 0.028, 0.0004, 0.0006, 0.0003)
MINI40 = {
    "SI-20-1": Mini40Range("SI-20-1", (20.0, 20.0, 60.0, 1.0, 1.0, 1.0), tuple(v / 2 for v in _N40), fz_confirmed=False),
    "SI-40-2": Mini40Range("SI-40-2", (40.0, 40.0, 120.0, 2.0, 2.0, 2.0), _N40),
    "SI-80-4": Mini40Range("SI-80-4", (80.0, 80.0, 240.0, 4.0, 4.0, 4.0), tuple(v * 2 for v in _N40)),
}


@dataclass
class FtBoard:
    """The F/T board as it sits on the bus: what both sides must agree on (the emulated board in sim/ati.py and the
    host driver in drivers/ft.py, whose `FtConfig` extends this with the host's own processing)."""
    protocol: str = "netcanoem"          # "netcanoem" (F/T CAN OEM board) or "netft" (Net F/T box)
    base_id: int | None = None           # None: the protocol's default (DEFAULT_BASE_ID, DEFAULT_NETFT_BASE)
    calibration_index: int = 0           # NETCANOEM: SET_CALIB at start
    calibration: str = "SI-40-2"         # the Mini40 range (rated loads for the overload flag)
    netft_short: bool = False            # Net F/T: 16-bit short data instead of 32-bit long
    counts_per_force: int = 1_000_000    # Net F/T: not readable over CAN
    counts_per_torque: int = 1_000_000   # Net F/T: counts per N m

    def __post_init__(self):
        if self.protocol not in ("netcanoem", "netft"):
            raise ValueError(f"ft protocol {self.protocol!r} is not one of netcanoem, netft")
        if self.calibration not in MINI40:
            raise ValueError(f"ft calibration {self.calibration!r} is not one of {', '.join(MINI40)}")
        if not 0 <= self.calibration_index < MAX_CALIBRATIONS:
            raise ValueError(f"calibration_index must be 0 .. {MAX_CALIBRATIONS - 1} (the board's calibrations), got "
                             f"{self.calibration_index!r}")
        for name in ("counts_per_force", "counts_per_torque"):   # READ_COUNTSPERU's two UNSIGNED32 (COUNTS)
            if not 0 < getattr(self, name) < 1 << 32:
                raise ValueError(f"{name} must be 1 .. 2^32 - 1 counts per unit, got {getattr(self, name)!r}")
        if self.base_id is None:
            self.base_id = DEFAULT_BASE_ID if self.protocol == "netcanoem" else DEFAULT_NETFT_BASE

    def frame_names(self) -> dict[int, str]:
        """What each of the board's identifiers carries: id -> name (a log's CAN census names them by it)."""
        if self.protocol == "netft":
            names = {self.base_id: "Net F/T request"}
            names.update({self.base_id + k: f"Net F/T long data {k}" for k in NETFT_LONG_FRAMES})
            names.update({self.base_id + k: f"Net F/T short data {k - 4}" for k in NETFT_SHORT_FRAMES})
            return names
        return {can_id(self.base_id, op): name for op, name in NETCANOEM_FRAMES.items()}

    @property
    def exchange(self) -> tuple[int, ...]:
        """Payload lengths of the frames of one poll (for the cycle's bus time)."""
        if self.protocol == "netft":
            return NETFT_SHORT_EXCHANGE if self.netft_short else NETFT_LONG_EXCHANGE
        return READ_SG_EXCHANGE
