"""The lockstep executor: components in separate OS processes on one virtual clock (docs/architecture.md §3).

A request/response step, as PX4's lockstep with its simulator, at the granularity of single events: the
coordinator is a `DeterministicExecutor` (its one event heap, its CAN segment model, its message routing), and the
components it holds are proxies of components hosted by other processes (`LockstepHost`). When an event is due
for a hosted component (a timer, a message, a CAN frame) the coordinator sends it with its model time and waits
for what the component did in reaction (publications, timers armed, frames sent, subscriptions), which it then
applies in that order, as the in-process executor applies them inline. The schedule is the deterministic
executor's, event for event, so the payloads are byte-identical to a deterministic run of the same scenario and
seed, whatever the host's load; only the speed depends on it.

Frames that one segment delivery hands to several processes go out together and are answered in parallel; a
process of sinks only (`Component.sink`, the recorder) gets its messages in batches of up to `SINK_BATCH`, each
with its model time, and never replies: it cannot change the schedule, so it need not be waited for, and one
socket write and one wake-up carry a few hundred messages. Anything else due for that process sends its batch
first, so its calls keep their order.

Wire format: 4-byte little-endian length + pickle, on a Unix stream socket in a directory only the user can open
(the coordinator creates it mode 0700); the peers are the user's own processes.
"""
from __future__ import annotations

import os
import pickle
import socket
import struct
import time
import traceback

import can

from canbus.segment import CanSegment, SegmentPort
from core.component import Component, ComponentContext, Context, Timer
from executors.deterministic import DeterministicExecutor

_LEN = struct.Struct("<I")
SINK_BATCH = 256   # messages per batch to a process of sinks


class LockstepError(RuntimeError):
    """A hosted component failed, or a host broke the protocol (the coordinator stops the run)."""


