"""A constant-memory histogram of durations with percentiles: the latency, period and lateness figures of long runs."""
from __future__ import annotations

from bisect import bisect_left
from itertools import accumulate

_FINE, _MID, _COARSE = 2000, 1800, 980   # 1 us bins to 2 ms, 10 us to 20 ms, 1 ms to 1 s; one bin beyond
N_BINS = _FINE + _MID + _COARSE + 1
_BLOCK_BITS = 6
BLOCK = 1 << _BLOCK_BITS   # bins per block


def _bin(ns: int) -> int:
    us = ns // 1000
    if us < 2000:
        return us if us > 0 else 0
    if us < 20_000:
        return _FINE + (us - 2000) // 10
    if us < 1_000_000:
        return _FINE + _MID + (us - 20_000) // 1000
    return N_BINS - 1


def _middle_us(b: int) -> float:
    if b == N_BINS - 1:
        return float("inf")    # beyond 1 s: the maximum stands for the bin
    if b < _FINE:
        return b + 0.5
    if b < _FINE + _MID:
        return 2000 + (b - _FINE) * 10 + 5
    return 20_000 + (b - _FINE - _MID) * 1000 + 500


class DurationHistogram:
    """Durations in ns; `percentile_us(q)` to the bin's resolution (1 us below 2 ms), never above the maximum. The
    bins are counted in blocks of `BLOCK` as well, so percentiles walk ~80 block sums and one block, not every bin:
    a real-time loop reads them every 0.1 s."""

    __slots__ = ("counts", "blocks", "n", "max_ns", "_min_ns")

    def __init__(self):
        self.counts = [0] * N_BINS
        self.blocks = [0] * ((N_BINS + BLOCK - 1) // BLOCK)
        self.n = 0
        self.max_ns = 0
        self._min_ns = 1 << 62

    @property
    def min_ns(self) -> int:
        """The shortest duration added (0 before the first)."""
        return self._min_ns if self.n else 0

    def add(self, ns: int) -> None:
        b = ns // 1000 if 0 <= ns < 2_000_000 else _bin(ns)   # the 1 us bins without a call
        self.counts[b] += 1
        self.blocks[b >> _BLOCK_BITS] += 1
        self.n += 1
        if ns > self.max_ns:
            self.max_ns = ns
        if ns < self._min_ns:
            self._min_ns = ns

    def percentile_us(self, q: float) -> float:
        return self.percentiles_us(q)[0]

    def percentiles_us(self, *qs: float) -> list[float]:
        """Several percentiles: each the middle of the bin holding the ceil(q/100 n)-th smallest duration."""
        if not self.n:
            return [0.0] * len(qs)
        cum = list(accumulate(self.blocks))
        out = []
        for q in qs:
            target = max(q / 100 * self.n, 1)   # at least the smallest duration
            k = bisect_left(cum, target)
            if k >= len(cum):
                b = N_BINS - 1
            else:
                lo = k << _BLOCK_BITS
                inside = list(accumulate(self.counts[lo:lo + BLOCK], initial=cum[k - 1] if k else 0))
                b = min(lo + bisect_left(inside, target, 1) - 1, N_BINS - 1)
            out.append(min(_middle_us(b), self.max_ns / 1e3))
        return out
