"""The real-time executor's processes: one OS process per component (docs/architecture.md §3), started and stopped by PID.

`service_argv` is the one definition of each process's command line; docker-compose.yml runs the same
commands (tests/test_compose.py checks it).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from core import topics
from rig.scenario import Scenario

# start order: transport first, then the recorder so it sees everything, the world, the services, the driver last
SERVICES = ("router", "canbus", "recorder", "sim", "controller", "human", "driver")
READY_TIMEOUT_S = 30.0
RT_PRIORITY_ENV = "RIG_RT_PRIORITY"


def apply_rt_priority(env=os.environ) -> str:
    """SCHED_FIFO at the priority in $RIG_RT_PRIORITY for this process and the threads it starts afterwards
    (call first). On 2 shared cores it cuts the rig's missed cycles 4-30 x (`./run bench`). Returns a note."""
    value = env.get(RT_PRIORITY_ENV, "").strip()
    if not value:
        return ""
    try:
        prio = int(value)
        if not 1 <= prio <= 99:
            raise ValueError
    except ValueError:
        raise ValueError(f"{RT_PRIORITY_ENV}={value!r}: a SCHED_FIFO priority is an integer 1..99") from None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except PermissionError:
        return f"SCHED_FIFO priority {prio} refused (needs root or CAP_SYS_NICE): running at normal priority"
    return f"running at SCHED_FIFO priority {prio}"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on now (the OS picks it)."""
    import socket
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def choose_ports(scn: Scenario, zenoh_port: int | None = None, can_port: int | None = None) -> list[str]:
    """Move the scenario's zenoh endpoint and rigcan hub to loopback ports (0: a free one); returns what changed."""
    notes = []
    if zenoh_port is not None:
        scn.zenoh_endpoint = f"tcp/127.0.0.1:{zenoh_port or free_port()}"
        notes.append(f"zenoh {scn.zenoh_endpoint}")
    if can_port is not None:
        if scn.bus.interface != "rigcan":
            raise ValueError(f"--can-port moves the rig's virtual CAN hub; this scenario's [bus] is {scn.bus.interface}")
        scn.bus.channel = f"127.0.0.1:{can_port or free_port()}"
        notes.append(f"rigcan {scn.bus.channel}")
    return notes


def service_argv(name: str, scenario: str, law: str, log: str, zenoh: str | None = None,
                 can_channel: str | None = None, listen: str | None = None, program=("rig",)) -> list[str]:
    argv = [*program, "service", name, "--scenario", scenario, "--law", law, "--log", log]
    if zenoh:
        argv += ["--zenoh", zenoh]
    if can_channel:
        argv += ["--can-channel", can_channel]
    if listen:
        argv += ["--listen", listen]
    return argv


class RigProcesses:
    """Starts the services in order (each reports READY on stdout), stops them in reverse, always."""

    def __init__(self, scn: Scenario, law: str, log: Path, services=SERVICES, env=None):
        self.scn = scn
        self.law = law
        self.log = log
        self.services = services
        self.procs: dict[str, subprocess.Popen] = {}
        self.outputs: dict[str, list[str]] = {}
        self.env = dict(os.environ, **(env or {}))
        self.env["PYTHONUNBUFFERED"] = "1"

    def __enter__(self):
        try:
            for name in self.services:
                self._start(name)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc):
        self.stop()

    def _start(self, name: str):
        argv = service_argv(name, str(self.scn.path), self.law, str(self.log), zenoh=self.scn.zenoh_endpoint,
                            can_channel=self.scn.bus.channel, program=(sys.executable, "-m", "rig"))
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=self.env)
        self.procs[name] = proc
        lines: list[str] = []
        self.outputs[name] = lines
        ready = threading.Event()

        def pump():
            for line in proc.stdout:
                lines.append(line.rstrip())
                if line.startswith("READY"):
                    ready.set()
            ready.set()
        threading.Thread(target=pump, daemon=True).start()
        if not ready.wait(READY_TIMEOUT_S) or proc.poll() is not None:
            tail = " | ".join(lines[-3:])
            raise RuntimeError(f"service {name} did not start (exit {proc.poll()}): {tail}")

    def alive(self) -> dict[str, bool]:
        return {n: p.poll() is None for n, p in self.procs.items()}

    def stop(self, timeout_s: float = 10.0):
        for name in reversed(list(self.procs)):
            p = self.procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)


def services_for(scn: Scenario) -> tuple[str, ...]:
    """The processes of a scenario on the simulated bus, in start order; an arm case has no human emulator (its
    limb and intention are the case's environment, inside sim). The deterministic executor runs the same set."""
    return tuple(n for n in SERVICES if not (scn.arm is not None and n == "human"))


HARDWARE_SERVICES = ("router", "recorder", "controller", "driver")


def hardware_services(scn: Scenario) -> tuple[str, ...]:
    """The processes for a real bus: no CAN hub, no simulated world, no human emulator (the human is real)."""
    if scn.bus.interface == "rigcan":
        raise ValueError(f"{scn.path}: a run on hardware needs a real CAN interface in [bus] (socketcan, pcan, "
                         f"kvaser, ...), not the rig's virtual 'rigcan'")
    return HARDWARE_SERVICES


def run_realtime(scn: Scenario, law: str, log: Path, progress: bool = True, services=SERVICES) -> dict:
    """Bring the rig up, run the experiment for scn.duration from the first joint state, bring it down."""
    from core.transport import ZenohTransport
    first_state = threading.Event()
    with RigProcesses(scn, law, log, services=services) as rig:
        watcher = ZenohTransport(scn.zenoh_endpoint)
        try:
            watcher.subscribe(topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axis.joint),
                              lambda k, p: first_state.set())
            deadline = time.monotonic() + 30
            while not first_state.wait(0.2):
                dead = [n for n, up in rig.alive().items() if not up]
                if dead or time.monotonic() > deadline:
                    outs = {n: rig.outputs[n][-2:] for n in (dead or rig.procs)}
                    raise RuntimeError(f"the rig did not start: stopped services {dead}; last output {outs}")
            t0 = time.monotonic()
            while (el := time.monotonic() - t0) < scn.duration:
                if progress:
                    print(f"\r  [{law}] rig running {el:5.1f} / {scn.duration:.1f} s", end="", file=sys.stderr, flush=True)
                dead = [n for n, up in rig.alive().items() if not up]
                if dead:
                    raise RuntimeError(f"service(s) {dead} stopped: {[rig.outputs[n][-2:] for n in dead]}")
                time.sleep(0.1)
            if progress:
                print(file=sys.stderr)
        finally:
            watcher.close()
    return {n: o for n, o in rig.outputs.items()}
