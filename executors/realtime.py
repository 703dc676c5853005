"""The real-time executor: components in wall-clock time (docs/architecture.md §3).

A timer heap plus one input queue; library threads (zenoh callbacks, CAN readers) only feed the queue, and
every component reacts on the runner's thread.
"""
from __future__ import annotations

import heapq
import itertools
import queue
import threading
import traceback
from typing import Callable

from core.component import Component, ComponentContext, Context, Timer, WallClock


class RealtimeRunner(Context):
    """Runs components in wall-clock time: a timer heap plus one input queue fed by library threads."""

    def __init__(self, rig_id: str, transport, seed: int = 0, can_factory: Callable[[str], object] | None = None,
                 clock=WallClock):
        super().__init__(rig_id, seed)
        self.transport = transport
        self.clock = clock
        self._heap: list = []
        self._order = itertools.count()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._can_factory = can_factory
        self._can_ports: dict = {}
        self.components: list[Component] = []
        self._stop = threading.Event()

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def call_at(self, t_ns, fn, *args) -> Timer:
        timer = Timer()
        if threading.current_thread() is threading.main_thread():
            heapq.heappush(self._heap, (t_ns, next(self._order), timer, fn, args))
        else:
            self._inbox.put(("timer", (t_ns, timer, fn, args)))
        return timer

    def _transmit(self, keyexpr, payload, msgtype):
        self.transport.put(keyexpr, payload, msgtype)

    def _listen(self, pattern, handler):
        def on_sample(key, payload):  # zenoh thread: hand over to the main loop
            self._inbox.put(("msg", (handler, key, payload, self.clock.now_ns())))
        self.transport.subscribe(pattern, on_sample)

    def can(self, channel: str, node: str | None = None):
        if (channel, node) not in self._can_ports:
            if self._can_factory is None:
                raise RuntimeError(f"no CAN bus configured for channel {channel!r}")
            self._can_ports[(channel, node)] = BusPort(self._can_factory(channel), self._inbox)
        return self._can_ports[(channel, node)]

    def add(self, *components):
        for c in components:
            self.components.append(c)
            c.setup(ComponentContext(self, c.name))

    def stop(self):
        self._stop.set()
        self._inbox.put(("wake", None))

    def run(self, until_ns: int | None = None):
        for port in self._can_ports.values():
            port.start()
        heap = self._heap
        while not self._stop.is_set():
            now = self.clock.now_ns()
            if until_ns is not None and now >= until_ns:
                break
            while heap and heap[0][0] <= now:
                t, _, timer, fn, args = heapq.heappop(heap)
                if not timer.cancelled:
                    fn(*args)
                now = self.clock.now_ns()
            deadline = heap[0][0] if heap else now + 50_000_000
            if until_ns is not None:
                deadline = min(deadline, until_ns)
            timeout = max(0.0, (deadline - self.clock.now_ns()) / 1e9)
            try:
                kind, item = self._inbox.get(timeout=timeout) if timeout > 0 else self._inbox.get_nowait()
            except queue.Empty:
                continue
            self._handle(kind, item)
            while True:  # drain what arrived meanwhile before looking at timers again
                try:
                    kind, item = self._inbox.get_nowait()
                except queue.Empty:
                    break
                self._handle(kind, item)

    def _handle(self, kind, item):
        if kind == "msg":
            handler, key, payload, t = item
            handler(key, payload, t)
        elif kind == "can":
            handler, frame = item
            handler(frame)
        elif kind == "timer":
            t_ns, timer, fn, args = item
            heapq.heappush(self._heap, (t_ns, next(self._order), timer, fn, args))

    def finish(self):
        for c in self.components:
            try:
                c.finish()
            except Exception:  # a failing finish must not hide the others
                traceback.print_exc()
        for port in self._can_ports.values():
            port.stop()


class BusPort:
    """A python-can bus seen as a component port: a reader thread feeds the runner's queue."""

    def __init__(self, bus, inbox):
        self.bus = bus
        self._inbox = inbox
        self._handlers: list = []
        self._thread = None
        self._running = False

    def send(self, msg) -> None:
        self.bus.send(msg)

    def on_frame(self, handler) -> None:
        self._handlers.append(handler)

    def start(self):
        if self._running:
            return
        self._running = True
        self._thread = threading.Thread(target=self._read, name="can-reader", daemon=True)
        self._thread.start()

    def _read(self):
        while self._running:
            try:
                msg = self.bus.recv(timeout=0.1)
            except Exception:  # bus closed under us at shutdown
                if not self._running:
                    return
                raise
            if msg is not None:
                for h in self._handlers:
                    self._inbox.put(("can", (h, msg)))

    def stop(self):
        self._running = False
        if self._thread:
            self._thread.join(timeout=1.0)
        self.bus.shutdown()
