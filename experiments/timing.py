"""Was a real-time run valid? The executors' own timing (`ExecutorStats`, executors/realtime.py) read from its log.

A process whose events ran later than the overrun bound missed those control cycles: its emulated hardware still
advanced exactly (model time), but no longer in step with the wall clock, so anything outside the process saw
the rig late. Only the processes of the control loop (those hosting sim or driver) decide validity; the side
consumers (recorder, human emulator) get batched data and may lag by a batch.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from core import topics
from core.mcaplog import read_log

LOOP_COMPONENTS = frozenset({"sim", "driver"})


@dataclass
class ProcessTiming:
    """One process over the experiment window; the lateness percentiles are its whole run's (a process's reports
    carry them since its start), the longest burst and the largest lateness the window's own."""
    process: str
    cycles: int
    missed: int
    late_events: int
    longest_burst: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    cpu_per_cycle_us: float
    in_loop: bool

    @property
    def missed_fraction(self) -> float:
        return self.missed / self.cycles if self.cycles else 0.0

    def row(self) -> str:
        return (f"{self.process:<24} {self.cycles:>7d} {self.missed:>7d} {100 * self.missed_fraction:>7.2f} "
                f"{self.lateness_p50_us:>8.0f} {self.lateness_p99_us:>8.0f} {self.lateness_max_us:>9.0f} "
                f"{self.cpu_per_cycle_us:>9.0f}")

    @staticmethod
    def header() -> str:
        return (f"{'process':<24} {'cycles':>7} {'missed':>7} {'miss %':>7} {'late p50':>8} {'p99 us':>8} "
                f"{'max us':>9} {'CPU/cyc':>9}")


@dataclass
class RunTiming:
    processes: list[ProcessTiming]
    max_missed: float

    @property
    def loop(self) -> list[ProcessTiming]:
        return [p for p in self.processes if p.in_loop]

    @property
    def valid(self) -> bool:
        return bool(self.loop) and all(p.missed_fraction <= self.max_missed for p in self.loop)

    def verdict(self) -> str:
        if not self.loop:
            return "invalid: no timing from the control loop's process in the log"
        worst = max(self.loop, key=lambda p: p.missed_fraction)
        state = "valid" if self.valid else "INVALID"
        return (f"{state}: {worst.process} missed {worst.missed} of {worst.cycles} control cycles "
                f"({100 * worst.missed_fraction:.2f} %, limit {100 * self.max_missed:.2f} %), "
                f"lateness p99 {worst.lateness_p99_us:.0f} us, max {worst.lateness_max_us:.0f} us")


def timing(log: Path, scn) -> RunTiming | None:
    """Each process's timing over the experiment window (from the first joint state, scn.duration long): the
    difference of its first report in the window (they come every 0.1 s) and its first after it; None for a log
    without any (deterministic)."""
    messages, _ = read_log(log)
    prefix = topics.key(scn.rig_id, topics.EXECUTOR, process="")
    k_s = topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axes[0].joint)
    t0 = next((m.decode().stamp_ns for m in messages if m.topic == k_s), None)
    series: dict[str, list] = {}
    per_period = True   # reports that carry their period's burst and lateness (a log of an older rig does not)
    for m in messages:
        if m.topic.startswith(prefix):
            s = m.decode()
            series.setdefault(s.process, []).append(s)
            per_period = per_period and (m.schema is None or "burst_in_period" in m.schema)
    if not series:
        return None
    out = []
    for process, stats in series.items():
        stats.sort(key=lambda s: s.stamp_ns)
        n = len(stats)
        i_first = next((i for i, s in enumerate(stats) if t0 is not None and s.stamp_ns >= t0), None)
        i_last = next((i for i, s in enumerate(stats) if t0 is not None and s.stamp_ns >= t0 + int(scn.duration * 1e9)),
                      n - 1)
        first, last = (stats[i_first] if i_first is not None else None), stats[i_last]
        cycles = last.cycles - (first.cycles if first else 0)
        cpu = last.cpu_s - (first.cpu_s if first else 0.0)
        inside = stats[(i_first + 1 if i_first is not None else 0):i_last + 1]   # the window's periods' reports
        if per_period:
            burst = max((s.burst_in_period for s in inside), default=0)
            late_max = max((s.lateness_max_in_period_us for s in inside), default=0.0)
        else:       # since the process's start: at least the window's
            burst, late_max = last.longest_burst, last.lateness_max_us
        out.append(ProcessTiming(
            process=process, cycles=cycles, missed=last.missed_cycles - (first.missed_cycles if first else 0),
            late_events=last.late_events - (first.late_events if first else 0), longest_burst=burst,
            lateness_p50_us=last.lateness_p50_us, lateness_p99_us=last.lateness_p99_us,
            lateness_max_us=late_max, cpu_per_cycle_us=1e6 * cpu / cycles if cycles else 0.0,
            in_loop=bool(LOOP_COMPONENTS & set(last.components))))
    return RunTiming(sorted(out, key=lambda p: p.process), scn.realtime.max_missed)
