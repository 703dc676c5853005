"""NMT of the emulated EPOS2 (CiA 301, docs/reference/epos2.md §1.10): boot-up after power-on or reset, reset
communication, the NMT state, the heartbeat producer 0x1017 and consumer 0x1016, node guarding with the toggle bit
when the heartbeat is off and life guarding 0x100C x 0x100D. Consumer and life-guarding timeouts are faults 0x8130."""
from __future__ import annotations

from devices import epos2 as E

RESET_COMM_S = 0.002      # reset communication to boot-up frame [assumed]


class Nmt:
    def __init__(self, dev):
        self.dev = dev
        self.state: int | None = None     # None: booting, not on the bus yet
        self._guard_toggle = 0

    def reset(self) -> None:
        """Power-on: not on the bus until the boot-up frame."""
        self.state = None
        self._guard_toggle = 0

    def boot_done(self, can_passive: bool = False) -> None:
        dev = self.dev
        self.state = E.NMT_STATE_BOOTUP
        dev.send(E.COB_HEARTBEAT + dev.node_id, b"\x00")
        self.state = E.NMT_STATE_PREOP
        self.restart_heartbeat()
        if can_passive:
            dev.cia402.fault(0x8120)

    def reset_communication(self) -> None:
        dev = self.dev
        dev.od.clear(below=0x2000)
        dev.pdo.clear_pending()
        for name in ("heartbeat", "life_guard", "hb_consumer_1", "hb_consumer_2"):
            dev.timer(name, None, None)
        self.state = None
        dev.timer("boot", RESET_COMM_S, self.boot_done)

    def restart_heartbeat(self) -> None:
        period_ms = self.dev.od.value(0x1017)
        self.dev.timer("heartbeat", period_ms / 1e3 if period_ms else None, self._send_heartbeat)

    def _send_heartbeat(self) -> None:
        if self.state is not None:
            self.dev.send(E.COB_HEARTBEAT + self.dev.node_id, bytes([self.state]))
        self.restart_heartbeat()

    def command(self, command: int) -> None:
        """An NMT command addressed to this node (or to all)."""
        entering_op = command == E.NMT_START and self.state != E.NMT_STATE_OPERATIONAL
        if command == E.NMT_START:
            self.state = E.NMT_STATE_OPERATIONAL
        elif command == E.NMT_STOP:
            self.state = E.NMT_STATE_STOPPED
        elif command == E.NMT_PREOP:
            self.state = E.NMT_STATE_PREOP
        elif command == E.NMT_RESET_NODE:
            self.dev.power_on(can_passive=False)
        elif command == E.NMT_RESET_COMM:
            self.reset_communication()
        if entering_op:
            self.dev.pdo.entering_operational()

    def guard_request(self) -> None:
        """A remote frame on 0x700 + id: the guarding reply, unless the heartbeat is on (then it is not served)."""
        dev = self.dev
        if dev.od.value(0x1017):
            return
        dev.send(E.COB_HEARTBEAT + dev.node_id, bytes([(self.state & 0x7F) | (self._guard_toggle << 7)]))
        self._guard_toggle ^= 1
        life_ms = dev.od.value(0x100C) * dev.od.value(0x100D)
        dev.timer("life_guard", life_ms / 1e3 if life_ms else None, lambda: dev.cia402.fault(0x8130))

    def heartbeat_seen(self, node: int) -> None:
        """Another node's heartbeat: re-arm the consumer that watches it."""
        dev = self.dev
        for sub in (1, 2):
            entry = dev.od.value(0x1016, sub)
            if entry and (entry >> 16) & 0x7F == node and entry & 0xFFFF:
                dev.timer(f"hb_consumer_{sub}", (entry & 0xFFFF) / 1e3, lambda: dev.cia402.fault(0x8130))

    def consumer_off(self, sub: int) -> None:
        self.dev.timer(f"hb_consumer_{sub}", None, None)
