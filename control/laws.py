"""Control laws of the thesis (Li, NUS 2013) as small objects: parameters (thesis values as defaults),
learned state, and `step(obs, dt) -> Output` (control/interface.py OuterLaw), independent of any transport
(docs/architecture.md §7).

Sign convention (rig/conventions.py): x is the joint angle, f the torque the robot exerts on the human,
f = -(sensor Tz). With the target impedance model (4.1)
    M_x (x_0'' - x'') + C_x (x_0' - x') + G_x (x_0 - x) = f,
a push of the human (f < 0) moves the robot forward.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control import stability
from control.interface import Observation, Output
from control.signals import low_pass, min_jerk, smooth_sign


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices only)."""
    norm = max(1.0, float(np.abs(a).sum()))
    s = max(0, int(math.ceil(math.log2(norm))) + 1)
    x = a / (2 ** s)
    out, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 20):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


class ImpedanceFilter:
    """f'(s) = f(s) / (M_x s^2 + C_x s + G_x) of (6.2), discretised exactly for a zero-order-held f."""

    def __init__(self, m_x: float, c_x: float, g_x: float):
        if m_x <= 0 or c_x < 0 or g_x < 0:
            raise ValueError(f"impedance model needs M_x > 0, C_x >= 0, G_x >= 0 (got {m_x}, {c_x}, {g_x})")
        self.m_x, self.c_x, self.g_x = m_x, c_x, g_x
        self.z = (0.0, 0.0)  # f', f''
        self._dt = None

    def _discretise(self, dt: float):
        a = np.array([[0.0, 1.0], [-self.g_x / self.m_x, -self.c_x / self.m_x]])
        b = np.array([0.0, 1.0 / self.m_x])
        aug = np.zeros((3, 3))
        aug[:2, :2], aug[:2, 2] = a * dt, b * dt
        e = _expm(aug)
        self._ad, self._bd, self._dt = tuple(e[:2, :2].ravel().tolist()), tuple(e[:2, 2].tolist()), dt

    def step(self, f: float, dt: float) -> float:
        """z <- A_d z + B_d f on Python floats (a 2-state update: numpy's per-call cost is most of it)."""
        if self._dt is None or abs(dt - self._dt) > 1e-9:
            self._discretise(dt)
        (a00, a01, a10, a11), (b0, b1), (z0, z1) = self._ad, self._bd, self.z
        f = float(f)
        self.z = (a00 * z0 + a01 * z1 + b0 * f, a10 * z0 + a11 * z1 + b1 * f)
        return self.z[0]

    def reset(self):
        self.z = (0.0, 0.0)


@dataclass
class FilterData:
    """What an impedance-control law changes while it runs: the impedance model's state."""
    filter: ImpedanceFilter


@dataclass(frozen=True)
class ImpedanceZeroStiffness:
    """Position-based impedance control with zero stiffness: the thesis's baseline (ch. 5.5, 6.5).

    The outer loop turns measured force into a position demand x_d = x_0 - f' (6.1)/(6.29) with
    f' = f / (M_x s^2 + C_x s + G_x) (6.2); the drive's position loop tracks x_d (Fig. 1.1, Fig. 6.1).
    Defaults: M_x = 0.01, C_x = 0.8, G_x = 0 (ch. 5.5 and 6.5), rest position 0.
    """
    M_x: float = 0.01                    # N m s^2/rad, target inertia of (6.2)
    C_x: float = 0.8                     # N m s/rad, target damping
    G_x: float = 0.0                     # N m/rad, target stiffness (0: zero stiffness)
    rest_position: float = 0.0           # rad, x_0
    name: str = "impedance"

    def __post_init__(self):
        ImpedanceFilter(self.M_x, self.C_x, self.G_x)   # refuse a model that is not passive here, at construction
        self.reset()

    def new_data(self) -> FilterData:
        return FilterData(ImpedanceFilter(self.M_x, self.C_x, self.G_x))

    def reset(self, data=None):
        """Start afresh (or from `data`, a snapshot of this law's data)."""
        object.__setattr__(self, "data", self.new_data() if data is None else data)

    def restart(self, x: float) -> None:
        """Start again with the wrist at x (after the driver's safe state): the filter's f' = x_0 - x, so that
        x_d = x_0 - f' begins at x, not at the rest position."""
        self.reset()
        self.data.filter.z = (self.rest_position - float(x), 0.0)

    def step(self, obs: Observation, dt: float) -> Output:
        f_prime = self.data.filter.step(obs.f, dt)
        x_d = self.rest_position - f_prime
        return Output(x_d=x_d, x_0=self.rest_position, impedance_error=x_d - obs.x, params={"f_prime": f_prime})


