"""Benchmarks (`rig bench`, `--only deterministic,fastpath,...` for some): numbers measured in this run, as
ratios where they compare.

0. Fast path (experiments/fastpath.py) speed at 1 kHz in multiples of real time for the 2-DOF arm and the PUMA560, against
   the plant alone in the same loop.
1. Deterministic executor speed as a multiple of real time (point-to-point scenario, zero-force law).
2. SYNC rate limit with 1, 2 and 6 EPOS2 nodes: the computed bus-time limit of the PDO set (worst-case and
   nominal stuffing) against the highest rate without missed cycles on the modelled bus (deterministic
   executor) and in the real-time executor (one process per component), at normal priority and at
   SCHED_FIFO priority 10 ($RIG_RT_PRIORITY) where the user may.
3. ATI wrench rate on the virtual bus at 1 Mbit/s (back-to-back polling, and the shortest driver cycle without
   a lost reply) against the READ_SG bus-time limit.
4. Real-time executor at a 1 ms and a 2 ms control period: achieved control rate (commands the driver applied per
   second, against the SYNC rate), sensor-to-command latency p50/p99 (driver publishes the sensor set of a
   cycle -> driver receives the command answering it), SYNC period p50/p99, missed cycles, CAN bus load,
   and the peak RSS (VmHWM) of every process.
5. The thesis's arms on the rig (experiments/cases.py; two EPOS2 nodes and the ATI board, 1.25 ms period):
   deterministic executor speed as a multiple of real time per case, and the CPU time each component spends per
   control period (the arm world's physics and drives, the driver, the arm controller) against the period:
   the budget that decides whether the one-process-per-component real-time executor keeps up in real time.
6. Where the deterministic executor's time goes on the wrist and the ch. 6 arm: each event, message delivery and CAN frame delivery
   timed, per ms of model time, by the time spent in it less that of the handlers it called.
7. `--only instructions` (needs valgrind): the deterministic executor's instructions per ms of model time for the
   wrist and the ch. 6 arm, counted by callgrind: the one cost figure that does not move with the host's minute.
"""
from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from core import msgs, topics
from rig.scenario import DEFAULT_SCENARIO
from core.mcaplog import read_log


def deterministic_speed(seconds: float) -> float:
    from rig.assembly import run_deterministic
    from rig.scenario import load
    scn = load(DEFAULT_SCENARIO)
    scn.duration = seconds
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        run_deterministic(scn, "zero_force", Path(d) / "b.mcap")
        wall = time.perf_counter() - t
    return (seconds + 1.0) / wall


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, s."""
    import os
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def steal_s(stat: str = "/proc/stat") -> float | None:
    """CPU time the hypervisor gave to others while this VM's CPUs wanted it, summed over the CPUs, s (the `steal`
    column of /proc/stat's cpu line, proc(5)); None where the kernel does not report it."""
    try:
        fields = Path(stat).read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else None
    except (OSError, ValueError):
        return None


def _rss_kib(pid: int, field: str = "VmRSS:") -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field):
            return int(line.split()[1])
    return -1


def _bench_scenario(d: Path, period_s: float, arm: bool, spin_s: float = 0.0):
    from rig.scenario import load, write_arm_scenario
    extra = f'[zenoh]\nendpoint = "tcp/127.0.0.1:{_free()}"\n' + (f"\n[realtime]\nspin = {spin_s}\n" if spin_s else "")
    if arm:
        return write_arm_scenario(d / "bench.toml", "ch6-p2p-rig", ["zero_force_p2p"], trials=1, trial_s=600.0,
                                  extra=extra)
    text = DEFAULT_SCENARIO.read_text().replace("period = 0.001", f"period = {period_s}")
    text = text.replace('channel = "127.0.0.1:29536"', f'channel = "127.0.0.1:{_free()}"')
    text += "\n" + extra
    (d / "bench.toml").write_text(text)
    return load(d / "bench.toml")


def _free() -> int:
    from rig.launcher import free_port
    return free_port()


