"""CANopen master pieces as step-wise exchanges: NMT, SDO client (expedited and segmented), boot-up wait.

Values are encoded and decoded with the `canopen` library's object dictionary (parsed from the node's EDS),
so the types, sizes and signs are those of the EDS; the transfers follow CiA 301 §7.2.4.
"""
from __future__ import annotations

import math
import struct

import can

from drivers.sequence import DeviceError, Wait
from devices import epos2 as E


class SdoAbort(DeviceError):
    def __init__(self, node: int, index: int, sub: int, code: int):
        self.code = code
        text = E.SDO_ABORT.get(code, "unknown abort code")
        super().__init__(f"node {node}: SDO abort 0x{code:08X} ({text}) on 0x{index:04X}:{sub:02X}")


def value_problem(var, value) -> str | None:
    """Why an integer `value` cannot be written to the object `var` (a `canopen` Variable): outside the range its EDS
    gives (LowLimit/HighLimit) or its data type holds; None when it fits."""
    packer = var.STRUCT_TYPES.get(var.data_type)
    if packer is None or packer.format[-1] in "fd":   # strings, domains and floats: the encoder says
        return None
    bits = 8 * packer.size
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if packer.format[-1].islower() else (0, (1 << bits) - 1)
    where = "its data type's"
    if var.min is not None and var.min > lo:
        lo, where = var.min, "the EDS's"
    if var.max is not None and var.max < hi:
        hi, where = var.max, "the EDS's"
    finite = math.isfinite(value)
    if finite and lo <= int(value) <= hi:
        return None
    return f"{int(value) if finite else value} is outside {where} {lo}..{hi} for 0x{var.index:04X}:{var.subindex:02X} ({var.name})"


class CanopenMaster:
    """Frames for one node: `send` is the CAN port's send; the generator methods are used with `yield from`."""

    def __init__(self, port, node_id: int, od, sdo_timeout_s: float = 0.1, now_ns=None):
        self.port = port
        self.node_id = node_id
        self.od = od
        self.sdo_timeout_s = sdo_timeout_s
        self._now_ns = now_ns or (lambda: 0)

    def send(self, cob_id: int, data: bytes = b"", remote: bool = False) -> None:
        self.port.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, is_remote_frame=remote,
                                   timestamp=self._now_ns() / 1e9))

    def nmt(self, command: int) -> None:
        self.send(E.COB_NMT, bytes([command, self.node_id]))

    def var(self, index: int, sub: int = 0):
        obj = self.od[index]
        return obj if not hasattr(obj, "subindices") else obj[sub]

    def wait_bootup(self, timeout_s: float):
        cob = E.COB_HEARTBEAT + self.node_id
        yield Wait(lambda m: m.arbitration_id == cob and bytes(m.data) == b"\x00", timeout_s,
                   f"no boot-up frame from CANopen node {self.node_id} within {timeout_s:.2f} s (is the device powered and on this bus?)")

    def _sdo_reply(self, index: int, sub: int):
        cob = E.COB_SDO_TX + self.node_id
        key = struct.pack("<HB", index, sub)
        msg = yield Wait(lambda m: m.arbitration_id == cob and len(m.data) == 8 and bytes(m.data[1:4]) == key,
                         self.sdo_timeout_s, f"node {self.node_id}: no SDO reply for 0x{index:04X}:{sub:02X} within {self.sdo_timeout_s * 1e3:.0f} ms")
        data = bytes(msg.data)
        if data[0] == 0x80:
            raise SdoAbort(self.node_id, index, sub, struct.unpack_from("<I", data, 4)[0])
        return data

    def request_download(self, index: int, sub: int, value) -> None:
        """Send an expedited download request (the value encoded by the OD's type, objects of <= 4 bytes) and do
        not wait for the reply: what `download` waits on, and all a driver that is ending can still do."""
        var = self.var(index, sub)
        problem = value_problem(var, value)
        if problem:   # never sent: a real drive would abort it, or take a value wrapped by the packing
            raise DeviceError(f"node {self.node_id}: {problem}")
        raw = var.encode_raw(value)
        if len(raw) > 4:
            raise DeviceError(f"0x{index:04X}:{sub:02X}: segmented download is not needed by the driver")
        cs = 0x23 | ((4 - len(raw)) << 2)
        self.send(E.COB_SDO_RX + self.node_id, struct.pack("<BHB", cs, index, sub) + raw.ljust(4, b"\x00"))

    def download(self, index: int, sub: int, value) -> None:
        """Write a value (encoded by the OD's type) with an expedited download (objects of <= 4 bytes)."""
        self.request_download(index, sub, value)
        reply = yield from self._sdo_reply(index, sub)
        if reply[0] != 0x60:
            raise DeviceError(f"node {self.node_id}: unexpected SDO reply {reply.hex()} to a download of 0x{index:04X}:{sub:02X}")

    def upload(self, index: int, sub: int = 0):
        """Read a value, decoded by the OD's type; expedited or segmented as the server chooses."""
        cob_rx = E.COB_SDO_RX + self.node_id
        self.send(cob_rx, struct.pack("<BHB", 0x40, index, sub) + b"\x00" * 4)
        reply = yield from self._sdo_reply(index, sub)
        cs = reply[0]
        if cs & 0xE0 != 0x40:
            raise DeviceError(f"node {self.node_id}: unexpected SDO reply {reply.hex()} to an upload of 0x{index:04X}:{sub:02X}")
        if cs & 0x02:  # expedited
            n = 4 - ((cs >> 2) & 3) if cs & 0x01 else 4
            raw = reply[4:4 + n]
        else:
            size = struct.unpack_from("<I", reply, 4)[0] if cs & 0x01 else None
            raw = b""
            toggle = 0
            cob_tx = E.COB_SDO_TX + self.node_id
            while True:
                self.send(cob_rx, bytes([0x60 | (toggle << 4)]) + b"\x00" * 7)
                seg = yield Wait(lambda m: m.arbitration_id == cob_tx and len(m.data) == 8, self.sdo_timeout_s,
                                 f"node {self.node_id}: segmented upload of 0x{index:04X}:{sub:02X} stalled")
                seg = bytes(seg.data)
                if seg[0] == 0x80:
                    raise SdoAbort(self.node_id, index, sub, struct.unpack_from("<I", seg, 4)[0])
                unused = (seg[0] >> 1) & 0x7
                raw += seg[1:8 - unused]
                if seg[0] & 0x01:
                    break
                toggle ^= 1
            if size is not None:
                raw = raw[:size]
        return self.var(index, sub).decode_raw(raw)
