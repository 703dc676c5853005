"""Emulated ATI Mini40 on the F/T CAN OEM board (NETCANOEM protocol, ../shared/reference/ati.md §1A).

The transducer: six strain gauges driven by the true wrench at the sensor site through the inverse of a full,
coupled 6x6 calibration matrix, gauge offsets, Gaussian noise at the measured static levels of a SI-40-2
(ati.md §2, NI DAQ at 1 kHz), 16-bit quantization and clipping at the gauge ADC.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import can
import numpy as np

from rig import ati as A


@dataclass(frozen=True)
class Calibration:
    """One calibration of the Mini40: rated ranges (ati.md §2) and counts per unit (1e6: a real NETCANOEM dump)."""
    name: str = "SI-40-2"
    rated: tuple = (40.0, 40.0, 120.0, 2.0, 2.0, 2.0)           # N, N, N, N m, N m, N m
    noise_std: tuple = (0.015, 0.014, 0.028, 0.0004, 0.0006, 0.0003)  # measured static noise (ati.md §2)
    counts_per_force: int = 1_000_000
    counts_per_torque: int = 1_000_000
    gauge_counts_at_rated: float = 20000.0  # gauge excursion of a rated single-axis load [assumed]
    seed: int = 40_2

    def matrix(self) -> np.ndarray:
        """Calibration matrix M (wrench counts = M @ gauges): coupled through a fixed orthogonal mixing."""
        rng = np.random.default_rng(self.seed)
        q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        cpu = np.array([self.counts_per_force] * 3 + [self.counts_per_torque] * 3, dtype=float)
        scale = np.array(self.rated) * cpu / self.gauge_counts_at_rated
        return (np.diag(scale) @ q.T).astype(np.float32).astype(np.float64)  # the board stores float32


class AtiNetCanOem:
    """The board: answers requests on (base_id << 4) | opcode after `turnaround_s`."""

    def __init__(self, calibration: Calibration = Calibration(), base_id: int = A.DEFAULT_BASE_ID,
                 serial: str = "FT40002", firmware=(3, 8, 2), turnaround_s: float = 150e-6):
        self.cal = calibration
        self.base_id = base_id
        self.serial = serial.ljust(8)[:8]
        self.firmware = firmware
        self.turnaround_ns = int(turnaround_s * 1e9)  # [assumed: no figure in the reference notes]
        self.M = calibration.matrix()
        self.M_inv = np.linalg.inv(self.M)
        self.cpu = np.array([calibration.counts_per_force] * 3 + [calibration.counts_per_torque] * 3, dtype=float)
        self.noise_std = np.array(calibration.noise_std)
        self.status = 0
        self.offsets = None
        self.requests = 0

    def attach(self, ctx, port, wrench_source) -> None:
        """`wrench_source()` returns the true wrench (tool on sensor, sensor frame) at the time of the call."""
        self.ctx = ctx
        self.port = port
        self.wrench_source = wrench_source
        self.rng = ctx.rng(f"ati-{self.base_id}")
        self.offsets = self.rng.integers(-3000, 3000, size=6).astype(float)
        port.on_frame(self.on_frame)

    def gauges(self, wrench: np.ndarray) -> np.ndarray:
        """Raw gauge counts for a wrench in SI: offsets + M^-1 (cpu * (w + noise)), quantized and clipped to int16."""
        noisy = wrench + self.rng.normal(size=6) * self.noise_std
        sg = self.offsets + self.M_inv @ (self.cpu * noisy)
        return np.clip(np.rint(sg), -32768, 32767).astype(int)

    def _reply(self, opcode: int, data: bytes) -> None:
        self.port.send(can.Message(arbitration_id=A.can_id(self.base_id, opcode), data=data, is_extended_id=False,
                                   timestamp=self.ctx.now_ns() / 1e9))

    def _later(self, frames: list[tuple[int, bytes]]) -> None:
        def send():
            for op, data in frames:
                self._reply(op, data)
        self.ctx.call_at(self.ctx.now_ns() + self.turnaround_ns, send)

    def on_frame(self, msg: can.Message) -> None:
        op = A.opcode_of(self.base_id, msg.arbitration_id)
        if op is None or msg.is_remote_frame:
            return
        data = bytes(msg.data)
        self.requests += 1
        if op == A.READ_SG and len(data) == 0:
            sg = self.gauges(np.asarray(self.wrench_source(), dtype=float))
            self._later([(A.READ_SG, A.SG_A.pack(self.status, sg[0], sg[2], sg[4])),
                         (A.READ_SG_B, A.SG_B.pack(sg[1], sg[3], sg[5]))])
        elif op == A.READ_MATRIX and len(data) == 1 and data[0] < 6:
            row = self.M[data[0]]
            self._later([(A.READ_MATRIX + k, A.MATRIX_FRAME.pack(row[2 * k], row[2 * k + 1])) for k in range(3)])
        elif op == A.READ_SERIALNR and not data:
            self._later([(A.READ_SERIALNR, self.serial.encode("ascii"))])
        elif op == A.READ_COUNTSPERU and not data:
            self._later([(A.READ_COUNTSPERU, A.COUNTS.pack(self.cal.counts_per_force, self.cal.counts_per_torque))])
        elif op == A.READ_UNITCODE and not data:
            self._later([(A.READ_UNITCODE, bytes([A.UNIT_FORCE_N, A.UNIT_TORQUE_NM]))])
        elif op == A.READ_FIRMWARE and not data:
            self._later([(A.READ_FIRMWARE, A.FIRMWARE.pack(*self.firmware))])
        elif op == A.SET_CALIB and len(data) == 1:
            self._later([(A.SET_CALIB, bytes([0]))])  # one calibration loaded: index 0 stays active
        elif op == A.RESET and not data:
            self.status = 0
        # anything else (including the board's own reply ids seen on the bus) is not a request