def rig_run(period_s: float, seconds: float, placement: str = "fastloop", arm: bool = False, env=None,
            soak_marks_s: tuple = (), pin: bool = False, spin_s: float = 0.0) -> dict:
    """The real-time executor for `seconds` of steady state (from 1 s after the first joint state): the executors'
    timing per process (ExecutorStats), the driver's view (commands per SYNC, sensor-to-command latency, SYNC
    period), physics steps skipped, CPU per cycle per process from /proc, RSS. `spin_s`: the scenario's
    `[realtime] spin`."""
    from core.transport import ZenohTransport
    from experiments.timing import timing
    from rig.launcher import RigProcesses, monitor_login
    law = "zero_force_p2p" if arm else "zero_force"
    with tempfile.TemporaryDirectory() as d:
        scn = _bench_scenario(Path(d), period_s, arm, spin_s)
        log = Path(d) / "bench.mcap"
        with RigProcesses(scn, law, log, placement=placement, env=env, pin=pin) as rig:
            watch = ZenohTransport(scn.zenoh_endpoint, security=monitor_login(scn))
            seen = []
            watch.subscribe(topics.key(scn.rig_id, topics.DRIVER_STATUS), lambda k, p: seen.append(1), decimated=True)
            stats = {}   # process -> its latest ExecutorStats (every 0.1 s), for the soak's progress lines
            if soak_marks_s:
                watch.subscribe(topics.key(scn.rig_id, topics.EXECUTOR, process="*"),
                                lambda k, p: stats.__setitem__(k.rsplit("/", 1)[1], p), decimated=True)
            deadline = time.monotonic() + 30
            while not seen and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            pids = {name: p.pid for name, p in rig.procs.items()}
            cpu0 = {n: _cpu_s(pid) for n, pid in pids.items()}
            t0, steal0 = time.monotonic(), steal_s()
            rss_marks, steal_last = {}, steal0
            for mark in soak_marks_s:
                time.sleep(max(0.0, t0 + mark - time.monotonic()))
                rss_marks[mark] = {n: _rss_kib(pid) for n, pid in pids.items()}
                steal_now = steal_s()
                stolen = "" if steal_now is None else f"; host steal {(steal_now - steal_last) * 1e3:.0f} ms this minute"
                steal_last = steal_now
                print(f"  soak: {mark:.0f} of {seconds:.0f} s; " + _soak_progress(stats, rss_marks[mark]) + stolen,
                      flush=True)
            time.sleep(max(0.0, t0 + seconds - time.monotonic()))
            wall = time.monotonic() - t0
            steal1 = steal_s()
            cpu = {n: (_cpu_s(pid) - cpu0[n]) / (wall / period_s) * 1e6 for n, pid in pids.items()}
            rss = {n: _rss_kib(pid, "VmHWM:") / 1024 for n, pid in pids.items()}
            watch.close()
        messages, _ = read_log(log)
        scn.duration = seconds + 1.0
        run_timing = timing(log, scn)
    k_status = topics.key(scn.rig_id, topics.DRIVER_STATUS)
    k_cmd = [topics.key(scn.rig_id, topics.COMMAND, joint=a.joint) for a in scn.driver.axes][0]
    truth_topic = topics.key(scn.rig_id, topics.ARM_TRUTH, arm="arm") if arm else topics.key(scn.rig_id, topics.TRUTH, joint="wrist")
    status = [m.decode() for m in messages if m.topic == k_status]
    cmds = [m.log_time for m in messages if m.topic == k_cmd]
    # the wrist publishes its truth every physics step, an arm on its trial's sample grid (t_env >= 0)
    truth = sorted(t.stamp_ns for t in (m.decode() for m in messages if m.topic == truth_topic)
                   if not arm or t.t_env >= 0)
    step_ns = int((scn.arm_drive.physics_dt if arm else scn.plant.physics_dt) * 1e9)
    gaps = [b - a for a, b in zip(truth, truth[1:])]
    truth_every = round(min(gaps) / step_ns) if gaps else 1
    skipped = sum(round(g / (step_ns * truth_every)) - 1 for g in gaps)
    first, last = status[0], status[-1]
    span = (cmds[-1] - cmds[0]) / 1e9 if len(cmds) > 1 else float("nan")
    return {"period_ms": period_s * 1e3, "placement": placement, "arm": arm, "pin": pin, "fifo": bool(env), "spin_s": spin_s,
            "commands_per_sync": (len(cmds) - 1) / span * period_s if span else 0.0,
            "latency_p50_us": last.latency_p50_us, "latency_p99_us": last.latency_p99_us,
            "latency_max_us": last.latency_max_us, "period_p50_us": last.period_p50_us,
            "period_p99_us": last.period_p99_us, "period_min_us": last.period_min_us,
            "period_max_us": last.period_max_us,
            "driver_missed": last.missed_cycles - first.missed_cycles, "driver_cycles": last.cycles - first.cycles,
            "steps_skipped": skipped, "timing": run_timing, "cpu_us": cpu, "rss_mib": rss, "rss_marks": rss_marks,
            "steal_ms": None if steal0 is None or steal1 is None else (steal1 - steal0) * 1e3, "wall_s": wall}


class _ZeroTorque:
    """Plant-only baseline for the fast-path ratio: no law work at all."""
    name = "zero_torque"

    def __init__(self, nv):
        self.nv = nv

    def start_trial(self, k, n, dt):
        pass

    def end_trial(self):
        pass

    def step(self, obs):
        return np.zeros(self.nv)


def fast_path_speed(seconds: float, repeat: int = 3) -> list[tuple[str, float, float]]:
    """Fast path at 1 kHz (experiments/fastpath.py): simulated seconds per wall second for the 2-DOF arm with zero-force
    regulation (ch. 6) and the PUMA560 with impedance learning (ch. 4), and the plant alone in the same loop; the best
    of `repeat` runs of each, taken in turn (as timeit: the slower runs measure the host's other work)."""
    from control import model as cm
    from control.arm import PositionBasedArm
    from control.impedance_learning import ImpedanceLearning, puma_task_trajectory
    from control.laws import ZeroForceAdaptive
    from experiments.fastpath import run_trials
    from sim.arm_plant import ArmSim
    from sim.environments import HumanLimb, MassDamperSpring
    out = []
    for plant, make_law, env in (
            ("planar2_ch6", lambda rm: PositionBasedArm(rm, {0: ZeroForceAdaptive(gamma=0.01, velocity_filter_hz=0.0,
                                                                                  cancel_impedance=True)}),
             HumanLimb(lambda t: np.array([0.25, 0.0]), 1.0, 50.0, 0.4, 0.1, (0,))),
            ("puma560", lambda rm: ImpedanceLearning(rm, *puma_task_trajectory(int(seconds * 1000), 1e-3)),
             MassDamperSpring(6))):
        rates = [0.0, 0.0]
        for _ in range(repeat):
            for k, law_of in enumerate((make_law, lambda rm: _ZeroTorque(rm.nv))):
                sim, rm = ArmSim(plant), cm.load(plant)
                law = law_of(rm)
                t = time.perf_counter()
                run_trials(sim, law, env, seconds, 1)
                rates[k] = max(rates[k], seconds / (time.perf_counter() - t))
        out.append((plant, rates[0], rates[1]))
    return out


def _axes(n: int):
    from rig.scenario import axis_from_plant
    from plants.params import WristParams
    return [axis_from_plant(WristParams(), {"joint": f"j{k}", "node_id": k}) for k in range(1, n + 1)]


def _no_missed_deterministic(n: int, period_s: float, seconds: float = 0.4) -> bool:
    from drivers.driver import Driver, DriverConfig
    from executors.deterministic import DeterministicExecutor
    from sim.drives import AxisBench
    ex = DeterministicExecutor("bench", seed=1)
    drv = Driver(DriverConfig(axes=_axes(n), period_s=period_s, sensor=None, max_bus_load=100.0))
    ex.add(AxisBench(range(1, n + 1)), drv)
    while drv.state != "ready" and ex.now_ns() < 5e9:  # booting and enabling take longer at long periods
        ex.run(ex.now_ns() + 50_000_000)
    if drv.state != "ready":
        return False
    start = drv.missed_cycles
    ex.run(ex.now_ns() + int(seconds * 1e9))
    return drv.missed_cycles == start