class ConstantIntention:
    """x_h_hat' = -gamma f of (6.8): the point-to-point estimate (Assumption 5), explicit Euler."""

    def __init__(self, gamma: float, x_start: float):
        self.gamma, self.x_h_hat = gamma, x_start

    def value(self, t: float, r: np.ndarray) -> float:
        return self.x_h_hat

    def update(self, t: float, r: np.ndarray, f: float, gain: float, dt: float) -> None:
        self.x_h_hat += -gain * f * dt


def periodic_contraction(gamma: float, k_h: float) -> float:
    """Per period, the factor by which (6.14) shrinks the interaction force against a limb of stiffness K_h: with the
    robot on x_h_hat, f = K_h (x_h_hat - x_h), so e_{k+1}(t) = e_k(t) - gamma f_k(t) = (1 - gamma K_h) e_k(t) and
    f_{k+1} = (1 - gamma K_h) f_k slot by slot. The sampled law converges iff 0 < gamma K_h < 2, without a sign
    change iff gamma K_h <= 1; Theorem 8's "any gamma > 0" holds for its continuous form only (docs/thesis-notes.md).
    Units: gamma in m/N (rad/(N m) at a joint), K_h in N/m (N m/rad)."""
    return abs(1.0 - gamma * k_h)


def check_periodic_learning(gamma: float, k_h: float, where: str) -> None:
    """Refuse, in one line, a periodic learning gain that diverges against the limb it will meet (the bound:
    control/stability.py `periodic`)."""
    if not stability.periodic("zero_force", gamma, k_h).stable:
        raise ValueError(f"{where}: (6.14) with gamma {gamma:g} against a limb of stiffness {k_h:g} has gamma K_h = "
                         f"{gamma * k_h:.3g} >= 2: the force grows by {periodic_contraction(gamma, k_h):.3g} x per "
                         f"period; choose gamma < {2.0 / k_h:.3g} (< {1.0 / k_h:.3g} for no overshoot)")


class PeriodicIntention:
    """x_h_hat(t) = x_h_hat(t - T) - gamma f(t) of (6.14) with a known period T (Assumption 6); per period the force
    shrinks by `periodic_contraction(gamma, K_h)`.

    Choice: (6.14) sets x_h_hat(t) = 0 for t < 0, which would pull the arm to the origin of the task frame in
    the first period; we start from the first measured position instead (the origin moved to x(0)).
    The corrections -gamma f(t) of one period are collected and added to the table at the period's end: the same
    law (slot t is read next at t + T), which lets `q_filter_hz` > 0 smooth them first with a zero-phase, circular
    moving average (twice, of width 1 / q_filter_hz): the Q-filter of iterative learning control (Bristow, Tharayil
    and Alleyne 2006, IEEE Control Systems Magazine 26(3):96), without which a table stores the force sensor's
    noise sample by sample and replays it a period later as a jittering position demand (docs/nancy.md)."""

    def __init__(self, gamma: float, x_start: float, period: float, dt: float, q_filter_hz: float = 0.0):
        if period <= 0:
            raise ValueError(f"periodic learning (6.14) needs a period T > 0, got {period}")
        self.gamma, self.period, self.dt = gamma, period, dt
        self.table = np.full(max(1, int(round(period / dt))), x_start)
        self.pending = np.zeros_like(self.table)
        self.width = 0 if q_filter_hz <= 0 else max(1, int(round(1.0 / (q_filter_hz * dt))))
        self.t0 = None
        self.cycle = 0

    def _slot(self, t: float) -> int:
        if self.t0 is None:
            self.t0 = t
        n = int(round((t - self.t0) / self.dt))
        cycle, slot = divmod(n, len(self.table))
        if cycle != self.cycle:   # a period ended: its corrections go into the table
            self.table += self._q(self.pending)
            self.pending[:] = 0.0
            self.cycle = cycle
        return slot

    def _q(self, c: np.ndarray) -> np.ndarray:
        if self.width <= 1 or self.width >= len(c):
            return c
        k = np.ones(self.width) / self.width
        for _ in range(2):
            c = np.convolve(np.concatenate([c[-self.width:], c, c[:self.width]]), k, mode="same")[self.width:-self.width]
        return c

    def value(self, t: float, r: np.ndarray) -> float:
        return float(self.table[self._slot(t)])

    def update(self, t: float, r: np.ndarray, f: float, gain: float, dt: float) -> None:
        # gain is gamma, or 0 inside the dead-band of Remark 26
        self.pending[self._slot(t)] -= gain * f