def _send(sock: socket.socket, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(_LEN.pack(len(data)) + data)


def _recv(sock: socket.socket, buf: bytearray, spin_s: float = 0.0):
    """One message; with `spin_s`, poll that long before sleeping in recv (a reply comes in tens of us, and a
    sleep and wake-up cost about as much again)."""
    if spin_s and len(buf) < 4:
        deadline = time.perf_counter() + spin_s
        while len(buf) < 4 and time.perf_counter() < deadline:
            try:
                chunk = sock.recv(1 << 16, socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue
            if not chunk:
                raise EOFError("lockstep peer closed the connection")
            buf += chunk
    while len(buf) < 4:
        chunk = sock.recv(1 << 16)
        if not chunk:
            raise EOFError("lockstep peer closed the connection")
        buf += chunk
    n = _LEN.unpack_from(buf)[0]
    while len(buf) < 4 + n:
        chunk = sock.recv(max(1 << 16, 4 + n - len(buf)))
        if not chunk:
            raise EOFError("lockstep peer closed the connection")
        buf += chunk
    obj = pickle.loads(bytes(buf[4:4 + n]))
    del buf[:4 + n]
    return obj


def _frame(msg: can.Message) -> tuple:
    return (msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id, msg.is_remote_frame, msg.timestamp)


def _message(f: tuple, channel: str | None) -> can.Message:
    arb, data, dlc, ext, rtr, ts = f
    return can.Message(timestamp=ts, arbitration_id=arb, data=data, dlc=dlc, is_extended_id=ext,
                       is_remote_frame=rtr, channel=channel)


# -- the component side --------------------------------------------------------------------------------------------
class _HostPort:
    def __init__(self, host: "LockstepHost", port_id: int, channel: str):
        self.host, self.port_id, self.channel = host, port_id, channel
        self.handlers: list = []

    def send(self, msg: can.Message) -> None:
        self.host._effects.append(("F", self.port_id, _frame(msg)))

    def on_frame(self, handler) -> None:
        self.handlers.append(handler)

    def accept(self, ids) -> None:
        self.host._effects.append(("A", self.port_id, None if ids is None else tuple(sorted(ids))))


class LockstepHost(Context):
    """Hosts components for a coordinator: runs what it is sent at the time it is told, reports what they did."""

    def __init__(self, path: str, rig_id: str, seed: int = 0, process: str = "host", spin_s: float = 0.0):
        super().__init__(rig_id, seed)
        self.process = process
        self.spin_s = spin_s
        self._t = 0
        self._effects: list = []
        self._timers: dict[int, tuple] = {}
        self._subs: list = []
        self._ports: list[_HostPort] = []
        self.components: list[Component] = []
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.connect(path)
        self._buf = bytearray()

    def now_ns(self) -> int:
        return self._t

    def call_at(self, t_ns: int, fn, *args) -> Timer:
        timer = Timer()
        tid = len(self._timers) + 1
        while tid in self._timers:
            tid += 1
        self._timers[tid] = (timer, fn, args)
        self._effects.append(("T", tid, max(t_ns, self._t)))
        return timer

    def post(self, fn, *args) -> None:
        raise LockstepError("a component with its own threads cannot run in lockstep (post from a library thread)")

    def _transmit(self, keyexpr, payload, msgtype):
        self._effects.append(("P", keyexpr, payload))

    def _listen(self, pattern, handler):
        self._subs.append(handler)
        self._effects.append(("S", len(self._subs) - 1, pattern))

    def can(self, channel: str, node: str | None = None):
        port = _HostPort(self, len(self._ports), channel)
        self._ports.append(port)
        self._effects.append(("C", port.port_id, channel))
        return port

    def add(self, *components: Component) -> None:
        self.components.extend(components)

    def serve(self) -> None:
        """Answer the coordinator until it says finish (or goes away)."""
        _send(self._sock, ("hello", [c.name for c in self.components], [c.sink for c in self.components]))
        try:
            while True:
                req = _recv(self._sock, self._buf, self.spin_s)
                kind = req[0]
                if kind == "finish":
                    self._finish()
                    _send(self._sock, ("done",))
                    return
                try:
                    reply = self._run(req)
                except Exception:
                    _send(self._sock, ("error", traceback.format_exc()))
                    raise
                if reply is not None:
                    _send(self._sock, reply)
        except EOFError:
            self._finish()
        finally:
            self._sock.close()

    def _run(self, req):
        kind = req[0]
        if kind == "setup":
            _, t, index = req
            self._t = t
            c = self.components[index]
            c.setup(ComponentContext(self, c.name))
            return ("effects", [self._take()])
        if kind == "calls":
            _, t, calls = req
            self._t = t
            out = []
            for call in calls:
                self._call(call)
                out.append(self._take())
            return ("effects", out)
        if kind == "sink":
            for t, call in req[1]:
                self._t = t
                self._call(call)
                if self._effects:
                    raise LockstepError(f"{self.process}: a sink component reacted to a message")
            return None
        raise LockstepError(f"unknown lockstep request {kind!r}")

    def _call(self, call) -> None:
        kind = call[0]
        if kind == "T":
            timer, fn, args = self._timers.pop(call[1])
            if not timer.cancelled:
                fn(*args)
        elif kind == "M":
            _, sub, key, payload, t_msg = call
            self._subs[sub](key, payload, t_msg)
        elif kind == "F":
            _, port_id, f = call
            port = self._ports[port_id]
            msg = _message(f, port.channel)
            for h in port.handlers:
                h(msg)

    def _take(self) -> list:
        out, self._effects = self._effects, []
        return out

    def _finish(self):
        for c in self.components:
            try:
                c.finish()
            except Exception:
                traceback.print_exc()


# -- the coordinator side ------------------------------------------------------------------------------------------
class _Remote:
    """The coordinator's view of one host process."""

    def __init__(self, conn: socket.socket, names: list[str], sinks: list[bool]):
        self.conn = conn
        self.names = names
        self.sinks = sinks
        self.buf = bytearray()
        self.ports: dict[int, SegmentPort] = {}
        self.sink_batch: list[tuple[int, tuple]] = []   # (model time, call) not yet sent to a process of sinks

    def send_sinks(self) -> None:
        """Send what is gathered for this process of sinks (no reply)."""
        if self.sink_batch:
            batch, self.sink_batch = self.sink_batch, []
            _send(self.conn, ("sink", batch))


class _LockstepSegment(CanSegment):
    """The coordinator's segment: the deliveries of one frame to several hosts go out together."""

    def __init__(self, coordinator, **kw):
        super().__init__(coordinator, **kw)
        self.coordinator = coordinator

    def _deliver(self, sender, msg, t_end):
        self.coordinator._gathering = True
        try:
            super()._deliver(sender, msg, t_end)
        finally:
            self.coordinator._gathering = False
        self.coordinator._flush()


class LockstepCoordinator(DeterministicExecutor):
    """A deterministic executor whose components live in other processes (`LockstepHost`s connected to `path`)."""

    def __init__(self, path: str, rig_id: str = "sim", seed: int = 0, msg_latency_ns: int = 100_000,
                 bitrate: int = 1_000_000, spin_s: float = 0.0005, latency=None):
        super().__init__(rig_id, seed, msg_latency_ns=msg_latency_ns, bitrate=bitrate, latency=latency)
        self.path = path
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._server.bind(path)
        os.chmod(path, 0o600)
        self._server.listen(16)
        self.remotes: list[_Remote] = []
        self._by_name: dict[str, tuple[_Remote, int]] = {}
        self._gathering = False
        self._queue: list[tuple[_Remote, tuple]] = []
        self.round_trips = 0
        self.spin_s = spin_s

    def accept(self, n: int, timeout_s: float = 30.0) -> None:
        """Wait for `n` hosts to connect and name their components."""
        self._server.settimeout(timeout_s)
        for _ in range(n):
            conn, _ = self._server.accept()
            conn.settimeout(None)
            r = _Remote(conn, [], [])
            hello = _recv(conn, r.buf)
            if hello[0] != "hello":
                raise LockstepError(f"a host opened with {hello[0]!r}, not hello")
            r.names, r.sinks = list(hello[1]), list(hello[2])
            self.remotes.append(r)
            for i, name in enumerate(r.names):
                self._by_name[name] = (r, i)

    def can(self, channel: str, node: str | None = None):
        if channel not in self.segments:
            self.segments[channel] = _LockstepSegment(self, bitrate=self.bitrate, name=channel)
        return SegmentPort(self.segments[channel])

    def setup(self, names) -> None:
        """Set the hosted components up in this order (the deterministic executor's order of `add`)."""
        for name in names:
            if name not in self._by_name:
                raise LockstepError(f"no host holds component {name!r} (hosted: {', '.join(self._by_name)})")
            r, index = self._by_name[name]
            _send(r.conn, ("setup", self._t, index))
            self._apply(r, self._reply(r))

    # calls out to the hosts
    def _call(self, r: _Remote, call: tuple, sink: bool = False) -> None:
        """Run `call` in its host now (a sink's: sent without waiting for a reply), or, while one frame's deliveries
        are gathered, with the others of that frame."""
        if sink:
            r.sink_batch.append((self._t, call))
            if len(r.sink_batch) >= SINK_BATCH:
                r.send_sinks()
            return
        r.send_sinks()
        self._queue.append((r, call))
        if not self._gathering:
            self._flush()

    def _flush(self) -> None:
        if not self._queue:
            return
        queue, self._queue = self._queue, []
        by_remote: dict[int, list] = {}
        for slot, (r, call) in enumerate(queue):
            by_remote.setdefault(id(r), [r, []])[1].append((slot, call))
        for r, items in by_remote.values():     # every host works at once ...
            _send(r.conn, ("calls", self._t, [c for _, c in items]))
        results: list = [None] * len(queue)
        for r, items in by_remote.values():     # ... and its effects are applied in the order of the calls
            self.round_trips += 1
            effects = self._reply(r)
            for (slot, _), eff in zip(items, effects):
                results[slot] = (r, eff)
        for r, eff in results:
            self._apply(r, [eff])

    def _reply(self, r: _Remote):
        msg = _recv(r.conn, r.buf, self.spin_s)
        if msg[0] == "error":
            raise LockstepError(f"component in {'+'.join(r.names)} failed:\n{msg[1]}")
        if msg[0] != "effects":
            raise LockstepError(f"{'+'.join(r.names)} answered {msg[0]!r}")
        return msg[1]

    def _apply(self, r: _Remote, effect_lists) -> None:
        for effects in effect_lists:
            for eff in effects:
                kind = eff[0]
                if kind == "P":
                    self._transmit(eff[1], eff[2], None)
                elif kind == "T":
                    self.call_at(eff[2], self._call, r, ("T", eff[1]))
                elif kind == "S":
                    self._listen(eff[2], _MessageProxy(self, r, eff[1]))
                elif kind == "C":
                    port = self.can(eff[2])
                    port.on_frame(_FrameProxy(self, r, eff[1]))
                    r.ports[eff[1]] = port
                elif kind == "F":
                    r.ports[eff[1]].send(_message(eff[2], None))
                elif kind == "A":
                    r.ports[eff[1]].accept(eff[2])
                else:
                    raise LockstepError(f"unknown effect {kind!r} from {'+'.join(r.names)}")

    def finish(self):
        for r in self.remotes:
            try:
                r.send_sinks()
                _send(r.conn, ("finish",))
                while _recv(r.conn, r.buf)[0] != "done":
                    pass
            except (OSError, EOFError):
                pass
            r.conn.close()
        self._server.close()


class _MessageProxy:
    __slots__ = ("co", "r", "sub", "sink")

    def __init__(self, co, r, sub):
        self.co, self.r, self.sub = co, r, sub
        self.sink = all(r.sinks)   # a host of sinks only never reacts to a message

    def __call__(self, key, payload, t):
        self.co._call(self.r, ("M", self.sub, key, payload, t), sink=self.sink)


class _FrameProxy:
    __slots__ = ("co", "r", "port_id")

    def __init__(self, co, r, port_id):
        self.co, self.r, self.port_id = co, r, port_id

    def __call__(self, msg):
        self.co._call(self.r, ("F", self.port_id, _frame(msg)))
