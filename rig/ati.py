"""ATI F/T CAN OEM board ("NETCANOEM") protocol, defined once (../shared/reference/ati.md §1A).

Request and reply identifiers are (base_id << 4) | opcode; replies are big-endian. READ_SG answers with two
frames (opcode 0: status u16 + gauges 0, 2, 4 as int16; opcode 1: gauges 1, 3, 5), READ_MATRIX with three
frames of two IEEE-754 float32 each (opcodes 2, 3, 4).
"""
from __future__ import annotations

import struct

READ_SG, READ_SG_B = 0x0, 0x1
READ_MATRIX, READ_MATRIX_B, READ_MATRIX_C = 0x2, 0x3, 0x4
READ_SERIALNR, SET_CALIB, READ_COUNTSPERU, READ_UNITCODE, READ_DIAGNOV = 0x5, 0x6, 0x7, 0x8, 0x9
RESET, SET_BASEID, SET_BAUD, READ_FIRMWARE = 0xC, 0xD, 0xE, 0xF

# Status word bits (TRI / griloHBG list, ati.md §1A)
ST_WATCHDOG_RESET = 1 << 0
ST_BAD_ACTIVE_CALIBRATION = 1 << 6
ST_CAN_BUS_ERROR = 1 << 14
ST_ANY_ERROR = 1 << 15

UNIT_FORCE_N, UNIT_TORQUE_NM = 2, 3

# Base id 0x7F (replies 0x7F0-0x7FF): the ids (0x20 << 4) | op of the KIT example would collide with the
# EPOS2's RxPDO1 0x201 on the same bus, and 0x7F0+ is clear of every CANopen id of nodes 1-127 and of LSS.
DEFAULT_BASE_ID = 0x7F

SG_A = struct.Struct(">Hhhh")   # status, sg0, sg2, sg4
SG_B = struct.Struct(">hhh")    # sg1, sg3, sg5
MATRIX_FRAME = struct.Struct(">ff")
COUNTS = struct.Struct(">II")
FIRMWARE = struct.Struct(">BBH")


def can_id(base_id: int, opcode: int) -> int:
    if not 0 <= base_id <= 0x7F:
        raise ValueError(f"ATI base id must be 7 bits (0..0x7F), got {base_id:#x}")
    return (base_id << 4) | opcode


def opcode_of(base_id: int, arbitration_id: int) -> int | None:
    """The opcode if the identifier belongs to this board, else None."""
    return arbitration_id & 0xF if arbitration_id >> 4 == base_id else None
