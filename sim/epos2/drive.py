"""The drive side of the emulated EPOS2: the encoder in quadcounts and the velocity from its counts over 1 ms
(docs/reference/epos2.md §1.4), the averaged values 0x2027 / 0x2028, the PID position and PI velocity loops at
1 kHz (0x60FB, 0x60F9) and the PI current loop at 10 kHz (0x60F6), as maxon's controller architecture draws them
(EPOS2 Application Notes §9.3: PID on the following error with velocity and acceleration feed-forward; PI on the
velocity error): gains in firmware units converted at the motor shaft (devices.epos2.GAIN_UNITS), the current loop
on the winding's R-L with back-EMF and the supply limit; the continuous and peak current limits with the winding's
thermal time constant (0x6410); the following error (0x6065, EMCY 0x8611). Anti-windup [assumed: maxon does not
document it]: an integrator holds while its regulator's output is beyond the current limit (or the current
regulator's beyond the supply) and the error would drive it further."""
from __future__ import annotations

import math

from devices import epos2 as E

VELOCITY_WINDOW_S = 1e-3  # the drive's velocity measurement window
RAD_S_PER_RPM = 2 * math.pi / 60.0
OVER_CURRENT_FACTOR = 1.5  # hardware over-current trip at this multiple of 0x6410:2 [assumed]


class StoredValues:
    """The stored objects the drive reads on every physics step (current limits and gains, position limits),
    converted once per write to one of them (`Dictionary.generation` counts writes to `OBJECTS`) instead of on
    every step."""

    OBJECTS = frozenset({0x6410, 0x607D, 0x60F6})   # motor data (current limits), software position limits, gains
    __slots__ = ("generation", "thermal_tau_s", "hot_a2", "continuous_a", "peak_a", "trip_a", "position_min_qc",
                 "position_max_qc", "kp", "ki")

    def __init__(self, od):
        v = od.value
        self.generation = od.generation
        self.thermal_tau_s = max(v(0x6410, 5), 1) * 0.1
        i_cont, i_peak = v(0x6410, 1), v(0x6410, 2)
        self.hot_a2 = (i_cont / 1000.0) ** 2
        self.continuous_a, self.peak_a = i_cont / 1000.0, i_peak / 1000.0
        self.trip_a = OVER_CURRENT_FACTOR * i_peak / 1000.0
        self.position_min_qc, self.position_max_qc = v(0x607D, 1), v(0x607D, 2)
        self.kp = v(0x60F6, 1) * E.GAIN_UNITS["current_p"]
        self.ki = v(0x60F6, 2) * E.GAIN_UNITS["current_i"]


class StepTiming:
    """What a physics step of `dt` needs from the motor and the drive's clocks, derived once per step length."""

    __slots__ = ("dt", "span", "velocity_avg_gain", "current_avg_gain", "current_samples", "h", "decay", "dt_ns",
                 "qc_per_rad", "gear_ratio", "torque_per_amp")

    def __init__(self, p, dt: float):
        self.dt = dt
        self.dt_ns = int(round(dt * 1e9))
        self.qc_per_rad = p.quadcounts_per_rad          # the motor's constants, read once instead of every step
        self.gear_ratio = p.gear.ratio
        self.torque_per_amp = p.torque_per_amp
        self.span = max(1, int(round(VELOCITY_WINDOW_S / dt)))
        self.velocity_avg_gain = 1 - math.exp(-2 * math.pi * 5.0 * dt)
        self.current_avg_gain = 1 - math.exp(-2 * math.pi * 50.0 * dt)
        self.current_samples = dt * p.current_loop.rate_hz
        self.h = 1.0 / p.current_loop.rate_hz
        self.decay = math.exp(-p.motor.resistance / p.motor.inductance * self.h)


