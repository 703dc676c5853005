"""EPOS2 emulator, ATI emulator and driver in the deterministic executor: behaviour, not just that it runs."""
import math

import numpy as np
import pytest

from devices import epos2 as E
from core import msgs, topics
from core.msgs import CommandMode
from rig.assembly import build
from core.component import Component
from executors.deterministic import DeterministicExecutor
from rig.scenario import load
from tests.conftest import SCENARIO


class Tap(Component):
    """Listens to CAN and to topics; records what it sees with the time."""
    name = "tap"

    def __init__(self, keys=()):
        self.frames = []
        self.msgs = {k: [] for k in keys}

    def setup(self, ctx):
        self.ctx = ctx
        ctx.can("can0", node="tap").on_frame(lambda m: self.frames.append((ctx.now_ns(), m)))
        for k in self.msgs:
            ctx.subscribe(k, lambda key, m, k=k: self.msgs[k].append(m))


def run(seconds, law="impedance", components=("sim", "driver", "controller", "human"), keys=(), setup=None):
    scn = load(SCENARIO)
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed)
    comps = {n: build(scn, n, law) for n in components}
    tap = Tap([topics.key(scn.rig_id, t, joint="wrist", sensor="wrist_ft", source="driver") for t in keys])
    ex.add(*comps.values(), tap)
    if setup:
        setup(ex, comps)
    ex.run(int(seconds * 1e9))
    return scn, ex, comps, tap


def test_enable_sequence_statuswords_and_nmt():
    scn, ex, comps, tap = run(1.2, components=("sim", "driver"))
    node = 1
    sws = [m.data[0] | m.data[1] << 8 for _, m in tap.frames if m.arbitration_id == E.COB_TPDO1 + node]
    states = []
    for sw in sws:
        st = E.sw_state(sw)
        if not states or states[-1] != st:
            states.append(st)
    assert states[:6] == [E.SW_SWITCH_ON_DISABLED, E.SW_READY_TO_SWITCH_ON, E.SW_SWITCHED_ON, E.SW_REFRESH,
                          E.SW_MEASURE_INIT, E.SW_OPERATION_ENABLED]
    assert all(sw & E.SW_REMOTE for sw in sws)  # NMT operational
    boot = [t for t, m in tap.frames if m.arbitration_id == 0x700 + node and bytes(m.data) == b"\x00"]
    assert len(boot) == 1 and abs(boot[0] / 1e9 - E.BOOT_TIME_S) < 0.01  # boot-up ~262 ms after reset node
    hb = [t for t, m in tap.frames if m.arbitration_id == 0x700 + node and bytes(m.data) == b"\x05"]
    assert len(hb) >= 5 and np.allclose(np.diff(hb) / 1e6, scn.driver.heartbeat_ms, atol=1)
    assert comps["driver"].state == "ready"


def test_tpdo_position_matches_plant_at_sync():
    positions = []

    def hook(ex, comps):
        sim = comps["sim"]
        class SyncProbe(Component):
            name = "probe"

            def setup(self, ctx):
                ctx.can("can0", node="probe").on_frame(
                    lambda m: positions.append(("sync", sim.epos.position_qc, (sim.plant.q, sim.plant.q_dot))) if m.arbitration_id == 0x80
                    else positions.append(("tpdo", int.from_bytes(bytes(m.data[2:6]), "little", signed=True), None))
                    if m.arbitration_id == 0x181 else None)
        ex.add(SyncProbe())
    scn, ex, comps, tap = run(4.0, setup=hook)
    pairs = [(a, b) for a, b in zip(positions, positions[1:]) if a[0] == "sync" and b[0] == "tpdo"]
    assert len(pairs) > 1000
    qc_per_rad = scn.plant.quadcounts_per_rad
    moving = 0
    for (_, qc_sync, q_sync), (_, qc_pdo, _) in pairs:
        assert qc_pdo == qc_sync                       # the TxPDO carries the value sampled at SYNC
        q, q_dot = q_sync  # the drive sampled its encoder at the start of the last 1 ms physics step
        assert abs(qc_sync - q * qc_per_rad) <= 1 + abs(q_dot) * scn.plant.physics_dt * qc_per_rad
        moving += q > 0.01
    assert moving > 100


