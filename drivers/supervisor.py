"""The driver's safety supervisor: which commands reach a drive (mode, finite, fresh, within the axis's limits),
when the driver must take its safe state (a node silent, a drive in fault, no valid command, never armed), and the
safe state itself on every axis: quick stop now, the power stage off once the quick-stop ramp is done."""
from __future__ import annotations

import math

from devices import epos2 as E

DISABLE_AFTER_S = 0.2   # quick stop, then disable: the EPOS2's quick-stop ramp is over by then
SILENT_CYCLES = 3       # cycles without a TxPDO1 after which a node may be lost (with pdo_timeout_s or the command timeout)

NMT_NAMES = {E.NMT_START: "start", E.NMT_STOP: "stop", E.NMT_PREOP: "enter pre-operational",
             E.NMT_RESET_NODE: "reset node", E.NMT_RESET_COMM: "reset communication"}


def foreign_frame(msg, nodes, master_id: int) -> tuple[str, str, int | None] | None:
    """(code, text, node) when `msg`, heard from the bus, is a frame only this driver may send: an NMT command to one
    of its nodes (or to all), a SYNC, an SDO request or an RxPDO to one of its nodes, a heartbeat with the driver's own
    node id (the master owns NMT, SYNC and the client side of SDO: docs/reference/epos2.md §1.10). CAN frames carry
    no sender address, so this is what a master can tell; None for every other frame."""
    if msg.is_extended_id or msg.is_error_frame:
        return None
    cob, data = msg.arbitration_id, msg.data
    if cob == E.COB_NMT:
        if len(data) < 2 or not (data[1] == 0 or data[1] in nodes):
            return None
        what = NMT_NAMES.get(data[0], f"0x{data[0]:02X}")
        return "foreign_nmt", f"NMT {what} to node {data[1] or 'all'} from another master", data[1]
    if cob == E.COB_SYNC and not msg.is_remote_frame:
        return "foreign_sync", "a SYNC the driver did not send (a second SYNC producer)", None
    node = cob & 0x7F
    if node in nodes:
        function = cob & 0x780
        if function == E.COB_SDO_RX:
            return "foreign_sdo", f"an SDO request to node {node} from another client", node
        if function in (0x200, 0x300, 0x400, 0x500):
            return "foreign_pdo", f"RxPDO 0x{cob:03X} to node {node} from another node", node
    if cob == E.COB_HEARTBEAT + master_id:
        return "foreign_master", f"another node sends the driver's heartbeat (node id {master_id})", None
    return None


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
            silent_pdo = ax.silent_cycles >= SILENT_CYCLES and ax.last_tpdo_ns is not None and \
                now - ax.last_tpdo_ns > c.pdo_timeout_s * 1e9
            if silent_hb or silent_pdo:
                why = (f"no heartbeat for {(now - ax.last_heartbeat_ns) / 1e6:.0f} ms" if silent_hb
                       else f"no TxPDO for {ax.silent_cycles} cycles")
                return ax, why
        return None

    def silent_node(self, axes, now: int, last_command_ns: int):
        """At a command timeout: the first axis whose TxPDO1 has stayed away for >= 3 cycles since before the
        commands stopped (within 2 cycles: the controller answers the states the last TxPDO1s gave), the cause of
        the missing commands, with why, or None. A node only late now (a stalled emulator, a busy bus) is not: the
        controller stopped first."""
        commandless_ns = now - last_command_ns
        for ax in axes:
            silent_ns = now - ax.last_tpdo_ns if ax.last_tpdo_ns is not None else commandless_ns
            if ax.silent_cycles >= SILENT_CYCLES and silent_ns >= commandless_ns - 2 * self.cfg.period_s * 1e9:
                return ax, (f"no TxPDO for {ax.silent_cycles} cycles, and so no command for "
                            f"{commandless_ns / 1e6:.0f} ms")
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
