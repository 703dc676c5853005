"""Emulated ATI Mini40 on CAN (docs/reference/ati.md): the transducer, and either the F/T CAN OEM board
(NETCANOEM, §1A) or the Net F/T box's CAN interface (§1B) in front of it.

`Transducer` (the physics, no CAN): six strain gauges driven by the true wrench at the sensor site through the
inverse of a full, coupled 6x6 calibration matrix; per-gauge offsets, a slow offset random walk and a
temperature effect (warm-up after power-on); white noise; the board's internal first-order low-pass sampled at
the ADC rate; 16-bit ADC quantization and clipping (with the status bits). Noise is specified as the standard
deviation at the board's output per wrench axis, the figure the measured levels of §2 give.

Assumptions where the notes are silent, each a parameter: ADC rate 7 kHz (the board's RS-485 side streams at
7 kHz), internal filter cut-off 500 Hz, a rated single-axis load at 20 000 gauge counts (ADC full scale about
1.6 x rated), turnaround 150 us, 130 us between the frames of one reply, a new request cutting off the rest of
a reply in progress (the Net F/T manual says so of its CAN interface; assumed for the OEM board too), RESET
silent for 10 ms (KIT waits 10 ms), SET_BASEID / SET_BAUD stored and applied at the next power cycle (TRI:
"power cycle sensor"), diagnostic voltages on a 12-bit ADC with a 3.3 V reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from devices import ati as A


@dataclass(frozen=True)
class Calibration:
    """One calibration stored on the board: the Mini40 range it is for, counts per unit and unit codes."""
    name: str = "SI-40-2"
    counts_per_force: int = 1_000_000      # a real NETCANOEM dump (docs/reference/ati.md §1A)
    counts_per_torque: int = 1_000_000
    force_unit: int = A.UNIT_FORCE_N
    torque_unit: int = A.UNIT_TORQUE_NM
    noise_std: tuple | None = None         # output noise per axis [N, N m]; None: the range's (rig.ati.MINI40)

    @property
    def range(self) -> A.Mini40Range:
        return A.MINI40[self.name]

    @property
    def noise(self) -> np.ndarray:
        return np.array(self.noise_std if self.noise_std is not None else self.range.noise_std, dtype=float)

    @property
    def cpu(self) -> np.ndarray:
        """Counts per SI unit for the six axes (the unit codes' factors applied)."""
        f = self.counts_per_force / A.FORCE_UNITS[self.force_unit][1]
        t = self.counts_per_torque / A.TORQUE_UNITS[self.torque_unit][1]
        return np.array([f] * 3 + [t] * 3)


@dataclass(frozen=True)
class TransducerParams:
    seed: int = 40_2                          # the coupling of this transducer's gauges
    gauge_counts_at_rated: float = 20_000.0   # gauge vector length of a rated single-axis load [assumed]
    adc_rate_hz: float = 7_000.0              # [assumed]
    filter_cutoff_hz: float = 500.0           # internal first-order low-pass [assumed]
    offset_range: int = 3_000                 # factory gauge offsets, uniform in +-
    drift_counts_per_sqrt_s: float = 0.5      # offset random walk per gauge [assumed]
    temp_coeff_counts_per_K: float = 4.0      # per gauge, random sign and size up to this [assumed]
    ambient_C: float = 25.0                   # temperature at calibration and at power-on
    warmup_K: float = 3.0                     # self-heating after power-on, first order
    warmup_tau_s: float = 600.0
    temp_limits_C: tuple = (0.0, 60.0)        # status bits TEMP_TOO_LOW / TEMP_TOO_HIGH beyond


class Transducer:
    """The Mini40's gauges as the board's ADC sees them; `sample(t_ns, wrench)` advances to t and returns int16s."""

    def __init__(self, calibration: Calibration = Calibration(), params: TransducerParams = TransducerParams()):
        self.p = params
        q, _ = np.linalg.qr(np.random.default_rng(params.seed).normal(size=(6, 6)))
        self.coupling = q                      # orthogonal: every axis loads every gauge
        self.a = math.exp(-2 * math.pi * params.filter_cutoff_hz / params.adc_rate_hz)
        self.rng = np.random.default_rng(params.seed + 1)
        self._normals, self._k = np.empty((0, 6)), 0
        self.offsets = np.zeros(6)
        self.temp_coeff = np.zeros(6)
        self.state = None
        self.t_ns = 0
        self.t_power_ns = 0
        self.extra_temp_K = 0.0
        self.stuck: dict[int, float] = {}
        self.select(calibration)

    def seed_rng(self, rng: np.random.Generator) -> None:
        """Draw the factory offsets and temperature coefficients from the executor's seeded generator."""
        self.rng = rng
        self.offsets = rng.integers(-self.p.offset_range, self.p.offset_range, size=6).astype(float)
        self.temp_coeff = rng.uniform(-1, 1, size=6) * self.p.temp_coeff_counts_per_K
        self.state = None
        self._normals = np.empty((0, 6))
        self._k = 0

    def _normal6(self) -> np.ndarray:
        """Six standard normals: the generator's stream drawn a block at a time (the same numbers, in order)."""
        if self._k >= len(self._normals):
            self._normals, self._k = self.rng.normal(size=(512, 6)), 0
        self._k += 1
        return self._normals[self._k - 1]

    def _gain(self, calibration: Calibration) -> np.ndarray:
        """Gauges per SI unit under one calibration: its rated range maps to gauge_counts_at_rated."""
        return self.coupling @ np.diag(self.p.gauge_counts_at_rated / np.array(calibration.range.rated))

    def select(self, calibration: Calibration) -> None:
        """The gauge gains of one calibration."""
        self.cal = calibration
        self.gain = self._gain(calibration)
        self.state = None

    def matrix(self, calibration: Calibration | None = None) -> np.ndarray:
        """The calibration matrix M the board stores (float32): counts = M @ (gauges - offsets)."""
        cal = calibration or self.cal
        return (np.diag(cal.cpu) @ np.linalg.inv(self._gain(cal))).astype(np.float32).astype(np.float64)

    def temperature_C(self, t_ns: int) -> float:
        age = max(t_ns - self.t_power_ns, 0) / 1e9
        return self.p.ambient_C + self.p.warmup_K * (1 - math.exp(-age / self.p.warmup_tau_s)) + self.extra_temp_K

    def power_on(self, t_ns: int) -> None:
        self.t_power_ns = self.t_ns = t_ns
        self.state = None

    def _target(self, t_ns: int, wrench: np.ndarray) -> np.ndarray:
        return self.offsets + self.temp_coeff * (self.temperature_C(t_ns) - self.p.ambient_C) + self.gain @ wrench

    def sample(self, t_ns: int, wrench) -> tuple[np.ndarray, int]:
        """Gauges (int16) at t_ns and the ADC status bits. The wrench is held since the last call (the filter
        and noise are advanced exactly over the ADC samples in between)."""
        wrench = np.asarray(wrench, dtype=float)
        n = max(int((t_ns - self.t_ns) * self.p.adc_rate_hz / 1e9), 0)
        if n and self.p.drift_counts_per_sqrt_s:
            dt = n / self.p.adc_rate_hz
            self.offsets = self.offsets + self._normal6() * self.p.drift_counts_per_sqrt_s * math.sqrt(dt)
        if n or self.state is None:
            self.t_ns += int(n * 1e9 / self.p.adc_rate_hz)
            u = self._target(t_ns, wrench)
            decay = 0.0 if self.state is None else self.a ** n
            fresh = math.sqrt(1 - decay ** 2)  # the filtered noise's share renewed over n samples
            noise = self.gain @ (self._normal6() * self.cal.noise * fresh)
            base = u if self.state is None else decay * self.state + (1 - decay) * u
            self.state = base + noise
        raw = self.state.copy()
        for i, v in self.stuck.items():
            raw[i] = v
        sg = np.rint(raw)
        status = (A.ST_ADC_TOO_HIGH if sg.max() > 32767 else 0) | (A.ST_ADC_TOO_LOW if sg.min() < -32768 else 0)
        if status:
            sg = np.clip(sg, -32768, 32767)
        return sg.astype(int), status

    # faults ------------------------------------------------------------------------------------------
    def stick(self, gauge: int, value: float | None = None) -> None:
        """Gauge `gauge` stops following the load (frozen at its present value, or at `value`)."""
        self.stuck[gauge] = float(self.state[gauge] if value is None and self.state is not None else value or 0.0)

    def offset_jump(self, gauge: int, counts: float) -> None:
        self.offsets[gauge] += counts
        if self.state is not None:
            self.state[gauge] += counts


SUPPLY_LIMITS_V = (4.5, 5.5)  # status SUPPLY_TOO_LOW / _HIGH outside [assumed: a 5 V board, +-10 %]
# status bits the board sets from what it measures at each reading (the others latch until reset)
MEASURED_BITS = (A.ST_ADC_TOO_HIGH | A.ST_ADC_TOO_LOW | A.ST_TEMP_TOO_HIGH | A.ST_TEMP_TOO_LOW
                 | A.ST_SUPPLY_TOO_HIGH | A.ST_SUPPLY_TOO_LOW)


class _Board:
    """What both CAN front-ends share: the transducer, the wrench source, the CAN port, replies that a new
    request cuts off, dropped replies and the bus-error condition."""

    def __init__(self, transducer: Transducer, turnaround_s: float, frame_gap_s: float, bitrate: int,
                 bus_bitrate: int | None):
        self.transducer = transducer
        self.turnaround_ns = int(turnaround_s * 1e9)
        self.frame_gap_ns = int(frame_gap_s * 1e9)
        self.bitrate = bitrate
        self.bus_bitrate = bus_bitrate or bitrate
        self.status = 0
        self.requests = 0
        self.replies_cut = 0
        self.replies_dropped = 0
        self._pending: list = []
        self._drop = 0            # replies still to drop (-1: all)
        self.silent_until_ns = 0
        self.supply_V = 5.0

    def attach(self, ctx, port, wrench_source) -> None:
        """`wrench_source()` returns the true wrench (tool on sensor, sensor frame) at the time of the call."""
        self.ctx = ctx
        self.port = port
        self.wrench_source = wrench_source
        self.transducer.seed_rng(ctx.rng(f"ati-{type(self).__name__}"))
        self.transducer.power_on(ctx.now_ns())
        port.on_frame(self._on_frame)
        port.accept(self.request_ids())

    def request_ids(self) -> frozenset:
        """The identifiers the board answers on (its acceptance filter)."""
        raise NotImplementedError

    @property
    def on_bus(self) -> bool:
        return self.bitrate == self.bus_bitrate and self.ctx.now_ns() >= self.silent_until_ns

    def gauges(self) -> tuple[np.ndarray, int]:
        now = self.ctx.now_ns()
        sg, adc = self.transducer.sample(now, self.wrench_source())
        t = self.transducer.temperature_C(now)
        (t_lo, t_hi), (v_lo, v_hi) = self.transducer.p.temp_limits_C, SUPPLY_LIMITS_V
        measured = adc | (A.ST_TEMP_TOO_HIGH if t > t_hi else 0) | (A.ST_TEMP_TOO_LOW if t < t_lo else 0) \
            | (A.ST_SUPPLY_TOO_HIGH if self.supply_V > v_hi else 0) | (A.ST_SUPPLY_TOO_LOW if self.supply_V < v_lo else 0)
        self.status = (self.status & ~MEASURED_BITS) | measured
        return sg, self.full_status()

    def full_status(self) -> int:
        s = self.status & ~A.ST_ANY_ERROR
        return s | (A.ST_ANY_ERROR if s else 0)

    def _send(self, cob: int, data: bytes) -> None:
        self.port.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False,
                                   timestamp=self.ctx.now_ns() / 1e9))

    def _reply(self, frames: list[tuple[int, bytes]]) -> None:
        """Frames of one reply: the first after the turnaround, the others frame_gap apart."""
        if self._drop:
            self._drop -= self._drop > 0
            self.replies_dropped += 1
            return
        t = self.ctx.now_ns() + self.turnaround_ns
        for k, (cob, data) in enumerate(frames):
            t_k = t + k * self.frame_gap_ns
            self._pending.append((t_k, self.ctx.call_at(t_k, self._send, cob, data)))

    def _cut_reply(self) -> None:
        """A new request ends the reply in progress: its frames not yet sent are not sent."""
        now = self.ctx.now_ns()
        cut = [tm for t, tm in self._pending if t > now and not tm.cancelled]
        for tm in cut:
            tm.cancel()
        self.replies_cut += bool(cut)
        self._pending = []

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_remote_frame or msg.is_error_frame or not self.on_bus:
            return
        self.on_request(msg.arbitration_id, bytes(msg.data))

    # fault injection -----------------------------------------------------------------------------------
    def drop_replies(self, count: int | None = 1) -> None:
        """Answer none of the next `count` requests (None: none at all until drop_replies(0))."""
        self._drop = -1 if count is None else count

    def watchdog_reset(self) -> None:
        """The board's processor is reset by its watchdog: silent for the reset time, then status bit 0 set
        until a RESET command clears it."""
        self._cut_reply()
        self.silent_until_ns = self.ctx.now_ns() + getattr(self, "reset_time_ns", 10_000_000)
        self.status |= A.ST_WATCHDOG_RESET

    def hardware_fault(self, bit: int, on: bool = True) -> None:
        """A board condition with no physics behind it here: EEPROM failure, artificial ground out of range,
        invalid configuration (rig.ati ST_* bits); it stays until cleared with on=False or a power cycle."""
        allowed = A.ST_EEPROM_FAILURE | A.ST_GND_OUT_OF_RANGE | A.ST_INVALID_CONFIGURATION
        if bit & ~allowed or not bit:
            raise ValueError(f"hardware_fault takes EEPROM, ground or configuration bits, got 0x{bit:04X}")
        self.status = self.status | bit if on else self.status & ~bit

    def can_bus_error(self, on: bool = True) -> None:
        """Status bit 14 (CAN bus error) and 15, as after error frames on the bus."""
        self.status = self.status | A.ST_CAN_BUS_ERROR if on else self.status & ~A.ST_CAN_BUS_ERROR