def test_gauge_to_wrench_round_trip_within_noise():
    from drivers.ati import AtiBoard
    from sim.ati import AtiNetCanOem
    ex = DeterministicExecutor(seed=3)
    applied = np.array([3.0, -2.0, 10.0, 0.3, -0.2, 0.8])
    board = AtiNetCanOem()
    board.attach(ex, ex.can("can0", node="ati"), lambda: applied)
    port = ex.can("can0", node="host")
    host = AtiBoard(port, now_ns=ex.now_ns)
    from drivers.sequence import Sequence
    seq = Sequence(ex, host.start())
    got = []
    port.on_frame(lambda m: (seq.on_frame(m), got.append(host.on_frame(m))))
    ex.run(50_000_000)
    assert seq.done and seq.error is None and host.serial == "FT40002"
    np.testing.assert_allclose(host.matrix, board.M, rtol=1e-6)
    # bias from the unloaded sensor, as the driver does at start
    for k in range(400):
        ex.call_at(ex.now_ns() + k * 1_000_000, host.poll)
    got.clear()
    applied_now = [np.zeros(6)]
    board.wrench_source = lambda: applied_now[0]
    ex.run(ex.now_ns() + 200_000_000)
    host.set_bias(np.mean([g for g in got if g is not None], axis=0))
    applied_now[0] = applied
    got.clear()
    ex.run(ex.now_ns() + 250_000_000)
    w = np.array([host.wrench(g) for g in got if g is not None])[5:]  # after the internal filter's step response
    assert len(w) > 150
    std = board.cal.noise
    err = w.mean(axis=0) - applied
    assert np.all(np.abs(err) < 4 * std / math.sqrt(len(w)) + 2 * std / math.sqrt(200))  # bias error included
    assert np.all(w.std(axis=0) < 1.5 * std) and np.all(w.std(axis=0) > 0.6 * std)


def test_bad_commands_are_counted_and_reported_never_crash():
    keys = (topics.EVENTS,)

    def hook(ex, comps):
        drv = comps["driver"]
        k = topics.key("wrist", topics.COMMAND, joint="wrist")

        def inject():
            if drv.state != "ready":
                ex.call_at(ex.now_ns() + 1_000_000, inject)
                return
            ex._transmit(k, b"\x00\x01garbage", msgs.JointCommand)  # malformed payload
            ex.publish(k, msgs.JointCommand(mode=CommandMode.POSITION, position=float("nan"), source_stamp_ns=ex.now_ns(), name="wrist"))
            ex.publish(k, msgs.JointCommand(mode=CommandMode.POSITION, position=0.0, source_stamp_ns=ex.now_ns() - 10**9, name="wrist"))
            ex.publish(k, msgs.JointCommand(mode=CommandMode.TORQUE, effort=1.0, source_stamp_ns=ex.now_ns(), name="wrist"))
        ex.call_at(500_000_000, inject)
    scn, ex, comps, tap = run(1.5, components=("sim", "driver"), keys=keys, setup=hook)
    drv = comps["driver"]
    assert drv.rejected == 2 and drv.stale == 1
    assert ex.bad_payloads == 1
    codes = [e.code for e in tap.msgs[topics.key("wrist", topics.EVENTS, source="driver")]]
    assert codes.count("command_rejected") == 2 and codes.count("command_stale") == 1
    assert drv.state == "ready"


