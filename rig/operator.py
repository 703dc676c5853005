"""The operator's view of a running rig: the driver's status and its events, whatever the placement (`rig status`,
`rig acknowledge`).

A process that batches (the fast loop's) sends its messages in batches and a decimated copy of each key; one that
does not puts each message on its own key. `DriverWatch` reads both (`ZenohTransport.subscribe_keys`), so it sees
every event of the driver and each status once, in either placement.
"""
from __future__ import annotations

import threading
import time

from core import msgs, topics


class DriverWatch:
    """The driver's latest DriverStatus and its events (level, code, text, stamp) since the watch began."""

    def __init__(self, transport, rig_id: str):
        self.status: msgs.DriverStatus | None = None
        self.events: list[msgs.Event] = []
        self._changed = threading.Condition()
        self._k_status = topics.key(rig_id, topics.DRIVER_STATUS)
        self._k_events = topics.key(rig_id, topics.EVENTS, source="driver")
        transport.subscribe_keys((self._k_status, self._k_events), topics.batches(rig_id), self._on)

    def _on(self, key, payload):
        with self._changed:
            if key == self._k_status:
                self.status = msgs.DriverStatus.decode(payload)
            else:
                self.events.append(msgs.Event.decode(payload))
            self._changed.notify_all()

    def wait(self, pred, timeout_s: float) -> bool:
        """Wait until `pred(self)` holds (checked on every message), at most `timeout_s`; whether it holds."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not pred(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(left)
            return True


def status_line(st: msgs.DriverStatus) -> str:
    """One line of a DriverStatus for a person: the state and its reason, then the cycle's counters."""
    state = f"{st.state} ({st.reason})" if st.reason else st.state
    latency = (f"sensor-to-command p50 {st.latency_p50_us:.0f} us, p99 {st.latency_p99_us:.0f} us, "
               f"max {st.latency_max_us:.0f} us"
               if st.latency_samples else "no command answered yet")
    return (f"driver {state}: {st.cycles} cycles, {st.missed_cycles} missed; {latency}; commands rejected "
            f"{st.rejected_commands}, limited {st.limited_commands}, stale {st.stale_commands}")