def _no_missed_rig(n: int, period_s: float, seconds: float, env=None) -> tuple[bool, int, int]:
    """Real-time executor, split placement (router, canbus, sim, driver as processes): `seconds` of cycles from 1 s after the
    driver's first `ready` status; (no cycle missed, missed, cycles)."""
    import re
    import threading
    from rig.launcher import RigProcesses, monitor_login
    from rig.scenario import load
    from core.transport import ZenohTransport
    blocks = "".join(f"\n[[driver.axes]]\njoint = \"j{k}\"\nnode_id = {k}\n" for k in range(1, n + 1))
    text = DEFAULT_SCENARIO.read_text().replace("period = 0.001", f"period = {period_s}")
    text = re.sub(r"\[driver\.axis\][^\[]*", "", text).replace("[driver]\n", "[driver]\nmax_bus_load = 1.0\nsensor = \"\"\n") + blocks
    status: list = []
    ready = threading.Event()

    def on_status(key, payload):
        s = topics.DRIVER_STATUS.msgtype.decode(payload)
        if s.state == "ready":
            status.append(s)
            ready.set()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.toml"
        path.write_text(text)
        scn = load(path)
        with RigProcesses(scn, "impedance", Path(d) / "bench.mcap", components=("sim", "driver"), placement="split",
                          env=env) as rig:
            watcher = ZenohTransport(scn.zenoh_endpoint, security=monitor_login(scn))
            try:
                watcher.subscribe(topics.key(scn.rig_id, topics.DRIVER_STATUS), on_status)
                if not ready.wait(20.0):
                    raise RuntimeError(f"{n} node(s) at {period_s * 1e3:g} ms: the driver did not get ready: "
                                       + " | ".join(rig.outputs["driver"][-3:]))
                time.sleep(1.0)  # start-up: the first second after `ready` is not steady state
                k0 = len(status)
                time.sleep(seconds)
                first, last = status[k0 - 1], status[-1]
            finally:
                watcher.close()
    missed, cycles = last.missed_cycles - first.missed_cycles, last.cycles - first.cycles
    return missed == 0 and cycles > 0, missed, cycles


def sync_rate_limits(quick: bool, env=None) -> list[dict]:
    """Per node count: computed limit (worst-case / nominal stuffing), highest SYNC rate without missed cycles on
    the modelled bus (bisection on the period) and in the real-time executor (a rising ladder of rates, up to the
    first with more than 5 % of its cycles missed; every rung's count is kept)."""
    from drivers.epos2 import cycle_bus_time, cycle_frames
    from canbus.bittiming import nominal_bits
    out = []
    for n in (1, 2, 6):
        axes = _axes(n)
        t_worst = cycle_bus_time(axes, (), 1_000_000, 50, 0.001)
        t_nominal = sum(nominal_bits(k) for k in cycle_frames(axes)) / 1e6
        lo, hi = t_nominal * 0.5, t_worst * 2.0  # bisection: hi has no missed cycles, lo has
        if not _no_missed_deterministic(n, hi):
            hi = float("nan")
        else:
            for _ in range(7 if quick else 10):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if _no_missed_deterministic(n, mid) else (mid, hi)
        ladder = (0.01, 0.005, 0.002) if quick else (0.02, 0.01, 0.005, 0.003, 0.002, 0.0015, 0.001)
        rig_best, rungs = float("nan"), []
        for period in ladder:
            if period < t_worst:  # the driver refuses it (max_bus_load 1.0 here)
                break
            try:
                ok, missed, cycles = _no_missed_rig(n, period, 2.0 if quick else 4.0, env)
            except RuntimeError as exc:   # the host could not bring this rung up: it ends the ladder, not the bench
                print(f"  {exc}")
                break
            rungs.append((1 / period, missed, cycles))
            if ok:
                rig_best = 1 / period  # the ladder rises: the last rung without a miss
            if missed > 0.05 * cycles:
                break
        out.append({"nodes": n, "limit_worst_hz": 1 / t_worst, "limit_nominal_hz": 1 / t_nominal,
                    "modelled_bus_hz": 1 / hi, "rig_hz": rig_best, "rig_rungs": rungs})
    return out


def ft_rates(seconds: float = 1.0) -> dict:
    """Highest wrench rate of the emulated Mini40 and the driver's ATI host on the virtual bus at 1 Mbit/s:
    back-to-back polling (the next READ_SG as soon as a reply is complete) with the driver's AtiBoard, and the
    shortest driver cycle (one EPOS2 axis + the sensor) without a lost reply; against the READ_SG bus-time
    limit (request + two replies, worst-case and nominal stuffing)."""
    from drivers.ati import AtiBoard
    from drivers.driver import Driver, DriverConfig
    from drivers.sequence import Sequence
    from devices import ati as A
    from executors.deterministic import DeterministicExecutor
    from canbus.bittiming import nominal_bits, worst_case_bits
    from sim.ati import AtiNetCanOem
    from sim.world import SimWorld
    ex = DeterministicExecutor("bench", seed=1)
    board = AtiNetCanOem()
    board.attach(ex, ex.can("can0", node="ati"), lambda: np.zeros(6))
    port = ex.can("can0", node="host")
    host = AtiBoard(port, now_ns=ex.now_ns)
    seq = Sequence(ex, host.start())
    count = [0]

    def on_frame(m):
        if not seq.done:
            seq.on_frame(m)
        elif host.on_frame(m) is not None:
            count[0] += 1
            host.poll()
    port.on_frame(on_frame)
    ex.run(100_000_000)
    t0, n0 = ex.now_ns(), count[0]
    host.poll()
    ex.run(t0 + int(seconds * 1e9))
    back_to_back = (count[0] - n0) / seconds

    def lost(period):
        exd = DeterministicExecutor("bench", seed=1)
        drv = Driver(DriverConfig(axes=_axes(1), period_s=period, sensor="ft", max_bus_load=100.0))
        exd.add(SimWorld(ft=drv.cfg.ft), drv)
        while drv.state != "ready" and exd.now_ns() < 5e9:
            exd.run(exd.now_ns() + 50_000_000)
        if drv.state != "ready":
            return True
        start = drv.ft_replies_lost
        exd.run(exd.now_ns() + int(0.3e9))
        return drv.ft_replies_lost > start
    lo, hi = 100e-6, 2e-3
    for _ in range(9):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if not lost(mid) else (mid, hi)
    worst = sum(worst_case_bits(k) for k in A.READ_SG_EXCHANGE) / 1e6
    nominal = sum(nominal_bits(k) for k in A.READ_SG_EXCHANGE) / 1e6
    return {"back_to_back_hz": back_to_back, "driver_hz": 1 / hi, "limit_worst_hz": 1 / worst,
            "limit_nominal_hz": 1 / nominal, "turnaround_us": board.turnaround_ns / 1e3}