class Drive:
    def __init__(self, dev):
        self.dev = dev
        self._stored: StoredValues | None = None
        self._timing: StepTiming | None = None
        self.reset()

    def stored(self) -> StoredValues:
        """The step's values of the objects as they are stored now."""
        k, od = self._stored, self.dev.od
        if k is None or k.generation != od.generation:
            k = self._stored = StoredValues(od)
        return k

    def timing(self, dt: float) -> StepTiming:
        t = self._timing
        if t is None or t.dt != dt:
            t = self._timing = StepTiming(self.dev.p, dt)
        return t

    def reset(self) -> None:
        self.current = 0.0            # A, winding current
        self.current_demand = 0.0     # A
        self._current_clock = 0.0     # current-regulator samples due (fraction carried to the next step)
        self._i_integral = 0.0
        self._pos_integral = 0.0
        self._vel_integral = 0.0
        self._prev_err = 0.0
        self._thermal = 0.0           # low-passed i^2
        self.raw_qc = 0               # encoder counter
        self._offset_qc = 0           # position actual = raw - offset (set by homing)
        self.position_qc = 0
        self.velocity_rpm = 0
        self.velocity_avg_rpm = 0.0
        self.current_avg_ma = 0.0
        self._prev_raw = None
        self._raw_history: list[int] = []   # encoder counts of the last VELOCITY_WINDOW_S
        self.following_error_qc = 0

    def clear_regulators(self) -> None:
        self._pos_integral = self._vel_integral = 0.0
        self._prev_err = 0.0

    def set_reference(self, offset_qc: int) -> None:
        """Homing: position actual = encoder count - offset from now on."""
        self._offset_qc = offset_qc
        self.position_qc = self.raw_qc - self._offset_qc

    def sense(self, q_joint: float, dt: float, encoder_ok: bool) -> bool:
        """Read the encoder at joint angle q; returns whether the index pulse passed since the last tick."""
        k = self.timing(dt)
        if encoder_ok:
            self.raw_qc = math.floor(q_joint * k.qc_per_rad + 0.5)
        raw = self.raw_qc
        turn = self.dev.qc_per_turn
        prev = self._prev_raw
        index_crossed = prev is not None and raw // turn != prev // turn
        # velocity actual: the count difference over 1 ms, whatever the physics step (ref. §1.4: 1 qc/ms resolution)
        hist = self._raw_history
        hist.append(raw)
        n = len(hist)
        if n > k.span + 1:
            del hist[0]
            n -= 1
        if n > 1:
            self.velocity_rpm = int(round((raw - hist[0]) / ((n - 1) * dt) * 60.0 / turn))
        self._prev_raw = raw
        self.position_qc = raw - self._offset_qc
        self.velocity_avg_rpm += k.velocity_avg_gain * (self.velocity_rpm - self.velocity_avg_rpm)
        return index_crossed

    def position_loop(self, demand, dt: float) -> float:
        """PID on the following error (0x60FB:1-3) with velocity/acceleration feed-forward (0x60FB:4-5), in A."""
        u, v = E.GAIN_UNITS, self.dev.od.value
        err = demand.p - self.position_qc
        self.following_error_qc = max(-32768, min(32767, int(round(err))))
        if abs(err) > v(0x6065):
            self.dev.cia402.fault(0x8611)
            self.dev.cia402.status_bits |= E.SW_FOLLOWING_ERROR
            return 0.0
        rad = self.dev.rad_per_qc              # motor shaft
        d_err = (err - self._prev_err) / dt * rad
        self._prev_err = err
        out = (v(0x60FB, 1) * u["position_p"] * err * rad + v(0x60FB, 3) * u["position_d"] * d_err
               + v(0x60FB, 4) * u["velocity_ff"] * demand.v * rad + v(0x60FB, 5) * u["acceleration_ff"] * demand.a * rad)
        ki = v(0x60FB, 2) * u["position_i"]
        self._pos_integral = self._integrate(self._pos_integral, err * rad * dt, ki, out)
        return out + ki * self._pos_integral

    def velocity_loop(self, rpm_demand: float, rpm_s_demand: float, dt: float) -> float:
        """PI on the velocity error (0x60F9:1-2) with feed-forward (0x60F9:4-5), in A; demand limited by 0x6410:4."""
        u, v = E.GAIN_UNITS, self.dev.od.value
        v_max = v(0x6410, 4)
        rpm_demand = min(max(rpm_demand, -v_max), v_max)
        err = (rpm_demand - self.velocity_rpm) * RAD_S_PER_RPM
        out = (v(0x60F9, 1) * u["velocity_p"] * err + v(0x60F9, 4) * u["velocity_ff"] * rpm_demand * RAD_S_PER_RPM
               + v(0x60F9, 5) * u["acceleration_ff"] * rpm_s_demand * RAD_S_PER_RPM)
        ki = v(0x60F9, 2) * u["velocity_i"]
        self._vel_integral = self._integrate(self._vel_integral, err * dt, ki, out)
        return out + ki * self._vel_integral

    def _integrate(self, integral: float, step: float, ki: float, out: float) -> float:
        """The integrator's next value, held while the output is past the current limit and the step pushes it
        further (conditional integration)."""
        nxt = integral + step
        total = out + ki * nxt
        if abs(total) > self.current_limit() and total * step > 0:
            return integral
        return nxt

    def current_limit(self, k: StoredValues | None = None) -> float:
        """A: the peak limit 0x6410:2, or the continuous 0x6410:1 while the winding is hot (`k`: the stored values,
        when the caller has them)."""
        k = k or self.stored()
        return k.continuous_a if self._thermal > k.hot_a2 else k.peak_a

    def limit(self, demand: float, dt: float) -> float:
        """Peak limit 0x6410:2, reduced to the continuous limit 0x6410:1 while the winding's I^2 (low-passed with
        0x6410:5) is above Icont^2."""
        c, k = self.dev.cia402, self.stored()
        self._thermal += (self.current ** 2 - self._thermal) * dt / k.thermal_tau_s
        limit = self.current_limit(k)
        if abs(demand) > limit:
            c.status_bits |= E.SW_INTERNAL_LIMIT
            return math.copysign(limit, demand)
        c.status_bits &= ~E.SW_INTERNAL_LIMIT
        return demand

    def current_loop(self, demand: float, omega_motor: float, dt: float, enabled: bool) -> None:
        """PI (0x60F6) at current_loop.rate_hz on L di/dt = v - R i - Ke w, exact zero-order-hold per step."""
        m, t = self.dev.p.motor, self.timing(dt)
        # the regulator's own 10 kHz clock: as many samples as have fallen due in this physics step
        self._current_clock += t.current_samples
        n = int(self._current_clock + 1e-9)
        self._current_clock -= n
        recorder = self.dev.recorder
        if not enabled:
            self.current = 0.0
            self._i_integral = 0.0
            for _ in range(n if recorder.status else 0):
                recorder.sample()
            return
        k = self.stored()
        kp, ki, h, a = k.kp, k.ki, t.h, t.decay
        back_emf = m.torque_constant * omega_motor  # Ke = Kt in SI
        supply, resistance = m.supply_voltage, m.resistance
        i = self.current
        integral = self._i_integral
        gain, recording = 1 - a, recorder.status   # nothing in the loop starts the recorder; a sample may end it
        for _ in range(n):
            err = demand - i
            u = kp * err + integral + back_emf
            if abs(u) > supply:
                u = math.copysign(supply, u)
            else:
                integral += ki * err * h
            i = a * i + gain * (u - back_emf) / resistance
            if recording:
                self.current = i
                self._i_integral = integral
                recorder.sample()
                recording = recorder.status
        self._i_integral = integral
        self.current = i

    def trip(self) -> None:
        """The hardware over-current trip: the power stage cuts the current."""
        self.current = 0.0
        self._i_integral = 0.0

    def average_current(self, dt: float) -> None:
        self.current_avg_ma += self.timing(dt).current_avg_gain * (self.current * 1000 - self.current_avg_ma)