def test_position_step_limit_and_command_timeout_quick_stop():
    def hook(ex, comps):
        k = topics.key("wrist", topics.COMMAND, joint="wrist")
        state = {"n": 0}

        def on_state(key, m):  # a runaway controller: asks for 1 rad at once, then goes silent after 100 cycles
            state["n"] += 1
            if state["n"] <= 100:
                ex.publish(k, msgs.JointCommand(mode=CommandMode.POSITION, position=1.0, source_stamp_ns=m.stamp_ns, name="wrist"))
            elif state["n"] == 101:
                state["target"] = comps["driver"].target_qc
        ex.subscribe(topics.key("wrist", topics.JOINT_STATE, joint="wrist"), on_state)
        comps["_state"] = state
    scn, ex, comps, tap = run(2.0, components=("sim", "driver"), setup=hook)
    drv, sim = comps["driver"], comps["sim"]
    assert drv.limited == 100
    step = scn.driver.axis.max_position_step
    assert comps["_state"]["target"] / scn.driver.axis.qc_per_rad == pytest.approx(100 * step, abs=2 * step)
    # the controller gone: three unanswered cycles, then the quick stop (not the 0.25 s command timeout)
    assert drv.state == "safe" and drv.safe_reason == "controller lost"
    sws = [E.sw_state(m.data[0] | m.data[1] << 8) for _, m in tap.frames if m.arbitration_id == 0x181]
    assert E.SW_QUICK_STOP_ACTIVE in sws and sws[-1] == E.SW_SWITCH_ON_DISABLED
    assert abs(sim.plant.q_dot) < 1e-3 and sim.epos.current == 0.0


def test_the_step_limit_holds_per_period_however_many_commands_come_in_it():
    """A controller (or a stranger on the bus of messages) answering each state five times, each asking for 1 rad:
    the set-point still moves at most max_position_step per control period."""
    def hook(ex, comps):
        k = topics.key("wrist", topics.COMMAND, joint="wrist")
        state = {"n": 0}

        def on_state(key, m):
            state["n"] += 1
            drv = comps["driver"]
            # 100 cycles of five commands each, then one per cycle holding where the set-point got to
            hold = drv.target_qc / drv.cfg.axes[0].qc_per_rad if drv.axes else 0.0
            for _ in range(5 if state["n"] <= 100 else 1):
                ex.publish(k, msgs.JointCommand(mode=CommandMode.POSITION, position=1.0 if state["n"] <= 100 else hold,
                                                source_stamp_ns=m.stamp_ns, name="wrist"))
        ex.subscribe(topics.key("wrist", topics.JOINT_STATE, joint="wrist"), on_state)
    scn, ex, comps, tap = run(1.2, components=("sim", "driver"), setup=hook)
    drv = comps["driver"]
    step = scn.driver.axis.max_position_step
    reached = drv.target_qc / scn.driver.axis.qc_per_rad
    assert drv.state == "running" and 95 * step <= reached <= 101 * step      # 100 periods: not 500 steps
    assert drv.limited >= 100


def test_missing_device_is_a_clear_error():
    from drivers.sequence import DeviceError
    scn = load(SCENARIO)
    scn.driver.axis.node_id = 5  # nothing answers at node 5
    with pytest.raises(DeviceError, match="no boot-up frame from CANopen node 5"):
        ex = DeterministicExecutor(seed=1)
        drv = build(scn, "driver", "impedance")
        sim = build(load(SCENARIO), "sim", "impedance")
        ex.add(sim, drv)
        ex.run(3_000_000_000)
        raise drv.error


def test_a_value_outside_the_objects_range_is_a_device_error_and_never_sent():
    """The driver's SDO client checks a value against the node's EDS (LowLimit/HighLimit) and its data type before
    sending: 26 A for the 70/10's 25 A output current limit (0x6410:2, EDS 0..25000 mA) and a position limit past
    INTEGER32 are one-line DeviceErrors with nothing on the bus; 25 A goes out as its two bytes."""
    from drivers.canopen_master import CanopenMaster
    from drivers.sequence import DeviceError

    class Port:
        sent = []

        def send(self, msg):
            self.sent.append(msg)

    master = CanopenMaster(Port(), 1, E.load_od(1))
    with pytest.raises(DeviceError, match=r"node 1: 26000 is outside the EDS's 0\.\.25000 for 0x6410:02 \(Output "
                                          r"Current Limit\)"):
        master.request_download(0x6410, 2, 26_000)
    with pytest.raises(DeviceError, match=r"-2147483649 is outside its data type's -2147483648\.\.2147483647 for 0x607D:01"):
        master.request_download(0x607D, 1, -2 ** 31 - 1)
    assert Port.sent == []
    master.request_download(0x6410, 2, 25_000)
    (frame,) = Port.sent
    assert frame.arbitration_id == 0x601 and bytes(frame.data) == bytes([0x2B, 0x10, 0x64, 0x02]) + (25_000).to_bytes(2, "little") + b"\x00\x00"
