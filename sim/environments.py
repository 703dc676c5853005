"""What the arm touches: the environments of the thesis's simulation studies, as the force the robot exerts on
them (tau_e of (2.4), f of (2.6)/(4.16)/(5.2)), in joint space or at the handle (task space).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np


class Environment(Protocol):
    space: str   # "joint" (tau_e on the joints) or "task" (force f at the handle)

    def force(self, t: float, q: np.ndarray, v: np.ndarray, a: np.ndarray, x: np.ndarray, x_dot: np.ndarray) -> np.ndarray:
        """The force the robot exerts on the environment (tau_e of (2.4), f of (2.6)/(4.16)/(5.2))."""


@dataclass
class FreeMotion:
    """No contact: tau_e = 0 (the first case of ch. 2 and ch. 3)."""
    n: int
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        return np.zeros(self.n)


@dataclass
class ConstantForce:
    """A constant interaction force on every joint (the second case of §2.4.2: 0.1; §3.3: 0.02 N m)."""
    value: float
    n: int
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        return np.full(self.n, self.value)


def limb_force(x: float, x_dot: float, x_h: float, t: float, c_h: float, k_h: float, d_x: float, d_v: float) -> float:
    """The human limb as the thesis's simulations write it (ch. 5-6): the force the robot exerts on the hand,
    f = C_h x' + K_h (x - x_h) + delta, delta = (d_x x + d_v x') / (1 + x^2 + x'^2 + t^2). (5.2) prints
    K_h (x_h - x), the opposite sign of the same model (core/conventions.py)."""
    delta = (d_x * x + d_v * x_dot) / (1 + x * x + x_dot * x_dot + t * t)
    return c_h * x_dot + k_h * (x - x_h) + delta


@dataclass
class HumanLimb:
    """The human limb of ch. 5 and ch. 6 acting at the handle: per task axis
    f = C_h x' + K_h (x - x_h(t)) - (b_x x - b_v x') / (1 + x^2 + x'^2 + t^2), the force the robot exerts on the
    hand (the thesis's simulation form; (5.2) prints K_h (x_h - x), the opposite sign of the same model).
    §5.4: C_h = 0.5, K_h = 11, b = (0.1, 0.1), x_h a circle of radius 0.1 m; §6.4: C_h = 1, K_h = 50,
    b = (0.4, 0.1), X axis only. `axes` lists the task axes the hand pushes along."""
    intention: Callable[[float], np.ndarray]
    c_h: float
    k_h: float
    b_x: float
    b_v: float
    axes: tuple[int, ...]
    n: int = 2
    space: str = "task"

    def force(self, t, q, v, a, x, x_dot):
        x_h = np.asarray(self.intention(t), float).tolist()
        x, x_dot = np.asarray(x, float).tolist(), np.asarray(x_dot, float).tolist()   # Python floats: cheaper arithmetic
        f = np.zeros(self.n)
        for ax in self.axes:
            f[ax] = limb_force(x[ax], x_dot[ax], x_h[ax], t, self.c_h, self.k_h, -self.b_x, self.b_v)
        return f


@dataclass
class MassDamperSpring:
    """The time-varying environment of §4.3 on every joint, (4.16) with x_E = 0:
    f = M_E q'' + C_E q' + G_E (q - x_E), M_E = 0.01 s, C_E = 0.1 s, G_E = 20 s with s = sin^2(pi t), all zero
    for t > t_release (the force drops to zero at t = 1 s)."""
    n: int
    m_e: float = 0.01
    c_e: float = 0.1
    g_e: float = 20.0
    t_release: float = 1.0
    x_e: tuple | None = None   # the environment's rest position (None: q = 0, as §4.3)
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        if t > self.t_release:
            return np.zeros(self.n)
        s = math.sin(math.pi * t) ** 2
        e = q if self.x_e is None else q - np.asarray(self.x_e, float)
        return s * (self.m_e * a + self.c_e * v + self.g_e * e)
