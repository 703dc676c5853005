"""Small signal functions the laws share."""
from __future__ import annotations

import math

import numpy as np


def smooth_sign(v, eps):
    """The smooth threshold function in place of sgn(v) (Remarks 16, 29): tanh(v / eps); eps <= 0 gives sgn(v).
    Scalars or arrays; eps may be an array of positive layer widths. (Called every sample: type tests, not
    np.ndim, keep the scalar case cheap.)"""
    if isinstance(v, float) and isinstance(eps, float):
        if eps > 0:
            return math.tanh(v / eps)
        return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
    if not isinstance(eps, np.ndarray) and eps <= 0:
        return np.sign(v)
    return np.tanh(np.asarray(v) / eps)


def low_pass(y: float, u: float, hz: float, dt: float) -> float:
    """One step of a first-order low-pass at `hz` (pass-through for hz <= 0)."""
    if hz <= 0:
        return u
    return y + (1 - math.exp(-2 * math.pi * hz * dt)) * (u - y)
