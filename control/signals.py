"""Small signal functions the laws share."""
from __future__ import annotations

import math

import numpy as np


def smooth_sign(v, eps):
    """The smooth threshold function in place of sgn(v) (Remarks 16, 29): tanh(v / eps); eps <= 0 gives sgn(v).
    Scalars or arrays; eps may be an array of positive layer widths."""
    if np.ndim(eps) == 0 and eps <= 0:
        return np.sign(v) if np.ndim(v) else float(np.sign(v))
    if np.ndim(v) == 0 and np.ndim(eps) == 0:
        return math.tanh(v / eps)
    return np.tanh(np.asarray(v) / eps)


def low_pass(y: float, u: float, hz: float, dt: float) -> float:
    """One step of a first-order low-pass at `hz` (pass-through for hz <= 0)."""
    if hz <= 0:
        return u
    return y + (1 - math.exp(-2 * math.pi * hz * dt)) * (u - y)
