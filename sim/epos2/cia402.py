"""The CiA 402 state machine of the emulated EPOS2 with the EPOS2's statusword values (docs/reference/epos2.md
§1.8): the controlword's transitions, refresh and measure-init on enabling, quick stop with 0x6085, shutdown /
disable operation with their option codes 0x605B / 0x605C, fault reset on bit 7's rising edge, and the fault
reaction 0x605E (a ramp with 0x6084 or 0x6085, then the power stage off; power-stage and sensor faults at once)."""
from __future__ import annotations

from devices import epos2 as E

REFRESH_S = 0.002         # power-stage refresh on enabling [assumed duration]
MEASURE_INIT_S = 0.003    # offset current measurement on enabling [assumed duration]
IMMEDIATE_DISABLE = frozenset({0x2310, 0x3210, 0x4210, 0x7320})  # power-stage and sensor faults: no ramp (gen-1 §12.2)

ENABLED_STATES = (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE, E.SW_FAULT_REACTION_ENABLED)
FAULT_STATES = (E.SW_FAULT, E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED)


class Cia402:
    def __init__(self, dev):
        self.dev = dev
        self.reset()

    def reset(self) -> None:
        self.state = E.SW_SWITCH_ON_DISABLED
        self.status_bits = 0          # mode-specific statusword bits (10, 12, 13) and 11, 15
        self.controlword = 0
        self._enable_done_at = None
        self.stop_ramp = None         # deceleration (qc/s^2) while a quick stop / fault reaction / halt ramps down
        self._ramp_then = None        # the state a shutdown / disable operation ramp (0x605B/0x605C = 1) ends in

    @property
    def statusword(self) -> int:
        sw = self.state | self.status_bits
        if self.dev.nmt.state == E.NMT_STATE_OPERATIONAL:
            sw |= E.SW_REMOTE
        return sw

    @property
    def power_stage_on(self) -> bool:
        return self.state in ENABLED_STATES

    def fault(self, code: int) -> None:
        """An error event: EMCY, then the fault reaction (0x605E) from an enabled state, or Fault at once."""
        if self.state in FAULT_STATES:
            return
        self.dev.emcy.emergency(code)
        self.dev.modes.homing = None
        self._ramp_then = None
        reaction = self.dev.od.value(0x605E)
        if self.state in (E.SW_OPERATION_ENABLED, E.SW_QUICK_STOP_ACTIVE) and code not in IMMEDIATE_DISABLE \
                and reaction in (1, 2):
            self.state = E.SW_FAULT_REACTION_ENABLED
            self.start_ramp(self.dev.od.value(0x6084 if reaction == 1 else 0x6085))
        else:
            self.state = E.SW_FAULT

    def on_controlword(self, cw: int) -> None:
        prev = self.controlword
        self.controlword = cw
        rising = cw & ~prev
        st = self.state
        low = cw & 0x8F
        disable_voltage = not (cw & 0x02)
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x87) == 0x06
        switch_on = low == 0x07
        enable = low == 0x0F
        if st == E.SW_FAULT:
            if rising & 0x80:
                self.state = E.SW_SWITCH_ON_DISABLED
                self.dev.emcy.error_register = 0
            return
        if st in (E.SW_FAULT_REACTION_ENABLED, E.SW_FAULT_REACTION_DISABLED):
            return
        if st == E.SW_SWITCH_ON_DISABLED:
            if shutdown:
                self.state = E.SW_READY_TO_SWITCH_ON
        elif st in (E.SW_READY_TO_SWITCH_ON, E.SW_SWITCHED_ON):
            if disable_voltage or quick_stop:
                self.state = E.SW_SWITCH_ON_DISABLED
            elif st == E.SW_SWITCHED_ON and shutdown:
                self.state = E.SW_READY_TO_SWITCH_ON
            elif st == E.SW_READY_TO_SWITCH_ON and switch_on:
                self.state = E.SW_SWITCHED_ON
            elif enable:
                self.state = E.SW_SWITCHED_ON
                self._begin_enable()
        elif st in (E.SW_REFRESH, E.SW_MEASURE_INIT):
            if disable_voltage or quick_stop:
                self.state = E.SW_SWITCH_ON_DISABLED
                self._enable_done_at = None
        elif st == E.SW_OPERATION_ENABLED:
            self._in_operation(cw, rising, disable_voltage, quick_stop, shutdown, switch_on, enable)
        elif st == E.SW_QUICK_STOP_ACTIVE:
            if disable_voltage:   # power stage off: the quick-stop ramp ends with it, a later enabling starts afresh
                self.state = E.SW_SWITCH_ON_DISABLED
                self.stop_ramp = None
            elif enable:
                self.state = E.SW_OPERATION_ENABLED
                self.hold_here()

    def _in_operation(self, cw, rising, disable_voltage, quick_stop, shutdown, switch_on, enable) -> None:
        if self._ramp_then is not None and (disable_voltage or quick_stop or enable):
            self._ramp_then = self.stop_ramp = None  # a new command ends the slow-down
            if enable:
                self.hold_here()
        if disable_voltage:
            self.state = E.SW_SWITCH_ON_DISABLED
        elif quick_stop:
            self.state = E.SW_QUICK_STOP_ACTIVE
            self.start_ramp(self.dev.od.value(0x6085))
        elif shutdown or switch_on:
            # 0x605B (shutdown) / 0x605C (disable operation): 0 power stage off at once, 1 slow down with the
            # profile deceleration 0x6084 first (still operation enabled meanwhile)
            then = E.SW_READY_TO_SWITCH_ON if shutdown else E.SW_SWITCHED_ON
            if self.dev.od.value(0x605B if shutdown else 0x605C) == 1:
                if self._ramp_then is None:
                    self._ramp_then = then
                    self.start_ramp(self.dev.od.value(0x6084))
            else:
                self.state = then
        elif self._ramp_then is None:
            self.dev.modes.controlword_bits(cw, rising)

    def _begin_enable(self) -> None:
        self.state = E.SW_REFRESH
        now = self.dev.ctx.now_ns()
        self._enable_done_at = (now + int(REFRESH_S * 1e9), now + int((REFRESH_S + MEASURE_INIT_S) * 1e9))

    def advance_enable(self) -> None:
        if self._enable_done_at is None:
            return
        now = self.dev.ctx.now_ns()
        t_refresh, t_done = self._enable_done_at
        if now >= t_done:
            self.state = E.SW_OPERATION_ENABLED
            self._enable_done_at = None
            self.dev.modes.set_mode(self.dev.modes.mode)
        elif now >= t_refresh:
            self.state = E.SW_MEASURE_INIT

    def hold_here(self) -> None:
        """Demand = actual position at rest; regulator memories cleared (on enabling and on mode changes)."""
        dev = self.dev
        dev.drive.clear_regulators()
        self.stop_ramp = None
        dev.modes.demand.reset(dev.drive.position_qc)
        if dev.modes.mode == E.MODE_POSITION:
            dev.od.store(0x2062, 0, dev.drive.position_qc)

    def start_ramp(self, decel_rpm_s: int) -> None:
        dev = self.dev
        dev.modes.demand.reset(dev.drive.position_qc, dev.drive.velocity_rpm * dev.qc_per_turn / 60.0)
        self.stop_ramp = max(decel_rpm_s, 1) * dev.qc_per_turn / 60.0

    def ramp_down(self, dt: float) -> float:
        """Quick stop / fault reaction / halt: the demand decelerates to rest, held by the position loop."""
        demand_gen = self.dev.modes.demand
        demand_gen.to_velocity(0.0, self.stop_ramp, self.stop_ramp, dt)
        demand = self.dev.drive.position_loop(demand_gen, dt)
        if demand_gen.v == 0.0 and self.state == E.SW_FAULT_REACTION_ENABLED:
            self.state = E.SW_FAULT  # fault reaction done: power stage off
            self.stop_ramp = None
        elif demand_gen.v == 0.0 and self._ramp_then is not None:
            self.state, self._ramp_then, self.stop_ramp = self._ramp_then, None, None
        return demand