class RBFIntention:
    """x_h_hat = sum_i w_i s_i(r) - sgn(f) eps, w_i' = -alpha s_i f, s_i(r) = exp(-||r - mu_i||^2 / eta_i^2) with
    r = [f, x, x'] ((5.3), (5.8)-(5.9); with eps > 0 the NN law (6.24) of the non-periodic case).

    Choice: the thesis starts from w_i(0) unspecified; we set w_i(0) so that x_h_hat = x at the first sample
    (the robot's rest position is where it starts, as with the adaptive laws).

    The thesis's network (every mu_i = `center`, one width): all nodes are one, x_h_hat' = -gamma p s^2 f, an
    integrator of f. `spans` = (f, x, x') half-ranges instead lays 27 nodes on a 3 x 3 x 3 grid over the region
    the state visits, centred on (0, x_start, 0), each component's width its span, and approximates x_h - x_start
    from w_i(0) = 0 (a sum of Gaussians holds no constant: w_i = x_start / sum s_i made x_h_hat jump with every
    sample of f through the f-width; docs/thesis-notes.md)."""

    def __init__(self, gamma: float, x_start: float, nodes: int = 10, center: float = 0.0, width: float = 20.0,
                 eps: float = 0.0, sign_eps: float = 0.05, spans=None):
        if nodes < 1 or width <= 0:
            raise ValueError(f"RBF needs nodes >= 1 and a positive width (got {nodes}, {width})")
        self.gamma, self.eps, self.sign_eps = gamma, eps, sign_eps
        if spans is None:
            self.mu = np.full((nodes, 3), center)
            self.scale = np.full(3, float(width))
        else:
            spans = np.asarray(spans, float)
            if spans.shape != (3,) or not np.all(spans > 0) or not np.all(np.isfinite(spans)):
                raise ValueError(f"RBF spans are three positive half-ranges of (f, x, x'), got {spans.tolist()}")
            grid = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], float)
            self.mu = grid * spans + np.array([0.0, x_start, 0.0])
            self.scale = spans
        self.bias = 0.0 if spans is None else x_start
        self.w = None if spans is None else np.zeros(len(self.mu))
        self.x_start = x_start
        self._f = 0.0
        self._s_of = (None, None)   # (r, s(r)) of the last value(): the update that follows it takes the same s

    def s(self, r: np.ndarray) -> np.ndarray:
        return np.exp(-(((r[None, :] - self.mu) / self.scale) ** 2).sum(axis=1))

    def value(self, t: float, r: np.ndarray) -> float:
        s = self.s(r)
        self._s_of = (r, s)
        if self.w is None:
            self.w = np.full(len(s), self.x_start / s.sum())
        return self.bias + float(self.w @ s) - smooth_sign(r[0], self.sign_eps) * self.eps

    def update(self, t: float, r: np.ndarray, f: float, gain: float, dt: float) -> None:
        """(5.9) with the nodes at r: those value() computed when it was given this same r, else anew."""
        last, s = self._s_of
        self.w += -gain * (s if last is r else self.s(r)) * f * dt


