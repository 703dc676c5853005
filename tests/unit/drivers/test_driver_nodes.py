"""The driver with several EPOS2 nodes on one bus, every cyclic mode, and the fault injections of the emulator:
the safe state is reached within a bounded number of cycles and the driver recovers."""
from __future__ import annotations

import math

import pytest

from drivers.driver import BusLoadError, Driver, DriverConfig
from core.msgs import CommandMode
from drivers.epos2 import CYCLIC_MODES
from drivers.sequence import DeviceError
from devices import epos2 as E
from core import msgs, topics
from core.component import Component
from executors.deterministic import DeterministicExecutor
from rig.scenario import axis_from_plant
from sim.drives import AxisBench
from plants.params import WristParams

P = WristParams()


def axis(node, mode="position", **kw):
    return axis_from_plant(P, {"joint": f"j{node}", "node_id": node, "mode": mode, **kw})


class Commander(Component):
    """A controller stand-in: answers every joint state with a command from `law(joint, t, state)`."""
    name = "commander"

    def __init__(self, joints, law, start_s=0.0):
        self.joints = joints
        self.law = law
        self.start_ns = int(start_s * 1e9)
        self.states = {j: [] for j in joints}
        self.events = []

    def setup(self, ctx):
        self.ctx = ctx
        for j in self.joints:
            ctx.subscribe(ctx.key(topics.JOINT_STATE, joint=j), lambda k, m, j=j: self.on_state(j, m))
        ctx.subscribe(ctx.key(topics.EVENTS, source="driver"), lambda k, m: self.events.append((ctx.now_ns(), m)))

    def on_state(self, joint, m):
        self.states[joint].append((self.ctx.now_ns(), m))
        if self.ctx.now_ns() < self.start_ns:
            return
        cmd = self.law(joint, self.ctx.now_ns() / 1e9, m)
        if cmd is not None:
            mode, value = cmd
            field = CommandMode(mode).field
            self.ctx.publish(self.ctx.key(topics.COMMAND, joint=joint),
                             msgs.JointCommand(mode=mode, source_stamp_ns=m.stamp_ns, name=joint, **{field: value}))

    def codes(self):
        return [e.code for _, e in self.events]


def run(axes, law, seconds, period=0.001, hook=None, bench_kw=None, **cfg):
    ex = DeterministicExecutor("rig", seed=2)
    bench = AxisBench([a.node_id for a in axes], P, **(bench_kw or {}))
    drv = Driver(DriverConfig(axes=axes, period_s=period, sensor=None, **cfg))
    cmd = Commander([a.joint for a in axes], law, start_s=0.0)
    ex.add(bench, drv, cmd)
    if hook:
        hook(ex, bench, drv, cmd)
    ex.run(int(seconds * 1e9))
    if drv.error is not None:
        raise drv.error
    return ex, bench, drv, cmd


def sine(amplitude=0.2, freq=0.5, t0=0.5):
    return lambda joint, t, m: (CommandMode.POSITION, amplitude * math.sin(2 * math.pi * freq * max(t - t0, 0.0)))


def test_six_nodes_refuse_a_cycle_that_does_not_fit_the_bus():
    axes = [axis(n) for n in range(1, 7)]
    with pytest.raises(BusLoadError, match=r"1\.000 ms cycle with 6 EPOS2 nodes needs 2\d{3} us .* period >= 2\.\d+ ms"):
        Driver(DriverConfig(axes=axes, period_s=0.001, sensor=None))
    assert Driver(DriverConfig(axes=axes, period_s=0.003, sensor=None)).bus_load < 0.9


