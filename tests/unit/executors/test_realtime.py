"""The real-time executor keeps model time per event (a stalled host makes events late, never skips or stretches
a step) and counts the lateness; batches and the lateness histogram are exact where they can be."""
import math
import struct
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import msgs, topics
from core.component import Component
from core.histogram import DurationHistogram, _bin, _middle_us
from core.transport import DECIMATED, Batch, BatchError, decode_batch, encode_batch
from executors.realtime import RealtimeRunner
from tests.unit.executors.fake_transport import FakeTransport, JointSource


def _run_beside(runner, target, run_ns: int, stop: threading.Event | None = None) -> None:
    """Run `runner` for `run_ns` with `target` on a thread of its own (a library's), stopped and joined however the
    run ends."""
    th = threading.Thread(target=target)
    th.start()
    try:
        runner.run(until_ns=runner.clock.now_ns() + run_ns)
    finally:
        if stop is not None:
            stop.set()
        th.join(5)


class _Plant(Component):
    """Steps every 1 ms; at step 20 the host stalls for 4 ms (a busy wait: the process does not get the CPU back)."""
    name = "sim"

    def __init__(self):
        self.times = []

    def setup(self, ctx):
        self.ctx = ctx
        ctx.call_every(1_000_000, self.tick)

    def tick(self):
        self.times.append(self.ctx.now_ns())
        if len(self.times) == 20:
            end = time.perf_counter() + 0.004
            while time.perf_counter() < end:
                pass


def test_a_stalled_host_makes_steps_late_never_skipped_and_the_late_cycles_are_counted():
    runner = RealtimeRunner("t", None, process="sim", cycle_s=0.001, lead_s=0.0)
    plant = _Plant()
    runner.add(plant)
    runner.run(until_ns=runner.clock.now_ns() + 150_000_000)
    steps = [b - a for a, b in zip(plant.times, plant.times[1:])]
    assert len(plant.times) >= 100 and set(steps) == {1_000_000}   # every step, 1 ms of model time each
    lt = runner.lateness
    assert lt.max_ns >= 2_500_000            # the steps after the stall ran > 2.5 ms late ...
    assert 2 <= lt.missed <= 60 and lt.missed < lt.cycles   # ... those cycles are missed, not the whole run
    assert 2 <= lt.longest_burst <= lt.missed               # in a row
    assert 100 <= lt.cycles <= 160


class _StalledClock:
    """The wall clock, 300 ms ahead from `stall()` on: the process lost the CPU for that long."""
    offset = 0

    @classmethod
    def now_ns(cls):
        return time.time_ns() + cls.offset


def test_after_a_stall_a_run_bounded_on_the_wall_clock_catches_up_and_one_on_the_models_does_nothing():
    runner = RealtimeRunner("t", None, process="sim", cycle_s=0.001, clock=_StalledClock)
    plant = _Plant()
    runner.add(plant)
    runner.run(until_ns=runner.clock.now_ns() + 30_000_000)
    n = len(plant.times)
    _StalledClock.offset = 300_000_000
    try:
        runner.run(until_ns=runner.now_ns() + 100_000_000)   # the model's time + 100 ms has passed on the wall clock
        assert len(plant.times) == n                         # so nothing ran: a loop around it would never progress
        runner.run(until_ns=runner.clock.now_ns() + 50_000_000)
        assert runner.lag_ns() < 60_000_000 and len(plant.times) >= n + 300   # every step of the stall, late
    finally:
        _StalledClock.offset = 0


def test_the_runner_publishes_its_timing_as_executor_stats():
    got = []
    runner = RealtimeRunner("t", None, process="sim+driver", cycle_s=0.001, stats_period_s=0.02)
    runner.subscribe(runner.key(topics.EXECUTOR, process="sim+driver"), lambda k, m: got.append(m))
    runner.add(_Plant())
    runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
    assert len(got) >= 3
    last = got[-1]
    assert last.process == "sim+driver" and last.components == ["sim"]
    assert last.events > 50 and 0 <= last.missed_cycles <= last.cycles
    assert 0 <= last.lateness_p50_us <= last.lateness_p99_us <= last.lateness_max_us


