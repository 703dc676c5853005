"""Host side of the ATI F/T CAN OEM board: read the calibration at start, poll gauges, convert to SI, bias.

Conversion as the open-source drivers do it (ati.md §1A, TRI): wrench = M (sg - bias) / counts_per_unit.
"""
from __future__ import annotations

import struct

import can
import numpy as np

from drivers.sequence import DeviceError, Wait
from rig import ati as A


class AtiBoard:
    """One board at `base_id` on a CAN port. Generators are used with `yield from` inside a Sequence."""

    def __init__(self, port, base_id: int = A.DEFAULT_BASE_ID, timeout_s: float = 0.1, now_ns=None):
        self.port = port
        self.base_id = base_id
        self.timeout_s = timeout_s
        self._now_ns = now_ns or (lambda: 0)
        self.matrix = None
        self.cpu = None
        self.serial = ""
        self.firmware = (0, 0, 0)
        self.bias = np.zeros(6)
        self._sg_a = None
        self.last_status = 0

    def request(self, opcode: int, data: bytes = b"") -> None:
        self.port.send(can.Message(arbitration_id=A.can_id(self.base_id, opcode), data=data, is_extended_id=False,
                                   timestamp=self._now_ns() / 1e9))

    def _reply(self, opcode: int, what: str):
        cob = A.can_id(self.base_id, opcode)
        msg = yield Wait(lambda m: m.arbitration_id == cob and not m.is_remote_frame and len(m.data) > 0, self.timeout_s,
                         f"no reply from the ATI F/T board (base id 0x{self.base_id:02X}) to {what} within {self.timeout_s * 1e3:.0f} ms (is it on this bus at this base id and bit rate?)")
        return bytes(msg.data)

    def read_calibration(self):
        """READ_SERIALNR, READ_FIRMWARE, READ_COUNTSPERU and the six rows of READ_MATRIX."""
        self.request(A.READ_SERIALNR)
        self.serial = (yield from self._reply(A.READ_SERIALNR, "READ_SERIALNR")).decode("ascii", "replace").strip()
        self.request(A.READ_FIRMWARE)
        self.firmware = A.FIRMWARE.unpack((yield from self._reply(A.READ_FIRMWARE, "READ_FIRMWARE"))[:4])
        self.request(A.READ_COUNTSPERU)
        cpf, cpt = A.COUNTS.unpack((yield from self._reply(A.READ_COUNTSPERU, "READ_COUNTSPERU"))[:8])
        if cpf == 0 or cpt == 0:
            raise DeviceError(f"ATI board reports zero counts per unit ({cpf}, {cpt}): bad active calibration")
        self.cpu = np.array([cpf] * 3 + [cpt] * 3, dtype=float)
        rows = []
        for row in range(6):
            self.request(A.READ_MATRIX, bytes([row]))
            vals = []
            for k in range(3):
                vals += A.MATRIX_FRAME.unpack((yield from self._reply(A.READ_MATRIX + k, f"READ_MATRIX row {row}"))[:8])
            rows.append(vals)
        self.matrix = np.array(rows, dtype=float)
        if not np.isfinite(self.matrix).all() or abs(np.linalg.det(self.matrix)) < 1e-30:
            raise DeviceError("ATI calibration matrix read over CAN is singular or not finite")

    # cyclic polling ------------------------------------------------------------------------------
    def poll(self) -> None:
        self._sg_a = None
        self.request(A.READ_SG)

    def on_frame(self, msg) -> np.ndarray | None:
        """Feed every frame; returns the six gauges (sg0..sg5) when both READ_SG frames have arrived."""
        op = A.opcode_of(self.base_id, msg.arbitration_id)
        if op == A.READ_SG and len(msg.data) == 8:
            self._sg_a = A.SG_A.unpack(bytes(msg.data))
        elif op == A.READ_SG_B and len(msg.data) == 6 and self._sg_a is not None:
            status, g0, g2, g4 = self._sg_a
            g1, g3, g5 = A.SG_B.unpack(bytes(msg.data))
            self._sg_a = None
            self.last_status = status
            return np.array([g0, g1, g2, g3, g4, g5], dtype=float)
        return None

    def wrench(self, gauges: np.ndarray) -> np.ndarray:
        return (self.matrix @ (gauges - self.bias)) / self.cpu
