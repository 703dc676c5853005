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


def _stuff_step(v: int, n: int, s: int, b: int) -> tuple[int, int, int]:
    """Bit `b` after a run of `n` bits at level `v` with `s` stuff bits so far: five equal bits in a row get a
    complementary stuff bit, which starts the next run (ISO 11898-1)."""
    if b == v:
        n += 1
    else:
        v, n = b, 1
    if n == 5:
        s += 1
        v, n = 1 - v, 1
    return v, n, s


def _stuff_table(width: int) -> list:
    """Stuffing over `width` bits, MSB first, as one lookup: index (state << width) | bits, where state = 8 * last
    level + run length, gives (next state, stuff bits)."""
    table = [None] * (16 << width)
    for v in (0, 1):
        for n in range(6):
            for bits in range(1 << width):
                lv, ln, s = v, n, 0
                for i in range(width - 1, -1, -1):
                    lv, ln, s = _stuff_step(lv, ln, s, (bits >> i) & 1)
                table[(8 * v + n) << width | bits] = (8 * lv + ln, s)
    return table


_CRC_TABLE = _crc_table()
_STUFF_BYTE = _stuff_table(8)    # a data byte, or the CRC's low byte
_STUFF_CRC_TOP = _stuff_table(7)  # the CRC's top 7 bits
_BITS_CACHE: dict = {}
# frames that repeat (SYNC, heartbeats, a held set-point, SDO requests) hit; sensor data and TxPDOs mostly miss. Kept small:
# each entry's key is a tuple the garbage collector tracks until it first collects, and at 50 000 entries the first
# collection after a clear traversed them all at once (a 7-10 ms pause in the 1 kHz loop, 34 s into every run)
BITS_CACHE_SIZE = 2048
TRAILER_BITS = 13  # CRC delimiter 1, ACK slot + delimiter 2, EOF 7, IFS 3: never stuffed


def _bit(crc: int, v: int, n: int, s: int, b: int) -> tuple[int, int, int, int]:
    """One bit through the CRC-15 register and the stuffing state (last level, run length, stuff bits so far)."""
    top = ((crc >> 14) & 1) ^ b
    crc = (crc << 1) & 0x7FFF
    if top:
        crc ^= _CRC_POLY
    return (crc, *_stuff_step(v, n, s, b))


_HEAD_CACHE: dict = {}


def _head(arbitration_id: int, dlc: int, extended: bool, remote: bool) -> tuple[int, int, int, int]:
    """CRC register, stuffing state (8 * last level + run length), stuff bits and length after SOF .. DLC of a frame
    (the part its data does not change)."""
    if extended:
        # SOF(0) + 11 id + SRR + IDE + 18 id + RTR + r1 + r0 + DLC
        bits = ((arbitration_id >> 18) & 0x7FF) << 20 | 1 << 19 | 1 << 18 | (arbitration_id & 0x3FFFF)
        length = 1 + 11 + 1 + 1 + 18
    else:
        bits, length = arbitration_id & 0x7FF, 1 + 11  # the leading SOF 0 is implicit in the length
    bits = (bits << 3) | (int(remote) << 2)            # RTR, then IDE/r1 and r0 dominant
    bits = (bits << 4) | (dlc & 0xF)
    length += 7
    crc, v, n, s = 0, 1, 0, 0                          # the bus idles recessive before SOF
    for i in range(length - 1, -1, -1):
        crc, v, n, s = _bit(crc, v, n, s, (bits >> i) & 1)
    return crc, 8 * v + n, s, length


def frame_bits(arbitration_id: int, dlc: int, data: bytes = b"", extended: bool = False, remote: bool = False) -> int:
    """Bits on the wire for one classical CAN frame, stuff bits of this exact frame included: SOF .. data and the
    CRC-15 over them, bit-stuffed, then the 13 unstuffed trailer bits."""
    payload = b"" if remote else bytes(data[:dlc])
    cache_key = (arbitration_id, dlc, payload, extended, remote)
    hit = _BITS_CACHE.get(cache_key)
    if hit is not None:
        return hit
    hk = cache_key[:2] + cache_key[3:]
    head = _HEAD_CACHE.get(hk)
    if head is None:
        head = _HEAD_CACHE[hk] = _head(arbitration_id, dlc, extended, remote)
    crc, state, s, length = head
    table, stuff = _CRC_TABLE, _STUFF_BYTE
    for byte in payload:
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
        state, ds = stuff[state << 8 | byte]
        s += ds
    state, ds = _STUFF_CRC_TOP[state << 7 | crc >> 8]   # the CRC field is stuffed too: its top 7 bits, then its low byte
    s += ds
    state, ds = stuff[state << 8 | (crc & 0xFF)]
    total = length + 8 * len(payload) + 15 + s + ds + TRAILER_BITS
    if len(_BITS_CACHE) >= BITS_CACHE_SIZE:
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
