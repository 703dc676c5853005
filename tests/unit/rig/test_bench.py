"""The benchmark's report of the kernel's real-time throttling, read from its two /proc settings; the soak's set-up
and its progress lines; the deterministic executor's anatomy (its meter, its handlers' names)."""
import pytest

from core import msgs
from rig.bench import _Meter, _handler_name, _soak_progress, anatomy_owners, deterministic_anatomy, resolve_soak_setup, rt_throttling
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
    assert line == ("recorder missed 12/6000, longest burst 2 (since its start); sim+controller+human+driver missed "
                    "31/60000, longest burst 4 (since its start); RSS MiB router 100, sim,controller,human,driver 171")


def test_the_meter_gives_each_label_its_time_less_the_labels_timed_inside_it():
    ticks = iter([0.0, 10.0, 12.0, 15.0, 20.0])
    meter = _Meter(clock=lambda: next(ticks))
    inner = meter.wrap("inner", lambda x: x + 1)
    outer = meter.wrap(lambda x: f"outer {x}", lambda x: inner(x) * 2)
    assert outer(1) == 4 and meter.spent == {}   # before start(): not timed, and the clock not read
    meter.start()
    assert outer(3) == 8
    assert meter.spent == {"outer 3": 7.0, "inner": 3.0} and meter.calls == {"outer 3": 1, "inner": 1}


def test_a_handler_is_named_through_the_contexts_wrappers():
    from executors.deterministic import DeterministicExecutor

    class Plant:
        def tick(self):
            pass

        def on_state(self, key, msg):
            pass
    ex, plant = DeterministicExecutor(), Plant()
    ex.call_every(1_000_000, plant.tick)
    ex.subscribe("sim/**", plant.on_state)
    assert _handler_name(ex._heap[0][3]) == "test_a_handler_is_named_through_the_contexts_wrappers.<locals>.Plant.tick"
    assert _handler_name(ex._subs[0][1]).endswith("Plant.on_state")


def test_the_anatomy_of_the_wrist_counts_one_physics_step_and_one_sync_per_ms():
    rows, metered_us, plain_us = deterministic_anatomy(0.2)
    calls = {label: n for label, _, n in rows}
    assert 0.99 <= calls["event SimWorld.tick"] <= 1.01
    assert 0.99 <= calls["frame 0x080 -> Epos2Emulator.on_frame"] <= 1.01   # SYNC, every 1 ms
    assert 0.99 <= calls["frame 0x020 -> _Board._on_frame"] <= 1.01         # the driver's READ_SG request
    assert all(us >= 0 for _, us, _ in rows) and sum(us for _, us, _ in rows) < metered_us
    assert 0 < plain_us < 1e5


def test_the_anatomy_sums_its_rows_by_the_class_whose_handler_ran():
    rows = [("event CanSegment._frame_end", 70.0, 7.0), ("frame 0x020 -> _Board._on_frame", 30.0, 1.0),
            ("message wrist/can/can0/frames -> Recorder.on_message", 15.0, 7.0), ("event CanSegment._arbitrate", 5.0, 2.0),
            ("event Driver._cycle_start", 4.0, 1.0), ("frame 0x281 -> Driver.on_frame", 33.0, 1.0)]
    assert anatomy_owners(rows) == [("CanSegment", 75.0), ("Driver", 37.0), ("_Board", 30.0), ("Recorder", 15.0)]


def test_host_steal_is_read_from_the_cpu_line_of_proc_stat(tmp_path):
    import os
    from rig.bench import steal_s
    stat = tmp_path / "stat"
    stat.write_text("cpu  7022301 0 688865 6353611 18696 0 95933 10108 0 0\ncpu0 3112144 0 322378 3611321 1708 0 46681 "
                    "5074 0 0\n")
    assert steal_s(str(stat)) == 10108 / os.sysconf("SC_CLK_TCK")     # the 8th number: steal
    stat.write_text("cpu  7022301 0 688865 6353611\n")                  # a kernel without the column
    assert steal_s(str(stat)) is None
    assert steal_s(str(tmp_path / "none")) is None