def test_a_runner_on_any_thread_delivers_its_own_publications_and_those_of_other_threads():
    """The thread that calls run() owns the heap (not necessarily the main thread: an application embedding the
    runner, or the CAN hub's tests): its publications are delivered at once, another thread's through the inbox,
    on the runner's thread, and neither circles the inbox (a publication that re-posted itself forever held the GIL
    and starved every other thread)."""
    got = []
    runner = RealtimeRunner("t", None, process="sim", cycle_s=0.001, stats_period_s=0.01)
    runner.subscribe(runner.key(topics.EXECUTOR, process="sim"), lambda k, m: got.append(("stats", threading.get_ident())))
    key = runner.key(topics.EVENTS, source="test")
    runner.subscribe(key, lambda k, m: got.append(("event", threading.get_ident())))
    plant = _Plant()
    owner, until = {}, runner.clock.now_ns() + 200_000_000   # read before the plant's first step is scheduled: 201
    runner.add(plant)                                          # steps at most, however late the add or the thread is

    def run():
        owner["id"] = threading.get_ident()
        runner.run(until_ns=until)
    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.05)
    sends = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.05:   # this thread keeps the GIL's other users honest: it must get its turns
        runner.publish(key, msgs.Event(level=1, source="test", code="from_another_thread", text="a library's thread"))
        sends += 1
        time.sleep(0.001)
    t.join(5)
    runner.finish()
    assert not t.is_alive()
    stats = [tid for kind, tid in got if kind == "stats"]
    events = [tid for kind, tid in got if kind == "event"]
    assert 10 <= len(stats) <= 21 and set(stats) == {owner["id"]}      # every 10 ms of 200 ms, on the runner's thread
    assert 20 <= sends <= 50 and len(events) == sends and set(events) == {owner["id"]}
    assert 180 <= len(plant.times) <= 201                               # the plant was not starved either


def test_batches_round_trip_and_a_malformed_one_is_refused_whole():
    entries = [(topics.key("w", topics.JOINT_STATE, joint="wrist"), 123_456_789, msgs.JointState.encode(msgs.JointState(name="wrist"))),
               ("nancy/w/clock", -5, b""), ("nancy/w/é", 2**62, bytes(range(256)))]
    data = encode_batch(entries, epoch=2**64 - 1, seq=7)
    head = b"NBT1" + struct.pack("<QQ", 2**64 - 1, 7)
    assert data == head + b"".join(struct.pack("<HqI", len(k.encode()), t, len(p)) + k.encode() + p for k, t, p in entries)
    assert decode_batch(data) == Batch(2**64 - 1, 7, entries)
    assert decode_batch(encode_batch([])) == Batch(0, 1, [])
    for bad in (data[:-1], data[:25], data + b"\x01", head + b"\xff\xff" + data[22:], b"", head[:19], b"NBT0" + data[4:]):
        with pytest.raises(BatchError):
            decode_batch(bad)


def test_duration_histogram_percentiles_to_its_resolution():
    h = DurationHistogram()
    for _ in range(990):
        h.add(1_000_000)     # 1 ms
    for _ in range(10):
        h.add(7_350_000)     # 7.35 ms
    assert h.percentile_us(50) == pytest.approx(1000.5)      # 1 us bins below 2 ms
    assert h.percentile_us(99) == pytest.approx(1000.5)
    assert 7340 <= h.percentile_us(99.5) <= 7350              # 10 us bins to 20 ms, never above the maximum
    assert h.max_ns == 7_350_000 and h.min_ns == 1_000_000 and h.n == 1000
    h.add(300_000)
    assert h.min_ns == 300_000 and DurationHistogram().min_ns == 0
    h.add(5_000_000_000)
    assert h.percentile_us(100) == 5_000_000.0                 # beyond 1 s: the maximum itself
    assert DurationHistogram().percentile_us(99) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.integers(-10, 2_100_000), st.integers(0, 1_200_000_000)), min_size=1, max_size=300),
       st.lists(st.floats(0, 100), min_size=1, max_size=4))
def test_duration_histogram_percentiles_equal_the_sorted_samples_bins(durations, qs):
    """Oracle: sort the samples' bins, take the ceil(q/100 n)-th (the block sums only make the walk shorter)."""
    h = DurationHistogram()
    for ns in durations:
        h.add(ns)
    bins = sorted(_bin(ns) if ns >= 0 else 0 for ns in durations)
    want = [min(_middle_us(bins[max(math.ceil(q / 100 * len(bins)), 1) - 1]), max(0, max(durations)) / 1e3) for q in qs]
    assert h.percentiles_us(*qs) == want
    assert sum(h.blocks) == sum(h.counts) == h.n == len(durations)


