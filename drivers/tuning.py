"""Regulation tuning of an EPOS2 axis the way a maxon user runs it in EPOS Studio, through CANopen only.

`Tuner(node, motor, limits, targets).run()` works on any `canopen.RemoteNode` (python-can underneath: the
emulated drive through `rigcan` or `riglockstep`, a real EPOS2 through socketcan) by SDO alone, and reads every
response from the drive's data recorder (0x2010-0x201B, docs/reference/epos2.md §1.6a), so host timing never
enters a measurement. Steps (docs/tuning.md §3):

1. current loop: a current step with the regulator's I part off; R and L from the one-step regression of the
   recorded current at 10 kHz, i[k+1] = a i[k] + b u[k], u[k] = K_P (i_d - i[k]): R = (1 - a) / b, L = -R h / ln a;
2. friction: constant-velocity runs both ways (velocity mode) at three speeds; joint torque tau = b w + c sgn w + d;
3. inertia: a current pulse and its opposite (current mode); J from the momentum balance of the model
   J w' = tau - b w - c sgn w - d where the axis moves (before friction is known, J and c together); a probing
   pulse too weak to move the axis only sizes the next one (its J from matching the recorded position);
4. design: current PI by pole cancellation (K_P = L w_c, K_I = R w_c); velocity PI K_P = J w_v, K_I = K_P w_v / 5;
   position PID K_P = J w_p^2, K_D = 2 zeta J w_p - b, K_I = K_P w_p / 10, feed-forward K_w = b, K_a = J (maxon:
   "velocity feedforward serves for compensation of speed-proportional friction, acceleration feedforward considers
   known inertia"); in firmware units (devices/epos2.py);
5. verification: a current step, a velocity step and a profile position move with the new gains, each against
   the response the design predicts (rise time, overshoot, settling, following error).

Safety, enforced in the drive and by the tuner: the drive's current limit 0x6410:2 set to `limits.max_current`,
its software position limits 0x607D to the start +- `limits.travel` (the drive faults, EMCY 0xFF09, past them),
its maximal speed 0x6410:4 to `limits.max_velocity`; the tuner stops at once (quick stop, then disable) when a
poll shows the axis beyond either, and the drive's heartbeat consumer (0x1016) watches the tuner's heartbeat, so
a tuner that dies leaves a drive that faults within `limits.heartbeat_timeout_s`. Every path out disables the drive.
"""
from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass, field, replace

import can
import numpy as np

from devices import epos2 as E

TUNER_NODE_ID = 0x7F          # the heartbeat the drive's consumer watches (the rig driver's master id)
RECORDER_WORDS = 512
PULSE_S = 0.05               # s, each half of an inertia pulse pair (at the current limit, up to LONGEST_PULSE_S)
LONGEST_PULSE_S = 0.2
IDENTIFICATION_ROUNDS = 3     # friction, then inertia, at most this often (until J settles within 5 %)
_FMT = {(16, True): "<h", (16, False): "<H", (32, True): "<i", (32, False): "<I"}


class TuningError(RuntimeError):
    """The tuning stopped: a limit, a fault or a drive that does not answer; the drive is left disabled."""


@dataclass(frozen=True)
class MotorData:
    """What a maxon user enters for the axis (EPOS Studio's startup wizard): motor, gear and encoder."""
    torque_constant: float      # N m/A
    gear_ratio: float           # motor turns per joint turn
    gear_efficiency: float
    counts_per_turn: int        # encoder counts per motor turn (x4 quadcounts)

    @property
    def torque_per_amp(self) -> float:
        return self.torque_constant * self.gear_ratio * self.gear_efficiency

    @property
    def qc_per_rad(self) -> float:
        """Quadcounts per joint radian."""
        return 4 * self.counts_per_turn * self.gear_ratio / (2 * math.pi)

    @property
    def rpm_per_rad_s(self) -> float:
        """Motor rpm per joint rad/s."""
        return self.gear_ratio * 60.0 / (2 * math.pi)


SOFT_LIMIT_FACTOR = 1.1   # the session's software position limits 0x607D at start +- this x the travel


@dataclass(frozen=True)
class Limits:
    max_current: float = 2.0          # A, the drive's output current limit while tuning
    travel: float = 0.3               # rad either side of where the axis stands
    max_velocity: float = 1.0         # rad/s at the joint
    heartbeat_period_s: float = 0.01  # the tuner's heartbeat
    heartbeat_timeout_s: float = 0.25  # the drive's consumer time for it
    joint_range: tuple[float, float] | None = None   # rad: where the joint may go ([driver.axis] position_min/max);
                                                     # the session's software limits must lie inside it


@dataclass(frozen=True)
class Targets:
    current_bandwidth_hz: float = 1000.0
    velocity_bandwidth_hz: float = 20.0
    position_bandwidth_hz: float = 8.0
    damping: float = 0.7


@dataclass
class Identified:
    resistance: float     # ohm
    inductance: float     # H
    inertia: float        # kg m^2 at the joint
    viscous: float        # N m s/rad at the joint
    coulomb: float        # N m at the joint
    offset: float         # N m, a constant load (gravity on a resting axis, cogging bias)


@dataclass
class Gains:
    """Firmware units (the objects' values) and their SI meaning at the joint (current: at the winding)."""
    current: tuple[int, int]
    velocity: tuple[int, int]
    position: tuple[int, int, int]
    si: dict = field(default_factory=dict)


@dataclass
class Response:
    """A recorded step response against the one the design predicts."""
    name: str
    unit: str
    t: np.ndarray
    command: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    metrics: dict
    predicted_metrics: dict


@dataclass
class TuningResult:
    identified: Identified
    gains: Gains
    responses: list[Response]
    fits: dict          # the identification data and model outputs, for the plot