def test_six_nodes_at_one_sync_track_their_commands():
    axes = [axis(n) for n in range(1, 7)]
    ex, bench, drv, cmd = run(axes, sine(), 3.0, period=0.003)
    assert drv.state == "running" and drv.missed_cycles == 0
    stamps = [[m.stamp_ns for _, m in cmd.states[a.joint]] for a in axes]
    assert all(s == stamps[0] for s in stamps) and len(stamps[0]) > 700  # one SYNC stamp for all six joints
    for a in axes:
        t_last, last = cmd.states[a.joint][-1]
        q_want = 0.2 * math.sin(2 * math.pi * 0.5 * (last.stamp_ns / 1e9 - 0.5))
        assert abs(last.position - q_want) < 0.01
        assert abs(bench.plants[a.node_id].q - last.position) < 0.01
    load = ex.segments["can0"].load()
    assert 0.4 < load < drv.bus_load  # measured on the modelled bus, below the worst-case figure


@pytest.mark.parametrize("mode", ["current", "velocity", "profile_position", "profile_velocity", "interpolated_position"])
def test_every_cyclic_mode_moves_the_axis_as_commanded(mode):
    kind = CYCLIC_MODES[mode][3]
    laws = {CommandMode.TORQUE: lambda j, t, m: (CommandMode.TORQUE, 0.3 if t < 1.0 else -0.3),
            CommandMode.VELOCITY: lambda j, t, m: (CommandMode.VELOCITY, 0.5),
            CommandMode.POSITION: sine(0.3, 0.5, 0.5)}
    ex, bench, drv, cmd = run([axis(1, mode)], laws[kind], 2.0)
    assert drv.state == "running" and bench.drives[1].mode == E.MODES[mode]
    states = [m for _, m in cmd.states["j1"]]
    if kind == CommandMode.TORQUE:
        v = [m.velocity for m in states]
        assert max(v) > 0.5 and v[-1] < max(v) - 0.5  # accelerated by +0.3 N m, then braked by -0.3 N m
    elif kind == CommandMode.VELOCITY:
        assert abs(sum(m.velocity for m in states[-200:]) / 200 - 0.5) < 0.02
    else:
        last = states[-1]
        want = 0.3 * math.sin(2 * math.pi * 0.5 * (last.stamp_ns / 1e9 - 0.5))
        assert abs(last.position - want) < (0.03 if mode == "profile_position" else 0.01)


def _first(cmd, code, after_ns=0):
    return next(t for t, e in cmd.events if e.code == code and t >= after_ns)


def _sw_of(cmd, joint, after_ns):
    return [(t, E.sw_state(m.statusword)) for t, m in cmd.states[joint] if t >= after_ns]


def test_drive_fault_quick_stops_every_axis_within_cycles_then_recovers():
    t_fault = int(1.0e9)

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault, bench.drives[2].overcurrent)
    ex, bench, drv, cmd = run([axis(1), axis(2)], sine(0.2, 0.5, 0.3), 2.5, hook=hook, recover="auto")
    t_detect = _first(cmd, "drive_fault")
    assert (t_detect - t_fault) / 1e6 <= 3  # the TxPDO after the fault shows it: <= 3 cycles
    assert "over current" in next(e.text for _, e in cmd.events if e.code == "emcy")
    sw1 = _sw_of(cmd, "j1", t_detect)
    t_qs = next(t for t, s in sw1 if s == E.SW_QUICK_STOP_ACTIVE)
    assert (t_qs - t_detect) / 1e6 <= 3  # the healthy axis is quick-stopped within 3 cycles
    t_ready = _first(cmd, "ready", t_detect)
    assert drv.recoveries == 1 and drv.state == "running" and t_ready > t_qs
    assert bench.drives[2].state == E.SW_OPERATION_ENABLED and bench.drives[1].state == E.SW_OPERATION_ENABLED