ARM_BENCH = (("ch3-free-rig", "nn_learning"), ("ch2-free-rig", "learning_regressor"),
             ("ch5-circle-rig", "intention_impedance"), ("ch6-p2p-rig", "zero_force_p2p"))


def _handler_name(fn) -> str:
    """A handler's own name: the function a context's wrapper (call_every's `fire`, subscribe's `decode_then`) holds."""
    code = getattr(fn, "__code__", None)
    for inner in ("fn", "handler"):
        if code is not None and fn.__closure__ and inner in code.co_freevars:
            return _handler_name(fn.__closure__[code.co_freevars.index(inner)].cell_contents)
    return getattr(fn, "__qualname__", type(fn).__name__)


class _Meter:
    """Exclusive time per label (a label's time less that of the labels timed inside it), from `start()` on."""

    def __init__(self, clock=time.perf_counter):
        self.clock = clock
        self.spent, self.calls = {}, {}
        self._inner = [0.0]
        self.active = False
        self.t0 = 0.0

    def start(self) -> None:
        self.active, self.t0 = True, self.clock()

    def wrap(self, label, fn):
        """`fn` timed under `label` (a string, or a function of fn's arguments that gives one)."""
        def timed(*args):
            if not self.active:
                return fn(*args)
            self._inner.append(0.0)
            t = self.clock()
            try:
                return fn(*args)
            finally:
                dt = self.clock() - t
                name = label if isinstance(label, str) else label(*args)
                self.spent[name] = self.spent.get(name, 0.0) + dt - self._inner.pop()
                self.calls[name] = self.calls.get(name, 0) + 1
                self._inner[-1] += dt
        return timed


def arm_costs(seconds: float) -> list[dict]:
    """Deterministic runs of the arm cases with each component's handlers timed (none runs inside another)."""
    from drivers.driver import Driver
    from rig.assembly import run_deterministic
    from rig.scenario import write_arm_scenario
    from services.arm_controller import ArmControllerService
    from sim.arm_world import ArmWorld
    meter = _Meter()
    meter.start()

    def timed(cls, name, key):
        fn = getattr(cls, name)
        setattr(cls, name, meter.wrap(key, fn))
        return fn
    originals = [(ArmWorld, "tick", timed(ArmWorld, "tick", "sim")),
                 (ArmControllerService, "_try_step", timed(ArmControllerService, "_try_step", "controller")),
                 (Driver, "_cycle_start", timed(Driver, "_cycle_start", "driver")),
                 (Driver, "on_frame", timed(Driver, "on_frame", "driver"))]
    rows = []
    try:
        with tempfile.TemporaryDirectory() as d:
            for case, law in ARM_BENCH:
                scn = write_arm_scenario(Path(d) / f"{case}.toml", case, [law], trials=1, trial_s=seconds)
                meter.spent.clear()
                t = time.perf_counter()
                ex = run_deterministic(scn, law, Path(d) / f"{case}.mcap")
                wall = time.perf_counter() - t
                driver = next(c for c in ex.components if c.name == "driver")
                cycles = max(driver.cycle, 1)
                rows.append(dict(case=case, law=law, speed=(scn.duration + 1.0) / wall,
                                 per_cycle_us={k: v / cycles * 1e6 for k, v in meter.spent.items()}, period_us=scn.period * 1e6))
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)
    return rows


def _metered_executors(meter: _Meter):
    """Two DeterministicExecutor types that start `meter` at the end of the boot: one that only marks that instant,
    and one whose every event, message delivery and CAN frame delivery `meter` times."""
    from executors.deterministic import DeterministicExecutor
    from rig.assembly import boot_margin_s

    class Marked(DeterministicExecutor):
        def add(self, *components):
            super().add(*components)
            self.call_at(int(boot_margin_s * 1e9), meter.start)

    class Metered(Marked):
        def _push(self, t_ns, timer, fn, args):
            # a periodic timer's event goes by its handler's name and includes its rescheduling
            return super()._push(t_ns, timer, meter.wrap(f"event {_handler_name(fn)}", fn), args)

        def _route(self, keyexpr):
            if keyexpr not in self._route_cache:
                topic = keyexpr.split("/", 1)[1]
                self._route_cache[keyexpr] = [meter.wrap(f"message {topic} -> {_handler_name(h)}", h)
                                              for h in super()._route(keyexpr)]
            return self._route_cache[keyexpr]

        def add(self, *components):
            super().add(*components)
            for seg in self.segments.values():
                seg._receivers = tuple(
                    (n, meter.wrap(lambda m, name=_handler_name(d): f"frame 0x{m.arbitration_id:03X} -> {name}", d),
                     own, ids) for n, d, own, ids in seg._receivers)
    return Marked, Metered


