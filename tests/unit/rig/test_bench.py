"""The benchmark's report of the kernel's real-time throttling, read from its two /proc settings."""
from rig.bench import rt_throttling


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