def step_metrics(t: np.ndarray, y: np.ndarray, y0: float, y1: float, t0: float = 0.0, band: float = 0.02) -> dict:
    """Rise time 10-90 %, overshoot (fraction of the step), settling time into +-band of the step, from t0."""
    span = y1 - y0
    if span == 0:
        raise ValueError("a step of zero height")
    s = (y - y0) / span
    after = t >= t0
    ts, ss = t[after], s[after]

    def first(cond):
        idx = np.flatnonzero(cond)
        return float(ts[idx[0]]) if idx.size else math.nan
    rise = first(ss >= 0.9) - first(ss >= 0.1)
    outside = np.flatnonzero(np.abs(ss - 1.0) > band)
    settle = float(ts[outside[-1] + 1] - t0) if outside.size and outside[-1] + 1 < ts.size else (
        0.0 if not outside.size else math.nan)
    return {"rise_s": rise, "overshoot": max(0.0, float(ss.max()) - 1.0), "settling_s": settle}


def unpack_recording(buf: bytes, variables, max_samples: int, recorded: int, start: int) -> list[np.ndarray]:
    """0x201B read back: one ring buffer per variable, variable k's at max_samples x (words before it), each sample
    padded to whole little-endian words; the `recorded` samples from offset `start`, in time order (§1.6a)."""
    out, off = [], 0
    for _, _, bits, signed in variables:
        words = max(1, bits // 16)
        fmt = _FMT[(bits, signed)]
        need = off + 2 * words * max_samples
        if len(buf) < need:
            raise TuningError(f"the data recorder's buffer holds {len(buf)} bytes, {need} expected")
        ring = [struct.unpack_from(fmt, buf, off + 2 * words * k)[0] for k in range(max_samples)]
        out.append(np.array([ring[(start + k) % max_samples] for k in range(recorded)], dtype=float))
        off += 2 * words * max_samples
    return out


# -- the identification fits (pure functions: tested on their own) -----------------------------------------------
def fit_winding(current: np.ndarray, demand: np.ndarray, kp: float, h: float) -> tuple[float, float]:
    """R, L from a current pulse under a P-only regulator of gain kp [V/A], samples h apart (docs/tuning.md §3)."""
    i0, i1, d1 = current[:-1], current[1:], demand[1:]
    u = kp * (d1 - i0)
    rows = (np.abs(d1) > 0) | (np.abs(i0) > 0)   # the step and the decay after it
    (a, b), *_ = np.linalg.lstsq(np.column_stack([i0[rows], u[rows]]), i1[rows], rcond=None)
    if not (0 < a < 1 and b > 0):
        raise TuningError(f"current step does not fit an R-L winding (a = {a:.3f}, b = {b:.4g})")
    r = (1 - a) / b
    return float(r), float(-r * h / math.log(a))


def fit_friction(velocity: np.ndarray, torque: np.ndarray) -> tuple[float, float, float]:
    """b, c, d of tau = b w + c sgn(w) + d from steady runs at several velocities both ways; friction dissipates,
    so b and c are held at 0 when the unconstrained fit makes them negative (coupling torques of a chain)."""
    columns = {"b": velocity, "c": np.sign(velocity), "d": np.ones_like(velocity)}
    free = ["b", "c", "d"]
    while True:
        coef, *_ = np.linalg.lstsq(np.column_stack([columns[k] for k in free]), torque, rcond=None)
        fit = dict(zip(free, (float(v) for v in coef)))
        negative = [k for k in ("b", "c") if fit.get(k, 0.0) < 0]
        if not negative:
            return fit.get("b", 0.0), fit.get("c", 0.0), fit["d"]
        free.remove(min(negative, key=lambda k: fit[k]))


def simulate_axis(t: np.ndarray, torque: np.ndarray, inertia: float, viscous: float, coulomb: float, offset: float,
                  q0: float = 0.0, v0: float = 0.0) -> np.ndarray:
    """Position of J w' = tau - b w - c sgn w - d (sticking while |tau - d| <= c at rest), zero-order hold."""
    q, v, out = q0, v0, np.empty_like(t)
    for k in range(t.size):
        out[k] = q
        if k + 1 == t.size:
            break
        dt = t[k + 1] - t[k]
        drive = torque[k] - offset
        if v == 0.0 and abs(drive) <= coulomb:
            continue
        sgn = math.copysign(1.0, v if v != 0.0 else drive)
        v_new = v + (drive - viscous * v - coulomb * sgn) / inertia * dt
        if v != 0.0 and v_new * v < 0 and abs(drive) <= coulomb:
            v_new = 0.0  # friction stops the axis within the step
        q += 0.5 * (v + v_new) * dt
        v = v_new
    return out


def fit_inertia_coulomb(t, torque, position, viscous, offset, v0: float = 0.0) -> tuple[float, float]:
    """J and Coulomb friction together from a pulse pair (friction not yet identified): the accelerating and the
    braking half load the axis with tau - c and -tau - c, so both are seen; c on a grid, J by `fit_inertia`."""
    top = float(np.max(np.abs(torque - offset)))
    best = None
    for c in np.linspace(0.0, 0.95 * top, 20):
        j = fit_inertia(t, torque, position, viscous, float(c), offset, v0)
        err = float(np.sum((simulate_axis(t, torque, j, viscous, float(c), offset, float(position[0]), v0) - position) ** 2))
        if best is None or err < best[0]:
            best = (err, j, float(c))
    return best[1], best[2]


def slope(t: np.ndarray, y: np.ndarray, half: int) -> np.ndarray:
    """dy/dt by a least-squares line through the 2 half + 1 samples around each one (uniform t); NaN at the ends."""
    k = np.arange(-half, half + 1, dtype=float)
    h = float(t[1] - t[0])
    out = np.full(y.size, np.nan)
    if y.size > 2 * half:
        out[half:y.size - half] = np.convolve(y, k[::-1] / (np.sum(k * k) * h), mode="valid")
    return out


def steady_run(t: np.ndarray, position: np.ndarray, torque: np.ndarray, inertia: float, half: int = 10) -> tuple[float, float]:
    """One velocity run of the friction identification: its mean speed and the torque that friction took over it, by
    the momentum balance int tau dt - J (w_end - w_start) = int tau_f dt (w at the ends from a 2 half + 1-sample
    line). Exact for a run that has not settled: the velocity loop's slow integrator tail carries J w' of the order
    of the friction itself (0.05 N m on the wrist 0.1 s after the speed step)."""
    w = slope(t, position, half)
    i0, i1 = half, t.size - 1 - half
    span = float(t[i1] - t[i0])
    mean_speed = float(position[i1] - position[i0]) / span
    drive = float(np.mean(torque[i0:i1]))   # each sample's torque held until the next
    return mean_speed, drive - inertia * float(w[i1] - w[i0]) / span


def fit_inertia_moving(t, torque, position, viscous, coulomb, offset, fraction: float = 0.25, half: int = 4,
                       span: int = 10, min_speed: float = 0.0):
    """J from the momentum balance J (w(t+T) - w(t)) = int_t^{t+T} (tau - b w - c sgn w - d) dt over every interval
    of `span` samples in which the axis runs one way faster than `fraction` of its peak speed, by least squares;
    with `coulomb` None, (J, c) together (linear in both: the accelerating and the braking half of a pulse pair
    separate them). Where it moves, friction is the Coulomb-plus-viscous of the steady runs; near rest (breakaway,
    a real gear's or MuJoCo's soft friction) it is not, and a position match over the whole pulse takes that for
    inertia (5-13 % low on the emulated wrist). ValueError when the axis hardly moved (peak below `min_speed`)."""
    w = slope(t, position, half)
    w0 = np.nan_to_num(w)
    peak = float(np.max(np.abs(w0)))
    moving = np.abs(w0) > fraction * peak
    # an estimate whose window spans a step of the torque rounds the corner of w: not an end of an interval
    edge = np.flatnonzero(np.abs(np.diff(torque)) > 0.25 * np.max(np.abs(torque)))
    smooth = np.ones(t.size, bool)
    for e in edge:
        smooth[max(0, e - half + 1):e + half + 1] = False
    dt = np.diff(t)

    def integral(y):   # int y dt from t[0], the value held between samples
        return np.concatenate([[0.0], np.cumsum(y[:-1] * dt)])
    load = integral(torque - viscous * w0 - offset - (coulomb or 0.0) * np.sign(w0))
    sgn = integral(np.sign(w0))
    rows, rhs = [], []
    for i in range(0, t.size - span):
        j = i + span
        if smooth[i] and smooth[j] and moving[i:j + 1].all() and abs(np.sign(w[i:j + 1]).sum()) == span + 1:
            rows.append([w[j] - w[i]] if coulomb is not None else [w[j] - w[i], sgn[j] - sgn[i]])
            rhs.append(load[j] - load[i])
    if len(rows) < 10 or peak <= min_speed:
        raise ValueError(f"the axis hardly moved (peak {peak:.3f} rad/s, {len(rows)} intervals above "
                         f"{fraction:.0%} of it)")
    a, y = np.array(rows), np.array(rhs)
    if coulomb is None and not ((a[:, 0] * a[:, 1] > 0).any() and (a[:, 0] * a[:, 1] < 0).any()):
        raise ValueError("the pulse does not separate inertia from friction (it only speeds the axis up or only "
                         "slows it down)")
    x = np.linalg.lstsq(a, y, rcond=None)[0]
    return float(x[0]) if coulomb is not None else (float(x[0]), float(x[1]))


def fit_inertia(t, torque, position, viscous, coulomb, offset, v0: float = 0.0) -> float:
    """J that makes the model's position match the recorded one, from the recorded start position and velocity v0
    (golden-section search on log J)."""
    q0 = float(position[0])

    def cost(log_j):
        sim = simulate_axis(t, torque, math.exp(log_j), viscous, coulomb, offset, q0, v0)
        return float(np.sum((sim - position) ** 2))
    lo, hi = math.log(1e-7), math.log(1e3)
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = cost(a), cost(b)
    for _ in range(80):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = cost(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = cost(b)
    return math.exp(0.5 * (lo + hi))


def _regulators(ident: Identified, targets: Targets, motor: MotorData) -> Gains:
    """The three regulators from the identified plant and the target bandwidths; ValueError when a gain leaves the
    firmware's range."""
    wc = 2 * math.pi * targets.current_bandwidth_hz
    wv = 2 * math.pi * targets.velocity_bandwidth_hz
    wp = 2 * math.pi * targets.position_bandwidth_hz
    j, b = ident.inertia, ident.viscous
    kv_p = j * wv
    kv_i = kv_p * wv / 5
    kp = j * wp ** 2
    kd = max(2 * targets.damping * j * wp - b, 0.0)
    ki = kp * wp / 10
    g, k = motor.gear_ratio, motor.torque_per_amp
    return Gains(current=E.current_gains(ident.inductance, ident.resistance, targets.current_bandwidth_hz),
                 velocity=E.velocity_gains(kv_p, kv_i, g, k), position=E.position_gains(kp, ki, kd, g, k, b, j),
                 si={"current": (ident.inductance * wc, ident.resistance * wc), "velocity": (kv_p, kv_i),
                     "position": (kp, ki, kd, b, j)})


def design(ident: Identified, targets: Targets, motor: MotorData) -> Gains:
    """The three regulators from the identified plant and the target bandwidths (docs/tuning.md §3); a TuningError
    naming the highest velocity or position bandwidth that fits the firmware's gain range when one does not."""
    try:
        return _regulators(ident, targets, motor)
    except ValueError as exc:
        fits = []
        for name in ("velocity_bandwidth_hz", "position_bandwidth_hz"):
            lo, hi = 0.0, getattr(targets, name)      # bisection on this loop's bandwidth, the others as asked
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                try:
                    _regulators(ident, replace(targets, **{name: mid}), motor)
                    lo = mid
                except ValueError:
                    hi = mid
            if 0 < lo < getattr(targets, name) * 0.999:
                fits.append(f"--{name[:-3].replace('_', '-')} {math.floor(lo * 10) / 10:g} fits")
        raise TuningError(f"{exc}: lower the target bandwidths for this axis"
                          + (f" ({', '.join(fits)})" if fits else "")) from None


def predict_current_step(t, t0: float, step: float, gains: Gains, ident: Identified, h: float) -> np.ndarray:
    """The designed digital PI current loop (sample h, zero-order hold) on the identified winding."""
    kp, ki = E.gains_si(0x60F6, gains.current, 1.0, 1.0)
    a = math.exp(-ident.resistance / ident.inductance * h)
    i, integ, out = 0.0, 0.0, []
    for tk in t:
        out.append(i)
        if tk < t0:
            continue
        err = step - i
        u = kp * err + integ
        integ += ki * err * h
        i = a * i + (1 - a) * u / ident.resistance
    return np.array(out)


def predict_velocity_step(t, w_target, gains: Gains, ident: Identified, motor: MotorData, period=1e-3):
    """The designed PI velocity loop on the identified axis, sampled like the drive's (joint rad/s)."""
    kp, ki = E.gains_si(0x60F9, gains.velocity, motor.gear_ratio, motor.torque_per_amp)
    v, integ, out = 0.0, 0.0, []
    n_sub = 10
    for _ in t:
        out.append(v)
        err = w_target - v
        integ += err * period
        tau = kp * err + ki * integ
        for _ in range(n_sub):
            fr = ident.coulomb * math.copysign(1.0, v) if v else 0.0
            v += (tau - ident.viscous * v - fr - ident.offset) / ident.inertia * period / n_sub
    return np.array(out)


def predict_position(t, demand, gains: Gains, ident: Identified, motor: MotorData, q0: float, period=1e-3):
    """The designed PID position loop following the recorded demand, on the identified axis (joint rad)."""
    kp, ki, kd, kw, ka = (E.gains_si(0x60FB, gains.position, motor.gear_ratio, motor.torque_per_amp) + (0.0, 0.0))[:5]
    v_dem = np.gradient(demand, period)
    a_dem = np.gradient(v_dem, period)
    q, v, integ, prev, out = q0, 0.0, 0.0, demand[0] - q0, []
    n_sub = 10
    for k in range(t.size):
        out.append(q)
        err = demand[k] - q
        integ += err * period
        tau = kp * err + ki * integ + kd * (err - prev) / period + kw * v_dem[k] + ka * a_dem[k]
        prev = err
        for _ in range(n_sub):
            fr = ident.coulomb * math.copysign(1.0, v) if v else 0.0
            a = (tau - ident.viscous * v - fr - ident.offset) / ident.inertia
            if v == 0.0 and abs(tau - ident.offset) <= ident.coulomb:
                a = 0.0
            v += a * period / n_sub
            q += v * period / n_sub
    return np.array(out)


# -- the session with the drive ------------------------------------------------------------------------------
class _DriveClock(can.Listener):
    """The drive's time: the stamp of its latest heartbeat (every producer period)."""

    def __init__(self, node_id: int):
        self.cob = E.COB_HEARTBEAT + node_id
        self.stamp = None
        self.seen = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.cob and not msg.is_remote_frame:
            self.stamp = msg.timestamp
            self.seen.set()


class Tuner:
    """One tuning session on `node` (a canopen.RemoteNode on a connected network)."""

    def __init__(self, node, motor: MotorData, limits: Limits = Limits(), targets: Targets = Targets(),
                 progress=None, wall_timeout_s: float = 120.0, hold=()):
        self.node = node
        self.hold = list(hold)   # the other axes of a chain: held where they stand while this one is tuned
        self.motor = motor
        self.limits = limits
        self.targets = targets
        self.progress = progress or (lambda text: None)
        self.wall_timeout_s = wall_timeout_s
        self._clock = _DriveClock(node.id)
        self._heartbeat = None
        self.phase = "start"
        self._home_qc = 0
        self._recorder_setup = None   # the data recorder's configuration this session last wrote

    # -- SDO helpers ---------------------------------------------------------------------------------
    def _obj(self, index: int, sub: int | None):
        """An object of the node's dictionary: a variable (sub None, or 0 of a variable) or an array's or record's
        entry (sub 0 is its number of entries)."""
        obj = self.node.sdo[index]
        return obj[sub] if sub is not None and hasattr(obj, "__getitem__") else obj

    def _set(self, index: int, value: int, sub: int | None = None) -> None:
        self._obj(index, sub).raw = int(value)

    def _get(self, index: int, sub: int | None = None) -> int:
        return self._obj(index, sub).raw

    def _until(self, done, timeout_s: float | None, failure, limits: bool = True) -> None:
        """Poll (every 2 ms, the limits with it) until `done()`; TuningError with `failure` (a text, or a function
        giving it) once `timeout_s` of the drive's time (its heartbeat stamps) has passed, and when the heartbeat
        stops (`wall_timeout_s` of the wall clock without the condition)."""
        t0 = self._clock.stamp
        deadline = time.monotonic() + self.wall_timeout_s
        def text():
            return failure() if callable(failure) else failure
        while not done():
            if timeout_s is not None and self._clock.stamp - t0 > timeout_s:
                raise TuningError(text())
            if time.monotonic() > deadline:
                raise TuningError(f"{self.phase}: {text()} in {self.wall_timeout_s:g} s of the wall clock (has the "
                                  f"drive's heartbeat stopped?)")
            if limits:
                self._check_limits()
            time.sleep(0.002)

    def wait(self, seconds: float) -> None:
        """Let `seconds` of the drive's time pass (counted on its heartbeat stamps), polling the limits."""
        t0 = self._clock.stamp
        self._until(lambda: self._clock.stamp - t0 >= seconds, None, f"{seconds} s of drive time not reached")

    def _check_limits(self) -> None:
        sw = self._get(0x6041)
        if E.sw_state(sw) in (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED):
            raise TuningError(f"{self.phase}: the drive faulted (statusword 0x{sw:04X}, last error 0x{self._last_error():04X})")
        q = (self._get(0x6064) - self._home_qc) / self.motor.qc_per_rad
        if abs(q) > self.limits.travel:
            raise TuningError(f"{self.phase}: travel limit: the axis is {q:+.3f} rad from its start (limit {self.limits.travel} rad)")
        w = self._get(0x606C) / self.motor.rpm_per_rad_s
        if abs(w) > 1.2 * self.limits.max_velocity:
            raise TuningError(f"{self.phase}: velocity limit: {w:+.2f} rad/s (limit {self.limits.max_velocity} rad/s)")

    def _last_error(self) -> int:
        return self._get(0x1003, 1) & 0xFFFF if self._get(0x1003, 0) else 0

    # -- CiA 402 by SDO --------------------------------------------------------------------------------
    def _enable(self, mode: int) -> None:
        self._set(0x6040, E.CW_SHUTDOWN)
        self._set(0x6060, mode)
        for cw in (E.CW_SHUTDOWN, E.CW_SWITCH_ON, E.CW_ENABLE_OPERATION):
            self._set(0x6040, cw)
        self._until(lambda: E.sw_state(self._get(0x6041)) == E.SW_OPERATION_ENABLED, 0.5,
                    lambda: (f"the drive did not enable (statusword 0x{self._get(0x6041):04X}, last error "
                             f"0x{self._last_error():04X})"), limits=False)

    @property
    def _rest_rpm(self) -> int:
        """The motor speed below which the axis counts as at rest: 2 % of the velocity limit, at least 1 rpm."""
        return max(1, int(0.02 * self.limits.max_velocity * self.motor.rpm_per_rad_s))

    def _brake(self, timeout_s: float = 1.0) -> None:
        """After an open-loop current move: the velocity regulator at 0 until the axis rests. The halves of a pulse
        pair end at SDO-write times, so the pair leaves some speed; a frictionless axis (the planar arm's joints)
        would coast on through its travel limit (0.157 rad/s after the winding's 2 A step: 0xFF09 in 2 s)."""
        self._set(0x206B, 0)
        self._set(0x6060, E.MODE_VELOCITY)      # a mode change in Operation Enabled takes effect at once (CiA 402)
        self._until(lambda: abs(self._get(0x606C)) <= self._rest_rpm, timeout_s,
                    f"{self.phase}: the axis did not come to rest within {timeout_s} s")

    def _disable(self) -> None:
        self._set(0x6040, E.CW_SHUTDOWN)

    def _return_home(self, timeout_s: float = 3.0) -> None:
        """A profile position move back to where the session started (with the gains in the drive now)."""
        m, lim = self.motor, self.limits
        phase, self.phase = self.phase, f"{self.phase}, returning to the start"
        self._enable(E.MODE_PROFILE_POSITION)
        try:
            v = int(0.3 * lim.max_velocity * m.rpm_per_rad_s)
            self._set(0x6081, v)
            self._set(0x6083, 5 * v)
            self._set(0x6084, 5 * v)
            self._set(0x607A, self._home_qc)
            self._set(0x6040, E.CW_ENABLE_OPERATION | 0x10 | 0x20)
            self._until(lambda: (abs(self._get(0x6064) - self._home_qc) <= 0.002 * m.qc_per_rad
                                 and abs(self._get(0x606C)) <= self._rest_rpm), timeout_s,
                        f"{self.phase}: the axis did not return to its start within {timeout_s} s")
            self._set(0x6040, E.CW_ENABLE_OPERATION)
        finally:
            self._disable()
            self.phase = phase

    # -- the data recorder ------------------------------------------------------------------------------
    def record(self, variables, period_ticks: int, preceding: int, trigger: int, act=None, force: bool = False,
               then=None):
        """Arm the recorder on `variables` ((index, sub, bits, signed)), call `act()` (which makes the move), wait
        until the recording is complete, call `then()` (the buffer's upload takes a while: stop the move before it),
        read the buffer; the samples per variable, in time order, and their spacing in s."""
        self._set(0x2010, 0)
        setup = (tuple(variables), period_ticks, preceding, trigger)
        if setup != self._recorder_setup:   # each SDO write lets the axis run on (~5-30 ms of drive time on the arm)
            self._set(0x2014, len(variables))
            for k, (index, sub, _, _) in enumerate(variables, start=1):
                self._set(0x2015, index, k)
                self._set(0x2016, sub, k)
            self._set(0x2012, period_ticks)
            self._set(0x2013, preceding)
            self._set(0x2011, trigger)
            self._recorder_setup = setup
        self._set(0x2010, 0x3 if force else 0x1)
        if act is not None:
            act()
        self._until(lambda: not self._get(0x2017) & 0x1, None, "the data recorder did not finish")
        if then is not None:
            then()
        n_max, n, start = self._get(0x2018), self._get(0x2019), self._get(0x201A)
        buf = self.node.sdo.upload(0x201B, 0)
        return unpack_recording(buf, variables, n_max, n, start), period_ticks * E.REGULATOR_PERIOD_S["current"]

    # -- the session --------------------------------------------------------------------------------------
    def run(self) -> TuningResult:
        net = self.node.network
        net.notifier.add_listener(self._clock)
        saved = {}
        try:
            self._start_session(saved)
            ident, fits = self.identify()
            gains = design(ident, self.targets, self.motor)
            self.progress(f"design: current {gains.current}, velocity {gains.velocity}, position {gains.position}")
            self.write_gains(gains)
            responses = self.verify(ident, gains)
            return TuningResult(ident, gains, responses, fits)
        finally:
            try:
                self._disable()
            finally:
                self._end_session(saved)
                net.notifier.remove_listener(self._clock)

    def _start_session(self, saved: dict) -> None:
        lim, m = self.limits, self.motor
        self._home_qc = self._get(0x6064)   # travel counts from here
        if lim.joint_range is not None:     # before anything moves: the session's limits inside the joint's range
            q0, reach = self._home_qc / m.qc_per_rad, SOFT_LIMIT_FACTOR * lim.travel
            lo, hi = lim.joint_range
            if not (lo <= q0 - reach and q0 + reach <= hi):
                room = max(min(q0 - lo, hi - q0), 0.0) / SOFT_LIMIT_FACTOR
                raise TuningError(f"node {self.node.id}: at {q0:+.3f} rad a travel of {lim.travel} rad (software limits "
                                  f"+-{reach:.3f} rad) leaves the joint's range [{lo}, {hi}] rad: a travel of at most "
                                  f"{room:.3f} rad from here")
        self._set(0x1017, 10)           # the drive's heartbeat: the tuner's clock
        if not self._clock.seen.wait(5.0):
            raise TuningError(f"node {self.node.id} sends no heartbeat")
        sw = self._get(0x6041)
        if E.sw_state(sw) in (E.SW_FAULT, E.SW_FAULT_REACTION_DISABLED, E.SW_FAULT_REACTION_ENABLED):
            self._set(0x6040, E.CW_FAULT_RESET)
        self._heartbeat = self.node.network.bus.send_periodic(
            can.Message(arbitration_id=E.COB_HEARTBEAT + TUNER_NODE_ID, data=[E.NMT_STATE_OPERATIONAL],
                        is_extended_id=False), lim.heartbeat_period_s)
        self.wait(3 * lim.heartbeat_period_s)
        self._set(0x1016, (TUNER_NODE_ID << 16) | int(lim.heartbeat_timeout_s * 1000), 1)
        for key in ((0x6410, 2), (0x6410, 4), (0x607D, 1), (0x607D, 2), (0x6065, 0)):
            saved[key] = self._get(*key)
        span = int(lim.travel * m.qc_per_rad)
        self._set(0x6410, int(lim.max_current * 1000), 2)
        self._set(0x6410, max(1, int(lim.max_velocity * m.rpm_per_rad_s)), 4)
        self._set(0x607D, self._home_qc - int(SOFT_LIMIT_FACTOR * span), 1)
        self._set(0x607D, self._home_qc + int(SOFT_LIMIT_FACTOR * span), 2)
        self._set(0x6065, span)     # the following error a move of the identification may run up (EMCY 0x8611 past it)
        for other in self.hold:   # profile position mode at the present position: the drive's own loop holds it
            sdo = other.sdo
            sdo[0x1016][1].raw = (TUNER_NODE_ID << 16) | int(lim.heartbeat_timeout_s * 1000)
            sdo[0x6040].raw = E.CW_SHUTDOWN
            sdo[0x6060].raw = E.MODE_PROFILE_POSITION
            for cw in (E.CW_SHUTDOWN, E.CW_SWITCH_ON, E.CW_ENABLE_OPERATION):
                sdo[0x6040].raw = cw
            sdo[0x607A].raw = sdo[0x6064].raw
            sdo[0x6040].raw = E.CW_ENABLE_OPERATION | 0x10 | 0x20
        held = f"; holding node(s) {', '.join(str(o.id) for o in self.hold)}" if self.hold else ""
        self.progress(f"node {self.node.id}: limits {lim.max_current} A, +-{lim.travel} rad, {lim.max_velocity} rad/s; "
                      f"heartbeat consumer {lim.heartbeat_timeout_s * 1000:.0f} ms on node {TUNER_NODE_ID}{held}")

    def _end_session(self, saved: dict) -> None:
        try:
            for other in self.hold:
                other.sdo[0x6040].raw = E.CW_SHUTDOWN
                other.sdo[0x1016][1].raw = 0
            for (index, sub), value in saved.items():
                self._set(index, value, sub)
            self._set(0x1016, 0, 1)
        finally:
            if self._heartbeat is not None:
                self._heartbeat.stop()

    def write_gains(self, gains: Gains) -> None:
        for index, values in ((0x60F6, gains.current), (0x60F9, gains.velocity), (0x60FB, gains.position)):
            for sub, v in enumerate(values, start=1):
                self._set(index, v, sub)

    # -- identification --------------------------------------------------------------------------------
    def identify(self) -> tuple[Identified, dict]:
        lim = self.limits
        fits = {}
        self.phase = "winding"
        # 1. the winding: a current step with the regulator's I part off
        kp_units, ki_units = self._get(0x60F6, 1), self._get(0x60F6, 2)
        kp = kp_units * E.GAIN_UNITS["current_p"]
        step_ma = int(1000 * min(lim.max_current, 2.0))
        self._set(0x60F6, 0, 2)
        try:
            self._enable(E.MODE_CURRENT)
            self._set(0x2030, 0)

            # a pulse and its opposite within the recording: the rotor barely moves and ends at rest
            (i, d), h = self.record([(0x6078, 0, 16, True), (0x2031, 0, 16, True)], 1, 8, 0x1,
                                    act=lambda: self._current_pulses(step_ma, 0.005))
            self._brake()
        finally:
            self._disable()
            self._set(0x60F6, ki_units, 2)
        r, ell = fit_winding(i / 1000.0, d / 1000.0, kp, h)
        fits["winding"] = {"t": np.arange(i.size) * h, "current": i / 1000.0, "demand": d / 1000.0}
        self.progress(f"winding: R = {r:.4f} ohm, L = {ell * 1e3:.4f} mH (step {step_ma} mA, {i.size} samples at {h * 1e6:.0f} us)")
        # the identified current loop, so that the mechanics see a fast one
        wc_gains = E.current_gains(ell, r, self.targets.current_bandwidth_hz)
        self._set(0x60F6, wc_gains[0], 1)
        self._set(0x60F6, wc_gains[1], 2)
        self.phase = "inertia (first estimate)"
        # 2. inertia with Coulomb friction, viscous not known yet: the velocity and position loops of the next steps
        # are designed on each estimate (clipped to the firmware's range)
        j0, _, _ = self._inertia(0.0, None, 0.0)
        # 3.-4. friction from steady runs on a velocity loop designed for the latest J, then J again with that
        # friction; repeated while J moves by more than 5 % (the ch. 2 arm's first joint, its neighbour held: the
        # (J, c) estimate 0.02-0.05 against 0.07, and the runs' balance on it read 0.08-0.57 N m s/rad of viscous
        # friction on a frictionless joint); on the wrist the first J is within 1 %, one round
        j = j0
        for round_ in range(1, IDENTIFICATION_ROUNDS + 1):
            self.phase = "friction" if round_ == 1 else f"friction (round {round_})"
            b, c, off = self._friction(j, fits)
            self.phase = "inertia" if round_ == 1 else f"inertia (round {round_})"
            j_prev, (j, data, i_pulse) = j, self._inertia(b, c, off)
            fits["inertia"] = data
            self.progress(f"inertia: J = {j:.5f} kg m^2 at the joint (before: {j_prev:.5f}; pulses of {i_pulse:.3f} A)")
            if abs(j - j_prev) <= 0.05 * j:
                break
        return Identified(resistance=r, inductance=ell, inertia=j, viscous=b, coulomb=c, offset=off), fits

    def _friction(self, j0: float, fits: dict) -> tuple[float, float, float]:
        """Steady runs at three speeds, both ways, on the velocity loop in the drive; (b, c, d) by least squares."""
        m, lim = self.motor, self.limits
        speeds = [f * lim.max_velocity for f in (0.15, 0.35, 0.6)]
        runs = [sgn * w for w in speeds for sgn in (1, -1)]
        w_meas, tau_meas = [], []
        self._enable(E.MODE_VELOCITY)
        try:
            for w in runs:   # each run returns the axis to where the one before it started
                self._set(0x206B, int(round(w * m.rpm_per_rad_s)))
                self.wait(0.1)    # the velocity loop settles; then 170 samples 1 ms apart
                # at rest while the buffer uploads: the upload lasts 0.1-1 s of drive time (SDO segments), which a
                # run at the next speed would add to its travel (0.58 rad at 0.6 rad/s on the arm: 0xFF09)
                (pos, cur), hs = self.record([(0x6064, 0, 32, True), (0x6078, 0, 16, True)], 10, 0, 0, force=True,
                                             then=lambda: self._set(0x206B, 0))
                # the torque that accelerates J taken off, so a run that has not quite settled does not read as
                # friction
                w_run, tau_run = steady_run(np.arange(pos.size) * hs, pos / m.qc_per_rad,
                                            cur / 1000.0 * m.torque_per_amp, j0)
                w_meas.append(w_run)
                tau_meas.append(tau_run)
            self.wait(0.15)
        finally:
            self._disable()
        b, c, off = fit_friction(np.array(w_meas), np.array(tau_meas))
        fits["friction"] = {"velocity": np.array(w_meas), "torque": np.array(tau_meas), "b": b, "c": c, "d": off}
        self.progress(f"friction: viscous {b:.4f} N m s/rad, Coulomb {c:.4f} N m, offset {off:+.4f} N m "
                      f"({len(w_meas)} runs, {min(speeds):.2f}-{max(speeds):.2f} rad/s, J {j0:.5f} taken off)")
        return b, c, off

    def _inertia(self, b: float, c: float | None, off: float):
        """Pulse pairs of rising current (from 2 % of the limit), then at the current limit of rising length (50 to
        200 ms each half), until one moves the axis at 30-60 % of the velocity limit; J from that one (and c with it
        when `c` is None). (J, fit data, the pulse's A)."""
        lim = self.limits
        amps, half = 0.02 * lim.max_current, PULSE_S
        for _ in range(8):
            j, data = self._inertia_pulse(amps, b, c, off, half)
            t, q = data["t"], data["position"]
            peak = float(np.max(np.abs(np.diff(q)) / np.diff(t))) if t.size > 1 else 0.0
            if peak >= 0.3 * lim.max_velocity or (amps >= lim.max_current and half >= LONGEST_PULSE_S):
                if data["moved"]:
                    self._preliminary(j, b)
                    self._return_home()
                break
            # a probing pulse (the pair ends near where it began; the brake stopped the axis): its J could be far off
            # (0.0004 for 0.06 kg m^2; 0.012 for 0.07 on the ch. 2 arm's first joint, whose return then did not
            # settle), so neither gains from it nor a return on the drive's untuned gains (the EDS defaults ring at
            # 1.7 Hz, damping ~0.05, on the arm's first joint)
            gain = 0.5 * lim.max_velocity / max(peak, 1e-9)
            if amps < lim.max_current:
                amps = min(lim.max_current, amps * min(5.0, gain))
            else:   # a heavy axis (the planar arm's first joint with its neighbour held): a longer pulse
                half = min(LONGEST_PULSE_S, half * min(4.0, gain))
        return j, data, amps

    def _current_pulses(self, ma: int, seconds: float) -> None:
        """Current mode: `ma` for `seconds`, then -`ma` as long (the axis ends near rest), then 0."""
        for value in (ma, -ma):
            self._set(0x2030, value)
            self.wait(seconds)
        self._set(0x2030, 0)

    def _preliminary(self, j: float, b: float) -> None:
        """Velocity and position gains from the estimate so far, for the moves of the identification itself."""
        m, t = self.motor, self.targets
        k = E.to_motor(m.gear_ratio, m.torque_per_amp)
        wv, wp = 2 * math.pi * t.velocity_bandwidth_hz, 2 * math.pi * t.position_bandwidth_hz
        values = {(0x60F9, 1, "velocity_p"): j * wv, (0x60F9, 2, "velocity_i"): j * wv * wv / 5,
                  (0x60FB, 1, "position_p"): j * wp ** 2, (0x60FB, 2, "position_i"): j * wp ** 3 / 10,
                  (0x60FB, 3, "position_d"): max(2 * t.damping * j * wp - b, 0.0)}
        for (index, sub, unit), v in values.items():
            self._set(index, min(E.GAIN_MAX, max(0, round(v / k / E.GAIN_UNITS[unit]))), sub)

    def _inertia_pulse(self, amps: float, b: float, c: float | None, off: float, half: float = PULSE_S):
        m = self.motor
        ma = int(round(amps * 1000))
        ticks = int(round(10 * half / PULSE_S))   # the recording spans 3.4 x the pulse pair (170 samples)
        self._enable(E.MODE_CURRENT)
        try:
            self._set(0x2030, 0)

            (pos, cur), h = self.record([(0x6064, 0, 32, True), (0x6078, 0, 16, True)], ticks, 10, 0x1,
                                        act=lambda: self._current_pulses(ma, half))
            self._brake()
        finally:
            self._disable()
        self.wait(0.05)
        t = np.arange(pos.size) * h
        q = pos / m.qc_per_rad
        tau = cur / 1000.0 * m.torque_per_amp
        on = np.flatnonzero(np.abs(cur) > 0)
        k0 = int(on[0]) if on.size else 0
        v0 = float(np.polyfit(t[:k0], q[:k0], 1)[0]) if k0 >= 3 else 0.0   # the axis may still drift: from before
        moved = True
        try:
            fit = fit_inertia_moving(t, tau, q, b, c, off, min_speed=0.1 * self.limits.max_velocity)
        except ValueError:   # a probing pulse too weak to move the axis: its J only sizes the next pulse
            moved = False
            fit = fit_inertia_coulomb(t, tau, q, b, off, v0) if c is None else fit_inertia(t, tau, q, b, c, off, v0)
        j, c = fit if c is None else (fit, c)
        return j, {"t": t, "position": q, "torque": tau, "model": simulate_axis(t, tau, j, b, c, off, q[0], v0),
                   "moved": moved}

    # -- verification ------------------------------------------------------------------------------------
    def verify(self, ident: Identified, gains: Gains) -> list[Response]:
        m, lim = self.motor, self.limits
        out = []
        self.phase = "verification: current step"
        # current step: at most 1 A, and no more than moves the identified inertia at half the velocity limit in
        # 40 ms (each half lasts 10 ms of drive time by the request, up to 40 ms by the SDO writes' timing; the
        # arm's light distal joint ran through 1.2 x its limit at 1 A)
        step = min(1.0, lim.max_current / 2, 0.5 * lim.max_velocity * ident.inertia / (m.torque_per_amp * 0.04))
        self._return_home()
        self._enable(E.MODE_CURRENT)
        try:
            self._set(0x2030, 0)

            def pulse():   # the step, then its opposite: the axis ends at rest
                self._set(0x2030, int(step * 1000))
                self.wait(0.01)
                self._set(0x2030, -int(step * 1000))
                self.wait(0.01)
                self._set(0x2030, 0)
            (i, d), h = self.record([(0x6078, 0, 16, True), (0x2031, 0, 16, True)], 1, 8, 0x1, act=pulse)
            self._brake()
        finally:
            self._disable()
        on = d > 0
        last = int(np.flatnonzero(on)[-1]) if on.any() else i.size - 1
        if on.any() and not np.all(on[np.flatnonzero(on)[0]:last + 1]):
            raise TuningError("the current step was interrupted before its end")
        i, d = i[:last + 1], d[:last + 1]      # the step, up to the moment it is switched off
        t = np.arange(i.size) * h
        k0 = int(np.flatnonzero(d > 0)[0])
        t0 = t[k0] - h
        pred = predict_current_step(t, t0, step, gains, ident, h)
        out.append(Response("current step", "A", t, d / 1000.0, i / 1000.0, pred,
                            step_metrics(t, i / 1000.0, 0.0, step, t0), step_metrics(t, pred, 0.0, step, t0)))
        self.wait(0.2)
        self._return_home()
        self.phase = "verification: velocity step"
        # velocity step
        w_step = 0.4 * lim.max_velocity
        self._enable(E.MODE_VELOCITY)
        try:
            self._set(0x206B, 0)
            (w,), h = self.record([(0x606C, 0, 32, True)], 10, 5, 0x1,     # at rest again before the upload
                                  act=lambda: self._set(0x206B, int(round(w_step * m.rpm_per_rad_s))),
                                  then=lambda: self._set(0x206B, 0))
            self.wait(0.2)
        finally:
            self._disable()
        t = np.arange(w.size) * h
        w = w / m.rpm_per_rad_s
        k0 = int(np.flatnonzero(np.abs(w) > 0)[0]) if np.any(np.abs(w) > 0) else 5
        t0 = t[max(k0 - 1, 0)]
        pred = np.concatenate([np.zeros(max(k0 - 1, 0)), predict_velocity_step(t[max(k0 - 1, 0):] - t0, w_step,
                                                                               gains, ident, m)])
        cmd = np.where(t >= t0, w_step, 0.0)
        quantum = 60_000.0 / (4 * m.counts_per_turn)           # rpm: one quadcount per 1 ms (epos2.md §1.4)
        band = max(0.02, 1.5 * quantum / (m.rpm_per_rad_s * w_step))
        out.append(Response("velocity step", "rad/s", t, cmd, w, pred, step_metrics(t, w, 0.0, w_step, t0, band),
                            step_metrics(t, pred, 0.0, w_step, t0, band)))
        self.phase = "verification: profile position move"
        # profile position move
        self._return_home()
        dq = min(0.1, lim.travel / 3)
        self._enable(E.MODE_PROFILE_POSITION)
        try:
            v_prof = 0.6 * lim.max_velocity
            self._set(0x6081, int(v_prof * m.rpm_per_rad_s))
            self._set(0x6083, int(10 * v_prof * m.rpm_per_rad_s))
            self._set(0x6084, int(10 * v_prof * m.rpm_per_rad_s))
            start = self._get(0x6064)
            target = start + int(round(dq * m.qc_per_rad))

            def move():
                self._set(0x607A, target)
                self._set(0x6040, E.CW_ENABLE_OPERATION | 0x10 | 0x20)
            (dem, act), h = self.record([(0x6062, 0, 32, True), (0x6064, 0, 32, True)], 40, 5, 0x1, act=move)
            self._set(0x6040, E.CW_ENABLE_OPERATION)
        finally:
            self._disable()
        t = np.arange(dem.size) * h
        dem_r, act_r = (dem - start) / m.qc_per_rad, (act - start) / m.qc_per_rad
        pred = predict_position(t, dem_r, gains, ident, m, act_r[0], period=h)
        moving = np.flatnonzero(np.diff(dem_r) != 0)
        t0 = t[moving[0]] if moving.size else 0.0
        met = step_metrics(t, act_r, 0.0, dq, t0)
        met["max_following_error_rad"] = float(np.max(np.abs(dem_r - act_r)))
        pmet = step_metrics(t, pred, 0.0, dq, t0)
        pmet["max_following_error_rad"] = float(np.max(np.abs(dem_r - pred)))
        out.append(Response("profile position move", "rad", t, dem_r, act_r, pred, met, pmet))
        for r in out:
            self.progress(f"{r.name}: rise {r.metrics['rise_s'] * 1e3:.2f} ms (predicted {r.predicted_metrics['rise_s'] * 1e3:.2f}), "
                          f"overshoot {100 * r.metrics['overshoot']:.1f} % ({100 * r.predicted_metrics['overshoot']:.1f}), "
                          f"settling {r.metrics['settling_s'] * 1e3:.1f} ms ({r.predicted_metrics['settling_s'] * 1e3:.1f})")
        return out