def test_lost_node_is_detected_others_stop_and_it_is_taken_back():
    t_lost, t_back = int(1.0e9), int(1.6e9)
    drive1 = []

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_lost, bench.drives[2].stop_answering)
        ex.call_at(t_back, lambda: bench.drives[2].stop_answering(False))
        ex.call_every(1_000_000, lambda: drive1.append((ex.now_ns(), bench.drives[1].state)))
    ex, bench, drv, cmd = run([axis(1), axis(2)], sine(0.2, 0.5, 0.3), 3.0, hook=hook, recover="auto")
    t_detect = _first(cmd, "node_lost")
    assert (t_detect - t_lost) / 1e6 <= 105  # pdo_timeout_s = 0.1 s plus one cycle
    t_qs = next(t for t, s in drive1 if t >= t_detect and s == E.SW_QUICK_STOP_ACTIVE)
    assert (t_qs - t_detect) / 1e6 <= 3  # the drive that still answers is quick-stopped within 3 cycles
    assert _first(cmd, "ready", t_back) > t_back and drv.state == "running" and drv.recoveries == 1


def test_rebooted_node_is_configured_again():
    t_reset = int(1.0e9)

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_reset, bench.drives[2].power_on)
    ex, bench, drv, cmd = run([axis(1), axis(2)], sine(0.2, 0.5, 0.3), 3.0, hook=hook, recover="auto")
    assert _first(cmd, "node_rebooted") - t_reset < 0.3e9
    assert drv.state == "running" and drv.recoveries == 1
    d2 = bench.drives[2]
    assert d2.od.value(0x1A00, 0) == 3 and d2.od.value(0x1800, 2) == 1  # its PDO configuration was written again
    assert d2.od.value(0x60FB, 1) == axis(2).position_gains[0]
    assert cmd.states["j2"][-1][0] > ex.now_ns() - 5e6


def test_lone_node_in_can_passive_fault_is_reset_at_start():
    ex, bench, drv, cmd = run([axis(1)], sine(), 1.0, bench_kw={"can_passive_boot": True})
    assert drv.state == "running" and bench.drives[1].error_history[-1] == 0x8120
    assert "CAN passive mode" in next(e.text for _, e in cmd.events if e.code == "emcy")


def test_identity_mismatch_refuses_to_start_with_a_clear_error():
    with pytest.raises(DeviceError, match="node 1 is vendor 0x000000FB product 0x63200000, configured for .* product 0x63220000"):
        run([axis(1, expected_product=0x63220000)], sine(), 1.0)


def test_homing_at_boot_then_cyclic_position():
    ex, bench, drv, cmd = run([axis(1, homing_method=E.HOMING_CURRENT_NEG, home_offset_qc=20000, homing_current_ma=1500)],
                              lambda j, t, m: (CommandMode.POSITION, m.position), 8.0, boot_timeout_s=2.0)
    d = bench.drives[1]
    assert drv.state == "running" and d.statusword & E.SW_HOMED and d.mode == E.MODE_POSITION
    # home = 20000 qc from the negative end stop, position 0 there (0x2081 = 0)
    assert abs(bench.plants[1].q - (-P.link.stop_angle + 20000 / P.quadcounts_per_rad)) < 0.01
    assert abs(cmd.states["j1"][-1][1].position) < 0.005


class LateDriver(Component):
    """Adds the driver to the executor at `t_s`, as a driver process started after the drives were powered."""
    name = "late"

    def __init__(self, ex, drv, t_s):
        self.ex, self.drv, self.t_ns = ex, drv, int(t_s * 1e9)

    def setup(self, ctx):
        ctx.call_at(self.t_ns, lambda: self.ex.add(self.drv))


def test_a_power_on_boot_up_crossing_the_reset_node_is_survived():
    """The driver starts 30 us before the node's power-on boot-up: the node takes the reset just after booting,
    the driver hears that boot-up and asks for 0x1000 while the node boots again. The SDO times out; the driver
    resets the node once more, waits for its boot-up and goes on."""
    ex = DeterministicExecutor("rig", seed=2)
    bench = AxisBench([1], P)
    drv = Driver(DriverConfig(axes=[axis(1)], period_s=0.001, sensor=None))
    cmd = Commander(["j1"], sine())
    ex.add(bench, cmd, LateDriver(ex, drv, E.BOOT_TIME_S - 30e-6))
    ex.run(int(2.0e9))
    assert drv.error is None and drv.state == "running" and drv.recoveries == 0
    # one SDO timeout (0.5 s) plus one more boot (0.262 s) later than a clean start
    assert E.BOOT_TIME_S + drv.cfg.sdo_timeout_s + E.BOOT_TIME_S < drv.ready_ns / 1e9 < 1.5