def test_a_batching_runner_exports_every_message_in_batches_and_each_keys_latest_at_the_view_period():
    tr = FakeTransport()
    runner = RealtimeRunner("t", tr, process="loop", stats_period_s=None, batch_s=0.02, view_s=0.1, lead_s=0.001)

    src = JointSource(("a", "b"))
    runner.add(src)
    runner.run(until_ns=runner.clock.now_ns() + 500_000_000)
    runner.finish()
    batches = [decode_batch(p).entries for k, p, a in tr.puts if k == topics.batch_key("t", "loop")]
    views = [(k, p) for k, p, a in tr.puts if a == DECIMATED]
    entries = [e for b in batches for e in b]
    assert len(entries) == 2 * src.n and 20 <= len(batches) <= 27          # every message, every 20 ms
    for joint in ("a", "b"):   # each message once, in the order published
        assert [msgs.JointState.decode(e[2]).position for e in entries if e[0].endswith(f"/{joint}/state")] == \
            list(range(1, src.n + 1))
    per_key = {k: [msgs.JointState.decode(p).position for kk, p in views if kk == k] for k, _ in views}
    assert len(per_key) == 2 and all(4 <= len(v) <= 7 for v in per_key.values())   # every 0.1 s and at the end
    assert all(v == sorted(v) and v[-1] == src.n for v in per_key.values())       # the newest, the last one last


