"""The drive side of the emulated EPOS2: the encoder in quadcounts and the velocity from its counts over 1 ms
(docs/reference/epos2.md §1.4), the averaged values 0x2027 / 0x2028, the PID position and PI velocity loops at
1 kHz (0x60FB, 0x60F9) and the PI current loop at 10 kHz (0x60F6) in firmware units (devices.epos2.GAIN_UNITS),
on the winding's R-L with back-EMF and the supply limit; the continuous and peak current limits with the winding's
thermal time constant (0x6410); the following error (0x6065, EMCY 0x8611)."""
from __future__ import annotations

import math

from devices import epos2 as E

VELOCITY_WINDOW_S = 1e-3  # the drive's velocity measurement window


class Drive:
    def __init__(self, dev):
        self.dev = dev
        self.reset()

    def reset(self) -> None:
        self.current = 0.0            # A, winding current
        self.current_demand = 0.0     # A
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
        if encoder_ok:
            self.raw_qc = math.floor(q_joint * self.dev.p.quadcounts_per_rad + 0.5)
        raw = self.raw_qc
        turn = self.dev.qc_per_turn
        index_crossed = self._prev_raw is not None and raw // turn != self._prev_raw // turn
        # velocity actual: the count difference over 1 ms, whatever the physics step (ref. §1.4: 1 qc/ms resolution)
        hist = self._raw_history
        hist.append(raw)
        span = max(1, int(round(VELOCITY_WINDOW_S / dt)))
        if len(hist) > span + 1:
            del hist[0]
        if len(hist) > 1:
            self.velocity_rpm = int(round((raw - hist[0]) / ((len(hist) - 1) * dt) * 60.0 / turn))
        self._prev_raw = raw
        self.position_qc = raw - self._offset_qc
        self.velocity_avg_rpm += (1 - math.exp(-2 * math.pi * 5.0 * dt)) * (self.velocity_rpm - self.velocity_avg_rpm)
        return index_crossed

    def position_loop(self, demand, dt: float) -> float:
        """PID on the following error (0x60FB:1-3) with velocity/acceleration feed-forward (0x60FB:4-5)."""
        u, v = E.GAIN_UNITS, self.dev.od.value
        err = demand.p - self.position_qc
        self.following_error_qc = max(-32768, min(32767, int(round(err))))
        if abs(err) > v(0x6065):
            self.dev.cia402.fault(0x8611)
            self.dev.cia402.status_bits |= E.SW_FOLLOWING_ERROR
            return 0.0
        self._pos_integral += err * dt
        d_err = (err - self._prev_err) / dt
        self._prev_err = err
        rpm = demand.v * 60.0 / self.dev.qc_per_turn
        rpm_s = demand.a * 60.0 / self.dev.qc_per_turn
        return (v(0x60FB, 1) * u["position_p"] * err + v(0x60FB, 2) * u["position_i"] * self._pos_integral
                + v(0x60FB, 3) * u["position_d"] * d_err
                + v(0x60FB, 4) * u["velocity_ff"] * rpm + v(0x60FB, 5) * u["acceleration_ff"] * rpm_s)

    def velocity_loop(self, rpm_demand: float, rpm_s_demand: float, dt: float) -> float:
        """PI on the velocity error in rpm (0x60F9:1-2) with feed-forward (0x60F9:4-5); demand limited by 0x6410:4."""
        u, v = E.GAIN_UNITS, self.dev.od.value
        v_max = v(0x6410, 4)
        rpm_demand = min(max(rpm_demand, -v_max), v_max)
        err = rpm_demand - self.velocity_rpm
        self._vel_integral += err * dt
        return (v(0x60F9, 1) * u["velocity_p"] * err + v(0x60F9, 2) * u["velocity_i"] * self._vel_integral
                + v(0x60F9, 4) * u["velocity_ff"] * rpm_demand
                + v(0x60F9, 5) * u["acceleration_ff"] * rpm_s_demand)

    def limit(self, demand: float, dt: float) -> float:
        """Peak limit 0x6410:2, reduced to the continuous limit 0x6410:1 while the winding's I^2 (low-passed with
        0x6410:5) is above Icont^2."""
        v, c = self.dev.od.value, self.dev.cia402
        i_peak = v(0x6410, 2) / 1000.0
        i_cont = v(0x6410, 1) / 1000.0
        tau_th = max(v(0x6410, 5), 1) * 0.1
        self._thermal += (self.current ** 2 - self._thermal) * dt / tau_th
        limit = i_cont if self._thermal > i_cont ** 2 else i_peak
        if abs(demand) > limit:
            c.status_bits |= E.SW_INTERNAL_LIMIT
            return math.copysign(limit, demand)
        c.status_bits &= ~E.SW_INTERNAL_LIMIT
        return demand

    def current_loop(self, demand: float, omega_motor: float, dt: float, enabled: bool) -> None:
        """PI (0x60F6) at current_loop.rate_hz on L di/dt = v - R i - Ke w, exact zero-order-hold per step."""
        p, v = self.dev.p, self.dev.od.value
        m = p.motor
        if not enabled:
            self.current = 0.0
            self._i_integral = 0.0
            return
        kp = v(0x60F6, 1) * E.GAIN_UNITS["current_p"]
        ki = v(0x60F6, 2) * E.GAIN_UNITS["current_i"]
        n = max(1, int(round(dt * p.current_loop.rate_hz)))
        h = dt / n
        back_emf = m.torque_constant * omega_motor  # Ke = Kt in SI
        i = self.current
        a = math.exp(-m.resistance / m.inductance * h)
        for _ in range(n):
            err = demand - i
            u = kp * err + self._i_integral + back_emf
            if abs(u) > m.supply_voltage:
                u = math.copysign(m.supply_voltage, u)
            else:
                self._i_integral += ki * err * h
            i = a * i + (1 - a) * (u - back_emf) / m.resistance
        self.current = i

    def trip(self) -> None:
        """The hardware over-current trip: the power stage cuts the current."""
        self.current = 0.0
        self._i_integral = 0.0

    def average_current(self, dt: float) -> None:
        self.current_avg_ma += (1 - math.exp(-2 * math.pi * 50.0 * dt)) * (self.current * 1000 - self.current_avg_ma)
