"""Sampled-data stability limits of the thesis's laws, and the guard that refuses a configuration beyond them.

The thesis proves its laws in continuous time, where any positive gain converges (Theorems 1-9). Sampled at dt,
each law's fastest loop is, about its equilibrium, one of two discrete forms (derivations in docs/stability.md):

- first order, explicit Euler with d samples between a measurement and the command it causes:
  x(k+1) = x(k) - a dt x(k-d), a (1/s) the loop's gain. It converges iff 0 < a dt < 2 sin(pi / (2 (2 d + 1))):
  2 without delay, 1 with the rig's sample of delay, 0.618 with two (`euler_bound`);
- the critically damped second-order derivative filter of the inner loops (control/arm.py DerivativeFilter),
  semi-implicit Euler: converges iff w dt < 2 (sqrt 2 - 1) = 0.828 (`FILTER_BOUND`).

An outer integrator closed through a position loop that lags (ch. 6's intention estimate on the position-based arm
of Fig. 6.1) meets a continuous-time limit long before its sampled one: L(s) = a G(s) / s converges iff a < a_max =
w_c / |G(j w_c)| at the phase crossover w_c (`through_position_loop`).

A `Loop` names one loop of a law with its gain a and its bound; `refuse` raises the one-line error for the first
loop at or beyond its bound.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

FILTER_BOUND = 2.0 * (math.sqrt(2.0) - 1.0)   # w dt of the semi-implicit critically damped filter


def euler_bound(delay: int = 0) -> float:
    """The largest a dt for which x(k+1) = x(k) - a dt x(k - delay) converges: 2 sin(pi / (2 (2 delay + 1)))."""
    if delay < 0:
        raise ValueError(f"a delay is a number of samples >= 0, got {delay}")
    return 2.0 * math.sin(math.pi / (2.0 * (2 * delay + 1)))


@dataclass(frozen=True)
class Loop:
    """One sampled loop of a law: its name, the equation it comes from, its gain a (1/s; for "periodic" the
    dimensionless gamma K_h per period), the product a dt it runs at and the bound of that product, the
    parameter to lower and what the continuous-time theorem says."""
    law: str
    name: str
    equation: str
    gain: float
    dt: float
    bound: float
    parameter: str
    theorem: str
    dimensionless: bool = False     # `gain` is already the loop's product (per period of (6.14), or a capped rate)
    quantity: str = "a dt"       # what the product is called

    @property
    def product(self) -> float:
        return self.gain if self.dimensionless else self.gain * self.dt

    @property
    def margin(self) -> float:
        """bound / (a dt): above 1 the loop converges."""
        return math.inf if self.product <= 0 else self.bound / self.product

    @property
    def stable(self) -> bool:
        return math.isfinite(self.product) and self.product < self.bound


def first_order(law: str, name: str, equation: str, gain: float, dt: float, delay: int, parameter: str,
                theorem: str) -> Loop:
    """The explicit-Euler loop x(k+1) = x(k) - gain dt x(k - delay)."""
    return Loop(law, name, equation, float(gain), dt, euler_bound(delay), parameter, theorem)


def derivative_filter(law: str, w: float, dt: float) -> Loop:
    """The inner loop's second-order filter of bandwidth w (rad/s), semi-implicit Euler."""
    return Loop(law, "derivative filter of q_d / x_0", "control/arm.py DerivativeFilter", float(w), dt, FILTER_BOUND,
                "its bandwidth w", "none (a filter of the implementation)")


def periodic(law: str, gamma: float, k_h: float) -> Loop:
    """(6.14) per period against a limb of stiffness K_h: f shrinks by |1 - gamma K_h| (control/laws.py)."""
    return Loop(law, "periodic table against the limb", "(6.14)", float(gamma * k_h), 1.0, 2.0, "gamma",
                "Theorem 8: any gamma > 0", dimensionless=True, quantity="gamma K_h")


