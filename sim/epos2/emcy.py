"""EMCY of the emulated EPOS2: the emergency frame (bytes 0-1 code, 2 error register, 3-7 zero:
docs/reference/epos2.md §1.9), the error register 0x1001 and the error history 0x1003 (newest first, five)."""
from __future__ import annotations

from devices import epos2 as E


class Emcy:
    def __init__(self, dev):
        self.dev = dev
        self.reset()

    def reset(self) -> None:
        self.error_register = 0
        self.error_history: list[int] = []

    def emergency(self, code: int) -> None:
        """Send EMCY and log it in 0x1003."""
        _, reg_bit = E.EMCY.get(code, ("unknown", 0x01))
        self.error_register |= reg_bit | 0x01
        self.error_history.insert(0, code)
        del self.error_history[5:]
        dev = self.dev
        dev.send(dev.od.value(0x1014) & 0x7FF or E.COB_EMCY + dev.node_id,
                 bytes([code & 0xFF, code >> 8, self.error_register, 0, 0, 0, 0, 0]))
