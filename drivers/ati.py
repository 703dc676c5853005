"""Host side of the ATI F/T sensor on CAN: the F/T CAN OEM board (NETCANOEM) and the Net F/T box (docs/reference/ati.md §1A/§1B).

Both present the same surface to the driver: `start()` (a generator: identify, read or take the calibration),
`poll()` (one request per cycle), `on_frame(msg)` -> a raw reading when the reply is complete, `wrench(raw)`
-> the wrench in SI (N, N m), `bias` handling and `status`.
NETCANOEM conversion as the open-source drivers do it (TRI): wrench = M (sg - bias) / counts_per_unit, with the
unit codes of READ_UNITCODE converted to SI.
"""
from __future__ import annotations

import can
import numpy as np

from drivers.sequence import DeviceError, Wait
from devices import ati as A


class _Host:
    def __init__(self, port, timeout_s: float, now_ns):
        self.port = port
        self.timeout_s = timeout_s
        self._now_ns = now_ns or (lambda: 0)
        self.bias = np.zeros(6)
        self.last_status = 0

    def _send(self, cob: int, data: bytes) -> None:
        self.port.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False, timestamp=self._now_ns() / 1e9))

    def _wait(self, cob: int, what: str):
        msg = yield Wait(lambda m: m.arbitration_id == cob and not m.is_remote_frame and len(m.data) > 0, self.timeout_s,
                         f"no reply from the {self.product} (base 0x{self.base:02X}) to {what} within "
                         f"{self.timeout_s * 1e3:.0f} ms (is it on this bus at this base id and bit rate?)")
        return bytes(msg.data)

    def _adc_saturated(self) -> bool:
        return bool(self.last_status & (A.ST_ADC_TOO_HIGH | A.ST_ADC_TOO_LOW))

    def set_bias(self, raw_mean: np.ndarray) -> None:
        """Host-side bias: the mean raw reading of the unloaded sensor (the OEM board has none of its own)."""
        self.bias = np.asarray(raw_mean, dtype=float)


class AtiBoard(_Host):
    """One F/T CAN OEM board at `base_id`. Generators are used with `yield from` inside a Sequence."""
    product = "ATI F/T CAN OEM board"

    def __init__(self, port, base_id: int = A.DEFAULT_BASE_ID, calibration_index: int = 0, timeout_s: float = 0.1,
                 now_ns=None):
        super().__init__(port, timeout_s, now_ns)
        self.base = self.base_id = base_id
        self.calibration_index = calibration_index
        self.matrix = None
        self.cpu = None
        self.units = ("", "")
        self.serial = ""
        self.firmware = (0, 0, 0)
        self._sg_a = None

    def request(self, opcode: int, data: bytes = b"") -> None:
        self._send(A.can_id(self.base_id, opcode), data)

    def _reply(self, opcode: int, what: str):
        return (yield from self._wait(A.can_id(self.base_id, opcode), what))

    def start(self):
        """SET_CALIB, READ_SERIALNR, READ_FIRMWARE, READ_UNITCODE, READ_COUNTSPERU and the six READ_MATRIX rows."""
        self.request(A.SET_CALIB, bytes([self.calibration_index]))
        echo = (yield from self._reply(A.SET_CALIB, "SET_CALIB"))[0]
        if echo != self.calibration_index:
            raise DeviceError(f"ATI board activated calibration {echo}, asked for {self.calibration_index}")
        self.request(A.READ_SERIALNR)
        self.serial = (yield from self._reply(A.READ_SERIALNR, "READ_SERIALNR")).decode("ascii", "replace").strip()
        self.request(A.READ_FIRMWARE)
        self.firmware = A.FIRMWARE.unpack((yield from self._reply(A.READ_FIRMWARE, "READ_FIRMWARE"))[:4])
        self.request(A.READ_UNITCODE)
        fu, tu = (yield from self._reply(A.READ_UNITCODE, "READ_UNITCODE"))[:2]
        if fu not in A.FORCE_UNITS or tu not in A.TORQUE_UNITS:
            raise DeviceError(f"ATI calibration {self.calibration_index} has unit codes ({fu}, {tu}), not a known "
                              f"force/torque unit: bad active calibration")
        self.units = (A.FORCE_UNITS[fu][0], A.TORQUE_UNITS[tu][0])
        self.request(A.READ_COUNTSPERU)
        cpf, cpt = A.COUNTS.unpack((yield from self._reply(A.READ_COUNTSPERU, "READ_COUNTSPERU"))[:8])
        if cpf == 0 or cpt == 0:
            raise DeviceError(f"ATI board reports zero counts per unit ({cpf}, {cpt}): bad active calibration")
        # counts per SI unit: counts/unit divided by SI per unit
        self.cpu = np.array([cpf / A.FORCE_UNITS[fu][1]] * 3 + [cpt / A.TORQUE_UNITS[tu][1]] * 3)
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

    def describe(self) -> str:
        return (f"ATI board serial {self.serial!r} firmware {'.'.join(map(str, self.firmware))}, calibration "
                f"{self.calibration_index} in {self.units[0]}/{self.units[1]}")

    # cyclic ------------------------------------------------------------------------------------------------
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

    def saturated(self, raw: np.ndarray) -> bool:
        return self._adc_saturated() or bool((raw >= 32767).any() or (raw <= -32768).any())

    def wrench(self, raw: np.ndarray) -> np.ndarray:
        return (self.matrix @ (raw - self.bias)) / self.cpu