def deterministic_anatomy(seconds: float, arm: bool = False) -> tuple[list[tuple[str, float, float]], float, float]:
    """Where the deterministic executor's time goes after the boot, per ms of model time, on the wrist (point-to-point,
    zero-force) or the ch. 6 arm through the rig: rows (label, exclusive us, calls) by time, the metered run's total
    us, and an unmetered run's (the meter's own cost is the difference)."""
    from rig.assembly import run_deterministic
    from rig.scenario import load, write_arm_scenario
    totals = []
    with tempfile.TemporaryDirectory() as d:
        for wrapped in (False, True):
            meter = _Meter()
            if arm:
                scn, law = write_arm_scenario(Path(d) / "arm.toml", "ch6-p2p-rig", ["zero_force_p2p"], trials=1,
                                              trial_s=seconds), "zero_force_p2p"
            else:
                scn, law = load(DEFAULT_SCENARIO), "zero_force"
            scn.duration = seconds
            run_deterministic(scn, law, Path(d) / "b.mcap", executor_type=_metered_executors(meter)[wrapped])
            totals.append((time.perf_counter() - meter.t0) / seconds * 1e3)
    ms = seconds * 1e3   # the rows are the last run's, the metered one
    rows = sorted(((k, v / ms * 1e6, meter.calls[k] / ms) for k, v in meter.spent.items()), key=lambda r: -r[1])
    return rows, totals[1], totals[0]


ANATOMY_ROWS = 24


def anatomy_owners(rows) -> list[tuple[str, float]]:
    """The anatomy's exclusive times summed by the class whose handler ran (the text after '->', or after 'event'),
    largest first."""
    owners: dict[str, float] = {}
    for label, us, _ in rows:
        owner = (label.split("-> ", 1)[1] if "-> " in label else label.split(" ", 1)[1]).split(".", 1)[0]
        owners[owner] = owners.get(owner, 0.0) + us
    return sorted(owners.items(), key=lambda kv: -kv[1])


def _anatomy(quick: bool) -> None:
    for arm, what in ((False, "wrist (1 ms period, 1 kHz physics)"), (True, "ch. 6 arm (1.25 ms period, 4 kHz physics)")):
        rows, metered_us, plain_us = deterministic_anatomy(1.0 if quick else 3.0, arm)
        print(f"deterministic executor, {what}, per ms of model time after the boot: {plain_us:.0f} us "
              f"({1e3 / plain_us:.2f} x real time; {metered_us:.0f} us with each handler timed, the timing's cost the "
              f"difference); by exclusive time:")
        shown = sum(us for _, us, _ in rows)
        print("  by owner: " + ", ".join(f"{owner} {us:.0f} us" for owner, us in anatomy_owners(rows)))
        for label, us, calls in rows[:ANATOMY_ROWS]:
            print(f"  {us:6.1f} us {calls:5.2f} calls  {label}")
        print(f"  {sum(us for _, us, _ in rows[ANATOMY_ROWS:]):6.1f} us in {len(rows) - ANATOMY_ROWS} other handlers; "
              f"{metered_us - shown:.1f} us in the executor's loop outside them")


def _deterministic(quick: bool) -> None:
    speed = deterministic_speed(2.0 if quick else 6.0)
    print(f"deterministic executor: {speed:.2f} x real time (point-to-point, zero-force, 1 kHz control, 1 kHz physics)")


def _fastpath(quick: bool) -> None:
    repeat = 3 if quick else 5
    for plant, with_law, plant_only in fast_path_speed(1.0 if quick else 2.0, repeat=repeat):
        print(f"fast path {plant} at 1 kHz: {with_law:.1f} x real time with the law, {plant_only:.1f} x with the plant "
              f"alone in the same loop (law and logging cost {plant_only / with_law:.2f} x; the best of {repeat} runs "
              f"each)")


LOOP_COMPONENTS = ("sim", "controller", "human", "driver")   # the fast loop and the person, no recorder


LOOP_CASE = ("nancy_ch6_point_to_point", "zero_force")


def realtime_loop_cost(seconds: float) -> tuple[float, int, int]:
    """CPU per 1 ms of model time of the fast loop's components with the person (no recorder, no bus log) in the
    real-time runner in this process, without zenoh, for `seconds` after the 1 s boot: (us, missed cycles, cycles).
    What the fast-loop process needs at least, on this host now."""
    from rig.assembly import build, realtime_runner
    from rig.scenario import load
    name, law = LOOP_CASE
    scn = load(name)
    scn.driver.record_bus = False
    runner = realtime_runner(scn, None, "loop")
    runner.add(*[build(scn, n, law, None) for n in LOOP_COMPONENTS])
    t, t0 = time.process_time(), runner.now_ns()
    runner.run(time.time_ns() + int((seconds + 1.0) * 1e9))
    us = (time.process_time() - t) / ((runner.now_ns() - t0) / 1e9) * 1e3   # per ms of the model time covered
    runner.finish()   # the components' own ends (the driver's last quick stop), not timed
    return us, runner.lateness.missed, runner.lateness.cycles


def runner_overhead(seconds: float, rounds: int = 2) -> list[tuple[float, float, int, int]]:
    """CPU per 1 ms of the fast loop's components with the person (no recorder, no bus log), in the deterministic
    executor and in the real-time runner in this process without zenoh (`realtime_loop_cost`), alternated `rounds`
    times so that each pair is measured in the same minute: [(deterministic us, real-time us, missed cycles, cycles)]
    per round."""
    from rig.assembly import run_deterministic
    from rig.scenario import load
    name, law = LOOP_CASE
    out = []
    for _ in range(rounds):
        scn = load(name)
        scn.duration, scn.driver.record_bus = seconds, False
        with tempfile.TemporaryDirectory() as d:
            t = time.process_time()
            run_deterministic(scn, law, Path(d) / "b.mcap", services=LOOP_COMPONENTS)
            det = (time.process_time() - t) / (seconds + 1.0) * 1e3      # + the boot margin the executor runs
        out.append((det, *realtime_loop_cost(seconds)))
    return out


def _runner(quick: bool) -> None:
    for det, rt, missed, cycles in runner_overhead(2.0 if quick else 5.0):
        print(f"fast loop + person, CPU per 1 ms: deterministic {det:.0f} us, real-time runner in-process {rt:.0f} us "
              f"(x {rt / det:.2f} in the same minute; {missed} of {cycles} cycles missed at normal priority)")


