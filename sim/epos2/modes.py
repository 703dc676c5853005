"""The EPOS2's modes of operation (docs/reference/epos2.md §1.3): current (-3), velocity (-2), position (-1),
profile position (1), profile velocity (3), homing (6: current-threshold and index methods, actual position) and
interpolated position (7, the PVT buffer 0x20C1). Each tick a mode turns its set-points into the current demand
through the drive's loops (sim/epos2/drive.py); the profile generator is CiA 402's trapezoid."""
from __future__ import annotations

import math
from collections import deque

from devices import epos2 as E

IPM_BUFFER = 64           # PVT records (0x60C4:1; the EDS allows buffer positions 0..64)
# IPM buffer status 0x20C4:1 bits [assumed layout, after CiA 402 0x60C4 semantics]
IPM_UNDERFLOW_WARNING, IPM_OVERFLOW_WARNING, IPM_UNDERFLOW_ERROR, IPM_OVERFLOW_ERROR, IPM_ENABLED = 1, 2, 256, 512, 32768


class Profile:
    """CiA 402 trapezoidal set-point generator: demand position p [qc], velocity v [qc/s], acceleration a."""

    def __init__(self):
        self.p = 0.0
        self.v = 0.0
        self.a = 0.0

    def reset(self, p: float, v: float = 0.0) -> None:
        self.p, self.v, self.a = float(p), float(v), 0.0

    def _approach(self, v_des: float, acc: float, dec: float, dt: float) -> None:
        speeding_up = abs(v_des) > abs(self.v) and v_des * self.v >= 0
        lim = (acc if speeding_up else dec) * dt
        dv = min(max(v_des - self.v, -lim), lim)
        self.v += dv
        self.a = dv / dt
        self.p += self.v * dt

    def to_velocity(self, v_target: float, acc: float, dec: float, dt: float) -> bool:
        self._approach(v_target, acc, dec, dt)
        return self.v == v_target

    def to_position(self, target: float, v_max: float, acc: float, dec: float, dt: float) -> bool:
        """One step toward `target`; True once there at rest."""
        d = target - self.p
        if abs(d) <= 0.5 and abs(self.v) <= dec * dt:
            self.p, self.v, self.a = float(target), 0.0, 0.0
            return True
        v_stop = math.copysign(math.sqrt(2.0 * dec * max(abs(d) - 0.5 * abs(self.v) * dt, 0.0)), d)
        self._approach(min(max(v_stop, -v_max), v_max), acc, dec, dt)
        return False


