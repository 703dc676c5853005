"""The deterministic executor: every component in one process, in simulated time (docs/architecture.md §3).

One event heap; messages and CAN frames are delivered in-process in a fixed order, so a scenario and seed
give byte-identical payloads.
"""
from __future__ import annotations

import heapq
import itertools
from typing import Callable, Iterable

from canbus.segment import CanSegment, SegmentPort
from core.component import Component, ComponentContext, Context, Timer, key_matches


class DeterministicExecutor(Context):
    """All components in one process, simulated time, one event heap, a fixed order of delivery.

    msg_latency_ns models one pub/sub hop (default 100 us, the zenoh one-way figure of
    docs/reference/bus.md §2 on this machine kind); `latency` (core/latency.py), when given, replaces it with a
    distribution: one draw per publication from a generator seeded by the scenario, never overtaking the key's
    previous message (zenoh keeps a publisher's order).
    """

    def __init__(self, rig_id: str = "sim", seed: int = 0, msg_latency_ns: int = 100_000, bitrate: int = 1_000_000,
                 latency=None):
        super().__init__(rig_id, seed)
        if latency is not None:
            msg_latency_ns = int(latency.median_s * 1e9)
        self._hop = None if latency is None or latency.constant else latency.sampler(self.rng("latency/message"))
        self._last_delivery: dict[str, int] = {}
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
        return self._push(t_ns, Timer(), fn, args)

    def _push(self, t_ns: int, timer: Timer, fn, args) -> Timer:
        """Onto the heap, never before now, ties in the order they came (`_transmit` pushes its deliveries the same
        way without a timer of their own)."""
        heapq.heappush(self._heap, (max(t_ns, self._t), next(self._order), timer, fn, args))
        return timer

    def _route(self, keyexpr: str) -> list:
        """The handlers subscribed to a concrete key, in subscription order."""
        handlers = self._route_cache.get(keyexpr)
        if handlers is None:
            handlers = [h for p, h in self._subs if key_matches(p, keyexpr)]
            self._route_cache[keyexpr] = handlers
        return handlers

    def _transmit(self, keyexpr, payload, msgtype):
        self.messages += 1
        if self._hop is None:
            t = self._t + self.msg_latency_ns
        else:
            t = max(self._t + self._hop(), self._last_delivery.get(keyexpr, 0))
            self._last_delivery[keyexpr] = t
        if t < self._t:
            t = self._t
        handlers = self._route(keyexpr)
        if len(handlers) == 1:   # straight onto the heap: a delivery is never cancelled
            heapq.heappush(self._heap, (t, next(self._order), _DELIVERY, handlers[0], (keyexpr, payload, t)))
        elif handlers:           # one event for them all, in subscription order (`_deliver_all`)
            heapq.heappush(self._heap, (t, next(self._order), _DELIVERY, _deliver_all, (handlers, keyexpr, payload, t)))

    def _listen(self, pattern, handler):
        self._subs.append((pattern, handler))
        self._route_cache.clear()

    def can(self, channel: str, node: str | None = None):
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


_DELIVERY = Timer()   # the timer of every message delivery: never cancelled


def _deliver_all(handlers, keyexpr, payload, t) -> None:
    """A message to several subscribers as one event: their events would have had consecutive places in the heap's
    order at the same time, so nothing could run between them."""
    for h in handlers:
        h(keyexpr, payload, t)


def run_for(executor: DeterministicExecutor, seconds: float, components: Iterable[Component], progress=None):
    executor.add(*components)
    executor.run(int(seconds * 1e9), progress=progress)
    executor.finish()
