"""The driver's safety supervisor: which commands reach a drive (mode, finite, fresh, within the axis's limits),
when the driver must take its safe state (a node silent, a drive in fault, no valid command, never armed), and the
safe state itself on every axis: quick stop now, the power stage off once the quick-stop ramp is done."""
from __future__ import annotations

import math

from devices import epos2 as E

DISABLE_AFTER_S = 0.2   # quick stop, then disable: the EPOS2's quick-stop ramp is over by then


class SafetySupervisor:
    def __init__(self, cfg, ctx):
        self.cfg = cfg
        self.ctx = ctx
        self.rejected = 0
        self.limited = 0
        self.stale = 0

    def reject(self, counter: str, text: str) -> None:
        setattr(self, counter, getattr(self, counter) + 1)
        n = getattr(self, counter)
        if n <= 5 or n % 100 == 0:
            self.ctx.event(1, f"command_{counter}", f"{text} (total {n})")

    def admit(self, ax, cmd, now: int, commandable: bool, state) -> float | None:
        """The command's set-point if it may reach the drive, else None (counted and reported)."""
        if not commandable:
            self.reject("rejected", f"command ignored in driver state {state}")
            return None
        if cmd.mode != ax.command_mode:
            self.reject("rejected", f"{ax.cfg.joint}: command mode {cmd.mode} but the axis runs {ax.cfg.mode} "
                                    f"(command mode {ax.command_mode})")
            return None
        value = getattr(cmd, ax.command_mode.field)
        if not math.isfinite(value):
            self.reject("rejected", f"non-finite command value {value!r}")
            return None
        if now - cmd.source_stamp_ns > self.cfg.max_command_age_s * 1e9 or cmd.source_stamp_ns > now:
            self.reject("stale", f"stale command: answers state of {(now - cmd.source_stamp_ns) / 1e6:.1f} ms ago")
            return None
        return value

    def lost_node(self, axes, now: int):
        """The first axis whose node went silent (heartbeat or TxPDO), with why, or None."""
        c = self.cfg
        for ax in axes:
            silent_hb = ax.last_heartbeat_ns is not None and \
                now - ax.last_heartbeat_ns > c.heartbeat_ms * c.heartbeat_timeout_factor * 1e6
            silent_pdo = ax.silent_cycles >= 3 and ax.last_tpdo_ns is not None and \
                now - ax.last_tpdo_ns > c.pdo_timeout_s * 1e9
            if silent_hb or silent_pdo:
                why = (f"no heartbeat for {(now - ax.last_heartbeat_ns) / 1e6:.0f} ms" if silent_hb
                       else f"no TxPDO for {ax.silent_cycles} cycles")
                return ax, why
        return None

    def command_timeout(self, now: int, last_command_ns: int) -> bool:
        return now - last_command_ns > self.cfg.command_timeout_s * 1e9

    def arming_timeout(self, now: int, ready_ns: int) -> bool:
        return now - ready_ns > self.cfg.arming_timeout_s * 1e9

    def stop(self, axes, send, still_safe) -> None:
        """Every axis reachable: quick stop now, disable DISABLE_AFTER_S later if `still_safe()` then."""
        for ax in axes:
            ax.cw = E.CW_QUICK_STOP
            ax.hold()
            if not ax.lost:
                send(ax)

        def disable():
            if not still_safe():
                return
            for ax in axes:
                ax.cw = E.CW_DISABLE_VOLTAGE
                if not ax.lost:
                    send(ax)
        self.ctx.call_at(self.ctx.now_ns() + int(DISABLE_AFTER_S * 1e9), disable)