def _scenario_with_axes(tmp_path, n, period):
    from rig.cli import DEFAULT_SCENARIO
    text = DEFAULT_SCENARIO.read_text().replace("period = 0.001", f"period = {period}")
    head, _, tail = text.partition("[driver.axis]")
    tail = tail[tail.index("\n["):]  # drop the single-axis table
    blocks = "".join(f'\n[[driver.axes]]\njoint = "j{k}"\nnode_id = {k}\nmode = "current"\n' for k in range(1, n + 1))
    path = tmp_path / "axes.toml"
    path.write_text(head.replace("[driver]\n", '[driver]\nsensor = ""\n') + tail + blocks)
    return path


def test_a_scenario_whose_cycle_does_not_fit_the_bus_is_refused_in_one_line(tmp_path):
    from rig.scenario import ScenarioError, load
    with pytest.raises(ScenarioError, match=r"axes\.toml: \[driver\] a 1\.000 ms cycle with 6 EPOS2 nodes needs 2\d{3} us .* period >= 2\.\d+ ms"):
        load(_scenario_with_axes(tmp_path, 6, 0.001))
    scn = load(_scenario_with_axes(tmp_path, 6, 0.003))
    assert [a.node_id for a in scn.driver.axes] == [1, 2, 3, 4, 5, 6]
    assert {a.mode for a in scn.driver.axes} == {"current"} and scn.driver.sensor is None


def test_empty_gains_keep_the_drives_own():
    seen = []

    def spy(ex, bench, drv, cmd):
        d = bench.drives[1]
        orig = d.sdo.on_request
        d.sdo.on_request = lambda cob, data, ts: (seen.append(data[0] >> 5 == 1 and int.from_bytes(data[1:3], "little")), orig(cob, data, ts))
    run([axis(1, current_gains=[], velocity_gains=[], position_gains=[])], sine(), 0.5, hook=spy)
    assert seen and not {0x60F6, 0x60F9, 0x60FB} & set(seen)
    seen.clear()
    run([axis(1)], sine(), 0.5, hook=spy)
    assert {0x60F6, 0x60FB} <= set(seen)


# fault injection on node 2 of two -> (the driver's event, cycles from the injection to detection at most, the
# state node 2 ends in: its own fault reaction, or the driver's quick stop and disable where it still listens)
FAULTS = {
    "overcurrent": (lambda d: d.overcurrent(), "drive_fault", 3, E.SW_FAULT),
    "encoder_failure": (lambda d: d.encoder_failure(), "drive_fault", 3, E.SW_FAULT),
    "bus_off_50ms": (lambda d: d.bus_off(recover_after_s=0.05), "drive_fault", 53, E.SW_FAULT),  # seen when back
    "bus_off": (lambda d: d.bus_off(), "node_lost", 105, E.SW_FAULT),
    "txpdos_dropped": (lambda d: d.drop_frames(lambda cob: cob & 0x7F == 2 and cob & 0xF80 in (0x180, 0x280)),
                       "node_lost", 105, E.SW_SWITCH_ON_DISABLED),
    "frames_delayed_0.2s": (lambda d: d.delay_frames(0.2), "node_lost", 105, E.SW_SWITCH_ON_DISABLED),
    # a hung node hears nothing, not the driver's quick stop either: its own heartbeat consumer (0x1016, the
    # driver's heartbeat) faults it, and the fault reaction takes its power stage off
    "stops_answering": (lambda d: d.stop_answering(), "node_lost", 105, E.SW_FAULT),
}


