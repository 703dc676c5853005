"""The real-time executor: the deterministic executor's event heap, paced by the wall clock (docs/architecture.md §3).

Every event keeps its model time: a component sees `now_ns()` = the time its timer, message or frame was due, never
the moment a late wake-up got to it, so a plant, a drive's loops and a sensor advance exactly as in the
deterministic executor and never skip a step. What the host changes is only when, in wall-clock time, an event runs:
its lateness is measured, and a control cycle holding an event later than `overrun_ns` is a missed cycle
(`ExecutorStats`, published every `stats_period_s` and in the log; `rig run` marks a run past the scenario's
threshold invalid).

Components of one process exchange messages and CAN frames in-process (the same heap, the modelled latency, the
CAN segment model of canbus/segment.py). Messages to and from other processes go over the transport (zenoh),
each at once (`batch_s = 0`) or collected into one sample every `batch_s` for the other runners (side consumers of
the fast loop: recorder, human emulator), and each key's latest message every `view_s` for outside viewers (a plain
zenoh subscriber then sees every key at 1 / view_s: 10 Hz by default); those batched puts leave on a thread of
their own (`Sender`). With a lead (`lead_s`) the runner runs events up to that early and starts its model that far
ahead of the wall clock. A real CAN bus (`can_factory`) is read by a
thread that only feeds the inbox. With `spin_s`, a wait for the next event shorter than that is polled instead of
slept: no wake-up to pay, and the interpreter's caches stay warm (for a loop with a CPU of its own, at normal
priority: a SCHED_FIFO task that never sleeps is stopped by the kernel's RT throttling).
"""
from __future__ import annotations

import heapq
import math
import os
import queue
import sys
import threading
import time
import traceback
from typing import Callable

import can

from core import msgs, topics
from core.component import Timer, WallClock
from core.histogram import DurationHistogram
from core.transport import DECIMATED, KEEP_S, BatchError, BatchExport, BatchReceipt, BatchWriter, decode_batch
from executors.deterministic import DeterministicExecutor


class Lateness:
    """Lateness of events (wall time run - model time due) and the control cycles that held a late one."""

    def __init__(self, cycle_ns: int, overrun_ns: int):
        self.cycle_ns = cycle_ns
        self.overrun_ns = overrun_ns
        self.hist = DurationHistogram()
        self.events = 0
        self.late_events = 0
        self.cycles = 0
        self.missed = 0
        self.longest_burst = 0
        self._burst = 0
        self.period_burst = 0        # since `take_period`: the longest run of missed cycles reached, and the largest
        self.period_max_ns = 0       # lateness (a window of reports takes the largest of theirs)
        self._cycle = None
        self._cycle_late = False

    def add(self, t_ns: int, late_ns: int) -> None:
        self.events += 1
        if late_ns < 0:
            late_ns = 0
        self.hist.add(late_ns)
        k = t_ns // self.cycle_ns
        if k != self._cycle:
            if self._cycle is not None:
                self.cycles += k - self._cycle
                if self._cycle_late:
                    self.missed += 1
                    self._burst += 1
                    if self._burst > self.longest_burst:
                        self.longest_burst = self._burst
                    if self._burst > self.period_burst:
                        self.period_burst = self._burst
                else:
                    self._burst = 0
            self._cycle, self._cycle_late = k, False
        if late_ns > self.overrun_ns:
            self.late_events += 1
            self._cycle_late = True
        if late_ns > self.period_max_ns:
            self.period_max_ns = late_ns

    def take_period(self) -> tuple[int, int]:
        """(longest run of missed cycles, largest lateness ns) since the last call, and start the next period."""
        out = (self.period_burst, self.period_max_ns)
        self.period_burst = self.period_max_ns = 0
        return out

    @property
    def max_ns(self) -> int:
        return self.hist.max_ns

    def percentiles_us(self, *qs: float) -> list[float]:
        return self.hist.percentiles_us(*qs)