def test_a_runner_with_a_lead_runs_events_early_but_never_more_than_the_lead():
    """`lead_s`: an event runs once the wall clock is within the lead of its model time, never before; the runner
    sleeps until half the lead is due, so most events run well ahead of their time (the lead is used)."""
    lead_ns = 10_000_000
    runner = RealtimeRunner("t", None, process="loop", stats_period_s=None, cycle_s=0.001, lead_s=lead_ns / 1e9)

    class Ticker(Component):
        name = "sim"

        def setup(self, ctx):
            self.ctx, self.ahead = ctx, []
            ctx.call_every(1_000_000, self.tick)

        def tick(self):
            self.ahead.append(self.ctx.now_ns() - runner.clock.now_ns())   # model time minus wall clock
    ticker = Ticker()
    runner.add(ticker)
    runner.run(until_ns=runner.clock.now_ns() + 300_000_000)
    runner.finish()
    assert len(ticker.ahead) >= 250
    assert max(ticker.ahead) <= lead_ns                                    # never before its time minus the lead
    assert sorted(ticker.ahead)[len(ticker.ahead) // 2] > lead_ns // 4     # the median event ran > 2.5 ms early


class _SlowStart(Component):
    """Steps every 1 ms; its first step costs 4 ms (a first call's one-off costs: caches, lazy imports)."""
    name = "sim"

    def setup(self, ctx):
        self.ctx, self.t_setup, self.steps = ctx, ctx.now_ns(), 0
        ctx.call_every(1_000_000, self.tick)

    def tick(self):
        self.steps += 1
        if self.steps == 1:
            end = time.perf_counter() + 0.004
            while time.perf_counter() < end:
                pass


@pytest.mark.parametrize("lead_ms", [0, 20])
def test_a_runner_with_a_lead_starts_its_model_one_lead_ahead_so_a_slow_first_step_misses_no_cycle(lead_ms):
    """With a lead, the components are set up at the wall clock plus the lead (as far ahead as the loop runs in steady
    state): a first step slower than a cycle is absorbed. Without one the model starts at the wall clock, and the
    same first step makes the next cycles late."""
    runner = RealtimeRunner("t", None, process="loop", stats_period_s=None, cycle_s=0.001, lead_s=lead_ms / 1e3)
    plant = _SlowStart()
    before = runner.clock.now_ns()
    runner.add(plant)
    after = runner.clock.now_ns()
    runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
    runner.finish()
    assert before + lead_ms * 1_000_000 <= plant.t_setup <= after + lead_ms * 1_000_000
    assert plant.steps >= 80
    if lead_ms:
        assert runner.lateness.missed == 0
    else:
        assert 2 <= runner.lateness.missed <= 60 and runner.lateness.max_ns >= 2_000_000


def test_a_batching_runner_refuses_a_view_period_of_zero():
    with pytest.raises(ValueError, match="view_s"):
        RealtimeRunner("t", FakeTransport(), batch_s=0.02, view_s=0.0)


def _voluntary_switches_of_a_run(spin_s):
    import resource
    runner = RealtimeRunner("t", None, process="sim", cycle_s=0.001, lead_s=0.0, spin_s=spin_s, stats_period_s=None)
    plant = _Quiet()
    until = runner.clock.now_ns() + 100_000_000   # read before its first step is scheduled: 101 steps at most, however
    runner.add(plant)                             # late the add is
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw
    runner.run(until_ns=until)
    return resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw - before, plant.steps


class _Quiet(Component):
    """Steps every 1 ms and does nothing else: the runner waits ~1 ms between events."""
    name = "sim"

    def setup(self, ctx):
        self.steps = 0
        ctx.call_every(1_000_000, self.tick)

    def tick(self):
        self.steps += 1


def test_a_spinning_runner_polls_its_short_waits_instead_of_sleeping():
    slept, steps_slept = _voluntary_switches_of_a_run(0.0)
    spun, steps_spun = _voluntary_switches_of_a_run(0.002)
    assert 95 <= steps_slept <= 101 and 95 <= steps_spun <= 101      # the same steps either way
    assert slept >= 50            # a sleep and a wake-up for nearly every 1 ms step ...
    assert spun <= 10             # ... and none while polling waits up to 2 ms


def test_a_spinning_runner_leaves_the_gil_to_library_threads():
    """zenoh calls its callbacks on threads of its own: while the runner polls, they must get the GIL at once,
    not after the interpreter's 5 ms switch interval."""
    runner = RealtimeRunner("t", None, process="sim", cycle_s=0.001, lead_s=0.0, spin_s=0.002, stats_period_s=None)
    runner.add(_Quiet())
    delays, stop = [], threading.Event()

    def library_thread():
        while not stop.is_set():
            t = time.perf_counter()
            time.sleep(0.002)
            delays.append(time.perf_counter() - t - 0.002)
    _run_beside(runner, library_thread, 300_000_000, stop)
    delays.sort()
    assert len(delays) >= 30 and delays[len(delays) // 2] < 0.0025   # a held GIL: ~5 ms each, ~60 waits


def test_the_runners_sender_puts_in_order_off_the_loops_thread_and_close_sends_everything_queued():
    from executors.realtime import Sender
    sent, threads, queued = [], set(), threading.Event()

    def put(i):
        if i == 0:   # a put that takes until the caller has queued all 500: it holds up only the sender
            assert queued.wait(5)
        sent.append(i)
        threads.add(threading.get_ident())
    sender = Sender("t-put")
    for i in range(500):
        sender.call(put, i)
    assert not sent   # the caller went on while the first put was still under way
    queued.set()
    sender.close()
    assert sent == list(range(500)) and threading.get_ident() not in threads
    sender.call(put, 500)   # after the end: at once, on the caller's thread
    assert sent[-1] == 500 and threading.get_ident() in threads


HOST_STALL_CYCLES = 2   # cycles a loaded host may make a side consumer miss by stalling it (see the test)


class _SlowSink(Component):
    """Takes every joint state, 50 us of work each (a recorder writing its log)."""
    name = "recorder"
    sink = True

    def setup(self, ctx):
        self.ctx, self.got = ctx, []
        ctx.subscribe(ctx.key(topics.JOINT_STATE, joint="*"), self.on_state, raw=True)

    def on_state(self, key, payload, t_msg):
        self.got.append((msgs.JointState.decode(payload).position, t_msg, self.ctx.now_ns()))
        end = time.perf_counter() + 50e-6
        while time.perf_counter() < end:
            pass


def test_a_side_consumers_cycles_are_missed_when_its_batches_wait_not_by_the_time_it_takes_to_take_them():
    """Ten batches of 100 messages, 20 ms apart, each taking ~5 ms to consume: every message in order with its
    model time, all of a batch at the batch's arrival; no cycle missed, since no batch waited. Counted per message,
    each batch's later messages ran up to 5 ms after its arrival and made one cycle in twenty 'missed'."""
    tr = FakeTransport()
    runner = RealtimeRunner("t", tr, process="recorder", stats_period_s=None, cycle_s=0.001)
    sink = _SlowSink()
    runner.add(sink)
    key = topics.key("t", topics.JOINT_STATE, joint="a")

    def feed():
        for b in range(10):
            time.sleep(0.02)
            entries = [(key, 1_000_000 * (100 * b + i), msgs.JointState.encode(msgs.JointState(name="a", position=100 * b + i)))
                       for i in range(100)]
            tr.deliver(topics.batch_key("t", "loop"), encode_batch(entries, epoch=1, seq=b + 1))
    try:
        _run_beside(runner, feed, 350_000_000)
    finally:
        runner.finish()
    assert [p for p, _, _ in sink.got] == list(range(1000))
    assert [t for _, t, _ in sink.got] == [1_000_000 * i for i in range(1000)]
    for b in range(10):
        assert len({now for _, _, now in sink.got[100 * b:100 * b + 100]}) == 1   # one arrival time per batch
    # counted per message the 10 batches would miss 10 cycles; a host stall of the runner's own wake-ups beside the
    # other test workers may miss one (CI: 1 of 189 once), which is the host's, not the batches'
    assert runner.lateness.cycles >= 150 and runner.lateness.missed <= HOST_STALL_CYCLES, \
        (runner.lateness.missed, runner.lateness.cycles)