@pytest.mark.parametrize("fault", FAULTS)
def test_every_fault_injection_reaches_the_safe_state_within_bounded_cycles(fault):
    inject, event, max_cycles, node2_state = FAULTS[fault]
    t_fault = int(1.0e9)
    drive1 = []

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault, inject, bench.drives[2])
        ex.call_every(1_000_000, lambda: drive1.append((ex.now_ns(), bench.drives[1].state)))
    ex, bench, drv, cmd = run([axis(1), axis(2)], sine(0.2, 0.5, 0.3), 1.6, hook=hook, recover="never")
    t_detect = _first(cmd, event, t_fault)
    assert (t_detect - t_fault) / 1e6 <= max_cycles
    assert drv.state == "safe"
    t_stop = next(t for t, s in drive1 if t >= t_detect and s in (E.SW_QUICK_STOP_ACTIVE, E.SW_SWITCH_ON_DISABLED))
    assert (t_stop - t_detect) / 1e6 <= 3  # the healthy axis stops within 3 cycles of detection
    assert bench.drives[1].state == E.SW_SWITCH_ON_DISABLED  # and its power stage is off 0.2 s later
    assert bench.drives[2].state == node2_state


def test_a_silent_node_is_reported_lost_even_when_the_command_timeout_runs_out_first():
    """With the fault campaign's watchdogs (a 300 ms heartbeat consumer, 0.3 s of TxPDO silence) a node that stops
    answering also stops the commands: the controller answers sensor sets, and there are none. The command timeout
    (0.25 s) then runs out first; the driver names the cause, the lost node, not the symptom (it said
    command_timeout, and across processes which of the two came first depended on the heartbeat's phase)."""
    t_fault = int(1.0e9)
    safety = ("node_lost", "command_timeout", "controller_lost", "drive_fault")

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault, bench.drives[1].stop_answering)
    ex, bench, drv, cmd = run([axis(1)], sine(0.2, 0.5, 0.3), 1.6, hook=hook, recover="never", heartbeat_ms=100,
                              pdo_timeout_s=0.3)
    events = [(t, e) for t, e in cmd.events if t >= t_fault and e.code in safety]
    assert [e.code for _, e in events] == ["node_lost"], [(e.code, e.text) for _, e in events]
    t, e = events[0]
    assert 250 <= (t - t_fault) / 1e6 <= 250 + 3 and "no TxPDO for" in e.text and "no command for" in e.text
    assert drv.state == "safe"


def test_a_hung_controller_is_the_command_timeout_even_when_the_node_is_late_at_that_moment():
    """The controller in another process stops (SIGSTOP) and the commands with it; the node is late for a few cycles just when the command
    timeout runs out (its emulator stalled: the fault campaign saw it in 1 of 2 runs). The commands stopped first:
    the driver says command_timeout, not node_lost (it said node_lost whenever the node was 3 cycles late then)."""
    t_fault = int(1.0e9)
    safety = ("node_lost", "command_timeout", "controller_lost", "drive_fault")
    law = sine(0.2, 0.5, 0.3)

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault + 244_000_000, bench.drives[1].stop_answering)
        ex.call_at(t_fault + 262_000_000, bench.drives[1].stop_answering, False)
    ex, bench, drv, cmd = run([axis(1)], lambda j, t, m: None if t >= t_fault / 1e9 else law(j, t, m), 1.6, hook=hook,
                              recover="never", heartbeat_ms=100, pdo_timeout_s=0.3,
                              controller_loss_cycles=250)   # as `rig serve` sets it for a controller in another process
    events = [(t, e) for t, e in cmd.events if t >= t_fault and e.code in safety]
    assert [e.code for _, e in events] == ["command_timeout"], [(e.code, e.text) for _, e in events]
    assert 249 <= (events[0][0] - t_fault) / 1e6 <= 250 + 3   # from the last command, a cycle before the fault
    assert drv.state == "safe"


