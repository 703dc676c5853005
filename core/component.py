"""Components and their context: the contract every part of the rig is written against (docs/architecture.md §3).

A component owns no loop and no thread. In `setup(ctx)` it subscribes to keys, attaches to CAN
channels and arms timers; afterwards it only reacts, at the time `ctx.now_ns()` says. The same
component objects run in every executor (executors/): deterministic in simulated time, or in real time.
`WallClock` is the only place that reads the wall clock.
"""
from __future__ import annotations

import hashlib
import time
from collections import defaultdict
from typing import Callable

import numpy as np

from core import msgs, topics


EVENT_BURST = 10       # events of one code from one source published at once
EVENT_RATE_HZ = 10.0   # and after that, at most this many per second


class Component:
    """Base class: a named state machine that reacts to inputs at times given by its context."""

    name = "component"
    sink = False   # True: its message handlers never publish, arm timers or send frames (the lockstep need not wait)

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
        self.process = "rig"   # the OS process's name among the rig's (its liveliness token's, `topics.PEER`)
        self._seq = defaultdict(int)
        self.bad_payloads = 0
        self._owner = "rig"
        self._event_buckets: dict = {}
        self.events_suppressed = 0

    # -- time ------------------------------------------------------------------------------------
    def now_ns(self) -> int:
        raise NotImplementedError

    def call_at(self, t_ns: int, fn: Callable[[], None]) -> Timer:
        raise NotImplementedError

    def post(self, fn: Callable, *args) -> None:
        """From a library's own thread (a socket reader): run `fn(*args)` on the executor's thread, at its now."""
        self.call_at(self.now_ns(), fn, *args)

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

    def publish_raw(self, keyexpr: str, payload: bytes, msgtype: msgs.MsgType | None = None) -> None:
        """Send a payload as it is (stamp and sequence included): a replay of recorded messages, or one a component
        encoded itself (`msgtype`: its type, else the key's)."""
        self._transmit(keyexpr, payload, msgtype or topics.msgtype_for_key(keyexpr))

    def subscribe(self, pattern: str, handler: Callable, raw: bool = False, latest: bool = False) -> None:
        """Subscribe; `handler(key, msg)` gets decoded messages, or `handler(key, payload, t_ns)` with raw=True.
        `latest`: from outside the process, only the newest of the messages waiting on a key is handled (a flood
        of them is coalesced and counted, never queued): for commands.

        A payload that does not decode is counted and reported as an event, never raised into the rig.
        """
        listen = self._listen_latest if latest else self._listen
        if raw:
            listen(pattern, handler)
            return

        def decode_then(key, payload, t_ns):
            try:
                msg = topics.msgtype_for_key(key).decode(payload)
            except (KeyError, msgs.SchemaError) as exc:
                self.bad_payloads += 1
                self.event(1, "bad_payload", f"dropped message on {key}: {exc} (total {self.bad_payloads})")
                return
            handler(key, msg)

        listen(pattern, decode_then)

    def event(self, level: int, code: str, text: str, source: str | None = None) -> None:
        """Publish an event; each (source, code) gets EVENT_BURST at once and EVENT_RATE_HZ after (a token bucket on
        the context's clock), so a flood of bad input cannot flood the log: the next event that passes says how many
        of its code were suppressed."""
        src = source or self._owner
        now = self.now_ns()
        tokens, t_last, dropped = self._event_buckets.get((src, code), (EVENT_BURST, now, 0))
        tokens = min(float(EVENT_BURST), tokens + (now - t_last) * EVENT_RATE_HZ / 1e9)
        if tokens < 1.0:
            self._event_buckets[(src, code)] = (tokens, now, dropped + 1)
            self.events_suppressed += 1
            return
        if dropped:
            text += f" ({dropped} more {code!r} events suppressed)"
        self._event_buckets[(src, code)] = (tokens - 1.0, now, 0)
        self.publish(self.key(topics.EVENTS, source=src), msgs.Event(level=level, source=src, code=code, text=text))

    def _transmit(self, keyexpr: str, payload: bytes, msgtype: msgs.MsgType) -> None:
        raise NotImplementedError

    def _listen(self, pattern: str, handler) -> None:
        raise NotImplementedError

    def _listen_latest(self, pattern: str, handler) -> None:
        """`_listen` where messages from outside the process are coalesced per key (in-process delivery is in order
        and never floods)."""
        self._listen(pattern, handler)

    # -- CAN and randomness ----------------------------------------------------------------------
    def can(self, channel: str, node: str | None = None):
        """A CAN port on `channel` with `send(can.Message)`, `on_frame(handler(msg))` and `accept(ids)`; each `node`
        name is its own controller on the segment (frames it sends are not delivered back to it). `accept` names the
        identifiers the port's handlers act on (None: all), a superset: the port may deliver others too (a real
        bus does), and a handler still ignores what is not its own; the modelled segment and the lockstep then skip
        the rest."""
        raise NotImplementedError

    def rng(self, name: str) -> np.random.Generator:
        return np.random.default_rng(seed_for(self.seed, name))


class ComponentContext:
    """A view of a context that carries the owning component's name (for events)."""

    def __init__(self, base: Context, owner: str):
        self._base = base
        self._owner = owner
        for name in ("now_ns", "call_at", "call_every", "post", "publish", "publish_raw", "subscribe", "key", "can", "rng"):
            setattr(self, name, getattr(base, name))   # bound once: the hot calls skip __getattr__

    def __getattr__(self, item):
        return getattr(self._base, item)

    def event(self, level, code, text, source=None):
        self._base.event(level, code, text, source or self._owner)


class WallClock:
    """The only place the rig reads the wall clock: CLOCK_REALTIME in ns (comparable across processes)."""

    now_ns = staticmethod(time.time_ns)   # the C function itself: the real-time loop reads it twice per event
