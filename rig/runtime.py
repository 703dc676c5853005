"""Components, their context, and the two executors that run them (DESIGN.md §3).

A component owns no loop and no thread. In `setup(ctx)` it subscribes to keys, attaches to CAN
channels and arms timers; afterwards it only reacts, at the time `ctx.now_ns()` says. The same
component objects run in

* `DeterministicExecutor`: one process, simulated time, one event heap; messages and CAN frames are
  delivered in-process in a fixed order, so a scenario and seed give byte-identical payloads;
* `RealtimeRunner`: one OS process per component group, wall-clock time, zenoh between processes and a
  python-can bus for CAN; library threads (zenoh callbacks, CAN readers) only feed its input queue.
"""
from __future__ import annotations

import hashlib
import heapq
import itertools
import queue
import threading
import time
import traceback
from collections import defaultdict
from typing import Callable, Iterable

import numpy as np

from rig import msgs, topics


class Component:
    """Base class: a named state machine that reacts to inputs at times given by its context."""

    name = "component"

    def setup(self, ctx: "Context") -> None:
        raise NotImplementedError(f"{type(self).__name__} must define setup(ctx)")

    def finish(self) -> None:
        """Called once when the run ends (flush files, release devices)."""


class Timer:
    __slots__ = ("cancelled",)

    def __init__(self):
        self.cancelled = False

    def cancel(self):
        self.cancelled = True


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression match for the subset the rig uses: literal chunks, `*` (one chunk), `**` (any)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(p: list[str], k: list[str]) -> bool:
    if not p:
        return not k
    if p[0] == "**":
        return any(_match(p[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (p[0] == "*" or p[0] == k[0]) and _match(p[1:], k[1:])


def seed_for(seed: int, name: str) -> int:
    """A stable per-component seed (independent of Python's hash randomisation)."""
    return int.from_bytes(hashlib.sha256(f"{seed}:{name}".encode()).digest()[:8], "little")


class Context:
    """What a component may use: the clock, timers, publish/subscribe, CAN ports, a seeded RNG, events.

    Subclasses (one per executor) provide `now_ns`, `call_at`, `_transmit`, `_listen` and `can`.
    """

    def __init__(self, rig_id: str, seed: int = 0):
        self.rig_id = rig_id
        self.seed = seed
        self._seq = defaultdict(int)
        self.bad_payloads = 0
        self._owner = "rig"

    # -- time ------------------------------------------------------------------------------------
    def now_ns(self) -> int:
        raise NotImplementedError

    def call_at(self, t_ns: int, fn: Callable[[], None]) -> Timer:
        raise NotImplementedError

    def call_every(self, period_ns: int, fn: Callable[[], None], start_ns: int | None = None) -> Timer:
        """Call `fn` at start, start+period, ...; the grid does not drift, and slots already missed
        (a real-time runner that fell behind) are skipped rather than fired in a burst."""
        timer = Timer()
        t0 = self.now_ns() if start_ns is None else start_ns
        slot = [0]

        def fire():
            if timer.cancelled:
                return
            fn()
            k = slot[0] + 1
            now = self.now_ns()
            if t0 + k * period_ns <= now:
                k = (now - t0) // period_ns + 1
            slot[0] = k
            self.call_at(t0 + k * period_ns, fire)

        self.call_at(t0, fire)
        return timer

    # -- pub/sub ---------------------------------------------------------------------------------
    def key(self, topic: topics.Topic, **names) -> str:
        return topics.key(self.rig_id, topic, **names)

    def publish(self, keyexpr: str, msg) -> bytes:
        """Stamp (if unset), sequence and send a message; returns the payload bytes."""
        if msg.stamp_ns == 0:
            msg.stamp_ns = self.now_ns()
        self._seq[keyexpr] += 1
        msg.seq = self._seq[keyexpr]
        payload = msg.msgtype.encode(msg)
        self._transmit(keyexpr, payload, msg.msgtype)
        return payload

    def subscribe(self, pattern: str, handler: Callable, raw: bool = False) -> None:
        """Subscribe; `handler(key, msg)` gets decoded messages, or `handler(key, payload, t_ns)` with raw=True.

        A payload that does not decode is counted and reported as an event, never raised into the rig.
        """
        if raw:
            self._listen(pattern, handler)
            return

        def decode_then(key, payload, t_ns):
            try:
                msg = topics.msgtype_for_key(key).decode(payload)
            except (KeyError, msgs.SchemaError) as exc:
                self.bad_payloads += 1
                self.event(1, "bad_payload", f"dropped message on {key}: {exc} (total {self.bad_payloads})")
                return
            handler(key, msg)

        self._listen(pattern, decode_then)

    def event(self, level: int, code: str, text: str, source: str | None = None) -> None:
        src = source or self._owner
        self.publish(self.key(topics.EVENTS, source=src), msgs.Event(level=level, source=src, code=code, text=text))

    def _transmit(self, keyexpr: str, payload: bytes, msgtype: msgs.MsgType) -> None:
        raise NotImplementedError

    def _listen(self, pattern: str, handler) -> None:
        raise NotImplementedError

    # -- CAN and randomness ----------------------------------------------------------------------
    def can(self, channel: str, node: str | None = None):
        """A CAN port on `channel` with `send(can.Message)` and `on_frame(handler(msg))`; each `node` name is its
        own controller on the segment (frames it sends are not delivered back to it)."""
        raise NotImplementedError

    def rng(self, name: str) -> np.random.Generator:
        return np.random.default_rng(seed_for(self.seed, name))


class ComponentContext:
    """A view of a context that carries the owning component's name (for events)."""

    def __init__(self, base: Context, owner: str):
        self._base = base
        self._owner = owner

    def __getattr__(self, item):
        return getattr(self._base, item)

    def event(self, level, code, text, source=None):
        self._base.event(level, code, text, source or self._owner)


# ---------------------------------------------------------------------------------------------------
class DeterministicExecutor(Context):
    """All components in one process, simulated time, one event heap, a fixed order of delivery.

    msg_latency_ns models one pub/sub hop (default 100 us, the zenoh one-way figure of
    ../shared/reference/bus.md §2 on this machine kind).
    """

    def __init__(self, rig_id: str = "sim", seed: int = 0, msg_latency_ns: int = 100_000, bitrate: int = 1_000_000):
        super().__init__(rig_id, seed)
        self._t = 0
        self._heap: list = []
        self._order = itertools.count()
        self._subs: list[tuple[str, Callable]] = []
        self._route_cache: dict[str, list] = {}
        self.msg_latency_ns = msg_latency_ns
        self.bitrate = bitrate
        self.segments: dict = {}
        self.components: list[Component] = []
        self.messages = 0

    def now_ns(self) -> int:
        return self._t

    def call_at(self, t_ns: int, fn, *args) -> Timer:
        timer = Timer()
        heapq.heappush(self._heap, (max(t_ns, self._t), next(self._order), timer, fn, args))
        return timer

    def _transmit(self, keyexpr, payload, msgtype):
        self.messages += 1
        handlers = self._route_cache.get(keyexpr)
        if handlers is None:
            handlers = [h for p, h in self._subs if key_matches(p, keyexpr)]
            self._route_cache[keyexpr] = handlers
        t = self._t + self.msg_latency_ns
        for h in handlers:
            self.call_at(t, _deliver, h, keyexpr, payload, t)

    def _listen(self, pattern, handler):
        self._subs.append((pattern, handler))
        self._route_cache.clear()

    def can(self, channel: str, node: str | None = None):
        from rig.vcan import CanSegment, SegmentPort
        if channel not in self.segments:
            self.segments[channel] = CanSegment(self, bitrate=self.bitrate, name=channel)
        return SegmentPort(self.segments[channel])

    def add(self, *components: Component) -> None:
        for c in components:
            self.components.append(c)
            c.setup(ComponentContext(self, c.name))

    def run(self, until_ns: int, progress: Callable[[int], None] | None = None, progress_every_ns: int = 1_000_000_000):
        next_progress = self._t + progress_every_ns
        heap = self._heap
        while heap and heap[0][0] <= until_ns:
            t, _, timer, fn, args = heapq.heappop(heap)
            if timer.cancelled:
                continue
            self._t = t
            fn(*args)
            if progress and t >= next_progress:
                progress(t)
                next_progress += progress_every_ns
        self._t = until_ns

    def finish(self):
        for c in self.components:
            c.finish()


def _deliver(handler, key, payload, t):
    handler(key, payload, t)


# ---------------------------------------------------------------------------------------------------
class WallClock:
    """The only place the rig reads the wall clock: CLOCK_REALTIME in ns (comparable across processes)."""

    @staticmethod
    def now_ns() -> int:
        return time.time_ns()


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


def run_for(executor: DeterministicExecutor, seconds: float, components: Iterable[Component], progress=None):
    executor.add(*components)
    executor.run(int(seconds * 1e9), progress=progress)
    executor.finish()