def _states(ex, bench, trace):
    ex.call_every(1_000_000, lambda: trace.append((ex.now_ns(), {n: d.state for n, d in bench.drives.items()},
                                                   {n: d.current for n, d in bench.drives.items()})))


@pytest.mark.parametrize("how", ["dies", "ends"])
def test_a_driver_that_dies_or_ends_leaves_every_drive_disabled(how):
    """The driver killed (its frames stop: no heartbeat, no PDO) or ending normally (finish: quick stop now, then its
    heartbeat stops): once the drives' consumer timeout (3 heartbeat periods, 150 ms after the driver's last
    heartbeat, which came at most one period before the end) has passed and the fault reaction has ramped down,
    every drive is in Fault with its power stage off (EMCY 0x8130), and it stays so; a drive that had kept its last
    command would hold current."""
    t_end = int(1.0e9)
    trace = []

    def hook(ex, bench, drv, cmd):
        def end():
            if how == "ends":
                drv.finish()
            drv.port.send = lambda msg: None   # the process is gone: nothing it sends reaches the bus
        ex.call_at(t_end, end)
        _states(ex, bench, trace)
    ex, bench, drv, cmd = run([axis(1), axis(2)], sine(0.2, 0.5, 0.3), 1.8, hook=hook, recover="never")
    before = [s for t, s, _ in trace if t < t_end]
    assert before and all(v == E.SW_OPERATION_ENABLED for v in before[-1].values())   # running when it ended
    after = [(t, s, i) for t, s, i in trace if t >= t_end]
    if how == "ends":   # the quick stop went out with the finish: both axes quick-stop within a cycle or two
        t_qs = next(t for t, s, _ in after if all(v in (E.SW_QUICK_STOP_ACTIVE, E.SW_FAULT_REACTION_ENABLED,
                                                         E.SW_FAULT) for v in s.values()))
        assert (t_qs - t_end) / 1e6 <= 3
    t_off = next(t for t, s, _ in after if all(v == E.SW_FAULT for v in s.values()))
    assert 100 <= (t_off - t_end) / 1e6 <= 150 + 250   # the consumer's 150 ms from the last heartbeat, the ramp
    assert all(all(v == E.SW_FAULT for v in s.values()) and all(c == 0.0 for c in i.values())
               for t, s, i in after if t >= t_off)
    assert [bench.drives[n].error_history[0] for n in (1, 2)] == [0x8130, 0x8130]   # CAN life guard: the master is gone


