"""A simulated person holding Nancy's wrist: what they intend, how their limb responds, how their nervous system
perceives, corrects and adapts (docs/human.md). Transport-free: `Person` is the constant model (the [human] table
of a scenario), `PersonData` what changes while it runs, `cns_step` one tick of the central nervous system; the
service (services/human.py) runs it on the rig's clock, the limb's spring-damper acts in the plant (sim/world.py).

The limb (5.1)-(5.2): f = C_h q' + K_h (q - q_h) + delta, the hand's mass M_h in the plant. The CNS sends
(q_h, K_h, C_h) every tick:
- intention q_h(t): a generator (`profile`) plus, with `adaptation_rate` > 0, a drift toward where the person
  perceives the wrist: a' = rate (q_seen(t - delay) - q_h) (ch. 6.5, third case: "the human partner may change his
  motion intention according to robot trajectory");
- co-contraction: K_h and C_h scale by (1 + u), u low-passed from the felt effort |f| and the felt torque's
  variability (the uncertainty), as muscle co-activation stiffens and damps a joint together (Franklin et al. 2008,
  J Neurosci 28:11165; Falzarano et al. 2021, Front Hum Neurosci 15:726841: grip force raises wrist impedance);
- physiological tremor: a narrow-band oscillation of q_h at `tremor_hz` (8-12 Hz: Elble 2003, Handbook of Clinical
  Neurophysiology vol. 1 ch. 22; a clear peak between 6 and 12 Hz: Lakie et al. 2015, J Physiol 593:4411);
- signal-dependent motor noise: the muscle torque multiplied by (1 + eps), eps low-passed Gaussian with standard
  deviation `motor_noise` (the SD of force grows in proportion to its mean: Harris and Wolpert 1998, Nature 394:780;
  Jones, Hamilton and Wolpert 2002, J Neurophysiol 88:1533);
- perception: the wrist's angle, rate and the torque the hand feels (the world's `human/feel`), seen `delay` late
  (long-latency responses 50-100 ms, voluntary reactions to a proprioceptive cue from ~120 ms, visual corrections
  150-250 ms: the issue's 100-250 ms range; 0.15 s default [assumed within it]).
"""
from __future__ import annotations

import bisect
import csv
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from control.signals import min_jerk

PROFILES = ("point_to_point", "forward_back", "periodic", "smooth", "script", "log", "hold")
LOG_SIGNALS = ("intent", "position")
UNCERTAINTY_WINDOW_S = 0.5      # s of felt torque whose standard deviation is the person's uncertainty
MOTOR_NOISE_HZ = 5.0            # Hz: the motor noise's bandwidth (force fluctuations of a steady contraction) [assumed]
MIN_TICK_S, MAX_TICK_S = 1e-4, 0.1   # s: the CNS tick's range (finer is no more a person's, and costs events; coarser
                                   # than the 0.15 s voluntary delay it must resolve is not one either)
TREMOR_BANDWIDTH_HZ = 2.0       # Hz: width of the tremor's spectral peak [assumed; spectra span a few Hz, Lakie 2015]


