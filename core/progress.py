"""The progress line of a long run: one line rewritten in place on a terminal; elsewhere (a file, a pipe, CI,
`docker compose`'s output) whole lines, at most one every `every_s`, and the last state at the end.

A carriage return in a log file is no progress: 12 s of a real-time run at 10 updates a second wrote one line of
120 states there.
"""
from __future__ import annotations

import sys
import time

EVERY_S = 10.0   # s between two lines off a terminal


class Progress:
    """`show(text)` as often as the run likes; `done()` once at its end (a terminal gets its newline, a file the
    last state if it was not written yet). `enabled=False` writes nothing."""

    def __init__(self, stream=None, enabled: bool = True, every_s: float = EVERY_S, clock=time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every_s = every_s
        self.clock = clock
        self._width = 0           # the terminal line's length, to blank what a shorter one leaves
        self._last_s: float | None = None
        self._pending: str | None = None   # off a terminal: the newest state not written yet

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + text + " " * max(self._width - len(text), 0))
            self._width = len(text)
            self.stream.flush()
            return
        now = self.clock()
        if self._last_s is None or now - self._last_s >= self.every_s:
            self._last_s, self._pending = now, None
            self.stream.write(text + "\n")
            self.stream.flush()
        else:
            self._pending = text

    def done(self) -> None:
        if not self.enabled:
            return
        if self.tty:
            if self._width:
                self.stream.write("\n")
        elif self._pending is not None:
            self.stream.write(self._pending + "\n")
        self._width, self._last_s, self._pending = 0, None, None
        self.stream.flush()


def pace(simulated_s: float, total_s: float, wall_s: float) -> str:
    """How fast a simulated-time run goes and how long it has left at that speed, for its progress line:
    "2.4 x real time, 3 min 20 s left" ("" before there is a speed to tell)."""
    if simulated_s <= 0 or wall_s <= 0:
        return ""
    speed = simulated_s / wall_s
    left = max(total_s - simulated_s, 0.0) / speed
    if left < 60:
        when = f"{left:.0f} s"
    elif left < 3600:
        when = f"{left // 60:.0f} min {left % 60:02.0f} s"
    elif left < 172800:
        when = f"{left // 3600:.0f} h {left % 3600 // 60:02.0f} min"
    else:
        when = f"{left / 86400:.0f} days"
    return f"{speed:.1f} x real time, {when} left" if speed >= 1 else f"{speed:.2f} x real time, {when} left"