def _ati(quick: bool) -> None:
    r = ft_rates(0.5 if quick else 2.0)
    print(f"ATI Mini40 (NETCANOEM READ_SG, 1 Mbit/s): bus-time limit {r['limit_worst_hz']:.0f} Hz worst-case stuffing / "
          f"{r['limit_nominal_hz']:.0f} Hz nominal (no device turnaround); back-to-back polling with the driver's host "
          f"{r['back_to_back_hz']:.0f} Hz ({r['back_to_back_hz'] / r['limit_nominal_hz']:.2f} of nominal, {r['turnaround_us']:.0f} us "
          f"board turnaround assumed); driver with one EPOS2 axis, no lost reply up to {r['driver_hz']:.0f} Hz")


def log_writer_cost(messages: int, rounds: int = 3) -> list[tuple[float, float]]:
    """CPU per logged message, us: the recorder's writer (core/mcaplog.py McapWriter) and mcap's own Writer, which
    writes the same bytes, alternated `rounds` times in this process (120-byte payloads on 8 channels, 256 kB chunks,
    zstd, the summary included)."""
    import io
    from mcap.writer import CompressionType, Writer
    from core.mcaplog import McapWriter
    payload = bytes(120)

    def cost(make) -> float:
        w = make(io.BytesIO())
        w.start("ros2", "bench")
        sid = w.register_schema("s", "ros2msg", b"")
        cids = [w.register_channel(f"t{i}", "cdr", sid) for i in range(8)]
        add = w.add_message
        t = time.process_time()
        for i in range(messages):
            add(cids[i & 7], i * 1000, payload, i * 1000, i)
        w.finish()
        return (time.process_time() - t) / messages * 1e6
    return [(cost(lambda f: McapWriter(f, chunk_size=256 * 1024)),
             cost(lambda f: Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD))) for _ in range(rounds)]


def _logwriter(quick: bool) -> None:
    rows = log_writer_cost(30_000 if quick else 200_000)
    print("MCAP writer (recorder), CPU per message: " + ", ".join(f"{ours:.2f} us against mcap's Writer {theirs:.2f} us "
                                                                 f"({theirs / ours:.1f} x)" for ours, theirs in rows)
          + "; the same bytes")


def _sync(quick: bool) -> None:
    from rig.launcher import RT_PRIORITY_ENV
    fifo = _may_fifo()
    normal = sync_rate_limits(quick)
    rt = sync_rate_limits(quick, {RT_PRIORITY_ENV: "10"}) if fifo else None
    for i, r in enumerate(normal):
        print(f"SYNC rate with {r['nodes']} EPOS2 node(s) (RxPDO cw+set-point, TxPDO1 8 B, TxPDO2 5 B, 1 Mbit/s): "
              f"bus-time limit {r['limit_worst_hz']:.0f} Hz worst-case stuffing / {r['limit_nominal_hz']:.0f} Hz nominal; "
              f"modelled bus without missed cycles up to {r['modelled_bus_hz']:.0f} Hz "
              f"({r['modelled_bus_hz'] / r['limit_nominal_hz']:.2f} of nominal)")
        for label, row in (("normal priority", r), ("SCHED_FIFO 10", rt[i] if rt else None)):
            if row is None:
                print(f"  real-time executor, {label}: not measured (needs root or CAP_SYS_NICE)")
                continue
            print(f"  real-time executor, split placement, {label}: up to {row['rig_hz']:.0f} Hz ({row['rig_hz'] / r['limit_worst_hz']:.2f} of the "
                  f"worst-case limit); missed/cycles per rung: " + ", ".join(f"{hz:.0f} Hz {m}/{c}" for hz, m, c in row["rig_rungs"]))


def _arms(quick: bool) -> None:
    for r in arm_costs(2.0 if quick else 6.0):
        cost = r["per_cycle_us"]
        total = sum(cost.values())
        print(f"arm {r['case']} ({r['law']}): deterministic executor {r['speed']:.2f} x real time; CPU per "
              f"{r['period_us']:.0f} us period: " + ", ".join(f"{k} {v:.0f} us" for k, v in cost.items()) +
              f" (sum {total / r['period_us']:.2f} of the period)")


def _print_rig(r: dict) -> None:
    what = "arm ch6 (2 EPOS2 + ATI)" if r["arm"] else "wrist (EPOS2 + ATI)"
    t = r["timing"]
    how = ", ".join(x for x, on in (("SCHED_FIFO 10", r["fifo"]), ("pinned", r["pin"]),
                                    (f"polling waits up to {r['spin_s'] * 1e3:g} ms (its CPU is the whole core)", r["spin_s"]))
                    if on) or "normal priority"
    print(f"real-time executor, {what}, {r['period_ms']:g} ms period, placement {r['placement']}, {how}:")
    for p in (t.processes if t else []):
        print(f"  {p.process:<22} missed cycles {p.missed}/{p.cycles} ({100 * p.missed_fraction:.2f} %), longest "
              f"burst {p.longest_burst}, lateness p50 {p.lateness_p50_us:.0f} us p99 {p.lateness_p99_us:.0f} us "
              f"max {p.lateness_max_us:.0f} us" + ("" if p.in_loop or r["placement"] == "split" else
                                                   " (a side consumer on batched data: not the loop's verdict)"))
    print(f"  driver (model time): commands applied per SYNC {r['commands_per_sync']:.3f}, sensor-to-command p50 "
          f"{r['latency_p50_us']:.0f} us p99 {r['latency_p99_us']:.0f} us max {r['latency_max_us']:.0f} us; SYNC "
          f"period p50 {r['period_p50_us']:.1f} us p99 {r['period_p99_us']:.1f} us, {r['period_min_us']:.1f}-"
          f"{r['period_max_us']:.1f} us (jitter {r['period_max_us'] - r['period_min_us']:.1f} us); cycles without "
          f"their sensor set {r['driver_missed']}/{r['driver_cycles']}; plant steps skipped {r['steps_skipped']}")
    print("  CPU per cycle (us, /proc): " + ", ".join(f"{n} {v:.0f}" for n, v in r["cpu_us"].items()) +
          f"; total {sum(r['cpu_us'].values()):.0f} of the {2 * r['period_ms'] * 1e3:.0f} two cores give")
    print("  peak RSS MiB: " + ", ".join(f"{n} {v:.0f}" for n, v in r["rss_mib"].items()))
    if r["steal_ms"] is not None:   # what no set-up of the rig can win back: the hypervisor ran something else
        cpu_s = (os.cpu_count() or 1) * r["wall_s"]
        print(f"  host steal (the hypervisor's, /proc/stat): {r['steal_ms']:.0f} ms of the {cpu_s:.0f} CPU s "
              f"({r['steal_ms'] / (10 * cpu_s):.2f} %)")
    if r["fifo"]:
        print(f"  {rt_throttling()}")


