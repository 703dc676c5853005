"""The F/T processing chain between the board's reading and the published wrench: checks, tool gravity
compensation, the frame transform to the control frame and a configurable filter chain.

Order: SI wrench (drivers/ati.py) -> saturation / overload / status flags (never clipped silently) -> tool
gravity compensation in the sensor frame -> control frame -> filters. A model (`FtConfig`) and plain state
(`FtChain`), as the rest of the driver.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from devices import ati as A
from core import msgs

GRAVITY = np.array([0.0, 0.0, -9.81])


def rotation_rpy(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rotation_axis_angle(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def transform_wrench(w: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A wrench given at frame S, expressed at frame C where S's origin is at p (in C) and R = R_CS."""
    f = R @ w[:3]
    return np.concatenate([f, R @ w[3:] + np.cross(p, f)])


def tool_gravity_wrench(mass: float, com, R_world_sensor: np.ndarray) -> np.ndarray:
    """The wrench the tool's weight applies to the sensor, in the sensor frame (ATI convention: tool on sensor)."""
    f = R_world_sensor.T @ (mass * GRAVITY)
    return np.concatenate([f, np.cross(np.asarray(com, dtype=float), f)])


# ---- filters --------------------------------------------------------------------------------------------
class LowPass:
    """Butterworth low-pass per axis, order 1 or 2, bilinear transform with pre-warping at the cut-off."""

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 2):
        if not 0 < cutoff_hz < rate_hz / 2:
            raise ValueError(f"low-pass cut-off {cutoff_hz} Hz must be between 0 and half the {rate_hz:g} Hz rate")
        if order not in (1, 2):
            raise ValueError(f"low-pass order must be 1 or 2, got {order}")
        k = math.tan(math.pi * cutoff_hz / rate_hz)
        if order == 1:
            self.b = np.array([k, k, 0.0]) / (1 + k)
            self.a = np.array([1.0, (k - 1) / (1 + k), 0.0])
        else:
            q = 1 / math.sqrt(2)
            norm = 1 / (1 + k / q + k * k)
            self.b = np.array([k * k, 2 * k * k, k * k]) * norm
            self.a = np.array([1.0, 2 * (k * k - 1) * norm, (1 - k / q + k * k) * norm])
        self.cutoff_hz, self.rate_hz, self.order = cutoff_hz, rate_hz, order
        self.x = self.y = None

    def gain(self, f_hz: float) -> float:
        """|H(e^jw)| at f_hz: the design the tests compare the measured attenuation with."""
        z = np.exp(-1j * 2 * math.pi * f_hz / self.rate_hz)
        return float(abs((self.b[0] + self.b[1] * z + self.b[2] * z * z) / (1 + self.a[1] * z + self.a[2] * z * z)))

    def __call__(self, w: np.ndarray) -> np.ndarray:
        if self.x is None:  # start at rest on the first sample (no start-up transient from zero)
            self.x = [w, w]
            self.y = [w, w]
        y = self.b[0] * w + self.b[1] * self.x[0] + self.b[2] * self.x[1] - self.a[1] * self.y[0] - self.a[2] * self.y[1]
        self.x = [w, self.x[0]]
        self.y = [y, self.y[0]]
        return y


class MovingMean:
    def __init__(self, n: int):
        if n < 1:
            raise ValueError(f"moving mean over n >= 1 samples, got {n}")
        self.n = n
        self.buf: list[np.ndarray] = []

    def gain(self, f_hz: float, rate_hz: float) -> float:
        w = 2 * math.pi * f_hz / rate_hz
        return 1.0 if w == 0 else abs(math.sin(self.n * w / 2) / (self.n * math.sin(w / 2)))

    def __call__(self, w: np.ndarray) -> np.ndarray:
        self.buf.append(w)
        if len(self.buf) > self.n:
            self.buf.pop(0)
        return np.mean(self.buf, axis=0)


class DeadBand:
    """Zero inside the band, shifted by it outside (continuous, so no step at the band's edge)."""

    def __init__(self, force: float, torque: float):
        if force < 0 or torque < 0:
            raise ValueError("dead-band widths must be >= 0")
        self.band = np.array([force] * 3 + [torque] * 3)

    def __call__(self, w: np.ndarray) -> np.ndarray:
        return np.sign(w) * np.maximum(np.abs(w) - self.band, 0.0)