INTENTIONS = ("constant", "periodic", "rbf")


@dataclass
class ZeroForceData:
    """What zero-force regulation learns and filters while it runs."""
    filter: ImpedanceFilter
    estimator: object = None             # the intention estimate x_h_hat (made at the first sample)
    C_h_hat: float = 0.0
    b1_hat: float = 0.0
    b2_hat: float = 0.0
    x_dot_f: float = 0.0                 # the regressor's low-passed x'
    f_f: float = 0.0                     # the network input's low-passed f


@dataclass(frozen=True)
class ZeroForceAdaptive:
    """Zero-force regulation (ch. 6): rest position (6.4) x_0 = f' + x_h_hat - C_h_hat x' + x_delta with
    x_delta = b1 sgn(x f) x + b2 sgn(x' f) x' (6.5) and C_h_hat' = -g x' f, b1' = -g sgn(x f) x f,
    b2' = -g sgn(x' f) x' f (6.8), on the position-based inner loop (6.28)-(6.30): x_d = x_0 - f'.
    The intention estimate x_h_hat is one of: "constant" x_h_hat' = -g f (6.8), point-to-point, Theorem 7;
    "periodic" x_h_hat(t) = x_h_hat(t - T) - g f (6.14), Theorem 8; "rbf" the NN law (6.24), Theorem 9.
    Defaults: gamma = 0.06 (ch. 6.5, first case), M_x = 0.01, C_x = 0.8, G_x = 0 as the baseline.

    Choice (documented, `cancel_impedance`): with the f' term of (6.4) the impedance filter cancels exactly and
    x_d = x_h_hat - C_h_hat x' + x_delta, i.e. the wrist moves only as fast as gamma integrates f: with gamma = 0.06
    rad/(N m s) in SI units a 0.5 rad/s motion would need |f| = 8 N m, about twenty times the zero-stiffness
    baseline (|f| = C_x x' = 0.4 N m), while Figs. 6.13-6.14 show a similar joint angle and a *smaller* torque than
    the baseline. We therefore default to the implementation of Fig. 6.1 as the experiment describes it (the adapted
    x_h_hat - C_h_hat x' + x_delta is the rest position fed to the impedance model, x_d = x_0 - f'), which keeps the
    thesis's claim at the thesis's gamma; `cancel_impedance=True` gives (6.4) to the letter (the simulation study
    of §6.4, where K_h = 50 N/m makes the literal law fast enough, uses it).
    Initial x_h_hat = the first measured x (the thesis: "rest position is 0" with the wrist at 0).
    """
    gamma: float = 0.06                  # adaptation gain of (6.5)-(6.8)
    M_x: float = 0.01                    # N m s^2/rad, impedance model (6.2)
    C_x: float = 0.8                     # N m s/rad
    G_x: float = 0.0                     # N m/rad
    sign_eps: float = 0.05               # smooth sgn of (6.5): tanh(v / sign_eps) (Remark 29)
    adapt_deadband: float = 0.0          # N m: |f| below it does not adapt (0: off)
    projection: bool = True              # keep C_h/K_h, b1/K_h, b2/K_h estimates >= 0
    velocity_filter_hz: float = 5.0      # Hz, low-pass of x' in the regressor (0: off)
    force_filter_hz: float = 0.0         # Hz, low-pass of f in the RBF input r (0: off, the letter; docs/nancy.md)
    q_filter_hz: float = 0.0             # Hz, (6.14) only: zero-phase smoothing of each period's corrections (0: off, the letter)
    cancel_impedance: bool = False       # true: the letter of (6.4), f' cancels the filter
    intention: str = "constant"          # constant (6.8), periodic (6.14) or rbf (6.24)
    period: float = 4.0          # s, T of (6.14)
    nodes: int = 10              # RBF (6.22)
    rbf_center: float = 0.0              # rad, centre mu_i of every node (6.22)
    rbf_width: float = 20.0              # width of the Gaussian nodes
    rbf_eps: float = 0.001       # epsilon of (6.24)
    name: str = "zero_force"

    def __post_init__(self):
        if self.gamma <= 0:
            raise ValueError(f"gamma must be positive (6.8), got {self.gamma}")
        if self.intention not in INTENTIONS:
            raise ValueError(f"intention must be one of {', '.join(INTENTIONS)}, got {self.intention!r}")
        ImpedanceFilter(self.M_x, self.C_x, self.G_x)
        self.reset()

    def new_data(self) -> ZeroForceData:
        return ZeroForceData(ImpedanceFilter(self.M_x, self.C_x, self.G_x))

    def reset(self, data=None):
        """Start afresh (or from `data`, a snapshot of this law's data)."""
        object.__setattr__(self, "data", self.new_data() if data is None else data)

    def restart(self, x: float) -> None:
        """Start again (after the driver's safe state): afresh, the intention estimate at the next measured x."""
        self.reset()

    def estimate_loop(self, k_h: float, dt: float, delay: int, law: str = "zero_force") -> stability.Loop:
        """The sampled loop of the intention estimate against a limb of stiffness K_h: per period for (6.14), else
        x_h_hat' = -gamma f ((6.24): gamma on each of the nodes, which share one centre) with f = K_h (x - x_h) and
        `delay` samples between a measurement and its command."""
        if self.intention == "periodic":
            return stability.periodic(law, self.gamma, k_h)
        nodes, eq, th = (self.nodes, "(6.24)", "Theorem 9") if self.intention == "rbf" else (1, "(6.8)", "Theorem 7")
        return stability.first_order(law, "intention estimate against the limb", eq, self.gamma * nodes * k_h, dt,
                                     delay, "gamma", f"{th}: any gamma > 0")

    def _make_estimator(self, x: float, dt: float):
        if self.intention == "periodic":
            return PeriodicIntention(self.gamma, x, self.period, dt, self.q_filter_hz)
        if self.intention == "rbf":
            return RBFIntention(self.gamma, x, self.nodes, self.rbf_center, self.rbf_width, self.rbf_eps, self.sign_eps)
        return ConstantIntention(self.gamma, x)

    def step(self, obs: Observation, dt: float) -> Output:
        d = self.data
        # x' enters x_0 directly; the drive's quadcount velocity is coarse and one cycle late, so the regressor
        # uses it low-passed (without the filter the velocity feed-through destabilises the inner loop)
        d.x_dot_f = low_pass(d.x_dot_f, obs.x_dot, self.velocity_filter_hz, dt)
        x, xd, f, g = obs.x, d.x_dot_f, obs.f, self.gamma
        if d.estimator is None:
            d.estimator = self._make_estimator(x, dt)
        d.f_f = low_pass(d.f_f, f, self.force_filter_hz, dt)
        r = np.array([d.f_f, x, xd])
        x_h_hat = d.estimator.value(obs.t, r)
        s1 = smooth_sign(x * f, self.sign_eps)
        s2 = smooth_sign(xd * f, self.sign_eps)
        f_prime = d.filter.step(f, dt)
        x_delta = d.b1_hat * s1 * x + d.b2_hat * s2 * xd                       # (6.5)
        x_0 = x_h_hat - d.C_h_hat * xd + x_delta + (f_prime if self.cancel_impedance else 0.0)  # (6.4)
        x_d = x_0 - f_prime                                                           # (6.29)
        if abs(f) < self.adapt_deadband:  # Remark 26: adaptation off once the force is small
            g = 0.0
        # (6.8), explicit Euler at the control period
        d.estimator.update(obs.t, r, f, g, dt)
        d.C_h_hat += -g * xd * f * dt
        d.b1_hat += -g * s1 * x * f * dt
        d.b2_hat += -g * s2 * xd * f * dt
        if self.projection:  # C_h/K_h, b1/K_h, b2/K_h are positive (Property 7): project the estimates there
            d.C_h_hat = max(d.C_h_hat, 0.0)
            d.b1_hat = max(d.b1_hat, 0.0)
            d.b2_hat = max(d.b2_hat, 0.0)
        return Output(x_d=x_d, x_0=x_0, impedance_error=x_d - x,
                      params={"x_h_hat": x_h_hat, "C_h_hat": d.C_h_hat, "b1_hat": d.b1_hat,
                              "b2_hat": d.b2_hat, "f_prime": f_prime})