def rt_throttling(root: str = "/proc/sys/kernel") -> str:
    """The kernel's real-time throttling (Documentation/scheduler/sched-rt-group.rst): SCHED_FIFO tasks get
    sched_rt_runtime_us of every sched_rt_period_us; a loop that needs more stops for the rest of the period."""
    try:
        runtime, period = (int(Path(root, f"sched_rt_{k}_us").read_text()) for k in ("runtime", "period"))
    except (OSError, ValueError):
        return f"RT throttling: unknown (no {root}/sched_rt_*_us)"
    if runtime < 0:
        return "RT throttling: off (sched_rt_runtime_us -1)"
    return (f"RT throttling: SCHED_FIFO gets {runtime / period:.0%} of each {period / 1e6:g} s (sched_rt_runtime_us "
            f"{runtime}); a loop needing more of its CPU stops for the remaining {(period - runtime) / 1e3:.0f} ms")


def lockstep_speed(seconds: float) -> tuple[float, bool, float, float]:
    """The wrist scenario through the lockstep executor, one process per component: simulated s per wall s of the
    run (start-up excluded), whether its payloads equal the deterministic executor's, the round trips to the
    components' processes per 1 ms of model time, and the deterministic executor's speed on the same scenario
    measured just before (the host's minute in both)."""
    from rig.assembly import run_deterministic
    from rig.launcher import run_lockstep
    from rig.scenario import load
    scn = load(DEFAULT_SCENARIO)
    scn.duration = seconds
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        run_deterministic(scn, "zero_force", Path(d) / "det.mcap")
        det_speed = (seconds + 1.0) / (time.perf_counter() - t)
        co = run_lockstep(scn, "zero_force", Path(d) / "ls.mcap", progress=False)
        same = _payloads(Path(d) / "det.mcap") == _payloads(Path(d) / "ls.mcap")
    return (seconds + 1.0) / co.wall_s, same, co.round_trips / ((seconds + 1.0) * 1e3), det_speed


def _payloads(path: Path) -> list:
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _realtime(quick: bool) -> None:
    from rig.launcher import RT_PRIORITY_ENV
    seconds = 4.0 if quick else 10.0
    may_fifo = _may_fifo()
    for period, placement, arm, fifo, pin, spin in (
            (0.001, "fastloop", False, False, False, 0.0), (0.001, "fastloop", False, False, True, 0.0),
            (0.001, "fastloop", False, False, True, 0.001), (0.001, "fastloop", False, True, True, 0.0),
            (0.002, "fastloop", False, False, False, 0.0), (0.00125, "fastloop", True, False, False, 0.0),
            (0.00125, "fastloop", True, False, True, 0.001), (0.00125, "fastloop", True, True, True, 0.0),
            (0.001, "split", False, False, False, 0.0)):
        if fifo and not may_fifo:
            print(f"real-time executor at {period * 1e3:g} ms, SCHED_FIFO: not measured (needs root or CAP_SYS_NICE)")
            continue
        _print_rig(rig_run(period, seconds, placement, arm, env={RT_PRIORITY_ENV: "10"} if fifo else None, pin=pin,
                           spin_s=spin))


def _lockstep(quick: bool) -> None:
    speed, same, trips, det = lockstep_speed(1.0 if quick else 4.0)
    print(f"lockstep executor, wrist at 1 kHz, one process per component: {speed:.2f} x real time "
          f"({speed / det:.2f} x the deterministic executor's {det:.2f} x, same minute), {trips:.1f} round trips per "
          f"1 ms; payloads {'identical to' if same else 'DIFFERENT from'} the deterministic executor's")


class CpuHog:
    """One bounded busy loop per core, as other work on the host (processes of our own, stopped by PID)."""

    def __init__(self, seconds: float = 900.0):
        import os
        import subprocess
        import sys
        code = f"import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end: pass\n"
        self.procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(os.cpu_count() or 1)]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
            p.wait(5)


def _hog(quick: bool) -> None:
    from rig.launcher import RT_PRIORITY_ENV
    seconds = 4.0 if quick else 10.0
    with CpuHog():
        print("with a CPU hog on each of the machine's cores:")
        _print_rig(rig_run(0.001, seconds, "fastloop"))
        if _may_fifo():
            _print_rig(rig_run(0.001, seconds, "fastloop", env={RT_PRIORITY_ENV: "10"}, pin=True))
        else:
            print("  SCHED_FIFO: not measured (needs root or CAP_SYS_NICE)")
        _lockstep(quick)


def _soak_progress(stats: dict, rss_kib: dict) -> str:
    """One progress line of the soak: each process's missed cycles so far (its latest ExecutorStats) and RSS."""
    parts = []
    for process, payload in sorted(stats.items()):
        st = msgs.ExecutorStats.decode(payload)
        parts.append(f"{process} missed {st.missed_cycles}/{st.cycles}, longest burst {st.longest_burst} (since its start)")
    return "; ".join(parts + ["RSS MiB " + ", ".join(f"{n} {v / 1024:.0f}" for n, v in rss_kib.items())])


SOAK_SETUPS = ("fifo", "pin", "spin", "normal")   # SCHED_FIFO 10 pinned; pinned; pinned and polling; neither