@dataclass
class Person:
    """One person: intention, limb and nervous system (every field a key of the scenario's [human] table).

    Defaults: the thesis's limb for the wrist (plants/params.py Limb: K_h = 5 N m/rad, C_h = 0.1 N m s/rad), a
    physiological tremor of 10 Hz, 0.3 mrad RMS (hand acceleration ~0.01 g at the dominant frequency, Marsden
    et al. 1982 normative study, Arch Neurol 39:358: 25 um at 10 Hz, 0.3 mrad at the plate's 0.08 m grip
    radius), motor noise of 2 % (SD over mean torque; Jones et al. 2002 report a roughly constant coefficient of
    variation [value assumed]), no co-contraction and no adaptation: a person whose intention ignores the robot.
    """
    profile: str = "point_to_point"      # point_to_point, forward_back, periodic, smooth, script, log or hold
    start: float = 0.0                   # rad, q_h before the first move
    targets: list = field(default_factory=lambda: [0.5])  # rad: one (point_to_point) or two angles
    t_start: float = 1.0                 # s after the robot is ready
    move_time: float = 2.0               # s per move (minimum jerk)
    hold_time: float = 2.0               # s between moves (periodic: from the period)
    cycles: int = 1                      # forward_back: forward-back cycles (then at rest at target 2)
    jitter: float = 0.0                  # forward_back: seeded relative variation per cycle of times and targets
    period: float = 0.0                  # s: periodic, one forward-back; hold, the iteration the contact repeats in
    amplitude: float = 0.3               # rad: smooth, the peak excursion from `start`
    bandwidth: float = 0.2               # Hz: smooth, its highest frequency
    file: str = ""                       # script: CSV of t [s], q [rad]; log: an MCAP log
    signal: str = "intent"               # log: "intent" (its human/intent) or "position" (its measured wrist)
    contact: list = field(default_factory=list)   # [t_on, t_off] s: the hand holds the wrist only then (in each period)
    stiffness: float = 5.0               # N m/rad, K_h of (5.2) at rest
    damping: float = 0.1                 # N m s/rad, C_h
    cocontraction_effort: float = 0.0    # per N m of felt |f|: K_h, C_h scale by 1 + u
    cocontraction_uncertainty: float = 0.0   # per N m of the felt torque's SD over UNCERTAINTY_WINDOW_S
    cocontraction_time: float = 0.1      # s, the activation's time constant [assumed]
    delay: float = 0.15                  # s, perception to voluntary correction
    tremor_hz: float = 10.0              # Hz
    tremor_amplitude: float = 3.0e-4     # rad RMS (0: none)
    motor_noise: float = 0.02            # SD of the muscle torque over its mean (0: none)
    adaptation_rate: float = 0.0         # 1/s: the intention's drift toward the perceived wrist (0: none)
    seed: int | None = None              # None: the scenario's seed
    period_s: float = 0.005              # s, the CNS tick

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"unknown intention profile {self.profile!r} ({', '.join(PROFILES)})")
        need = {"point_to_point": 1, "forward_back": 2, "periodic": 2}.get(self.profile)
        if need is not None and len(self.targets) != need:
            raise ValueError(f"{self.profile} takes {'one target angle' if need == 1 else 'two target angles'}")
        if self.move_time <= 0:
            raise ValueError("move_time must be positive")
        if self.profile == "periodic" and not self.period >= 2 * self.move_time:
            raise ValueError(f"periodic needs period >= 2 move_time (two moves per period), got period {self.period}")
        if self.profile in ("script", "log") and not self.file:
            raise ValueError(f"{self.profile} needs file = the {'CSV' if self.profile == 'script' else 'MCAP'} to follow")
        if self.signal not in LOG_SIGNALS:
            raise ValueError(f"signal must be one of {', '.join(LOG_SIGNALS)}, got {self.signal!r}")
        if self.contact and not (len(self.contact) == 2 and 0 <= self.contact[0] < self.contact[1]):
            raise ValueError(f"contact must be [t_on, t_off] with 0 <= t_on < t_off, got {self.contact}")
        if self.contact and self.period and self.contact[1] > self.period:
            raise ValueError(f"contact {self.contact} does not fit in the period {self.period} s")
        if self.profile == "hold" and not self.contact:
            raise ValueError("hold needs contact = [t_on, t_off]: when the hand holds the wrist")
        if not 0 <= self.jitter < 0.5:
            raise ValueError(f"jitter must be 0 <= jitter < 0.5, got {self.jitter}")
        if self.cycles < 1 or self.amplitude < 0 or self.bandwidth <= 0:
            raise ValueError("cycles must be >= 1, amplitude >= 0 and bandwidth > 0")
        for name in ("stiffness", "damping", "cocontraction_effort", "cocontraction_uncertainty", "delay",
                     "tremor_amplitude", "motor_noise", "adaptation_rate", "hold_time", "t_start", "period"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)}")
        if not (self.cocontraction_time > 0 and MIN_TICK_S <= self.period_s <= MAX_TICK_S):
            raise ValueError(f"cocontraction_time must be positive and period_s {MIN_TICK_S * 1e3:g} .. "
                             f"{MAX_TICK_S * 1e3:g} ms, got {self.cocontraction_time!r} and {self.period_s!r}")
        if self.tremor_amplitude > 0 and not 0 < self.tremor_hz < 0.4 / self.period_s:
            raise ValueError(f"tremor_hz must lie in (0, {0.4 / self.period_s:g}) Hz at the CNS tick {self.period_s} s")

    @property
    def final_target(self) -> float:
        """Where the intention ends (the last target; `start` for the generators without targets)."""
        return self.targets[-1] if self.profile in ("point_to_point", "forward_back", "periodic") else self.start

    def in_contact(self, t: float) -> bool:
        """Whether the hand holds the wrist at script time t."""
        if not self.contact:
            return True
        s = t % self.period if self.period > 0 else t
        return self.contact[0] <= s < self.contact[1]


# --- intention generators: plan(t) -> (q, q') at script time t ---------------------------------------------------

