"""The driver's cycle scheduler's bookkeeping: the SYNC's cadence and count, which cycles missed their sensor set,
the SYNC periods and the sensor-to-command latencies (for DriverStatus), and which sensor sets were published when
(so a command's age and latency are known by the stamp it answers)."""
from __future__ import annotations

from core import msgs
from core.histogram import DurationHistogram

PUBLISHED_KEPT = 64   # stamps remembered for latency: commands answer one of the last few cycles


class CycleClock:
    def __init__(self):
        self.cycle = 0
        self.missed = 0
        self.sync_ns = 0              # the stamp of this cycle's sensor set
        self.published_this_cycle = False
        self._last_sync = None
        self._published: dict[int, int] = {}   # stamp -> time published
        self._latencies = DurationHistogram()
        self._periods = DurationHistogram()

    def begin(self, now: int) -> bool:
        """A SYNC is due at `now`; True when a cycle came before it (whose completeness can be judged)."""
        had = self._last_sync is not None
        if had:
            self._periods.add(now - self._last_sync)
        self._last_sync = now
        return had

    def started(self, now: int) -> None:
        self.published_this_cycle = False
        self.cycle += 1
        self.sync_ns = now

    def published(self, now: int) -> None:
        self._published[self.sync_ns] = now
        if len(self._published) > PUBLISHED_KEPT:  # stamps arrive in order: drop the oldest (dicts keep insertion order)
            del self._published[next(iter(self._published))]

    def command_answers(self, stamp_ns: int, now: int) -> None:
        """A command answering the sensor set of `stamp_ns` arrived at `now`: its latency, if that set is known."""
        published = self._published.get(stamp_ns)
        if published is not None:
            self._latencies.add(now - published)

    def status(self, state, rejected: int, limited: int, stale: int, reason: str = "") -> msgs.DriverStatus:
        (l50, l99), (p50, p99) = self._latencies.percentiles_us(50, 99), self._periods.percentiles_us(50, 99)
        return msgs.DriverStatus(
            cycles=self.cycle, missed_cycles=self.missed, rejected_commands=rejected,
            limited_commands=limited, stale_commands=stale,
            latency_p50_us=l50, latency_p99_us=l99, latency_max_us=self._latencies.max_ns / 1e3,
            period_p50_us=p50, period_p99_us=p99, period_min_us=self._periods.min_ns / 1e3,
            period_max_us=self._periods.max_ns / 1e3,
            latency_samples=self._latencies.n, state=state, reason=reason)
