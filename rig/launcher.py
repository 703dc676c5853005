"""The real-time executor's processes, as the placement groups the components (rig/placement.py), started and stopped by PID.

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
from core.progress import Progress, pace
from rig.placement import services_for, spin_refusal
from rig.scenario import Scenario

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


CPUS_ENV = "RIG_CPUS"


def apply_cpu_affinity(env=os.environ) -> str:
    """Pin this process to the CPUs in $RIG_CPUS ("1" or "0,2-3"; call first). Returns a note."""
    value = env.get(CPUS_ENV, "").strip()
    if not value:
        return ""
    cpus = set()
    try:
        for part in value.split(","):
            lo, _, hi = part.partition("-")
            cpus.update(range(int(lo), int(hi or lo) + 1))
        os.sched_setaffinity(0, cpus)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{CPUS_ENV}={value!r}: CPUs as 0,2-3 of the {os.cpu_count()} here ({exc})") from None
    return f"pinned to CPU(s) {sorted(cpus)}"


def pinning(plan_names: list[str]) -> dict[str, str]:
    """`--pin`: the control loop's process (the one with the driver) alone on the last CPU, the others on the rest."""
    n = os.cpu_count() or 1
    if n < 2:
        return {}
    loop = next((p for p in plan_names if "driver" in p.split(",")), None)
    rest = f"0-{n - 2}" if n > 2 else "0"
    return {p: (str(n - 1) if p == loop else rest) for p in plan_names}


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
                 can_channel: str | None = None, listen: str | None = None, batch_s: float = 0.0,
                 lockstep: str | None = None, security: str | None = None, program=("rig",)) -> list[str]:
    """The command line of one process: `name` is router, canbus or the comma-separated components it hosts."""
    argv = [*program, "service", name, "--scenario", scenario, "--law", law, "--log", log]
    if zenoh:
        argv += ["--zenoh", zenoh]
    if can_channel:
        argv += ["--can-channel", can_channel]
    if listen:
        argv += ["--listen", listen]
    if batch_s:
        argv += ["--batch", f"{batch_s:g}"]
    if lockstep:
        argv += ["--lockstep", lockstep]
    if security:
        argv += ["--security", security]
    return argv


def compose_service_name(process: str) -> str:
    """The docker compose service of a process of `plan` (compose names take no commas)."""
    return process.replace(",", "-")


def plan(scn: Scenario, components: tuple[str, ...] | None = None, placement: str | None = None) -> list[tuple[str, float]]:
    """The processes of a run in start order, as (service name for `rig service`, batch period): the router, the CAN
    hub when the placement splits the virtual bus, then the component processes (rig/placement.py)."""
    from rig.placement import needs_hub, processes
    procs = processes(components or services_for(scn), scn.realtime, placement)
    out = [("router", 0.0)]
    if scn.bus.interface == "rigcan" and needs_hub(procs):
        out.append(("canbus", 0.0))
    return out + [(",".join(p.components), p.batch_s) for p in procs]


def start_waves(names: list[str]) -> list[list[str]]:
    """The processes of a plan (in its order) as waves started together, each wave once the one before is READY:
    the router (everyone connects to it); the CAN hub and the recorder (the sim connects to the hub, and the log
    must be listening before anyone publishes); every other process but the driver's; the driver's, which starts
    the cycle once everything it talks to is up. Starting a wave's processes together halves the bring-up on 2
    cores (their imports overlap), where one after the other took ~4 s for the split placement."""
    def wave(name: str) -> int:
        parts = name.split(",")
        if name == "router":
            return 0
        if "driver" in parts:
            return 3
        return 1 if name == "canbus" or "recorder" in parts else 2
    return [w for w in ([n for n in names if wave(n) == k] for k in range(4)) if w]


class RigProcesses:
    """Starts the services in waves (`start_waves`; each process reports READY on stdout), stops them one by one in
    reverse plan order, always."""

    def __init__(self, scn: Scenario, law: str, log: Path, components: tuple[str, ...] | None = None,
                 placement: str | None = None, env=None, pin: bool = False):
        self.scn = scn
        self.law = law
        self.log = log
        self.plan = plan(scn, components, placement)
        self.cpus = pinning([n for n, _ in self.plan]) if pin else {}
        self.procs: dict[str, subprocess.Popen] = {}
        self.outputs: dict[str, list[str]] = {}
        self.env = dict(os.environ, **(env or {}))
        self.env["PYTHONUNBUFFERED"] = "1"
        refusal = spin_refusal(scn.realtime, scn.path, fifo=bool(self.env.get(RT_PRIORITY_ENV, "").strip()))
        if refusal:
            raise RuntimeError(refusal)

    def __enter__(self):
        batch = dict(self.plan)
        try:
            for wave in start_waves([n for n, _ in self.plan]):
                ready = [self._start(name, batch[name]) for name in wave]
                for name, event in zip(wave, ready):
                    self._await(name, event)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc):
        self.stop()

    def _start(self, name: str, batch_s: float = 0.0) -> threading.Event:
        """Spawn the service `name`; the event is set at its READY line (or when its output ends)."""
        argv = service_argv(name, str(self.scn.path), self.law, str(self.log), zenoh=self.scn.zenoh_endpoint,
                            can_channel=self.scn.bus.channel, batch_s=batch_s, security=self.scn.security,
                            program=(sys.executable, "-m", "rig"))
        env = dict(self.env, **({CPUS_ENV: self.cpus[name]} if name in self.cpus else {}))
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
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
        return ready

    def _await(self, name: str, ready: threading.Event) -> None:
        """Wait for `name`'s READY line; one line naming it, its exit status and its last output if it never comes."""
        proc, lines = self.procs[name], self.outputs[name]
        if not ready.wait(READY_TIMEOUT_S) or proc.poll() is not None:
            tail = " | ".join(lines[-3:])
            raise RuntimeError(f"service {name} did not start (exit {proc.poll()}): {tail}")

    def process_of(self, component: str) -> str:
        """The name of the process that hosts `component`."""
        return next(n for n in self.procs if component in n.split(","))

    def alive(self) -> dict[str, bool]:
        return {n: p.poll() is None for n, p in self.procs.items()}

    def stop(self, timeout_s: float = 10.0):
        for name in reversed(list(self.procs)):
            p = self.procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)   # a stopped (SIGSTOP) process takes its SIGINT only once resumed
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)