def _move(q_a: float, q_b: float, t: float, t_a: float, duration: float) -> tuple[float, float]:
    p, v, _ = min_jerk((t - t_a) / duration)
    return float(q_a + (q_b - q_a) * p), float((q_b - q_a) * v / duration)


class Moves:
    """Point-to-point, forward-back (`cycles`, seeded `jitter`) and periodic intentions: minimum-jerk moves between
    targets with holds between them (Flash and Hogan 1985, the usual model of a voluntary point-to-point movement).
    Cycle k's times and targets come from a generator seeded by (seed, k): the same seed, the same person."""

    def __init__(self, p: Person, seed: int):
        self.p, self.seed = p, seed
        self._starts = [p.t_start]     # cycle start times, extended on demand
        self._cycle = []               # per cycle: (target 1, target 2, move, hold 1, hold 2)

    def _params(self, k: int):
        p = self.p
        hold = p.period / 2 - p.move_time if p.profile == "periodic" else p.hold_time
        if p.jitter == 0:
            return p.targets[0], p.targets[1], p.move_time, hold, hold
        r = np.random.default_rng([self.seed, k]).uniform(-p.jitter, p.jitter, 5)
        span = p.targets[0] - p.targets[1]
        return (p.targets[0] + r[0] * span / 2, p.targets[1] + r[1] * span / 2, p.move_time * (1 + r[2]),
                hold * (1 + r[3]), hold * (1 + r[4]))

    def at(self, t: float) -> tuple[float, float]:
        p = self.p
        if t < p.t_start:
            return p.start, 0.0
        if p.profile == "point_to_point":
            return _move(p.start, p.targets[0], min(t, p.t_start + p.move_time), p.t_start, p.move_time)
        n_max = p.cycles if p.profile == "forward_back" else math.inf
        while len(self._cycle) < n_max and (not self._cycle or self._starts[-1] <= t):
            k = len(self._cycle)
            c = self._params(k)
            self._cycle.append(c)
            self._starts.append(self._starts[-1] + 2 * c[2] + c[3] + c[4])
        k = int(np.searchsorted(self._starts, t, side="right")) - 1
        if k >= len(self._cycle):
            return float(self._cycle[-1][1]), 0.0
        a, b, move, h1, h2 = self._cycle[k]
        q_prev = p.start if k == 0 else self._cycle[k - 1][1]
        s = t - self._starts[k]
        if s < move:
            return _move(q_prev, a, t, self._starts[k], move)
        if s < move + h1:
            return float(a), 0.0
        if s < 2 * move + h1:
            return _move(a, b, t, self._starts[k] + move + h1, move)
        return float(b), 0.0


class Smooth:
    """A smooth non-periodic intention: q_h = start + w(t) sum_i a_i sin(2 pi f_i (t - t_start) + phi_i), five
    frequencies drawn in [bandwidth / 10, bandwidth] with amplitudes ~1/f, scaled so the peak excursion over the first
    10 / (bandwidth / 10) s is `amplitude`; w(t) a minimum-jerk fade-in over move_time, so the motion starts at rest."""

    def __init__(self, p: Person, seed: int):
        rng = np.random.default_rng([seed, 0x5300])
        self.p = p
        self.f = rng.uniform(p.bandwidth / 10, p.bandwidth, 5)
        self.phi = rng.uniform(0, 2 * math.pi, 5)
        a = 1.0 / self.f
        t = np.linspace(0, 100 / p.bandwidth, 20000)
        peak = np.abs((a[:, None] * np.sin(2 * math.pi * self.f[:, None] * t + self.phi[:, None])).sum(0)).max()
        self.a = a * (p.amplitude / peak if peak > 0 else 0.0)
        self.offset = float((self.a * np.sin(self.phi)).sum())   # the sum at t_start: subtracted, so q_h starts at `start`

    def at(self, t: float) -> tuple[float, float]:
        p = self.p
        if t < p.t_start:
            return p.start, 0.0
        s = t - p.t_start
        w, dw, _ = min_jerk(s, p.move_time)
        arg = 2 * math.pi * self.f * s + self.phi
        y = float((self.a * np.sin(arg)).sum()) - self.offset
        dy = float((self.a * 2 * math.pi * self.f * np.cos(arg)).sum())
        return float(p.start + w * y), float(dw * y + w * dy)


