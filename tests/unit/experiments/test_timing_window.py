"""A real-time run's timing over its experiment window (experiments/timing.py): the longest burst and the largest
lateness are the window's own, not a stall during the boot; a log of an older rig, whose reports carry only the
figures since the process's start, gets those."""
from __future__ import annotations

from core import msgs, topics
from core.mcaplog import LogWriter
from executors.realtime import Lateness
from experiments.timing import timing
from rig.scenario import load
from tests.conftest import SCENARIO

OLD_STATS = msgs.MsgType("ExecutorStats", [(f, t) for f, t in msgs.ExecutorStats.fields[2:]
                                           if f not in ("burst_in_period", "lateness_max_in_period_us")], "older")


def _log(path, scn, schema=None):
    """Reports every 0.1 s for 3 s: an 8-cycle burst (9 ms late) in the boot at 0.5 s, a 2-cycle one (1.5 ms late)
    in the window at 1.5 s; the first joint state at 1.0 s starts the 1 s window."""
    mt = msgs.ExecutorStats if schema is None else OLD_STATS
    w = LogWriter(path)
    key = topics.key(scn.rig_id, topics.EXECUTOR, process="loop")
    cid = w.channel_for(key, None if schema is None else OLD_STATS.schema_text)
    missed = longest = 0
    for k in range(31):
        t = k * 100_000_000
        burst, late_us = (8, 9000.0) if k == 5 else (2, 1500.0) if k == 15 else (0, 0.0)
        missed += burst
        longest = max(longest, burst)
        fields = dict(stamp_ns=t, seq=k + 1, events=1000 * k, cycles=100 * k, missed_cycles=missed, longest_burst=longest,
                      lateness_p50_us=0.0, lateness_p99_us=0.0, lateness_max_us=9000.0 if k >= 5 else 0.0,
                      cpu_s=0.05 * k, process="loop", components=["sim", "driver"])
        if schema is None:
            fields.update(burst_in_period=burst, lateness_max_in_period_us=late_us)
        w._writer.add_message(cid, t, mt.encode(mt(**fields)), t, k + 1)
    joint = topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axes[0].joint)
    w.write(joint, msgs.JointState.encode(msgs.JointState(stamp_ns=1_000_000_000, seq=1)), 1_000_000_000)
    w.close()


def test_the_windows_burst_and_largest_lateness_are_its_own_and_an_older_log_gets_the_whole_runs(tmp_path):
    scn = load(SCENARIO)
    scn.duration = 1.0
    _log(tmp_path / "new.mcap", scn)
    (p,) = timing(tmp_path / "new.mcap", scn).processes
    assert (p.cycles, p.missed, p.longest_burst, p.lateness_max_us) == (1000, 2, 2, 1500.0)
    _log(tmp_path / "old.mcap", scn, schema="old")
    (p,) = timing(tmp_path / "old.mcap", scn).processes
    assert (p.cycles, p.missed, p.longest_burst, p.lateness_max_us) == (1000, 2, 8, 9000.0)


def test_a_period_reports_the_longest_burst_it_reached_one_still_going_at_its_length_so_far():
    lt = Lateness(1_000_000, 1_000_000)

    def cycle(k, late_ms):
        lt.add(k * 1_000_000 + 100, int(late_ms * 1e6))
    for k in range(7):                  # cycles 2-4 late: counted as each next cycle begins
        cycle(k, 2.0 if k in (2, 3, 4) else 0.0)
    assert lt.take_period() == (3, 2_000_000)
    for k in range(7, 10):              # cycles 8, 9, 10 late, across the next report
        cycle(k, 2.0 if k in (8, 9) else 0.0)
    assert lt.take_period() == (1, 2_000_000)
    for k in range(10, 12):
        cycle(k, 2.0 if k == 10 else 0.0)
    assert lt.take_period() == (3, 2_000_000)
    assert lt.take_period() == (0, 0)
    assert (lt.longest_burst, lt.missed) == (3, 6)