@dataclass
class IntentionData:
    """What the intention law learns and filters while it runs."""
    filter: ImpedanceFilter
    estimator: object = None             # the RBF estimate of x_h (made at the first sample)
    x_dot_f: float = 0.0
    f_f: float = 0.0


@dataclass(frozen=True)
class IntentionImpedance:
    """Motion-intention estimation (ch. 5) on position-based impedance control: the RBF estimate (5.3)-(5.9)
    x_h_hat = sum w_i s_i(r), w_i' = -alpha s_i f, r = [f, x, x'], is the rest position x_0 of the target
    impedance model (4.1), and x_d = x_0 - f' (6.1)-(6.2) goes to the drive's position loop (Fig. 5.3 with the
    drive's own inner loop, as on Nancy). Defaults (§5.5): M_x = 0.01, C_x = 0.8, G_x = 0, p = 10, mu_i = 0,
    eta_i = 1, alpha = 0.01. Remark 26's dead-band switches the adaptation off for |f| < adapt_deadband."""
    alpha: float = 0.01                  # learning rate of (5.9)
    M_x: float = 0.01                    # N m s^2/rad, target impedance
    C_x: float = 0.8                     # N m s/rad
    G_x: float = 0.0                     # N m/rad
    nodes: int = 10                      # RBF nodes of (5.5)
    rbf_center: float = 0.0              # rad, centre of every node
    rbf_width: float = 1.0               # width of the Gaussian nodes
    adapt_deadband: float = 0.0          # N m: |f| below it does not adapt (0: off)
    velocity_filter_hz: float = 5.0   # as ZeroForceAdaptive: x' enters r, the drive's quadcount velocity is coarse
    force_filter_hz: float = 0.0      # Hz, low-pass of f in r (0: off, the letter): raw f through a unit-width node jitters x_0
    name: str = "intention"

    def __post_init__(self):
        if self.alpha <= 0:
            raise ValueError(f"alpha must be positive (5.8), got {self.alpha}")
        ImpedanceFilter(self.M_x, self.C_x, self.G_x)
        self.reset()

    def new_data(self) -> IntentionData:
        return IntentionData(ImpedanceFilter(self.M_x, self.C_x, self.G_x))

    def reset(self, data=None):
        """Start afresh (or from `data`, a snapshot of this law's data)."""
        object.__setattr__(self, "data", self.new_data() if data is None else data)

    def restart(self, x: float) -> None:
        """Start again (after the driver's safe state): afresh, the RBF estimate at the next measured x."""
        self.reset()

    def step(self, obs: Observation, dt: float) -> Output:
        d = self.data
        d.x_dot_f = low_pass(d.x_dot_f, obs.x_dot, self.velocity_filter_hz, dt)
        d.f_f = low_pass(d.f_f, obs.f, self.force_filter_hz, dt)
        r = np.array([d.f_f, obs.x, d.x_dot_f])
        if d.estimator is None:
            d.estimator = RBFIntention(self.alpha, obs.x, self.nodes, self.rbf_center, self.rbf_width)
        x_0 = d.estimator.value(obs.t, r)
        f_prime = d.filter.step(obs.f, dt)
        x_d = x_0 - f_prime
        d.estimator.update(obs.t, r, obs.f, 0.0 if abs(obs.f) < self.adapt_deadband else self.alpha, dt)
        return Output(x_d=x_d, x_0=x_0, impedance_error=x_d - obs.x, params={"x_h_hat": x_0, "f_prime": f_prime})