def resolve_soak_setup(setup: str | None) -> str:
    """The soak's set-up, checked: the one named, or by default "fifo" where this user may run SCHED_FIFO."""
    if setup is None:
        return "fifo" if _may_fifo() else "normal"
    if setup not in SOAK_SETUPS:
        raise ValueError(f"soak set-up {setup!r} is not one of {', '.join(SOAK_SETUPS)}")
    if setup == "fifo" and not _may_fifo():
        raise ValueError("soak set-up fifo needs SCHED_FIFO (root or CAP_SYS_NICE); use pin, spin or normal")
    return setup


def soak(seconds: float = 600.0, setup: str | None = None) -> None:
    """The real-time fast-loop placement for `seconds`: missed cycles, the longest burst, RSS growth from 60 s on,
    with a progress line every minute. `setup`: one of SOAK_SETUPS; by default the documented real-time set-up
    where the user may (SCHED_FIFO 10, the loop on its own CPU), else normal priority."""
    from rig.launcher import RT_PRIORITY_ENV
    setup = resolve_soak_setup(setup)
    marks = tuple(float(m) for m in range(60, int(seconds), 60)) if seconds > 90 else ()
    r = rig_run(0.001, seconds, "fastloop", soak_marks_s=marks, env={RT_PRIORITY_ENV: "10"} if setup == "fifo" else None,
                pin=setup != "normal", spin_s=0.001 if setup == "spin" else 0.0)
    _print_rig(r)
    if marks:
        base = r["rss_marks"][60.0]
        end = {n: v * 1024 for n, v in r["rss_mib"].items()}
        print("  RSS growth from 60 s to the end (peak): " + ", ".join(
            f"{n} {100 * (end[n] - base[n]) / base[n]:+.1f} %" for n in base))


def _may_fifo() -> bool:
    import os
    try:  # may this user run SCHED_FIFO? try it on this process and go back
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True
    except PermissionError:
        return False


INSTRUCTION_CASES = (("wrist_point_to_point", "zero_force"), ("arm_ch6_zero_force", "zero_force_p2p"))
_COUNT_RUN = """import sys, tempfile
from pathlib import Path
from rig.assembly import run_deterministic
from rig.scenario import load
scn = load(sys.argv[1]); scn.duration = float(sys.argv[3])
with tempfile.TemporaryDirectory() as d:
    run_deterministic(scn, sys.argv[2], Path(d) / "b.mcap")
"""


def instructions_per_ms(scenario: str, law: str, seconds: float = 0.5) -> float:
    """Instructions the deterministic executor spends per ms of model time on a scenario (recorder included),
    counted by valgrind's callgrind: a run of `seconds` less a run of none (the same imports, build and boot),
    both at once on two cores. Instruction counts do not depend on the host's load or clock."""
    import os
    import re
    import shutil
    import subprocess
    import sys
    if shutil.which("valgrind") is None:
        raise RuntimeError("valgrind is not installed (apt install valgrind)")
    env = dict(os.environ, PYTHONHASHSEED="0")   # the same dict layouts in both runs and in every session
    runs = [subprocess.Popen(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, "-c",
                              _COUNT_RUN, scenario, law, str(s)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, env=env) for s in (seconds, 0.0)]
    counts = []
    for p in runs:
        err = p.communicate()[1]
        m = re.search(r"Collected : (\d+)", err)
        if p.returncode or not m:
            raise RuntimeError(f"callgrind run failed ({p.returncode}): {err.strip().splitlines()[-1:]}")
        counts.append(int(m.group(1)))
    return (counts[0] - counts[1]) / (seconds * 1e3)


def _instructions(quick: bool) -> None:
    for scenario, law in INSTRUCTION_CASES:
        n = instructions_per_ms(scenario, law, 0.25 if quick else 0.5)
        print(f"deterministic executor, {scenario} ({law}): {n / 1e6:.3f} M instructions per ms of model time "
              f"(callgrind, host-independent)")


# the parts in the order they run, quickest first
PARTS = {"deterministic": _deterministic, "anatomy": _anatomy, "logwriter": _logwriter, "fastpath": _fastpath, "runner": _runner, "ati": _ati, "sync": _sync,
         "arms": _arms,
         "lockstep": _lockstep, "realtime": _realtime, "hog": _hog}
ON_REQUEST = {"instructions": _instructions}   # parts only `--only` runs (slow, and need a tool of their own)


def main(quick: bool = False, only=(), soak_s: float | None = None, soak_setup: str | None = None) -> int:
    unknown = set(only) - set(PARTS) - set(ON_REQUEST)
    if unknown:
        raise ValueError(f"unknown benchmark {', '.join(sorted(unknown))} (known: {', '.join([*PARTS, *ON_REQUEST])})")
    if soak_s is not None:
        soak_setup = resolve_soak_setup(soak_setup)   # a bad set-up refused before anything runs
    print(f"machine: {platform.node()} {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    start_ms = host_reference_ms()
    print(f"host speed at the start: {start_ms:.0f} ms for {HOST_REFERENCE_ADDS:,} Python additions")
    if soak_s is not None:
        soak(soak_s, soak_setup)
    else:
        for name, part in PARTS.items():
            if not only or name in only:
                part(quick)
        for name, part in ON_REQUEST.items():
            if name in only:
                part(quick)
    end_ms = host_reference_ms()
    print(f"host speed at the end: {end_ms:.0f} ms for {HOST_REFERENCE_ADDS:,} Python additions ({end_ms / start_ms:.2f} x "
          f"the start's time: above 1, the host slowed during the run)")
    return 0


HOST_REFERENCE_ADDS = 3_000_000


def host_reference_ms(rounds: int = 3) -> float:
    """The fastest of `rounds` timings of a fixed pure-Python loop, ms: how fast this host runs the interpreter now
    (on this VM it doubles and halves within the hour), so that rows measured at different times can be compared."""
    best = float("inf")
    for _ in range(rounds):
        t, total = time.perf_counter(), 0
        for i in range(HOST_REFERENCE_ADDS):
            total += i
        best = min(best, time.perf_counter() - t)
    return best * 1e3
