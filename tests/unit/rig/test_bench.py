"""The benchmark's report of the kernel's real-time throttling, read from its two /proc settings; the soak's set-up
and its progress lines."""
import pytest

from core import msgs
from rig.bench import _soak_progress, resolve_soak_setup, rt_throttling
from rig.cli import RigError, cmd_bench, parser


def _kernel(tmp_path, runtime, period=1_000_000):
    (tmp_path / "sched_rt_runtime_us").write_text(f"{runtime}\n")
    (tmp_path / "sched_rt_period_us").write_text(f"{period}\n")
    return str(tmp_path)


def test_the_default_throttling_is_reported_as_the_share_and_the_stop_it_makes(tmp_path):
    text = rt_throttling(_kernel(tmp_path, 950_000))
    assert "95%" in text and "each 1 s" in text and "remaining 50 ms" in text


def test_throttling_off_and_unknown_say_so(tmp_path):
    assert "off" in rt_throttling(_kernel(tmp_path, -1))
    assert "unknown" in rt_throttling(str(tmp_path / "nowhere"))
    assert "remaining 200 ms" in rt_throttling(_kernel(tmp_path, 300_000, 500_000)) and "60%" in rt_throttling(str(tmp_path))


def test_a_soak_setup_is_checked_before_anything_runs(capsys):
    with pytest.raises(ValueError, match="soak set-up 'fast' is not one of fifo, pin, spin, normal"):
        resolve_soak_setup("fast")
    assert resolve_soak_setup("spin") == "spin" and resolve_soak_setup(None) in ("fifo", "normal")
    with pytest.raises(RigError, match="not one of fifo, pin, spin, normal"):
        cmd_bench(parser().parse_args(["bench", "--soak", "5", "--soak-setup", "fast"]))
    with pytest.raises(RigError, match="give --soak S as well"):
        cmd_bench(parser().parse_args(["bench", "--soak-setup", "pin"]))
    assert capsys.readouterr().out == ""   # refused before the bench printed (or measured) anything


def test_a_soak_progress_line_gives_each_process_its_missed_cycles_and_rss():
    stats = {name: msgs.ExecutorStats.encode(msgs.ExecutorStats(cycles=cycles, missed_cycles=missed, longest_burst=burst,
                                                                process=name))
             for name, cycles, missed, burst in (("recorder", 6000, 12, 2), ("sim+controller+human+driver", 60000, 31, 4))}
    line = _soak_progress(stats, {"router": 100 * 1024, "sim,controller,human,driver": 171 * 1024})
    assert line == ("recorder missed 12/6000, longest burst 2; sim+controller+human+driver missed 31/60000, longest burst "
                    "4; RSS MiB router 100, sim,controller,human,driver 171")