def betterment_update(C, G, e_x, de_x, f, f_d: float, c, ab_c: float, ab_g: float, tracking_sign: float = -1.0):
    """(4.25) at one sample, in place: C^k = C^{k-1} - alpha beta_C e_x' (o' - o_d'), G^k = G^{k-1} - alpha beta_G e_x
    (o' - o_d'), with o' - o_d' = tracking_sign c_1 e_x' + c_3 (f - f_d) (module docstring), projected onto >= 0."""
    do = tracking_sign * c[0] * de_x + c[2] * (f - f_d)
    C -= ab_c * de_x * do
    G -= ab_g * e_x * do
    np.maximum(C, 0.0, out=C)
    np.maximum(G, 0.0, out=G)


@dataclass
class WristLearningData:
    """What impedance learning on the wrist learns and integrates: the tables C_d^k(t), G_d^k(t) of (4.25) (carried
    from iteration to iteration), this iteration's q_d, q_d', force integral, and where the iterations started."""
    C: np.ndarray | None = None
    G: np.ndarray | None = None
    q_d: float = 0.0
    dq_d: float = 0.0
    f_int: float = 0.0
    t0: float | None = None
    k: int = -1
    q_end: float = 0.0
    restart_at: float | None = None   # the wrist's angle at a restart: the next sample begins a return from there