def test_a_device_error_while_enabling_leaves_the_axes_already_enabled_disabled():
    """Node 1 is enabled, then node 2's encoder fails before its own enabling: node 2 never reaches operation enabled
    and the driver's enabling ends in a device error, final (failed). Node 1 must not stay enabled under a failed
    driver: it quick-stops at the next SYNC and is disabled DISABLE_AFTER_S later, and the driver's status gives the
    reason. (Before, the driver went failed without its safe state, and node 1 held position, enabled, for good.)"""
    from drivers.supervisor import DISABLE_AFTER_S
    ex = DeterministicExecutor("rig", seed=2)
    bench = AxisBench([1, 2], P)
    drv = Driver(DriverConfig(axes=[axis(1), axis(2)], period_s=0.001, sensor=None))
    cmd = Commander(["j1", "j2"], lambda j, t, m: (CommandMode.POSITION, m.position))
    status = []
    cmd_setup = cmd.setup

    def setup(ctx):
        cmd_setup(ctx)
        ctx.subscribe(ctx.key(topics.DRIVER_STATUS), lambda k, m: status.append(m))
    cmd.setup = setup
    ex.add(bench, drv, cmd)
    injected, trace = [], []

    def inject():
        if not injected and drv.state == "enabling" and bench.drives[1].state == E.SW_OPERATION_ENABLED:
            injected.append(ex.now_ns())
            bench.drives[2].encoder_failure(True)
    ex.call_every(100_000, inject)
    _states(ex, bench, trace)
    ex.run(int(2.5e9))
    assert injected and drv.state == "failed" and "statusword" in str(drv.error)
    t_err = next(t for t, e in cmd.events if e.code == "device_error")
    assert [s[2] for t, s, _ in trace if t >= injected[0]] and \
        all(s[2] != E.SW_OPERATION_ENABLED for t, s, _ in trace if t >= injected[0])
    assert all(s[1] == E.SW_OPERATION_ENABLED for t, s, _ in trace if injected[0] <= t < t_err)   # enabled until then
    t_stop = next((t for t, s, _ in trace if t >= t_err and s[1] != E.SW_OPERATION_ENABLED), None)
    assert t_stop is not None, "node 1 stayed enabled under the failed driver"
    t_off = next(t for t, s, _ in trace if t >= t_err and s[1] == E.SW_SWITCH_ON_DISABLED)
    assert 0 < (t_stop - t_err) / 1e6 <= 3                                      # quick stop at the next SYNC or so
    assert DISABLE_AFTER_S * 1e3 <= (t_off - t_err) / 1e6 <= DISABLE_AFTER_S * 1e3 + 3
    assert all(s[1] == E.SW_SWITCH_ON_DISABLED and i[1] == 0.0 for t, s, i in trace if t >= t_off)   # and stays off
    last = status[-1]
    assert last.state == "failed" and last.reason.startswith("device error: node 2: statusword")


def test_a_drive_switched_off_by_another_node_puts_the_driver_in_its_safe_state():
    """Another node on the bus sends node 1's RxPDO1 with controlword 0x0000 (disable voltage): the drive leaves
    operation enabled without the driver asking; the driver sees it in the next TxPDO1, says so (drive_state) and
    takes its safe state instead of reporting 'running' to a drive that no longer obeys. (The frame itself is foreign
    traffic, tests/unit/drivers/test_foreign_traffic.py; here it is only reported, to see the statusword's watch.)"""
    import can
    t_spoof = int(1.5e9)

    def hook(ex, bench, drv, cmd):
        port = ex.can("can0", node="stranger")
        sent = []

        def after_drivers(msg):   # a few cycles, each right behind the driver's own RxPDO1, so that it wins
            if msg.arbitration_id == 0x201 and ex.now_ns() >= t_spoof and len(sent) < 10 and msg.data[:2] != bytes(2):
                sent.append(ex.now_ns())
                port.send(can.Message(arbitration_id=0x201, data=bytes(6), is_extended_id=False))
        port.on_frame(after_drivers)
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 2.0, hook=hook, recover="never",
                              foreign_traffic="report")
    t_event = _first(cmd, "drive_state", t_spoof)
    assert (t_event - t_spoof) / 1e6 <= 13
    assert drv.state == "safe" and "left operation enabled" in drv.safe_reason
    assert bench.drives[1].state == E.SW_SWITCH_ON_DISABLED


def test_the_drive_holds_software_position_limits_beyond_the_commands_and_faults_past_them():
    """0x607D: the driver writes the axis's limits plus its margin; a joint at its limit pushed past them (15 N m from
    outside, more than the drive's 5 A can hold) faults the drive itself (EMCY 0xFF09), and the driver takes its safe
    state; the drive ends with its power stage off."""
    a = axis(1)
    t_push = int(1.0e9)

    def hook(ex, bench, drv, cmd):
        plant = bench.plants[1]
        step = plant.step
        plant.step = lambda tau_m, tau_h: step(tau_m, tau_h + (15.0 if ex.now_ns() >= t_push else 0.0))
    ex, bench, drv, cmd = run([a], lambda j, t, m: (CommandMode.POSITION, a.position_max), 2.0, hook=hook, recover="never")
    d = bench.drives[1]
    assert d.od.value(0x607D, 1) == math.floor((a.position_min - a.limit_margin) * a.qc_per_rad)
    assert d.od.value(0x607D, 2) == math.ceil((a.position_max + a.limit_margin) * a.qc_per_rad)
    assert [code & 0xFFFF for code in d.error_history][:1] == [0xFF09]
    assert not d.power_stage_on and drv.state != "running"
    t_fault = next(t for t, e in cmd.events if e.code == "drive_fault")
    assert t_push < t_fault < t_push + 200_000_000


