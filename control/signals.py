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


def min_jerk(t, t_f: float = 1.0):
    """The minimum-jerk profile p = 10 s^3 - 15 s^4 + 6 s^5, s = t / t_f clipped to [0, 1], and its first two time
    derivatives: the thesis's rest trajectory (2.64), (3.30), and the usual model of a voluntary point-to-point
    hand movement (Flash and Hogan 1985). Scalars or arrays."""
    s = np.clip(np.asarray(t, float) / t_f, 0.0, 1.0)
    p = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    dp = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / t_f
    ddp = (60 * s - 180 * s ** 2 + 120 * s ** 3) / t_f ** 2
    return p, dp, ddp


def norm(x: np.ndarray) -> float:
    """The Euclidean (Frobenius) norm, computed as np.linalg.norm(x) computes it, sqrt(x . x) over x in memory order,
    so the same float, without its dispatch (~1 us instead of ~5 us on the laws' short vectors, every sample)."""
    x = x.ravel(order="K")
    return math.sqrt(x.dot(x))


def spectral_norm_sq(a: np.ndarray) -> float:
    """||A||_2^2, the largest eigenvalue of A A^T. For two rows (or two columns: the 2-DOF arm's regressors,
    Jacobians and the ch. 2-3 bound matrices, every sample) in closed form from the 2x2 Gram matrix
    [[p, r], [r, s]]: (p + s) / 2 + sqrt(((p - s) / 2)^2 + r^2), ~20x cheaper than the SVD np.linalg.norm(A, 2)
    runs, and equal to it to rounding (both terms are >= 0: no cancellation); any other shape through the SVD."""
    if a.ndim == 2 and 2 in a.shape:
        u, w = (a[0], a[1]) if a.shape[0] == 2 else (a[:, 0], a[:, 1])
        p, s, r = float(u @ u), float(w @ w), float(u @ w)
        h = 0.5 * (p - s)
        return 0.5 * (p + s) + math.sqrt(h * h + r * r)
    return float(np.linalg.norm(a, 2)) ** 2


def spectral_norm(a: np.ndarray) -> float:
    """||A||_2 (see spectral_norm_sq)."""
    return math.sqrt(spectral_norm_sq(a))