@dataclass(frozen=True)
class ImpedanceLearningWrist:
    """Impedance learning (4.25) on Nancy's wrist (ch. 4.4, Figs. 4.8-4.12): the outer loop (4.1)
    M_d (q_0'' - q_d'') + C_d^k(t) (q_0' - q_d') + G_d^k(t) (q_0 - q_d) = f with q_0 = 0.02 t over each `iteration`,
    the drive's position loop tracking q_d (the two-loop framework of Fig. 4.1, the EPOS2 as the inner loop, as on
    Nancy); C_d, G_d learned per sample across iterations by the betterment gradient (4.25)
    (`betterment_update`, shared with the arm's law 5: control/impedance_learning.py, its sign and e_x = q_0 - q_d
    choices), cost
    Upsilon = ||c_1 e_x - c_3 integral e_f|| on the measured e_x = q_0 - q. Defaults §4.4: C_d^0 = G_d^0 = 3.6,
    alpha beta_C = alpha beta_G = 40, M_d the apparent inertia (J = 0.0438 kg m^2 identified by `rig tune`,
    docs/tuning.md §3), 18 s iterations, c = [10, 0, 1] (the first case; [1, 0, 1] the second).
    Choice: between iterations the wrist returns to 0 in `return_time` (minimum jerk, no learning): the thesis does
    not say how Nancy was reset."""
    rate: float = 0.02                   # rad/s, q_0 = rate t
    iteration: float = 18.0              # s, one iteration's q_0
    return_time: float = 2.0             # s, back to 0 before the next
    M_d: float = 0.0438                  # kg m^2, the apparent inertia
    C_init: float = 3.6                  # N m s/rad, C_d^0
    G_init: float = 3.6                  # N m/rad, G_d^0
    ab_c: float = 40.0                   # alpha beta_C of (4.25)
    ab_g: float = 40.0                   # alpha beta_G
    cost: list = (10.0, 0.0, 1.0)        # C(t) = [c_1, c_2, c_3]: Upsilon = ||c_1 e_x - c_3 integral e_f||
    f_d: float = 0.0                     # N m, the desired force
    name: str = "impedance_learning"

    def __post_init__(self):
        if not (self.rate > 0 and self.iteration > 0 and self.return_time > 0 and self.M_d > 0):
            raise ValueError("rate, iteration, return_time and M_d must be positive")
        if self.C_init < 0 or self.G_init < 0 or self.ab_c < 0 or self.ab_g < 0 or len(self.cost) != 3:
            raise ValueError("C_init, G_init, ab_c, ab_g must not be negative; cost takes three weights")
        self.reset()

    @property
    def cycle(self) -> float:
        """s from one iteration's start to the next's."""
        return self.iteration + self.return_time

    def new_data(self) -> WristLearningData:
        return WristLearningData()

    def reset(self, data=None):
        object.__setattr__(self, "data", self.new_data() if data is None else data)

    def restart(self, x: float) -> None:
        """Start again with the wrist at x (after the driver's safe state): the learned C_d, G_d are kept, the cut
        iteration ends there, and the return to 0 (minimum jerk, `return_time`) begins at x; then the next."""
        if self.data.t0 is None:
            self.reset()
        else:
            self.data.restart_at = float(x)

    def step(self, obs: Observation, dt: float) -> Output:
        d = self.data
        if d.t0 is None:
            d.t0 = obs.t
            n = int(round(self.iteration / dt))
            d.C, d.G = np.full(n, self.C_init), np.full(n, self.G_init)
        if d.restart_at is not None:   # this sample is the return's first: iteration d.k's end, from the wrist's x
            d.t0 = obs.t - (d.k * self.cycle + self.iteration)
            d.q_d, d.restart_at = d.restart_at, None
        t = obs.t - d.t0
        k, s = divmod(t, self.cycle)
        k = int(k)
        if k != d.k:   # a new iteration: q_d restarts on q_0
            d.k, d.q_d, d.dq_d, d.f_int = k, 0.0, self.rate, 0.0
        i = int(round(s / dt))
        if i >= len(d.C):   # returning to 0: no learning
            if i == len(d.C):
                d.q_end = d.q_d
            p, _, _ = min_jerk(s - self.iteration, self.return_time)
            x_d = float(d.q_end * (1 - p))
            return Output(x_d=x_d, x_0=x_d, impedance_error=x_d - obs.x,
                          params={"k": float(k), "C_d": math.nan, "G_d": math.nan, "cost": math.nan, "e_x": math.nan})
        q0, dq0 = self.rate * s, self.rate
        f = obs.f
        e_x, de_x = q0 - d.q_d, dq0 - d.dq_d
        d.f_int += (f - self.f_d) * dt
        c = self.cost
        cost = abs(-c[0] * (q0 - obs.x) - c[1] * (dq0 - obs.x_dot) + c[2] * d.f_int)
        C, G = d.C[i:i + 1], d.G[i:i + 1]
        dd_qd = (C[0] * (dq0 - d.dq_d) + G[0] * (q0 - d.q_d) - f) / self.M_d   # (4.1) with q_0'' = 0
        d.dq_d += dt * dd_qd
        d.q_d += dt * d.dq_d
        betterment_update(C, G, e_x, de_x, f, self.f_d, c, self.ab_c, self.ab_g)
        return Output(x_d=d.q_d, x_0=q0, impedance_error=d.q_d - obs.x,
                      params={"k": float(k), "C_d": float(C[0]), "G_d": float(G[0]), "cost": cost,
                              "e_x": q0 - obs.x})


LAWS = {"impedance": ImpedanceZeroStiffness, "zero_force": ZeroForceAdaptive, "intention": IntentionImpedance,
        "impedance_learning": ImpedanceLearningWrist}


def make_law(name: str, **params):
    """A law by name with parameters (thesis defaults for the rest); unknown names or parameters are errors."""
    try:
        cls = LAWS[name]
    except KeyError:
        raise ValueError(f"unknown control law {name!r} (known: {', '.join(LAWS)})") from None
    import dataclasses
    known = {f.name for f in dataclasses.fields(cls)} - {"name"}
    bad = set(params) - known
    if bad:
        raise ValueError(f"law {name!r} has no parameter(s) {', '.join(sorted(bad))} (known: {', '.join(sorted(known))})")
    return cls(**params)