class Sender:
    """A batching runner's puts to other processes, on a thread of their own and in order: a zenoh put can take
    milliseconds (the first one after a subscriber matched took 6-9 ms here, at the loop's start), and the loop must
    not wait for it. `close` sends what is queued, then returns."""

    def __init__(self, name: str):
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()
        self.closed = False

    def call(self, fn, *args) -> None:
        if self.closed:    # after the end (a second finish): at once, on the caller's thread
            fn(*args)
        else:
            self._queue.put((fn, args))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            fn, args = item
            try:
                fn(*args)
            except Exception:   # a failed put loses that sample only (the receivers count the batch as lost)
                traceback.print_exc()

    def close(self, timeout_s: float = 5.0) -> None:
        if not self.closed:
            self.closed = True
            self._queue.put(None)
            self._thread.join(timeout_s)


class RealtimeRunner(DeterministicExecutor):
    """Components in wall-clock time; `process` names this process (its stats key and its batches)."""

    def __init__(self, rig_id: str, transport=None, seed: int = 0, can_factory: Callable[[str], object] | None = None,
                 clock=WallClock, process: str = "rig", batch_s: float = 0.0, lead_s: float = 0.0,
                 cycle_s: float = 0.001, overrun_s: float | None = None, stats_period_s: float = 0.1,
                 msg_latency_ns: int = 100_000, bitrate: int = 1_000_000, latency=None, view_s: float = topics.VIEW_S,
                 spin_s: float = 0.0):
        super().__init__(rig_id, seed, msg_latency_ns=msg_latency_ns, bitrate=bitrate, latency=latency)
        self.transport = transport
        self.clock = clock
        self.process = process
        if batch_s > 0 and not view_s > 0:
            raise ValueError(f"view_s {view_s} s: a batching runner's latest-message copies need a period > 0")
        self.batch_s = batch_s
        self.view_s = view_s
        self.lead_ns = int(lead_s * 1e9)
        self.spin_ns = int(spin_s * 1e9)
        self.lateness = Lateness(int(cycle_s * 1e9), int((cycle_s if overrun_s is None else overrun_s) * 1e9))
        self.stats_period_s = stats_period_s
        self._t = clock.now_ns()
        self._owner = threading.get_ident()   # the thread that runs the events: the builder's, then run()'s
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._can_factory = can_factory
        self._can_ports: dict = {}
        self._stop = threading.Event()
        self._outbox = BatchWriter()
        # the batches' publisher and its matching status are declared now: declared at the first batch, they stalled
        # the loop's first 20 ms by ~6 ms
        self._export: BatchExport | None = None
        if transport is not None and batch_s > 0:
            key = topics.batch_key(rig_id, process)
            self._sender = Sender(f"{process}-put")
            self._export = BatchExport(lambda data: self._sender.call(transport.put, key, data),
                                       transport.matching(key), keep=math.ceil(KEEP_S / batch_s),
                                       epoch=int.from_bytes(os.urandom(8), "little"))
        self._receipt = BatchReceipt()            # the other processes' batch sequences, as received here
        self._latest: dict = {}
        self._importing_batches = False
        self._stats_armed = False
        self._cpu0 = time.process_time()
        self.bad_batches = 0
        self.coalesced = 0          # messages on a `latest` subscription replaced by a newer one before they ran

    # -- time: model time, paced -----------------------------------------------------------------
    def call_at(self, t_ns, fn, *args):
        if threading.get_ident() == self._owner:      # the runner's own thread: straight onto the heap
            return self._push(t_ns, Timer(), fn, args)
        timer = Timer()
        self._inbox.put(("timer", (t_ns, timer, fn, args)))
        return timer

    def post(self, fn, *args) -> None:
        self._inbox.put(("call", (fn, args, self.clock.now_ns())))

    def lag_ns(self) -> int:
        """How far the model clock is behind the wall clock now (negative: ahead, by at most the lead)."""
        return self.clock.now_ns() - self._t

    # -- messages: in-process delivery, export to other processes --------------------------------
    def _transmit(self, keyexpr, payload, msgtype):
        if threading.get_ident() != self._owner:   # a library's thread: the runner's own thread delivers it
            self._inbox.put(("call", (self._transmit, (keyexpr, payload, msgtype), self.clock.now_ns())))
            return
        super()._transmit(keyexpr, payload, msgtype)
        if self.transport is None:
            return
        if self.batch_s > 0:
            self._outbox.add(keyexpr, self._t, payload)
            self._latest[keyexpr] = (payload, msgtype)
        else:
            self.transport.put(keyexpr, payload, msgtype)

    def _listen(self, pattern, handler):
        super()._listen(pattern, handler)
        if self.transport is None:
            return
        inbox, clock = self._inbox, self.clock
        if pattern.split("/")[2:3] == [topics.PEER.suffix.split("/")[0]]:   # nancy/<rig>/alive/...: liveliness
            def on_token(key, alive):
                process = key.rsplit("/", 1)[1]   # this process's own too: it goes with its router link
                payload = msgs.Peer.encode(msgs.Peer(stamp_ns=clock.now_ns(), process=process, alive=alive))
                inbox.put(("msg", (handler, key, payload, clock.now_ns())))
            self.transport.liveliness(pattern, on_token)
            return

        def on_sample(key, payload):  # zenoh thread: hand over to the runner
            inbox.put(("msg", (handler, key, payload, clock.now_ns())))
        self.transport.subscribe(pattern, on_sample)
        self._import_batches()

    def _import_batches(self):
        if not self._importing_batches:
            self._importing_batches = True
            inbox, clock = self._inbox, self.clock
            self.transport.subscribe(topics.batches(self.rig_id),
                                     lambda key, payload: inbox.put(("batch", (key, payload, clock.now_ns()))))

    def _listen_latest(self, pattern, handler):
        DeterministicExecutor._listen(self, pattern, handler)   # in-process publishers: in order, as always
        if self.transport is None:
            return
        inbox, clock, slot, lock = self._inbox, self.clock, {}, threading.Lock()

        def on_sample(key, payload):  # zenoh thread: keep the newest per key; one wake-up per burst
            with lock:
                first = key not in slot
                if not first:
                    self.coalesced += 1
                slot[key] = (payload, clock.now_ns())
            if first:
                inbox.put(("latest", (handler, slot, lock, key)))
        self.transport.subscribe(pattern, on_sample)
        self._import_batches()

    def _flush_batch(self, final: bool = False):
        """The batch for the other runners (core/transport.py `BatchExport`: held while no one matches, sent again)."""
        note = self._export.push(self._outbox, self.clock.now_ns() / 1e9, final)
        if note is not None:
            self.event(1, *note, source=self.process)

    def _flush_view(self):
        """Each key's latest message since the last view, decimated, for outside viewers."""
        latest, self._latest = self._latest, {}
        if latest:
            self._sender.call(self._put_view, latest)

    def _put_view(self, latest: dict):
        for key, (payload, msgtype) in latest.items():
            self.transport.put(key, payload, msgtype, attachment=DECIMATED)

    def _publish_stats(self):
        lt = self.lateness
        p50, p99 = lt.percentiles_us(50, 99)   # one pass over the histogram: this runs in the loop's process
        burst, late_max_ns = lt.take_period()
        self.publish(self.key(topics.EXECUTOR, process=self.process), msgs.ExecutorStats(
            events=lt.events, late_events=lt.late_events, cycles=lt.cycles, missed_cycles=lt.missed,
            longest_burst=lt.longest_burst,
            lateness_p50_us=p50, lateness_p99_us=p99,
            lateness_max_us=lt.max_ns / 1e3, lag_us=self.lag_ns() / 1e3, cpu_s=time.process_time() - self._cpu0,
            burst_in_period=burst, lateness_max_in_period_us=late_max_ns / 1e3,
            process=self.process, components=[c.name for c in self.components]))

    # -- CAN: in-process segments, or a real bus through python-can --------------------------------
    def can(self, channel: str, node: str | None = None):
        if self._can_factory is None:
            return super().can(channel, node)
        if (channel, node) not in self._can_ports:
            self._can_ports[(channel, node)] = BusPort(self._can_factory(channel), self._inbox, self.clock)
        return self._can_ports[(channel, node)]

    def add(self, *components):
        """Set components up at the model's now: with a lead, the model starts one lead ahead of the wall clock, as it
        runs in steady state, so that the first events' one-off costs (first calls, caches) use the lead too."""
        self._t = max(self._t, self.clock.now_ns() + self.lead_ns)
        super().add(*components)

    def stop(self):
        self._stop.set()
        self._inbox.put(("wake", None))

    def run(self, until_ns: int | None = None):
        """Run due events until `until_ns` (wall clock) or `stop()`, on the calling thread (it owns the heap from now on).
        Take `until_ns` from `clock.now_ns()`: `now_ns()` is the model's time, behind the wall clock after a stall, and
        a bound taken from it may already have passed (the run then returns at once, and a loop around it stalls)."""
        self._owner = threading.get_ident()
        for port in self._can_ports.values():
            port.start()
        if not self._stats_armed:
            self._stats_armed = True
            if self.stats_period_s:   # None: a process whose output must be only its components' (a replay)
                self.call_every(int(self.stats_period_s * 1e9), self._publish_stats)
            if self.transport is not None and self.batch_s > 0:
                self.call_every(int(self.batch_s * 1e9), self._flush_batch)
                self.call_every(int(self.view_s * 1e9), self._flush_view)
        heap, clock, lateness, inbox = self._heap, self.clock, self.lateness, self._inbox
        pop, now_ns, add_lateness = heapq.heappop, clock.now_ns, lateness.add
        while not self._stop.is_set():
            now = now_ns()
            if until_ns is not None and now >= until_ns:
                break
            horizon = now + self.lead_ns
            end = until_ns if until_ns is not None else 1 << 62
            while heap and heap[0][0] <= horizon and now < end:   # a runner behind the clock still stops in time
                t, _, timer, fn, args = pop(heap)
                if timer.cancelled:
                    continue
                self._t = t
                add_lateness(t, now - t)
                fn(*args)
                now = now_ns()
                horizon = now + self.lead_ns
            # with a lead, sleep until half of it is due at once: a batch of events per wake-up, not one
            wake = (heap[0][0] - self.lead_ns // 2) if heap else now + 50_000_000
            if until_ns is not None:
                wake = min(wake, until_ns)
            wait_ns = wake - clock.now_ns()
            if 0 < wait_ns <= self.spin_ns:   # a short wait polled, not slept: no wake-up, the caches stay warm
                while inbox.empty() and now_ns() < wake:
                    os.sched_yield()   # releases the GIL: a library thread (zenoh's callbacks) gets it in ~60 us,
                                       # not after the 5 ms switch interval; no context switch with nothing to run
                wait_ns = 0            # what came, if anything, without waiting again
            try:   # a longer wait sleeps until the spin's share of it is left
                kind, item = inbox.get(timeout=(wait_ns - self.spin_ns) / 1e9) if wait_ns > 0 else inbox.get_nowait()
            except queue.Empty:
                continue
            self._handle(kind, item)
            while True:  # take in what arrived meanwhile before looking at the heap again
                try:
                    kind, item = inbox.get_nowait()
                except queue.Empty:
                    break
                self._handle(kind, item)

    def _handle(self, kind, item):
        """An input from a library thread becomes an event at its arrival time (never before the model's now)."""
        if kind == "msg":
            handler, key, payload, t = item
            self.call_at(max(t, self._t), handler, key, payload, max(t, self._t))
        elif kind == "latest":
            handler, slot, lock, key = item
            with lock:
                payload, t = slot.pop(key)
            self.call_at(max(t, self._t), handler, key, payload, max(t, self._t))
        elif kind == "can":
            handler, frame, t = item
            self.call_at(max(t, self._t), handler, frame)
        elif kind == "batch":
            key, payload, t = item
            try:
                batch = decode_batch(payload)
            except BatchError as exc:
                self.bad_batches += 1
                self.event(1, "bad_batch", f"dropped batch on {key}: {exc} (total {self.bad_batches})", source=self.process)
                return
            take, lost = self._receipt.accept(key, batch)
            if lost:
                self.event(2, "batches_lost", f"{lost} batch(es) of {key.rsplit('/', 1)[1]!r} before its batch "
                                              f"{batch.seq} never came: their messages are missing here "
                                              f"(total {self._receipt.lost})", source=self.process)
            if not take:
                return
            calls = [(h, ekey, epayload, t_msg) for ekey, t_msg, epayload in batch.entries for h in self._route(ekey)]
            if calls:
                self.call_at(max(t, self._t), self._deliver_batch, calls)
        elif kind == "call":
            fn, args, t = item
            self.call_at(max(t, self._t), fn, *args)
        elif kind == "timer":
            self._push(*item)

    @staticmethod
    def _deliver_batch(calls) -> None:
        """A batch's messages, in order, as one event: the order is the one separate events at the batch's arrival
        would have (nothing else can run between them), and the batch's lateness is when it began. Per message, the
        time the batch's own earlier messages took made a side consumer's ~5 % of cycles 'missed' (one per 20 ms
        batch that took over a cycle to write), which measured its work, not its waiting."""
        for handler, key, payload, t_msg in calls:
            handler(key, payload, t_msg)

    def finish(self):
        self._owner = threading.get_ident()   # run() has returned: whoever ends the run owns the heap now
        for c in self.components:
            try:
                c.finish()
            except Exception:  # a failing finish must not hide the others
                traceback.print_exc()
        if self._export is not None:   # a batching runner on a transport
            try:
                self._flush_batch(final=True)
                self._flush_view()
                self._sender.close()
                if self._export.unsent:
                    print(f"{self.process}: {self._export.unsent} batch(es) never sent: no subscriber matched at the "
                          f"end", file=sys.stderr, flush=True)
            except Exception:
                traceback.print_exc()
        for port in self._can_ports.values():
            port.stop()


class BusPort:
    """A python-can bus seen as a component port: a reader thread feeds the runner's inbox. A bus that fails (the
    adapter unplugged, the hub gone: `can.CanError` on send or receive) is reported once to the `on_error`
    handlers, on the runner's thread, and never raises into a component; later sends are counted and dropped."""

    def __init__(self, bus, inbox, clock=WallClock):
        self.bus = bus
        self._inbox = inbox
        self._clock = clock
        self._handlers: list = []
        self._error_handlers: list = []
        self._thread = None
        self._running = False
        self.failed: str | None = None
        self.send_errors = 0

    def send(self, msg) -> None:
        if self.failed is not None:
            self.send_errors += 1
            return
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.send_errors += 1
            self._fail(f"send: {exc}")

    def on_frame(self, handler) -> None:
        self._handlers.append(handler)

    def accept(self, ids) -> None:
        """The rig's segment (`rigcan`) routes by identifier; any other bus delivers every frame and the
        components' handlers ignore the others."""
        accept = getattr(self.bus, "accept", None)
        if accept is not None:
            try:
                accept(ids)
            except can.CanError as exc:
                self._fail(f"send: {exc}")

    def on_error(self, handler) -> None:
        """`handler(text)` once, when the bus fails."""
        self._error_handlers.append(handler)

    def _fail(self, text: str) -> None:
        if self.failed is None:
            self.failed = text
            for h in self._error_handlers:
                self._inbox.put(("call", (h, (text,), self._clock.now_ns())))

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
            except Exception as exc:  # closed under us at shutdown, or the bus failed
                if self._running:
                    self._fail(f"receive: {exc}")
                return
            if msg is not None:
                t = self._clock.now_ns()
                for h in self._handlers:
                    self._inbox.put(("can", (h, msg, t)))

    def stop(self):
        self._running = False
        if self._thread:
            self._thread.join(timeout=1.0)
        try:
            self.bus.shutdown()
        except Exception:   # a bus that already failed may not shut down cleanly
            traceback.print_exc()