def monitor_login(scn: Scenario):
    """The launcher's and the bench's zenoh login with the scenario's credentials (None without)."""
    if not scn.security:
        return None
    from rig.security import session
    return session(scn.security, "monitor", scn.rig_id)


HUNG_S = 1.0   # a process whose executor stats (10 Hz) stay away this long is hung: the run fails


def run_realtime(scn: Scenario, law: str, log: Path, progress: bool = True, components=None, placement=None,
                 pin: bool = False) -> dict:
    """Bring the rig up, run the experiment for scn.duration from the first joint state, bring it down."""
    from core.transport import ZenohTransport
    first_state = threading.Event()
    reported: dict[str, float] = {}   # process -> when its executor stats last came (every process sends them at 10 Hz)
    with RigProcesses(scn, law, log, components=components, placement=placement, pin=pin) as rig:
        watcher = ZenohTransport(scn.zenoh_endpoint, security=monitor_login(scn))
        try:
            watcher.subscribe_keys([topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axis.joint)],
                                   topics.batches(scn.rig_id), lambda k, p: first_state.set())
            watcher.subscribe(topics.key(scn.rig_id, topics.EXECUTOR, process="*"),
                              lambda k, p: reported.__setitem__(k.rsplit("/", 1)[1], time.monotonic()))
            deadline = time.monotonic() + 30
            while not first_state.wait(0.2):
                dead = [n for n, up in rig.alive().items() if not up]
                if dead or time.monotonic() > deadline:
                    outs = {n: rig.outputs[n][-2:] for n in (dead or rig.procs)}
                    raise RuntimeError(f"the rig did not start: stopped services {dead}; last output {outs}")
            t0 = time.monotonic()
            line = Progress(enabled=progress)
            while (el := time.monotonic() - t0) < scn.duration:
                line.show(f"  [{law}] rig running {el:5.1f} / {scn.duration:.1f} s")
                dead = [n for n, up in rig.alive().items() if not up]
                if dead:
                    raise RuntimeError(f"service(s) {dead} stopped: {[rig.outputs[n][-2:] for n in dead]}")
                now = time.monotonic()
                hung = sorted(n for n, t in reported.items() if now - t > HUNG_S)
                if hung:
                    raise RuntimeError(f"service(s) {hung} alive but silent for more than {HUNG_S} s (hung or "
                                       f"stopped): the run is not valid")
                time.sleep(0.1)
            line.done()
        finally:
            watcher.close()
    return {n: o for n, o in rig.outputs.items()}


def run_lockstep(scn: Scenario, law: str, log: Path, progress: bool = True, placement: str = "split"):
    """The components in their own processes (one per component by default), advanced by this process on one
    virtual clock (executors/lockstep.py); the schedule and the payloads are the deterministic executor's."""
    import shutil
    import tempfile
    from executors.lockstep import LockstepCoordinator
    from rig.assembly import DETERMINISTIC_ORDER, boot_margin_s
    from rig.placement import processes
    components = services_for(scn)
    tmp = tempfile.mkdtemp(prefix="rig-lockstep-")   # mode 0700: only this user reaches the socket
    path = str(Path(tmp) / "clock.sock")
    co = LockstepCoordinator(path, scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate, latency=scn.latency.message)
    procs: list[tuple[str, subprocess.Popen]] = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        for p in processes(components, scn.realtime, placement):
            argv = service_argv(",".join(p.components), str(scn.path), law, str(log), lockstep=path,
                                program=(sys.executable, "-m", "rig"))
            procs.append((p.name, subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                                   env=env)))
        co.accept(len(procs), timeout_s=READY_TIMEOUT_S)
        co.setup([n for n in DETERMINISTIC_ORDER if n in components])
        t_total = scn.duration + boot_margin_s

        line = Progress(enabled=progress)
        wall = time.perf_counter()
        co.run(int(t_total * 1e9),
               progress=(lambda t_ns: line.show(f"  [{law}] lockstep {t_ns / 1e9:5.1f} / {t_total:.1f} s simulated  "
                                                f"{pace(t_ns / 1e9, t_total, time.perf_counter() - wall)}"))
               if progress else None)
        co.wall_s = time.perf_counter() - wall
        line.done()
    finally:
        try:
            co.finish()
        finally:
            failed = []
            for name, proc in procs:
                try:
                    out, _ = proc.communicate(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    out, _ = proc.communicate(timeout=5)
                if proc.returncode not in (0, None):
                    failed.append(f"{name} (exit {proc.returncode}): {' | '.join(out.strip().splitlines()[-3:])}")
            shutil.rmtree(tmp, ignore_errors=True)
    if failed:
        raise RuntimeError(f"lockstep process(es) failed: {'; '.join(failed)}")
    return co