def make_filter(spec: dict, rate_hz: float):
    kind = spec.get("type")
    args = {k: v for k, v in spec.items() if k != "type"}
    try:
        if kind == "lowpass":
            return LowPass(rate_hz=rate_hz, **args)
        if kind == "moving_mean":
            return MovingMean(**args)
        if kind == "deadband":
            return DeadBand(**args)
    except TypeError as exc:
        raise ValueError(f"filter {spec}: {exc}") from None
    raise ValueError(f"filter type {kind!r} is not one of lowpass, moving_mean, deadband")


# ---- configuration and chain ---------------------------------------------------------------------------
@dataclass
class FtConfig(A.FtBoard):
    """The [driver.ft] table: the board on the bus (devices.ati.FtBoard: product, base id, calibration) and the
    host's processing of its readings: bias, tool, frames and filters."""
    bias_at_start: bool = True           # take the host-side bias before the first published wrench
    bias_samples: int = 200              # readings averaged into a bias
    reply_timeout_s: float = 0.1         # s: a board that does not answer this long is lost
    tool_mass: float = 0.0               # kg: gravity compensation of what is mounted on the sensor
    tool_com: tuple = (0.0, 0.0, 0.0)    # m, in the sensor frame
    mount_rpy: tuple = (0.0, 0.0, 0.0)   # sensor frame in the world at joint angle 0 (for gravity)
    joint_axis: tuple = (0.0, 0.0, 1.0)  # world axis the sensor turns about with the joint
    control_frame: str = ""              # "" : publish in the sensor frame
    control_rpy: tuple = (0.0, 0.0, 0.0)  # R_CS
    control_xyz: tuple = (0.0, 0.0, 0.0)  # sensor origin in the control frame, m
    filters: list = field(default_factory=list)  # e.g. [{type = "lowpass", cutoff_hz = 100, order = 2}]

    def __post_init__(self):
        super().__post_init__()
        for spec in self.filters:
            make_filter(spec, 1000.0)  # reject a bad filter at load time

    @property
    def rated(self) -> np.ndarray:
        return np.array(A.MINI40[self.calibration].rated)


class FtChain:
    """Per-sample processing: flags, gravity compensation, frame, filters (state: the filters and the bias pose)."""

    def __init__(self, cfg: FtConfig, rate_hz: float):
        self.cfg = cfg
        self.filters = [make_filter(spec, rate_hz) for spec in cfg.filters]
        self.R_mount = rotation_rpy(cfg.mount_rpy)
        self.R_control = rotation_rpy(cfg.control_rpy)
        self.p_control = np.array(cfg.control_xyz, dtype=float)
        self.rated = cfg.rated
        self.bias_angle: float | None = None   # joint angle the bias was taken at (its tool weight is in it)

    def R_world_sensor(self, q: float) -> np.ndarray:
        return rotation_axis_angle(self.cfg.joint_axis, q) @ self.R_mount

    def gravity(self, q: float) -> np.ndarray:
        return tool_gravity_wrench(self.cfg.tool_mass, self.cfg.tool_com, self.R_world_sensor(q))

    def flags(self, w_sensor: np.ndarray, saturated: bool, status: int) -> int:
        f = 0
        if saturated:
            f |= msgs.FLAG_FT_SATURATED
        if (np.abs(w_sensor) > self.rated).any():
            f |= msgs.FLAG_FT_OVERLOAD
        if status & ~(A.ST_ADC_TOO_HIGH | A.ST_ADC_TOO_LOW | A.ST_ANY_ERROR):
            f |= msgs.FLAG_FT_STATUS_ERROR
        if self.bias_angle is None and self.cfg.bias_at_start:
            f |= msgs.FLAG_FT_UNBIASED
        return f

    def __call__(self, w_sensor: np.ndarray, q: float) -> np.ndarray:
        """The wrench to publish from the board's (biased) wrench in the sensor frame at joint angle q."""
        w = w_sensor
        if self.cfg.tool_mass:
            # the bias removed the tool's weight at the bias pose: put that back, take today's off
            w = w + (self.gravity(self.bias_angle) if self.bias_angle is not None else 0.0) - self.gravity(q)
        if self.cfg.control_frame:
            w = transform_wrench(w, self.R_control, self.p_control)
        for flt in self.filters:
            w = flt(w)
        return w