class Modes:
    def __init__(self, dev):
        self.dev = dev
        self.demand = Profile()       # position demand 0x6062 / velocity demand 0x606B
        self.reset()

    def reset(self) -> None:
        self.mode = E.MODE_PROFILE_POSITION
        self.demand.reset(0.0)
        self._ppm_target = None
        self._ppm_next = None
        self._window_since = None
        self.homing = None
        self._ipm: deque = deque()
        self._ipm_seg = None
        self.ipm_status = 0
        self.ipm_access = False

    @property
    def ipm_level(self) -> int:
        return len(self._ipm)

    def _qc_s2(self, index: int, sub: int = 0) -> float:
        """An rpm/s (or rpm) object in qc/s^2 (or qc/s)."""
        return self.dev.od.value(index, sub) * self.dev.qc_per_turn / 60.0

    def set_mode(self, mode: int) -> None:
        self.mode = mode
        c = self.dev.cia402
        c.status_bits &= E.SW_HOMED | E.SW_INTERNAL_LIMIT
        self._ppm_target = self._ppm_next = None
        self.homing = None
        if c.stop_ramp is None:
            c.hold_here()
        # else a quick stop, fault reaction or slow-down is decelerating to rest: it runs to its end, and the new mode
        # takes over from there (holding here would end the ramp and leave a fault reaction active for ever)

    def controlword_bits(self, cw: int, rising: int) -> None:
        """Operation-mode controlword bits 4-6 and 8 in operation enabled."""
        c, v = self.dev.cia402, self.dev.od.value
        if self.mode == E.MODE_PROFILE_POSITION:
            if rising & 0x10:
                target = v(0x607A)
                if cw & 0x40:  # relative to the current target (CiA 402)
                    base = self._ppm_target if self._ppm_target is not None else self.demand.p
                    target = int(base) + target
                target = min(max(target, v(0x607D, 1)), v(0x607D, 2))
                if cw & 0x20 or self._ppm_target is None:
                    self._ppm_target, self._ppm_next = target, None
                else:
                    self._ppm_next = target  # single set-point buffer: runs when the present move ends
                c.status_bits = (c.status_bits | E.SW_SETPOINT_ACK) & ~E.SW_TARGET_REACHED
                self._window_since = None
            elif not cw & 0x10:
                c.status_bits &= ~E.SW_SETPOINT_ACK
        elif self.mode == E.MODE_HOMING:
            if rising & 0x10:
                self._start_homing()
            elif not cw & 0x10 and self.homing is not None:
                self.homing = None  # homing interrupted
                c.status_bits &= ~(E.SW_SETPOINT_ACK | E.SW_TARGET_REACHED)
        elif self.mode == E.MODE_INTERPOLATED:
            if rising & 0x10:
                self._ipm_seg = None
                c.status_bits = (c.status_bits | E.SW_SETPOINT_ACK) & ~E.SW_TARGET_REACHED
            elif not cw & 0x10:
                c.status_bits &= ~E.SW_SETPOINT_ACK

    def current_demand(self, dt: float, index_crossed: bool) -> float:
        """The mode's current demand (A) for this tick."""
        m, v, drive = self.mode, self.dev.od.value, self.dev.drive
        qc_per_turn = self.dev.qc_per_turn
        if m == E.MODE_CURRENT:
            return v(0x2030) / 1000.0
        if m == E.MODE_VELOCITY:
            return drive.velocity_loop(v(0x206B), 0.0, dt)
        if m == E.MODE_PROFILE_VELOCITY:
            v_max = min(v(0x60FF), v(0x607F)) if v(0x60FF) >= 0 else max(v(0x60FF), -v(0x607F))
            target = 0.0 if self.dev.cia402.controlword & 0x100 else v_max * qc_per_turn / 60.0
            self.demand.to_velocity(target, self._qc_s2(0x6083), self._qc_s2(0x6084), dt)
            self._velocity_window(target)
            rpm = self.demand.v * 60.0 / qc_per_turn
            return drive.velocity_loop(rpm, self.demand.a * 60.0 / qc_per_turn, dt)
        if m == E.MODE_POSITION:
            self.demand.reset(v(0x2062))
            return drive.position_loop(self.demand, dt)
        if m == E.MODE_PROFILE_POSITION:
            self._ppm_step(dt)
        elif m == E.MODE_HOMING:
            self._homing_step(dt, index_crossed)
        elif m == E.MODE_INTERPOLATED:
            self._ipm_step(dt)
        return drive.position_loop(self.demand, dt)

    def _velocity_window(self, target_qc_s: float) -> None:
        c, v = self.dev.cia402, self.dev.od.value
        rpm = self.dev.drive.velocity_rpm
        window = v(0x606D)
        err_rpm = abs(rpm - target_qc_s * 60.0 / self.dev.qc_per_turn)
        self._window_bit(err_rpm <= window if window else self.demand.v == target_qc_s, v(0x606E))
        c.status_bits = c.status_bits | E.SW_SETPOINT_ACK if rpm == 0 else \
            c.status_bits & ~E.SW_SETPOINT_ACK  # PVM bit 12: speed = 0

    def _window_bit(self, inside: bool, window_ms: int) -> None:
        """Statusword bit 10 once `inside` has held for the window time."""
        c = self.dev.cia402
        now = self.dev.ctx.now_ns()
        if not inside:
            self._window_since = None
            c.status_bits &= ~E.SW_TARGET_REACHED
            return
        if self._window_since is None:
            self._window_since = now
        if now - self._window_since >= window_ms * 1_000_000:
            c.status_bits |= E.SW_TARGET_REACHED

    def _position_window(self, done: bool, target: float) -> None:
        """Target reached (bit 10) once `done` and within the position window 0x6067 for 0x6068 ms."""
        v = self.dev.od.value
        window = v(0x6067)
        self._window_bit(done and (window == 0xFFFFFFFF or abs(target - self.dev.drive.position_qc) <= window),
                         v(0x6068) if window != 0xFFFFFFFF else 0)

    def _ppm_step(self, dt: float) -> None:
        if self._ppm_target is None:
            return
        v = self.dev.od.value
        halt = bool(self.dev.cia402.controlword & 0x100)
        v_max = min(v(0x6081), v(0x607F)) * self.dev.qc_per_turn / 60.0
        acc, dec = self._qc_s2(0x6083), self._qc_s2(0x6084)
        if halt:
            self.demand.to_velocity(0.0, dec, dec, dt)
            return
        done = self.demand.to_position(self._ppm_target, v_max, acc, dec, dt)
        if done and self._ppm_next is not None:
            self._ppm_target, self._ppm_next = self._ppm_next, None
            done = False
        self._position_window(done, self._ppm_target)

    # homing: a small state machine, one phase per tick
    def _start_homing(self) -> None:
        c, drive = self.dev.cia402, self.dev.drive
        method = self.dev.od.value(0x6098)
        c.status_bits &= ~(E.SW_SETPOINT_ACK | E.SW_FOLLOWING_ERROR | E.SW_TARGET_REACHED | E.SW_HOMED)
        if method == E.HOMING_ACTUAL_POSITION:
            self._set_home(drive.raw_qc)
            return
        if method not in (E.HOMING_CURRENT_POS_INDEX, E.HOMING_CURRENT_NEG_INDEX, E.HOMING_CURRENT_POS,
                          E.HOMING_CURRENT_NEG, E.HOMING_INDEX_NEG, E.HOMING_INDEX_POS):
            c.status_bits |= E.SW_FOLLOWING_ERROR  # homing error: method not implemented
            return
        positive = method in (E.HOMING_CURRENT_POS_INDEX, E.HOMING_CURRENT_POS, E.HOMING_INDEX_POS)
        phase = "index" if method in (E.HOMING_INDEX_NEG, E.HOMING_INDEX_POS) else "stop"
        self.demand.reset(drive.position_qc)
        self.homing = {"phase": phase, "dir": 1.0 if positive else -1.0, "method": method}

    def _set_home(self, raw_ref: int) -> None:
        """The reference point raw_ref becomes Home Position (0x2081) minus Home Offset (0x607C)."""
        v, drive = self.dev.od.value, self.dev.drive
        drive.set_reference(raw_ref + v(0x607C) - v(0x2081))
        self.homing = {"phase": "offset", "target": float(v(0x2081))}
        self.demand.reset(drive.position_qc, self.demand.v)

    def _homing_step(self, dt: float, index_crossed: bool) -> None:
        h = self.homing
        if h is None:
            return
        c, v, drive = self.dev.cia402, self.dev.od.value, self.dev.drive
        acc = self._qc_s2(0x609A)
        if h["phase"] == "stop":  # search the mechanical stop at switch-search speed until the current threshold
            self.demand.to_velocity(h["dir"] * self._qc_s2(0x6099, 1), acc, acc, dt)
            if abs(drive.current) * 1000.0 >= v(0x2080):
                if h["method"] in (E.HOMING_CURRENT_POS, E.HOMING_CURRENT_NEG):
                    self.demand.reset(drive.position_qc)
                    self._set_home(drive.raw_qc)
                else:  # then back off to the next index pulse
                    self.demand.reset(drive.position_qc)
                    h.update(phase="index", dir=-h["dir"])
        elif h["phase"] == "index":  # zero-search speed until the encoder's index pulse
            self.demand.to_velocity(h["dir"] * self._qc_s2(0x6099, 2), acc, acc, dt)
            if index_crossed:
                turn = self.dev.qc_per_turn
                ref = (drive.raw_qc // turn + (1 if h["dir"] < 0 else 0)) * turn
                self._set_home(int(ref))
        elif h["phase"] == "offset":  # move to the home position and settle there (position window 0x6067/8)
            done = self.demand.to_position(h["target"], self._qc_s2(0x6099, 1), acc, acc, dt)
            self._position_window(done, h["target"])
            if c.status_bits & E.SW_TARGET_REACHED:
                self.homing = None
                c.status_bits |= E.SW_SETPOINT_ACK | E.SW_HOMED

    # interpolated position mode: PVT records (0x20C1), cubic Hermite segments
    def set_ipm_access(self, enabled: bool) -> None:
        """0x60C4:6 buffer access: off clears the buffer."""
        self.ipm_access = enabled
        if not enabled:
            self._ipm.clear()
            self.ipm_status = 0

    def ipm_push(self, record: int) -> None:
        """0x20C1: bits 0-31 position (I32, qc), 32-55 velocity (I24, rpm), 56-63 time to reach it (U8, ms)."""
        if len(self._ipm) >= IPM_BUFFER:
            self.ipm_status |= IPM_OVERFLOW_ERROR
            self.dev.cia402.fault(0xFF0C)
            return
        pos = record & 0xFFFFFFFF
        pos -= (1 << 32) if pos >= 1 << 31 else 0
        vel = (record >> 32) & 0xFFFFFF
        vel -= (1 << 24) if vel >= 1 << 23 else 0
        self._ipm.append((pos, vel * self.dev.qc_per_turn / 60.0, ((record >> 56) & 0xFF) / 1000.0))
        self._ipm_flags()

    def _ipm_flags(self) -> None:
        v = self.dev.od.value
        n = len(self._ipm)
        st = self.ipm_status & (IPM_UNDERFLOW_ERROR | IPM_OVERFLOW_ERROR)
        if n <= v(0x20C4, 2):
            st |= IPM_UNDERFLOW_WARNING
        if n >= v(0x20C4, 3):
            st |= IPM_OVERFLOW_WARNING
        self.ipm_status = st

    def _ipm_step(self, dt: float) -> None:
        if not self.dev.cia402.controlword & 0x10:
            self.demand.v = self.demand.a = 0.0
            return
        seg = self._ipm_seg
        if seg is None or seg["t"] >= seg["T"]:
            if seg is not None and seg["T"] == 0.0:  # end of motion (a record with time 0): settle in the window
                self.demand.v = self.demand.a = 0.0
                self._position_window(True, seg["p1"])
                return
            if not self._ipm:
                if seg is None:
                    return  # enabled, nothing buffered yet
                self.ipm_status |= IPM_UNDERFLOW_ERROR
                self.dev.cia402.fault(0xFF0C)
                return
            p1, v1, T = self._ipm.popleft()
            self._ipm_flags()
            p0, v0 = (self.demand.p, self.demand.v) if seg is None else (seg["p1"], seg["v1"])
            seg = self._ipm_seg = {"p0": p0, "v0": v0, "p1": float(p1), "v1": v1, "T": T, "t": 0.0}
            if T == 0.0:
                self.demand.reset(p1)
                return
        seg["t"] = min(seg["t"] + dt, seg["T"])
        T, s = seg["T"], seg["t"] / seg["T"]
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        self.demand.p = h00 * seg["p0"] + h10 * T * seg["v0"] + h01 * seg["p1"] + h11 * T * seg["v1"]
        v = (d00 * seg["p0"] + d10 * T * seg["v0"] + d01 * seg["p1"] + d11 * T * seg["v1"]) / T
        self.demand.a = (v - self.demand.v) / dt
        self.demand.v = v
