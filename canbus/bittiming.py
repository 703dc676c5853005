"""Bit timing of classical CAN frames (docs/reference/epos2.md §4, from ISO 11898-1).

`frame_bits` is the real bit length of one frame: 47 + 8n nominal bits (SOF..IFS, 11-bit id) plus the stuff bits
of *this* frame's bit pattern, its CRC-15 computed; `worst_case_bits` the upper bound over all patterns.
"""
from __future__ import annotations

import can


_CRC_POLY = 0x4599


def _crc_table():
    table = []
    for i in range(256):
        r = i << 7
        for _ in range(8):
            r = ((r << 1) ^ _CRC_POLY) if r & 0x4000 else (r << 1)
        table.append(r & 0x7FFF)
    return table


def _stuff_table():
    """(last bit, run length, byte) -> (last bit, run length, stuff bits), MSB first."""
    table = {}
    for v in (0, 1):
        for n in range(6):
            for byte in range(256):
                lv, ln, s = v, n, 0
                for i in range(7, -1, -1):
                    b = (byte >> i) & 1
                    if b == lv:
                        ln += 1
                    else:
                        lv, ln = b, 1
                    if ln == 5:
                        s += 1
                        lv, ln = 1 - lv, 1
                table[(v, n, byte)] = (lv, ln, s)
    return table


_CRC_TABLE = _crc_table()
_STUFF_TABLE = _stuff_table()
_BITS_CACHE: dict = {}
TRAILER_BITS = 13  # CRC delimiter 1, ACK slot + delimiter 2, EOF 7, IFS 3: never stuffed


def _crc15(bits: int, length: int) -> int:
    crc = 0
    head = length % 8
    for i in range(length - 1, length - 1 - head, -1):
        b = (bits >> i) & 1
        top = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= _CRC_POLY
    for i in range((length - head) // 8 - 1, -1, -1):
        byte = (bits >> (8 * i)) & 0xFF
        crc = ((crc << 8) & 0x7FFF) ^ _CRC_TABLE[((crc >> 7) ^ byte) & 0xFF]
    return crc


def _stuff_bits(bits: int, length: int) -> int:
    v, n, s = 1, 0, 0
    head = length % 8
    for i in range(length - 1, length - 1 - head, -1):
        b = (bits >> i) & 1
        if b == v:
            n += 1
        else:
            v, n = b, 1
        if n == 5:
            s += 1
            v, n = 1 - v, 1
    for i in range((length - head) // 8 - 1, -1, -1):
        v, n, ds = _STUFF_TABLE[(v, n, (bits >> (8 * i)) & 0xFF)]
        s += ds
    return s


def frame_bits(arbitration_id: int, dlc: int, data: bytes = b"", extended: bool = False, remote: bool = False) -> int:
    """Bits on the wire for one classical CAN frame, stuff bits of this exact frame included."""
    cache_key = (arbitration_id, dlc, bytes(data), extended, remote)
    hit = _BITS_CACHE.get(cache_key)
    if hit is not None:
        return hit
    payload = b"" if remote else bytes(data[:dlc])
    if extended:
        head = ((arbitration_id >> 18) & 0x7FF) << 20 | 1 << 19 | 1 << 18 | (arbitration_id & 0x3FFFF)
        # SOF(0) + 11 id + SRR + IDE + 18 id + RTR + r1 + r0 + DLC
        bits, length = head, 1 + 11 + 1 + 1 + 18
        bits = (bits << 3) | (int(remote) << 2)
        length += 3
    else:
        bits, length = arbitration_id & 0x7FF, 1 + 11  # leading SOF 0 is implicit in the length
        bits = (bits << 3) | (int(remote) << 2)  # RTR, IDE=0, r0=0
        length += 3
    bits = (bits << 4) | (dlc & 0xF)
    length += 4
    for byte in payload:
        bits = (bits << 8) | byte
        length += 8
    crc = _crc15(bits, length)
    bits = (bits << 15) | crc
    length += 15
    total = length + _stuff_bits(bits, length) + TRAILER_BITS
    if len(_BITS_CACHE) > 50_000:
        _BITS_CACHE.clear()
    _BITS_CACHE[cache_key] = total
    return total


def nominal_bits(dlc: int, extended: bool = False) -> int:
    return (67 if extended else 47) + 8 * dlc


def worst_case_bits(dlc: int) -> int:
    """Upper bound for an 11-bit frame: 47 + 8n + floor((34 + 8n - 1)/4) (docs/reference/epos2.md §4)."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def msg_bits(msg: can.Message) -> int:
    return frame_bits(msg.arbitration_id, msg.dlc, msg.data, msg.is_extended_id, msg.is_remote_frame)