class AtiNetCanOem(_Board):
    """The F/T CAN OEM board: answers requests on (base_id << 4) | opcode (docs/reference/ati.md §1A message table)."""

    def __init__(self, calibrations=(Calibration(),), base_id: int = A.DEFAULT_BASE_ID, serial: str = "FT40002",
                 firmware=(3, 8, 2), bitrate: int = 1_000_000, bus_bitrate: int | None = None,
                 transducer: TransducerParams = TransducerParams(), turnaround_s: float = 150e-6,
                 frame_gap_s: float = 130e-6, reset_time_s: float = 0.010):
        if isinstance(calibrations, Calibration):
            calibrations = (calibrations,)
        calibrations = list(calibrations)
        if not 1 <= len(calibrations) <= A.MAX_CALIBRATIONS:
            raise ValueError(f"the board holds 1..{A.MAX_CALIBRATIONS} calibrations, got {len(calibrations)}")
        self.calibrations = list(calibrations) + [None] * (A.MAX_CALIBRATIONS - len(calibrations))
        if not any(self.calibrations):
            raise ValueError("the board needs at least one calibration")
        self.active = 0  # at power-on: slot 0 [assumed; the board may remember the last SET_CALIB]
        super().__init__(Transducer(next(c for c in self.calibrations if c), transducer), turnaround_s, frame_gap_s,
                         bitrate, bus_bitrate)
        if self.cal is None:
            self.status |= A.ST_BAD_ACTIVE_CALIBRATION
        self.base_id = base_id
        self.serial = serial.ljust(8)[:8]
        self.firmware = tuple(firmware)
        self.reset_time_ns = int(reset_time_s * 1e9)
        self.pending_base_id = base_id
        self.pending_bitrate = bitrate
        self._handlers = self._request_table()

    @property
    def cal(self) -> Calibration | None:
        return self.calibrations[self.active]

    @property
    def M(self) -> np.ndarray:
        return self.transducer.matrix(self.cal)

    def power_cycle(self) -> None:
        """Power off and on: the stored base id and bit rate take effect, the status clears."""
        self.base_id, self.bitrate = self.pending_base_id, self.pending_bitrate
        self.port.accept(self.request_ids())
        self.active = 0
        self.status = 0 if self.cal else A.ST_BAD_ACTIVE_CALIBRATION
        if self.cal:
            self.transducer.select(self.cal)
        self.transducer.power_on(self.ctx.now_ns())
        self.silent_until_ns = self.ctx.now_ns() + self.reset_time_ns

    def diag_counts(self, index: int) -> int:
        """READ_DIAGNOV: 12-bit ADC counts at 3.3 V reference [assumed scaling]."""
        def counts(volts):
            return int(round(min(max(volts, 0.0), 3.3) / 3.3 * 4095))
        if index == A.DIAG_THERMISTOR:  # 10 kOhm NTC (B = 3950) under 10 kOhm from 3.3 V [assumed circuit]
            t = self.transducer.temperature_C(self.ctx.now_ns()) + 273.15
            r = 10e3 * math.exp(3950 * (1 / t - 1 / 298.15))
            return counts(3.3 * r / (r + 10e3))
        return counts({A.DIAG_MID_VSG: 1.65, A.DIAG_UNUSED: 0.0, A.DIAG_POWER: self.supply_V / 2,
                       A.DIAG_DAC: 1.65, A.DIAG_GROUND: 0.0}[index])

    def request_ids(self) -> frozenset:
        return frozenset(A.can_id(self.base_id, op) for op in A.REQUEST_OPCODES)

    def on_request(self, cob: int, data: bytes) -> None:
        op = A.opcode_of(self.base_id, cob)
        if op is None or op not in A.REQUEST_OPCODES:
            return  # not for this board, or one of its own reply ids seen on the bus
        self.requests += 1
        self._cut_reply()
        accepts, handler = self._handlers[op]
        if accepts(data):
            handler(data)
        # a request with the wrong length or an out-of-range argument is not answered (as the drivers expect)

    def _request_table(self) -> dict:
        """opcode -> (the request data it accepts, its handler), the message table of docs/reference/ati.md §1A."""
        empty = lambda d: not d  # noqa: E731
        def one_byte(ok):
            return lambda d: len(d) == 1 and ok(d[0])
        return {
            A.READ_SG: (empty, self._read_sg),
            A.READ_MATRIX: (one_byte(lambda b: b < 6), self._read_matrix),
            A.READ_SERIALNR: (empty, lambda d: self._reply([(self._id(A.READ_SERIALNR), self.serial.encode("ascii"))])),
            A.SET_CALIB: (one_byte(lambda b: b < A.MAX_CALIBRATIONS), self._set_calib),
            A.READ_COUNTSPERU: (empty, self._read_counts),
            A.READ_UNITCODE: (empty, self._read_units),
            A.READ_DIAGNOV: (one_byte(lambda b: b < 6),
                             lambda d: self._reply([(self._id(A.READ_DIAGNOV), A.DIAG.pack(self.diag_counts(d[0])))])),
            A.RESET: (empty, self._reset),
            A.SET_BASEID: (one_byte(lambda b: b <= 0x7F), self._set_base_id),
            A.SET_BAUD: (one_byte(lambda b: b in A.BAUD_DIVISORS.values()), self._set_baud),
            A.READ_FIRMWARE: (empty, lambda d: self._reply([(self._id(A.READ_FIRMWARE), A.FIRMWARE.pack(*self.firmware))])),
        }

    def _id(self, opcode: int) -> int:
        return A.can_id(self.base_id, opcode)

    def _read_sg(self, data: bytes) -> None:
        sg, status = self.gauges()
        self._reply([(self._id(A.READ_SG), A.SG_A.pack(status, sg[0], sg[2], sg[4])),
                     (self._id(A.READ_SG_B), A.SG_B.pack(sg[1], sg[3], sg[5]))])

    def _read_matrix(self, data: bytes) -> None:
        row = self.M[data[0]] if self.cal is not None else np.zeros(6)
        self._reply([(self._id(A.READ_MATRIX + k), A.MATRIX_FRAME.pack(row[2 * k], row[2 * k + 1])) for k in range(3)])

    def _set_calib(self, data: bytes) -> None:
        self.active = data[0]
        if cal := self.cal:
            self.status &= ~A.ST_BAD_ACTIVE_CALIBRATION
            self.transducer.select(cal)
        else:
            self.status |= A.ST_BAD_ACTIVE_CALIBRATION
        self._reply([(self._id(A.SET_CALIB), bytes([self.active]))])

    def _read_counts(self, data: bytes) -> None:
        cal = self.cal
        counts = (cal.counts_per_force, cal.counts_per_torque) if cal else (0, 0)
        self._reply([(self._id(A.READ_COUNTSPERU), A.COUNTS.pack(*counts))])

    def _read_units(self, data: bytes) -> None:
        cal = self.cal
        units = (cal.force_unit, cal.torque_unit) if cal else (0, 0)
        self._reply([(self._id(A.READ_UNITCODE), bytes(units))])

    def _reset(self, data: bytes) -> None:
        self.status = 0
        self.silent_until_ns = self.ctx.now_ns() + self.reset_time_ns

    def _set_base_id(self, data: bytes) -> None:
        self.pending_base_id = data[0]
        self._reply([(self._id(A.SET_BASEID), bytes([data[0]]))])

    def _set_baud(self, data: bytes) -> None:
        self.pending_bitrate = A.bitrate_of_divisor(data[0])
        self._reply([(self._id(A.SET_BAUD), bytes([data[0]]))])