class Sampled:
    """An intention from samples (t, q): a CSV file (`script`) or a recorded log (`log`), linear between samples,
    held at the first before it and the last after it; q' by central differences."""

    def __init__(self, t: np.ndarray, q: np.ndarray, origin: str):
        if len(t) < 2 or not np.all(np.isfinite(t)) or not np.all(np.isfinite(q)) or np.any(np.diff(t) <= 0):
            raise ValueError(f"{origin}: needs at least two samples, finite, with increasing times")
        self.t, self.q = t, q
        self.v = np.gradient(q, t)

    def at(self, t: float) -> tuple[float, float]:
        if t <= self.t[0] or t >= self.t[-1]:
            return float(self.q[0] if t <= self.t[0] else self.q[-1]), 0.0
        return float(np.interp(t, self.t, self.q)), float(np.interp(t, self.t, self.v))


def read_script(path: Path) -> Sampled:
    """A CSV of (t s, q rad) rows, an optional header row."""
    rows = []
    try:
        with open(path, newline="") as f:
            for i, row in enumerate(csv.reader(f)):
                if not row or row[0].lstrip().startswith("#"):
                    continue
                try:
                    rows.append((float(row[0]), float(row[1])))
                except (ValueError, IndexError):
                    if i == 0:
                        continue   # the header
                    raise ValueError(f"{path}: row {i + 1} is not 't, q' numbers: {row}") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the intention script ({exc.strerror})") from None
    a = np.array(rows, float).reshape(-1, 2)
    return Sampled(a[:, 0], a[:, 1], str(path))


def read_recorded(path: Path, signal: str) -> Sampled:
    """The intention of a recorded run: its human/intent (`intent`) or its measured wrist angle (`position`), in s
    from the log's first joint state (the instant the driver was ready)."""
    from core.mcaplog import LogError, read_log
    try:
        messages, _ = read_log(path)
    except (LogError, OSError) as exc:
        raise ValueError(f"{path}: cannot read the recorded intention ({exc})") from None
    states = [m for m in messages if m.topic.endswith("/state") and "/joint/" in m.topic]
    if not states:
        raise ValueError(f"{path}: no joint state in the log: no time origin for its intention")
    t0 = min(m.decode().stamp_ns for m in states)
    if signal == "intent":
        got = [m.decode() for m in messages if m.topic.endswith("/human/intent")]
        pairs = [(x.stamp_ns, x.intention) for x in got]
    else:
        first = states[0].topic
        pairs = [(x.stamp_ns, x.position) for x in (m.decode() for m in states if m.topic == first)]
    if not pairs:
        raise ValueError(f"{path}: no {signal} messages in the log")
    pairs = sorted(dict(pairs).items())
    t = (np.array([p[0] for p in pairs], float) - t0) / 1e9
    return Sampled(t, np.array([p[1] for p in pairs], float), str(path))


class Hold:
    """The person as an unknown environment (ch. 4.4, Fig. 4.8): in each contact window the hand grabs the wrist and
    holds where it grabbed it (q_h = the wrist's angle at the grab); out of contact, no torque."""

    def __init__(self, p: Person):
        self.p = p

    def at(self, t: float) -> tuple[float, float]:
        return self.p.start, 0.0


def make_plan(p: Person, seed: int):
    """The intention generator of a person."""
    if p.profile in ("point_to_point", "forward_back", "periodic"):
        return Moves(p, seed)
    if p.profile == "smooth":
        return Smooth(p, seed)
    if p.profile == "script":
        return read_script(Path(p.file))
    if p.profile == "log":
        return read_recorded(Path(p.file), p.signal)
    return Hold(p)


# --- the nervous system -----------------------------------------------------------------------------------------

@dataclass
class Feel:
    """What the hand feels of the wrist at one instant: angle rad, rate rad/s, torque the robot exerts on the hand
    (the thesis's f, N m)."""
    t: float
    q: float
    q_dot: float
    f: float


@dataclass
class Efferent:
    """What the CNS sends to the limb at one tick: (5.2)'s q_h, q_h', K_h, C_h, the motor noise eps (the muscle
    torque is multiplied by 1 + eps) and whether the hand holds the wrist."""
    q_h: float
    q_h_dot: float
    stiffness: float
    damping: float
    effort_noise: float
    active: bool
    plan: float = 0.0          # the generator's q_h before adaptation and tremor (for the log)
    activation: float = 0.0    # the co-contraction u


