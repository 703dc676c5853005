"""Real-bus readiness: the CAN interface is configuration. The driver and the emulated drives run unchanged on
python-can's own `virtual` backend (not the rig's segment) in the wall-clock runner, and a run on hardware
refuses the virtual rig bus in one line."""
from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid

import can
import pytest

from drivers.driver import Driver, DriverConfig
from rig.cli import DEFAULT_SCENARIO, main
from rig.launcher import RT_PRIORITY_ENV, apply_rt_priority, plan
from rig.placement import HARDWARE_COMPONENTS, hardware_services
from executors.realtime import RealtimeRunner
from core import topics
from devices import epos2 as E
from rig.scenario import BusConfig, load
from sim.drives import AxisBench
from tests.unit.drivers.test_driver_nodes import P, Commander, axis, sine


def test_a_hardware_run_refuses_the_virtual_rig_bus(capsys, tmp_path):
    assert main(["run", str(DEFAULT_SCENARIO), "--hardware", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "needs a real CAN interface in [bus]" in err and "\n" not in err
    real = tmp_path / "real.toml"
    real.write_text(DEFAULT_SCENARIO.read_text().replace('interface = "rigcan"', 'interface = "socketcan"')
                    .replace('channel = "127.0.0.1:29536"', 'channel = "can0"'))
    scn = load(real)
    assert (scn.bus.interface, scn.bus.channel) == ("socketcan", "can0")
    assert hardware_services(scn) == HARDWARE_COMPONENTS and "sim" not in HARDWARE_COMPONENTS
    # the fast-loop placement on hardware: controller and driver in one process on the real bus, no CAN hub
    assert [name for name, _ in plan(scn, hardware_services(scn))] == ["router", "recorder", "controller,driver"]
    assert [name for name, _ in plan(scn, hardware_services(scn), "split")] == ["router", "recorder", "controller", "driver"]


def test_driver_and_two_drives_on_python_cans_virtual_backend(realtime_host):
    bus = BusConfig(interface="virtual", channel=f"test-{uuid.uuid4().hex[:8]}")
    runner = RealtimeRunner("rig", None, seed=3, can_factory=lambda _channel: bus.open())
    axes = [axis(1), axis(2)]
    drv = Driver(DriverConfig(axes=axes, period_s=0.002, sensor=None))
    bench = AxisBench([1, 2], P)
    cmd = Commander(["j1", "j2"], sine(amplitude=0.1, freq=1.0, t0=0.0))
    runner.add(bench, drv, cmd)
    try:
        deadline = time.monotonic() + 15.0
        while drv.state not in ("running", "failed") and time.monotonic() < deadline:
            runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
        runner.run(until_ns=runner.clock.now_ns() + 1_000_000_000)  # 1 s of commanded motion
    finally:
        runner.finish()
    assert drv.error is None and drv.state == "running", drv.state
    for joint in ("j1", "j2"):
        peak = max(abs(m.position) for _, m in cmd.states[joint][-400:])
        assert 0.05 < peak < 0.12, (joint, peak)  # it followed the 0.1 rad sine as commanded
    assert drv.cycle > 400


def test_rt_priority_setting():
    assert apply_rt_priority({}) == ""
    with pytest.raises(ValueError, match=r"RIG_RT_PRIORITY='high': a SCHED_FIFO priority is an integer 1\.\.99"):
        apply_rt_priority({RT_PRIORITY_ENV: "high"})
    out = subprocess.run([sys.executable, "-c", "import os; from rig.launcher import apply_rt_priority as a; "
                          "n = a(); print(n); print(os.sched_getscheduler(0) == os.SCHED_FIFO)"],
                         env={**os.environ, RT_PRIORITY_ENV: "5"}, capture_output=True, text=True, check=True)
    note, is_fifo = out.stdout.split("\n")[:2]
    assert (note, is_fifo) in (("running at SCHED_FIFO priority 5", "True"),
                               ("SCHED_FIFO priority 5 refused (needs root or CAP_SYS_NICE): running at normal priority", "False"))


class _Unpluggable:
    """A python-can bus whose adapter can be pulled out: then every send and receive raises CanOperationError."""

    def __init__(self, bus):
        self.bus, self.unplugged = bus, False

    def send(self, msg, timeout=None):
        if self.unplugged:
            raise can.CanOperationError("adapter unplugged")
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        if self.unplugged:
            raise can.CanOperationError("adapter unplugged")
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()


def test_a_failed_bus_is_an_event_and_the_safe_state_and_the_drives_stop_on_their_own(realtime_host):
    """The driver's adapter fails mid-run (a hub killed, a USB adapter pulled): no exception escapes, the driver
    reports bus_lost and takes its safe state, and the drives, no longer hearing its heartbeat, fault and disable
    within their consumer time (3 heartbeat periods)."""
    bus = BusConfig(interface="virtual", channel=f"test-{uuid.uuid4().hex[:8]}")
    runner = RealtimeRunner("rig", None, seed=3, can_factory=lambda _channel: bus.open())
    drv = Driver(DriverConfig(axes=[axis(1)], period_s=0.002, sensor=None))
    bench = AxisBench([1], P)
    cmd = Commander(["j1"], sine(amplitude=0.05, freq=1.0, t0=0.0))
    events = []
    runner.subscribe(runner.key(topics.EVENTS, source="driver"), lambda k, m: events.append(m))
    runner.add(bench, drv, cmd)
    plug = drv.port.bus = _Unpluggable(drv.port.bus)
    try:
        deadline = time.monotonic() + 15.0
        while drv.state != "running" and time.monotonic() < deadline:
            runner.run(until_ns=runner.clock.now_ns() + 100_000_000)
        assert drv.state == "running"
        epos = bench.drives[1]
        assert E.sw_state(epos.statusword) == E.SW_OPERATION_ENABLED
        plug.unplugged = True
        t_pull = runner.now_ns()
        deadline = time.monotonic() + 10.0
        while runner.now_ns() - t_pull < 600_000_000 and time.monotonic() < deadline:   # 0.6 s of the model's time
            runner.run(until_ns=runner.clock.now_ns() + 50_000_000)                    # nothing raises out of it
    finally:
        runner.finish()
    lost = [e for e in events if e.code == "bus_lost"]
    assert len(lost) == 1 and lost[0].level == 2 and lost[0].stamp_ns - t_pull < 250_000_000
    assert drv.state in ("safe", "recovering") and drv.port.send_errors > 0
    assert E.sw_state(epos.statusword) != E.SW_OPERATION_ENABLED   # the drive stopped itself, the master gone
    assert epos.current == 0.0
