"""Step-wise exchanges for a single-threaded executor (docs/architecture.md §3): a generator yields what it waits for.

A blocking exchange (an SDO upload waiting for its reply, a boot-up frame, a state reached) is written as
straight-line generator code; `Sequence` resumes it when a matching CAN frame arrives or a timer fires.
The same code therefore runs in the deterministic executor and in the real-time runner.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Generator


class DeviceError(RuntimeError):
    """A device did not answer, answered wrong, or does not match its configuration (one-line message)."""


class Timeout(DeviceError):
    """What a `Wait` waited for did not come in time."""


@dataclass
class Wait:
    """Resume with the first frame for which `match(frame)` is true, or raise Timeout(text) after timeout_s."""
    match: Callable
    timeout_s: float
    text: str


@dataclass
class Sleep:
    seconds: float


class Sequence:
    """Drives one generator; `on_frame` and timers resume it; `done`/`error` tell how it ended."""

    def __init__(self, ctx, gen: Generator, on_done: Callable[[object], None] | None = None,
                 on_error: Callable[[Exception], None] | None = None):
        self.ctx = ctx
        self.gen = gen
        self.on_done = on_done
        self.on_error = on_error
        self.waiting: Wait | None = None
        self._timer = None
        self.done = False
        self.error: Exception | None = None
        self.result = None
        self._running = False
        self._resume(None)

    def _resume(self, value=None, exc: Exception | None = None):
        if self._timer:
            self._timer.cancel()
            self._timer = None
        self.waiting = None
        self._running = True
        try:
            step = self.gen.throw(exc) if exc else self.gen.send(value)
        except StopIteration as stop:
            self.done = True
            self.result = stop.value
            if self.on_done:
                self.on_done(stop.value)
            return
        except Exception as err:  # noqa: BLE001 - reported to the owner, who decides
            self.done = True
            self.error = err
            if self.on_error:
                self.on_error(err)
                return
            raise
        finally:
            self._running = False
        if self.done:  # cancelled from inside its own step
            self.gen.close()
            return
        if isinstance(step, Wait):
            self.waiting = step
            self._timer = self.ctx.call_at(self.ctx.now_ns() + int(step.timeout_s * 1e9),
                                           lambda: self._resume(exc=Timeout(step.text)))
        elif isinstance(step, Sleep):
            self._timer = self.ctx.call_at(self.ctx.now_ns() + int(step.seconds * 1e9), lambda: self._resume(None))
        else:
            raise TypeError(f"a sequence must yield Wait or Sleep, got {step!r}")

    def on_frame(self, msg) -> None:
        if self.waiting is not None and self.waiting.match(msg):
            self._resume(msg)

    def cancel(self) -> None:
        """Stop it where it waits: no resume, no timeout, no on_done/on_error."""
        if self._timer:
            self._timer.cancel()
            self._timer = None
        self.waiting = None
        if not self.done:
            self.done = True
            if not self._running:
                self.gen.close()
