"""A python-can Bus onto a deterministic executor's CAN segment, for libraries that bring their own threads.

The `canopen` library's master (SDO client, PDO maps, NMT, EMCY consumer) blocks on queues fed by its
Notifier thread. `ExecutorBus` lets it join a `DeterministicExecutor` as an outside node: simulated time
advances only inside `recv` (the Notifier's thread), in small quanta and never faster than `speed` times
the wall clock, so the library's own timeouts (SDO 0.3 s, ...) keep their meaning in simulated time.
Everything that touches the executor holds `lock`; a test that pokes a component (fault injection) takes
it too: `with bus.lock: epos.overcurrent()`.

    ex = DeterministicExecutor(); ex.add(SimWorld())
    bus = can.Bus(interface="riglockstep", channel="can0", executor=ex)   # or ExecutorBus("can0", executor=ex)
    net = canopen.Network(bus)   # then RemoteNode, sdo, tpdo, nmt as on a real bus
"""
from __future__ import annotations

import collections
import threading
import time

import can


class ExecutorBus(can.BusABC):
    """python-can interface `riglockstep`: `channel` names the executor's segment, `executor` is the
    deterministic executor (executors/deterministic.py) that holds it."""

    def __init__(self, channel: str = "can0", executor=None, speed: float = 1.0, quantum_s: float = 0.0005,
                 max_lag_s: float = 0.02, **kwargs):
        if executor is None or not hasattr(executor, "can"):
            raise can.CanInitializationError("riglockstep needs executor=<a DeterministicExecutor>")
        self._ex = executor
        self.lock = threading.RLock()
        self.speed = speed
        self._quantum_ns = int(quantum_s * 1e9)
        self._max_lag_ns = int(max_lag_s * 1e9)
        self._rx: collections.deque = collections.deque()
        with self.lock:
            self._port = executor.can(channel, node="outside")
            self._port.on_frame(self._rx.append)
        self._wall0 = time.perf_counter()
        self._sim0 = executor.now_ns()
        self.channel_info = f"deterministic executor segment {channel!r}"
        super().__init__(channel=channel, **kwargs)

    def now_ns(self) -> int:
        return self._ex.now_ns()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self.lock:
            msg.timestamp = self._ex.now_ns() / 1e9
            self._port.send(msg)

    def advance(self, seconds: float) -> None:
        """Let `seconds` of simulated time pass (paced like recv), from any thread."""
        end = self._ex.now_ns() + int(seconds * 1e9)
        while self._ex.now_ns() < end:
            if not self._step(end):
                time.sleep(0.0002)

    def _step(self, limit_ns: int | None = None) -> bool:
        """Advance one quantum if the pacing allows it; False when the wall clock must catch up first."""
        with self.lock:
            now = self._ex.now_ns()
            allowed = self._sim0 + int((time.perf_counter() - self._wall0) * self.speed * 1e9)
            if allowed - now > self._max_lag_ns:
                # the process was stalled (a loaded machine): simulated time does not catch up in a burst,
                # which would run hundreds of ms while the master's thread waits for the interpreter
                self._wall0, self._sim0 = time.perf_counter(), now
                allowed = now
            target = now + self._quantum_ns
            if limit_ns is not None:
                target = min(target, limit_ns)
            if target > allowed:
                return False
            self._ex.run(target)
            return True

    def _recv_internal(self, timeout):
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            with self.lock:
                if self._rx:
                    return self._rx.popleft(), False
            if not self._step():
                if deadline is not None and time.perf_counter() >= deadline:
                    return None, False
                time.sleep(0.0002)

    def shutdown(self) -> None:
        super().shutdown()