def oscillator(law: str, name: str, equation: str, omega: float, dt: float, parameter: str, theorem: str) -> Loop:
    """A stiffness loop q'' = -omega^2 q with its damping integrated implicitly (the fast path's simulator, semi-implicit
    Euler): converges iff omega dt < 2."""
    return Loop(law, name, equation, float(omega), dt, 2.0, parameter, theorem)


def capped_rate(law: str, mu: float) -> Loop:
    """The iterative laws' learning rates, capped sample by sample at mu times the bound g dt / (m_min + dt K) < 2
    (control/learning.py rate_scale): the product is 2 mu."""
    return Loop(law, "pointwise learning rates, capped", "rate_scale of (2.26), (2.48), (3.10)", 2.0 * float(mu), 1.0,
                2.0, "mu", "Theorems 1, 2, 4: any positive rates", dimensionless=True, quantity="2 mu")


def phase_crossover_gain(G: Callable[[np.ndarray], np.ndarray]) -> tuple[float, float]:
    """(a_max, w_c) of L(s) = a G(s) / s: w_c the first frequency (rad/s) where L's phase reaches -180 deg, a_max =
    w_c / |G(j w_c)| (the gain margin of the integrator); (inf, inf) when the phase never gets there."""
    w = np.logspace(-2, 5, 20001)
    phase = np.unwrap(np.angle(G(1j * w))) - math.pi / 2
    k = int(np.argmax(phase <= -math.pi))
    if phase[k] > -math.pi:
        return math.inf, math.inf
    lo, hi = w[max(k - 1, 0)], w[k]
    for _ in range(60):           # bisection between the grid points around the crossover, where G's phase is
        mid = math.sqrt(lo * hi)  # near -90 deg: np.angle needs no unwrapping there
        p = float(np.angle(G(1j * np.array([mid])))[0]) - math.pi / 2
        lo, hi = (mid, hi) if p > -math.pi else (lo, mid)
    return hi / float(abs(G(1j * np.array([hi]))[0])), hi


def through_position_loop(law: str, name: str, equation: str, a: float, G, parameter: str, theorem: str) -> Loop:
    """An outer integrator x_h_hat' = -gamma f of loop gain a (1/s) that moves the robot through a position loop of
    transfer G(s) (position over demand, delay included): stable iff a < a_max (phase_crossover_gain)."""
    a_max, _ = phase_crossover_gain(G)
    return Loop(law, name, equation, float(a) / a_max, 1.0, 1.0, parameter, theorem, dimensionless=True,
                quantity=f"a / a_max (a = {a:.4g} 1/s, a_max = {a_max:.4g} 1/s)")


def pd_tracking(m: float, k_d: float, lam: float, w: float, dt: float, delay: int):
    """G(s) of ch. 6's inner loop (control/arm.py PositionBasedArm) on an axis of inertia m: the demand through the
    critically damped filter w^2 / (s + w)^2, then tau = -K_D (e' + Lambda e) on m (the adaptive feed-forward
    starts at zero): K_D (s + Lambda) / (m s^2 + K_D s + K_D Lambda), and `delay` samples of dt."""
    def G(s):
        return (w * w / (s + w) ** 2) * (k_d * (s + lam) / (m * s * s + k_d * s + k_d * lam)) * np.exp(-s * delay * dt)
    return G


def refuse(loops: list[Loop], where: str) -> None:
    """ValueError in one line for the first loop at or beyond its sampled-data bound."""
    for lp in loops:
        if not lp.stable:
            at = "" if lp.dimensionless else f" (a = {lp.gain:.4g} 1/s at dt = {lp.dt:g} s)"
            raise ValueError(f"{where}: the {lp.name} of {lp.law}, {lp.equation}, has {lp.quantity} = {lp.product:.3g} "
                             f">= {lp.bound:.3g}{at}, beyond its sampled-data limit; lower {lp.parameter} below "
                             f"{lp.bound / lp.product:.3g} x its value (docs/stability.md; the thesis: {lp.theorem})")