def test_a_flood_of_commands_does_not_flood_the_bus_and_the_newest_wins():
    """Twenty valid commands per cycle: at most two RxPDOs per cycle reach the bus, and the drive ends on the newest
    set-point of each cycle (the step limit per control period holds as well)."""
    from core.component import Component
    a = axis(1)

    class Flood(Component):
        name = "flood"

        def setup(self, ctx):
            self.ctx = ctx
            ctx.subscribe(ctx.key(topics.JOINT_STATE, joint="j1"), self.on_state)

        def on_state(self, key, st):
            if st.stamp_ns < int(0.5e9):
                return
            for k in range(20):   # the last one of each burst is the one that counts
                self.ctx.publish(self.ctx.key(topics.COMMAND, joint="j1"), msgs.JointCommand(
                    mode=CommandMode.POSITION, position=0.001 * k, source_stamp_ns=st.stamp_ns, name="j1"))
    rpdos = []

    def hook(ex, bench, drv, cmd):
        ex.add(Flood())
        ex.can("can0", node="count").on_frame(lambda m: rpdos.append(ex.now_ns()) if m.arbitration_id == 0x201 else None)
    ex, bench, drv, cmd = run([a], lambda j, t, m: (CommandMode.POSITION, 0.0) if t < 0.5 else None, 1.0, hook=hook)
    per_cycle = [sum(1 for t in rpdos if k * 1_000_000 <= t < (k + 1) * 1_000_000) for k in range(600, 1000)]
    assert max(per_cycle) <= 3 and sum(per_cycle) > 400     # two in the cycle, one before the next SYNC at most
    assert drv.state == "running"
    assert abs(bench.drives[1].od.value(0x2062) - round(0.019 * a.qc_per_rad)) <= 1


@pytest.mark.parametrize("period", [0.0007, 0.001, 0.00125, 0.002, 0.003, 0.01])
def test_no_watchdog_waits_past_a_second_and_a_controller_in_another_process_still_fits(period):
    """check_config refuses a watchdog longer than MAX_WATCHDOG_S (one both ways: at the bound it passes, past it
    it does not), and `rig serve`'s controller loss cycles for a controller in another process (the command
    timeout's, rounded up) pass it at every command timeout up to the bound."""
    from dataclasses import replace
    from drivers.driver import MAX_WATCHDOG_S, check_config, loss_cycles_across_processes
    base = DriverConfig(axes=[axis(1)], period_s=period, sensor=None, max_bus_load=100.0)
    for timeout in (max(2 * period, base.max_command_age_s), 0.25, 0.7, MAX_WATCHDOG_S):
        cfg = replace(base, command_timeout_s=timeout)
        cfg = replace(cfg, controller_loss_cycles=loss_cycles_across_processes(cfg))
        assert cfg.controller_loss_cycles * period >= timeout - 1e-12
        check_config(cfg)
    check_config(replace(base, pdo_timeout_s=MAX_WATCHDOG_S))
    for bad in (dict(command_timeout_s=MAX_WATCHDOG_S * 1.01), dict(pdo_timeout_s=MAX_WATCHDOG_S * 1.01),
                dict(heartbeat_ms=400, heartbeat_timeout_factor=2.6),
                dict(controller_loss_cycles=math.ceil(MAX_WATCHDOG_S / period) + 2)):
        with pytest.raises(ValueError, match="must wait at most 1 s before the safe state"):
            check_config(replace(base, **bad))
