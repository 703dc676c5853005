"""Impedance learning (thesis ch. 4) in the two-loop framework of Fig. 4.1, in joint space as the PUMA560
study of §4.3 runs it (one impedance model per joint).

Outer loop: the target impedance (4.1) M_x (q_0'' - q_d'') + C_x (q_0' - q_d') + G_x (q_0 - q_d) = f gives the
virtual desired trajectory q_d from the task trajectory q_0 and the measured force f; C_x^k(t), G_x^k(t) are
learned across iterations by gradient following with the betterment estimate of the gradient (4.25):
    C_x^k = C_x^{k-1} - alpha beta_C e_x' (o' - o_d'),   G_x^k = G_x^{k-1} - alpha beta_G e_x (o' - o_d'),
with o = C(t) [x, x', integral f]^T (4.21), o_d = C(t) [x_0, x_0', integral f_d]^T.
Choices:
- e_x = x_0 - x of (4.15) is the error of (4.1)'s own trajectory, q_0 - q_d: (4.15) is the sensitivity of (4.1),
  and in the two-loop framework the x of (4.1) is the outer loop's output ("q_d = integral J^-1 x' where x is
  obtained from (4.1)", §4.2), which the inner loop tracks (Theorem 5). The measured q_0 - q also carries the
  inner loop's tracking error (on the PUMA560 its Coulomb friction over K_P: ~0.03 rad on joint 1, ten times
  (4.1)'s deflection); fed into (4.25) as c_1 e_x'^2 >= 0 it raised C_x whatever C(t) asked for (measured,
  C = [3, 0, 1]: C_x 10.1 -> 10.8 in contact where the thesis has it fall) and it brings velocity noise in on the
  rig. The cost Upsilon is reported on the measured motion, the performance the learning is for.
- From (4.18)-(4.22) as printed, o' - o_d' = -c_1 e_x' - c_2 e_x'' + c_3 (f - f_d) (position enters o with a plus
  sign); the text's cost ||50 e_x - integral e_f|| flips the sign of the tracking term. We follow the derivation
  (`tracking_sign = -1`; +1 gives the text's sign) and report the cost
  Upsilon = |-c_1 e_x - c_2 e_x' + c_3 integral (f - f_d)| per sample, e_x = q_0 - q measured.
M_x is fixed to the apparent inertia: diag M(q(0)) (§4.3 "equal to the apparent inertia").

Inner loop (4.26)-(4.28): tau = K_P Sin(e) + K_D e' - K_s_hat sgn(y) + f with e = q_d - q, y = -e' - mu Sin(e)
(4.8), k_hat' = S_1^-1 [y_i sgn(y_i)] (4.28). Choices: mu = 1 (the thesis requires only mu > 0); sgn is the
smooth tanh(y / 0.01) (Remark 16), since the discontinuous law chatters at 1 kHz; k_hat carries over from
trial to trial; C_x, G_x are projected to >= 0 (a negative damping or stiffness is not an impedance).
Defaults §4.3: K_P = diag[1000, 100, 100, 10, 10, 10], K_D = diag[50, 10, 10, 1, 1, 1],
S_1 = diag[0.2, 0.02, 0.04, 0.2, 0.2, 0.2], C_x^0 = G_x^0 = 10, alpha beta_C = alpha beta_G = 20, t_f = 5 s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control import model as cm
from control.laws import betterment_update
from control.signals import norm, smooth_sign


def sat_sin(e: np.ndarray) -> np.ndarray:
    """Sin(e) of (4.7): sin(e) for |e| < pi/2, saturated at +-1 beyond."""
    return np.sin(np.minimum(np.maximum(e, -_HALF_PI), _HALF_PI))   # np.clip's values, without its wrapper's cost


_HALF_PI = math.pi / 2


def puma_task_trajectory(n: int, dt: float, t_f: float = 5.0, nv: int = 6):
    """q_0 of §4.3 for every joint: 12 s^5 - 30 s^4 + 20 s^3, s = t / t_f (from 0 to 2 rad in t_f)."""
    t = np.arange(n) * dt
    s = np.clip(t / t_f, 0, 1)
    q = 12 * s ** 5 - 30 * s ** 4 + 20 * s ** 3
    dq = (60 * s ** 4 - 120 * s ** 3 + 60 * s ** 2) / t_f
    ddq = (240 * s ** 3 - 360 * s ** 2 + 120 * s) / t_f ** 2
    return (np.repeat(q[:, None], nv, 1), np.repeat(dq[:, None], nv, 1), np.repeat(ddq[:, None], nv, 1))


@dataclass
class ImpedanceLearningData:
    """What law 5 learns and integrates while it runs: the impedance tables C_x^k(t), G_x^k(t) of (4.25), the inner
    loop's gains k_hat of (4.28) (both carried from trial to trial), and this trial's q_d, q_d', the force
    integral and the cost."""
    C: np.ndarray | None = None
    G: np.ndarray | None = None
    k_hat: np.ndarray | None = None
    q_d: np.ndarray | None = None
    dq_d: np.ndarray | None = None
    f_int: np.ndarray | None = None
    cost: np.ndarray | None = None


class ImpedanceLearning:
    """Law 5: impedance learning (4.25) with the adaptive PD-like inner loop (4.26)-(4.28), Fig. 4.1. Its attributes
    are its parameters; what it learns is in `data` (ImpedanceLearningData)."""
    name = "impedance_learning"

    def __init__(self, rm: cm.RobotModel, q0, dq0, ddq0, cost=(50.0, 0.0, 1.0), f_d: float = 0.0,
                 k_p=(1000, 100, 100, 10, 10, 10), k_d=(50, 10, 10, 1, 1, 1), s_1=(0.2, 0.02, 0.04, 0.2, 0.2, 0.2),
                 c_init: float = 10.0, g_init: float = 10.0, ab_c: float = 20.0, ab_g: float = 20.0, mu: float = 1.0,
                 sign_eps: float = 0.01, q_start=None):
        self.rm = rm
        self.q0, self.dq0, self.ddq0 = q0, dq0, ddq0
        self.c = np.asarray(cost, float)
        if self.c.shape != (3,):
            raise ValueError(f"cost C(t) must have three weights [position, velocity, force integral], got {cost}")
        self.f_d = f_d
        self.k_p, self.k_d = np.asarray(k_p, float), np.asarray(k_d, float)
        self.s_inv = 1.0 / np.asarray(s_1, float)
        self.c_init, self.g_init, self.ab_c, self.ab_g = c_init, g_init, ab_c, ab_g
        self.mu, self.sign_eps = mu, sign_eps
        self.dead_zone = 0.0   # rad/s: the k_hat update (4.28) sees |y| less this (0: the thesis's law)
        self.layer_mu = None   # widen the smooth sgn's layer with k_hat (see step); None: fixed at sign_eps
        self.tracking_sign = -1.0
        d = rm.data()
        q_start = np.zeros(rm.nv) if q_start is None else np.asarray(q_start, float)
        self.m_x = np.diag(cm.mass_matrix(rm, d, q_start)).copy()
        self.data = ImpedanceLearningData()
        self.log = {}

    @property
    def cost(self) -> tuple:
        """C(t) = [c_1, c_2, c_3] of the cost (4.20): position, velocity, force integral."""
        return tuple(float(x) for x in self.c)

    @cost.setter
    def cost(self, value) -> None:
        c = np.asarray(value, float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"cost C(t) must have three weights [position, velocity, force integral], got {value}")
        self.c = c

    def reset(self, data: ImpedanceLearningData | None = None) -> None:
        """Forget everything learned (or start from `data`, a snapshot)."""
        self.data = ImpedanceLearningData() if data is None else data

    @property
    def velocity_gain(self):
        return self.k_d

    def start_trial(self, k, n_steps, dt):
        nv = self.rm.nv
        if n_steps > len(self.q0):
            raise ValueError(f"{self.name}: {n_steps} samples but the task trajectory has {len(self.q0)}")
        d = self.data
        if d.C is None:
            d.C = np.full((n_steps, nv), self.c_init)
            d.G = np.full((n_steps, nv), self.g_init)
            d.k_hat = np.zeros(nv)   # the inner loop's adaptive gains carry over from trial to trial
        self.dt = dt
        d.q_d = self.q0[0].copy()
        d.dq_d = self.dq0[0].copy()
        d.f_int = np.zeros(nv)
        d.cost = np.zeros(n_steps)

    def end_trial(self):
        pass

    def step(self, obs):
        d = self.data
        i, dt = obs.i, self.dt
        q0, dq0, ddq0 = self.q0[i], self.dq0[i], self.ddq0[i]
        f = obs.f
        # learning (4.25) at this sample from (4.1)'s own error (module docstring); the cost on the measured motion
        e_x, de_x = q0 - d.q_d, dq0 - d.dq_d
        d.f_int += (f - self.f_d) * dt
        d.cost[i] = norm(-self.c[0] * (q0 - obs.q) - self.c[1] * (dq0 - obs.v) + self.c[2] * d.f_int)
        C, G = d.C[i], d.G[i]
        # outer loop: integrate the impedance model (4.1) for q_d with this trial's C_x^k(t), G_x^k(t)
        dd_qd = ddq0 + (C * (dq0 - d.dq_d) + G * (q0 - d.q_d) - f) / self.m_x
        d.dq_d = d.dq_d + dt * dd_qd
        d.q_d = d.q_d + dt * d.dq_d
        # inner loop (4.26)-(4.28)
        e, de = d.q_d - obs.q, d.dq_d - obs.v
        sin_e = sat_sin(e)
        y = -de - self.mu * sin_e
        eps = self.sign_eps
        if self.layer_mu is not None and eps > 0:
            # the switching term's slope k_hat / eps acts as velocity feedback on the sampled loop: kept within
            # layer_mu x the bound 2 M / dt (M: the apparent inertia m_x), as control.learning's sgn does
            eps = np.maximum(eps, d.k_hat * dt / (self.layer_mu * 2.0 * self.m_x))
        sg = smooth_sign(y, eps)
        tau = self.k_p * sin_e + self.k_d * de - d.k_hat * sg + f
        # (4.28); with dead_zone > 0 the dead-zone modification: y sgn(y) >= 0 rectifies measurement noise
        y_l = np.sign(y) * np.maximum(np.abs(y) - self.dead_zone, 0.0) if self.dead_zone != 0.0 else y
        d.k_hat += dt * self.s_inv * (y_l * sg)
        # the table update for the next iteration
        betterment_update(C, G, e_x, de_x, f, self.f_d, self.c, self.ab_c, self.ab_g, self.tracking_sign)
        self.log = {"C_x": C.copy(), "G_x": G.copy(), "cost": d.cost[i], "q_d": d.q_d.copy()}
        return tau