class NetFtCan(_Board):
    """The Net F/T box's CAN interface: requests on `base`, calibrated counts on base + 1..6 (docs/reference/ati.md §1B)."""

    def __init__(self, calibration: Calibration = Calibration(), base: int = A.DEFAULT_NETFT_BASE,
                 bitrate: int = 1_000_000, bus_bitrate: int | None = None,
                 transducer: TransducerParams = TransducerParams(), turnaround_s: float = 150e-6,
                 frame_gap_s: float = 130e-6):
        super().__init__(Transducer(calibration, transducer), turnaround_s, frame_gap_s, bitrate, bus_bitrate)
        self.cal = calibration
        self.base = base
        self.M = self.transducer.matrix(calibration)
        self.bias_counts = np.zeros(6)
        self.scale16 = A.netft_scale16(calibration.range.rated, calibration.counts_per_force, calibration.counts_per_torque)

    def attach(self, ctx, port, wrench_source) -> None:
        super().attach(ctx, port, wrench_source)
        self.factory_offsets = self.transducer.offsets.copy()  # the box's zero, as calibrated

    def counts(self) -> tuple[np.ndarray, int, int]:
        sg, status = self.gauges()
        c = self.M @ (sg - self.factory_offsets) - self.bias_counts
        sample = int((self.ctx.now_ns() - self.transducer.t_power_ns) * self.transducer.p.adc_rate_hz / 1e9)
        return np.rint(c).astype(np.int64), status, sample

    def request_ids(self) -> frozenset:
        return frozenset({self.base})

    def on_request(self, cob: int, data: bytes) -> None:
        if cob != self.base or len(data) != 1:
            return
        self.requests += 1
        self._cut_reply()
        cmd = data[0]
        if cmd == A.NETFT_LONG:
            c, status, sample = self.counts()
            pairs = [(c[0], c[3]), (c[1], c[4]), (c[2], c[5]), (status, sample & 0x7FFFFFFF)]
            self._reply([(self.base + k, A.NETFT_LONG_PAIR.pack(*map(int, pr))) for k, pr in zip(A.NETFT_LONG_FRAMES, pairs)])
        elif cmd == A.NETFT_SHORT:
            c, status, sample = self.counts()
            sf, st = self.scale16
            s = np.clip(np.rint(c / np.array([sf] * 3 + [st] * 3)), -32768, 32767).astype(int)
            status16 = status if status < 0x8000 else status - 0x10000
            sample16 = (sample & 0xFFFF) - (0x10000 if sample & 0x8000 else 0)
            self._reply([(self.base + 5, A.NETFT_SHORT_4.pack(s[0], s[3], s[1], s[4])),
                         (self.base + 6, A.NETFT_SHORT_4.pack(s[2], s[5], status16, sample16))])
        elif cmd == A.NETFT_BIAS:
            sg, _ = self.gauges()
            self.bias_counts = self.M @ (sg - self.factory_offsets)
        # NETFT_CLEAR_THRESHOLD: thresholds are not modelled, so there is no latch to clear


def emulated_board(ft: A.FtBoard, bitrate: int = 1_000_000):
    """The emulated Mini40 a driver configured for board `ft` expects: its product, base id, bit rate and calibration
    (the OEM board holds it in slot calibration_index; the other slots are empty)."""
    cal = Calibration(ft.calibration, ft.counts_per_force, ft.counts_per_torque)
    if ft.protocol == "netft":
        return NetFtCan(cal, base=ft.base_id, bitrate=bitrate)
    slots = [None] * ft.calibration_index + [cal]
    return AtiNetCanOem(slots, base_id=ft.base_id, bitrate=bitrate)