def _ar2(f_hz: float, bw_hz: float, dt: float) -> tuple[float, float, float]:
    """AR(2) resonator x_n = a1 x_{n-1} + a2 x_{n-2} + e_n with its peak at f_hz, -3 dB width ~bw_hz; returns (a1, a2,
    the SD of e that gives a unit-variance x)."""
    r = math.exp(-math.pi * bw_hz * dt)
    a1, a2 = 2 * r * math.cos(2 * math.pi * f_hz * dt), -r * r
    var_ratio = (1 - a2) / ((1 + a2) * ((1 - a2) ** 2 - a1 ** 2))   # var(x) / var(e)
    return a1, a2, 1.0 / math.sqrt(var_ratio)


class PersonData:
    """What changes while a person runs: the intention generator, the perceived samples, the adaptation, the
    activation, the tremor's and the noise's filter states and their random streams."""

    def __init__(self, p: Person, seed: int):
        self.plan = make_plan(p, seed)
        self.rng = np.random.default_rng([seed, 0xCE5])
        self.feel: deque[Feel] = deque()
        self.feel_t: deque[float] = deque()   # their times, for the delayed look-up
        self.last: Feel | None = None
        self.adapt = 0.0
        self.activation = 0.0
        self.tremor = [0.0, 0.0]
        self.tremor_coef = _ar2(p.tremor_hz, TREMOR_BANDWIDTH_HZ, p.period_s) if p.tremor_amplitude > 0 else None
        self.noise = 0.0
        self.grab: float | None = None
        self.in_contact = False


def perceive(p: Person, d: PersonData, sample: Feel) -> None:
    """A sample of the hand's feel arrives (kept for `delay` plus the uncertainty window)."""
    d.feel.append(sample)
    d.feel_t.append(sample.t)
    d.last = sample
    keep = p.delay + UNCERTAINTY_WINDOW_S + 2 * p.period_s
    while d.feel and d.feel[0].t < sample.t - keep:
        d.feel.popleft()
        d.feel_t.popleft()


def seen(p: Person, d: PersonData, t: float) -> Feel | None:
    """The newest sample the CNS has processed at time t: the one felt `delay` before (None: nothing yet)."""
    i = bisect.bisect_right(d.feel_t, t - p.delay + 1e-9)
    return d.feel[i - 1] if i else None


def cns_step(p: Person, d: PersonData, t: float) -> Efferent:
    """One CNS tick at script time t (s): intention, adaptation, co-contraction, tremor, motor noise."""
    dt = p.period_s
    q_p, v_p = d.plan.at(t)
    s = seen(p, d, t)
    active = p.in_contact(t)
    if p.profile == "hold":
        if active and not d.in_contact:
            d.grab = d.last.q if d.last is not None else p.start   # the hand grabs the wrist where it is
        q_p, v_p = (d.grab if d.grab is not None else p.start), 0.0
    d.in_contact = active
    # the intention's drift toward the perceived wrist, explicit Euler
    rate_adapt = 0.0
    if p.adaptation_rate > 0 and s is not None:
        rate_adapt = p.adaptation_rate * (s.q - (q_p + d.adapt))
        d.adapt += rate_adapt * dt
    # co-contraction from the felt effort and its variability
    if (p.cocontraction_effort > 0 or p.cocontraction_uncertainty > 0) and s is not None:
        window = [x.f for x in d.feel if s.t - UNCERTAINTY_WINDOW_S < x.t <= s.t]
        sd = float(np.std(window)) if len(window) > 1 else 0.0
        target = p.cocontraction_effort * abs(s.f) + p.cocontraction_uncertainty * sd
        d.activation += (target - d.activation) * (1 - math.exp(-dt / p.cocontraction_time))
    # tremor: the AR(2) resonator, scaled to its RMS amplitude
    trem, trem_rate = 0.0, 0.0
    if d.tremor_coef is not None:
        a1, a2, se = d.tremor_coef
        x = a1 * d.tremor[0] + a2 * d.tremor[1] + se * float(d.rng.standard_normal())
        d.tremor = [x, d.tremor[0]]
        trem = p.tremor_amplitude * x
        trem_rate = p.tremor_amplitude * (x - d.tremor[1]) / dt
    # signal-dependent noise: first-order low-passed Gaussian with SD motor_noise
    eps = 0.0
    if p.motor_noise > 0:
        a = math.exp(-2 * math.pi * MOTOR_NOISE_HZ * dt)
        d.noise = a * d.noise + math.sqrt(1 - a * a) * float(d.rng.standard_normal())
        eps = p.motor_noise * d.noise
    scale = 1.0 + d.activation
    return Efferent(q_h=q_p + d.adapt + trem, q_h_dot=v_p + rate_adapt + trem_rate, stiffness=p.stiffness * scale,
                    damping=p.damping * scale, effort_noise=eps, active=active, plan=q_p, activation=d.activation)