class NetFtBox(_Host):
    """The Net F/T box's CAN interface at `base`: calibrated counts (long or short). The driver biases on the
    host, as for the OEM board (an averaged bias; the box's own one-shot bias command is not used).

    Counts per unit are not readable over CAN (they are set on the box's web page): they are configuration.
    """
    product = "ATI Net F/T box"

    def __init__(self, port, base: int = A.DEFAULT_NETFT_BASE, counts_per_force: int = 1_000_000,
                 counts_per_torque: int = 1_000_000, short: bool = False, rated=None, timeout_s: float = 0.1,
                 now_ns=None):
        super().__init__(port, timeout_s, now_ns)
        self.base = base
        self.short = short
        self.cpu = np.array([counts_per_force] * 3 + [counts_per_torque] * 3, dtype=float)
        if short:
            if rated is None:
                raise ValueError("Net F/T short data needs the calibration's rated range for its 16-bit scaling")
            sf, st = A.netft_scale16(rated, counts_per_force, counts_per_torque)
            self.cpu = self.cpu / np.array([sf] * 3 + [st] * 3)
        self.sample = 0
        self._parts: dict[int, bytes] = {}

    def start(self):
        """The box has no identification over CAN: one reading proves it is there."""
        self.poll()
        frames = A.NETFT_SHORT_FRAMES if self.short else A.NETFT_LONG_FRAMES
        for k in frames:
            yield from self._wait(self.base + k, "a data request")

    def describe(self) -> str:
        return f"ATI Net F/T box at 0x{self.base:03X} ({'short' if self.short else 'long'} data)"

    def poll(self) -> None:
        self._parts = {}
        self._send(self.base, bytes([A.NETFT_SHORT if self.short else A.NETFT_LONG]))

    def on_frame(self, msg) -> np.ndarray | None:
        k = msg.arbitration_id - self.base
        frames = A.NETFT_SHORT_FRAMES if self.short else A.NETFT_LONG_FRAMES
        if k not in frames or len(msg.data) != 8:
            return None
        self._parts[k] = bytes(msg.data)
        if len(self._parts) < len(frames):
            return None
        p = self._parts
        self._parts = {}
        if self.short:
            fx, tx, fy, ty = A.NETFT_SHORT_4.unpack(p[5])
            fz, tz, status, sample = A.NETFT_SHORT_4.unpack(p[6])
            status &= 0xFFFF
        else:
            (fx, tx), (fy, ty), (fz, tz), (status, sample) = (A.NETFT_LONG_PAIR.unpack(p[i]) for i in (1, 2, 3, 4))
        self.last_status, self.sample = status, sample
        return np.array([fx, fy, fz, tx, ty, tz], dtype=float)

    def saturated(self, raw: np.ndarray) -> bool:
        return self._adc_saturated() or (self.short and bool((np.abs(raw) >= 32767).any()))

    def wrench(self, raw: np.ndarray) -> np.ndarray:
        return (raw - self.bias) / self.cpu
