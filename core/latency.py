"""Modelled latencies: the time a real host adds (a pub/sub hop, a controller's compute time), the same in every
executor, so "realistic latency" is a property of the scenario, not of the machine that runs it.

A latency is lognormal with a median and a 99th percentile (equal: a constant), drawn from a seeded generator.
Measured on this machine kind (docs/reference/bus.md §2): a zenoh hop peer to peer, one way, p50 90-125 us and
p99 150-250 us; through a router about 60 us more.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Z99 = 2.3263478740408408   # the standard normal's 99th percentile
Z9999 = 3.7190164854556804   # and its 99.99th
MAX_TAIL = 100.0   # p99 / median at most: the zenoh hop's is ~2 (bus.md §2); at 100 one draw in 10^4 is already 1 600
                   # times the median, and at 10^10 (1 ns median, 10 s p99) one was 110 days, a message that never came


@dataclass(frozen=True)
class Latency:
    median_s: float
    p99_s: float

    def __post_init__(self):
        if not 0 <= self.median_s <= 1.0 or not self.median_s <= self.p99_s <= 10.0:
            raise ValueError(f"latency needs 0 <= median ({self.median_s} s) <= p99 ({self.p99_s} s) <= 10 s")
        if self.median_s == 0 < self.p99_s:   # a lognormal has no zero median: the p99 would be ignored
            raise ValueError(f"latency with a zero median is zero: its p99 must be 0 too, got {self.p99_s} s")
        if self.p99_s > MAX_TAIL * self.median_s:
            raise ValueError(f"latency p99 ({self.p99_s} s) more than {MAX_TAIL:.0f} x its median ({self.median_s} s): "
                             f"a lognormal tail that long is no hop's (one message in 10^4 would come over "
                             f"{MAX_TAIL ** (Z9999 / Z99):.0f} x the median late)")

    @property
    def constant(self) -> bool:
        return self.p99_s == self.median_s

    def sampler(self, rng: np.random.Generator, block: int = 4096):
        """A function returning one latency in ns per call (draws `block` at a time)."""
        median_ns = int(self.median_s * 1e9)
        if self.constant:
            return lambda: median_ns
        sigma = math.log(self.p99_s / self.median_s) / Z99
        mu = math.log(self.median_s * 1e9)
        buf: list[int] = []

        def draw() -> int:
            if not buf:
                buf.extend(int(x) for x in rng.lognormal(mu, sigma, block)[::-1])
            return buf.pop()
        return draw


@dataclass(frozen=True)
class LatencyConfig:
    """`[latency]` of a scenario."""
    message_median: float = 100e-6    # s, one pub/sub hop (the zenoh one-way peer figure, docs/reference/bus.md §2)
    message_p99: float = 100e-6       # s; above the median the hop is lognormal (measured here: 150-250 us)
    controller_median: float = 0.0    # s the controller computes before its command goes out (0: none modelled)
    controller_p99: float = 0.0       # s, >= controller_median

    def __post_init__(self):
        self.message, self.controller   # both checked here: a bad pair is a scenario error at load

    @property
    def message(self) -> Latency:
        return Latency(self.message_median, self.message_p99)

    @property
    def controller(self) -> Latency:
        return Latency(self.controller_median, self.controller_p99)
