"""The fault campaign (docs/safety.md §4): the rig in its split placement (one process per component, the CAN hub,
the router), one fault per run, and what the drive did about it, seen from outside the rig: a zenoh monitor (the
driver's events, the plant's truth with the emulated drive's statusword and current) and a CAN node on the hub (the
drive's TxPDO1 and EMCY frames, the frames of an outside master).

Each fault: kill -9 (SIGKILL) or SIGSTOP of one process, or frames from an outside CAN node. Measured: when and how
it was detected (the driver's event, or the drive's own heartbeat consumer: EMCY 0x8130), control cycles from the
detection to the drive's quick stop or fault, whether the power stage is off at the end, and for the recorder the
log lost (from the last logged message to the fault). `rig campaign` prints the table.
"""
from __future__ import annotations

import os
import signal
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can

from core import msgs, topics
from core.mcaplog import LogError, read_log
from core.progress import Progress
from core.transport import ZenohTransport
from devices import epos2 as E
from rig.launcher import RigProcesses
from rig.scenario import Scenario

PROCESSES = ("driver", "controller", "sim", "human", "recorder", "canbus", "router")
SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "SIGINT": signal.SIGINT}
PULSE_S = 0.001          # the observer's wake-up period, its own measure of the host
STALL_BEFORE_S = 0.2     # the host's stalls counted from this long before the fault


@dataclass(frozen=True)
class Fault:
    name: str
    target: str          # a process of the split placement, or "bus" for frames from an outside node
    signal: str = ""     # kill | stop | SIGINT
    frame: tuple[int, bytes] | None = None   # (COB-ID, data) an outside node sends


FAULTS = {f.name: f for f in
          [Fault(f"{how} {p}", p, signal=how) for p in PROCESSES for how in ("kill", "stop")] +
          [Fault("SIGINT driver", "driver", signal="SIGINT")] +
          [Fault("NMT stop node 1", "bus", frame=(0x000, bytes([E.NMT_STOP, 1]))),
           Fault("NMT reset node 1", "bus", frame=(0x000, bytes([E.NMT_RESET_NODE, 1]))),
           Fault("controlword 0x0000", "bus", frame=(0x201, bytes(6)))]}


@dataclass
class Outcome:
    """What one fault did (times in ms from the fault, cycles of the control period)."""
    fault: str
    detected_by: str = "-"          # the driver's event code, or "drive: EMCY 0x8130" (its heartbeat consumer)
    detect_ms: float | None = None
    safe_cycles: float | None = None   # from detection to the drive leaving operation enabled
    drive_end: str = "-"            # the drive's state at the end (statusword), or why there is none
    power_off: bool | None = None   # the emulated drive's power stage is off at the end
    log_loss_ms: float | None = None   # recorder faults: fault time minus the last logged message's
    hand_torque: float | None = None   # human faults: max |tau_human| from 0.2 s after the fault while it lasts, N m
    stall_ms: float | None = None   # the host's longest stall of the rig around the fault (`_host_stall`)
    late_commands: int = 0          # the driver's stale-command events from command_timeout_s before the fault to its
                                    # detection: the host delayed the controller, so which watchdog ran out first
                                    # (the command timeout or the lost node's) was the host's doing, not the fault's
    applied: bool = True            # False: the rig never reached running, or left it before the fault (the note
                                    # says why): the fault met no running rig, so nothing of it was measured
    note: str = ""

    def row(self) -> str:
        def f(v, fmt):
            return "-" if v is None else format(v, fmt)
        return (f"| {self.fault} | {self.detected_by} | {f(self.detect_ms, '.0f')} | {f(self.safe_cycles, '.0f')} | "
                f"{self.drive_end} | {'-' if self.power_off is None else ('yes' if self.power_off else 'NO')} | "
                f"{f(self.log_loss_ms, '.0f')} | {f(self.stall_ms, '.0f')} | {self.note} |")

    HEADER = ("| fault | detected by | detection ms | cycles to safe | drive at the end | power off | log lost ms | "
              "host stall ms | note |\n|---|---|---|---|---|---|---|---|---|")


@dataclass
class _Seen:
    events: list = field(default_factory=list)      # (stamp_ns, code, text)
    truth: list = field(default_factory=list)       # (stamp_ns, statusword, current, tau_human)
    arrivals: list = field(default_factory=list)    # (arrival_ns, stamp_ns) of the truth: how late the plant runs
    pulse: list = field(default_factory=list)       # the observer's own wake-ups, PULSE_S apart when the host lets it
    tpdo1: list = field(default_factory=list)       # (t_ns, statusword, current_ma)
    emcy: list = field(default_factory=list)        # (t_ns, code)
    bus: list = field(default_factory=list)         # (t_ns, kind, value) in bus order: "sync", "stop" (the driver's
                                                    # quick stop or disable, RxPDO1 or SDO to 0x6040), "sw" (TxPDO1)
    status: list = field(default_factory=list)      # driver state strings


class _Observer:
    """The zenoh monitor and the CAN node on the hub; both only listen (the CAN node also sends an outside master's
    frames when told)."""

    def __init__(self, scn: Scenario, security=None):
        self.seen = _Seen()
        self.lock = threading.Lock()
        self.z = ZenohTransport(scn.zenoh_endpoint, security=security)
        joint = scn.driver.axis.joint
        self.z.subscribe(topics.key(scn.rig_id, topics.EVENTS, source="*"), self._event)
        self.z.subscribe(topics.key(scn.rig_id, topics.TRUTH, joint=joint), self._truth)
        self.z.subscribe(topics.key(scn.rig_id, topics.DRIVER_STATUS), self._status)
        self.bus = can.Bus(interface="rigcan", channel=scn.bus.channel)
        self.node = scn.driver.axis.node_id
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self._pulser = threading.Thread(target=self._pulse, daemon=True)
        self._pulser.start()

    def _pulse(self):
        while not self._stop.is_set():
            self.seen.pulse.append(time.time_ns())   # one writer, appends only
            time.sleep(PULSE_S)

    def _event(self, key, payload):
        e = msgs.Event.decode(payload)
        with self.lock:
            self.seen.events.append((e.stamp_ns, e.code, e.text))

    def _truth(self, key, payload):
        t = msgs.Truth.decode(payload)
        now = time.time_ns()
        with self.lock:
            self.seen.truth.append((t.stamp_ns, t.statusword, t.motor_current, t.tau_human))
            self.seen.arrivals.append((now, t.stamp_ns))

    def _status(self, key, payload):
        with self.lock:
            self.seen.status.append(msgs.DriverStatus.decode(payload).state)

    def _read(self):
        tp1, emcy = E.COB_TPDO1 + self.node, E.COB_EMCY + self.node
        rp1, sdo = E.COB_RPDO1 + self.node, E.COB_SDO_RX + self.node
        stops = (E.CW_QUICK_STOP, E.CW_DISABLE_VOLTAGE)
        while not self._stop.is_set():
            try:
                m = self.bus.recv(0.1)
            except can.CanError:
                return   # the hub is gone
            if m is None:
                continue
            t, cob, data = int(m.timestamp * 1e9), m.arbitration_id, bytes(m.data)
            with self.lock:
                if cob == tp1 and len(data) == 8:
                    sw, _, cur = struct.unpack("<Hih", data)
                    self.seen.tpdo1.append((t, sw, cur))
                    self.seen.bus.append((t, "sw", sw))
                elif cob == E.COB_SYNC and not data:
                    self.seen.bus.append((t, "sync", 0))
                elif cob == rp1 and len(data) >= 2 and (data[0] | data[1] << 8) in stops:
                    self.seen.bus.append((t, "stop", data[0] | data[1] << 8))
                elif cob == sdo and len(data) == 8 and data[1:3] == b"\x40\x60" and (data[4] | data[5] << 8) in stops:
                    self.seen.bus.append((t, "stop", data[4] | data[5] << 8))
                elif cob == emcy and len(data) == 8:
                    self.seen.emcy.append((t, data[0] | data[1] << 8))

    def recent(self) -> list[str]:
        """The last three detections the monitor heard (why a rig is not running)."""
        with self.lock:
            return [f"{c}: {t[:90]}" for _, c, t in self.seen.events if c in DRIVER_CODES][-3:]

    def send(self, frame_id: int, data: bytes):
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self._pulser.join(2)
        self.bus.shutdown()
        self.z.close()


def _cycles_to_safe(bus, truth, t_fault: int, t_detect: int, period_ns: int) -> float | None:
    """Control cycles from the driver's quick stop (RxPDO1 or SDO) to the first TxPDO1 that shows the drive out of
    operation enabled, counted in SYNCs on the bus: the TxPDO1s answer the SYNCs in order, so the one that shows the
    stop is paired with its SYNC (the offset taken where the drive had answered every SYNC before it) and the host's
    lateness does not enter. A drive out of operation enabled at one of the 2 SYNCs after the fault, before the
    driver's stop (the fault itself disabled it: an outside master's controlword), counts from the detection, 0 where
    it was before; later and still before the stop, the pairing is off.
    Where no TxPDO shows it (a node stopped by NMT), the plant's truth in periods."""
    syncs = sws = 0
    offset = stop_sync = detect_sync = fault_sync = None   # the SYNCs sent before the detection, the fault
    for t, kind, value in bus:
        if fault_sync is None and t >= t_fault:
            fault_sync = syncs
        if detect_sync is None and t > t_detect:
            detect_sync = syncs
        if kind == "sync":
            syncs += 1
        elif kind == "sw":
            sws += 1
            if stop_sync is None:
                offset = syncs - sws if offset is None else min(offset, syncs - sws)
            if t < t_fault or _enabled(value) or offset is None:
                continue
            answered = sws + offset   # the SYNC this TxPDO1 answers
            if fault_sync < answered <= fault_sync + 2 and (stop_sync is None or answered < stop_sync):
                # the fault's own frame took effect at the next SYNC or so
                return float(max(0, answered - (syncs if detect_sync is None else detect_sync)))
            if stop_sync is not None and answered >= stop_sync - 1:   # 1: the drive took the stop at the first SYNC
                return float(answered - stop_sync + 1)                # after it (0: one SYNC it did not answer)
            break   # SYNCs the drive never heard (its process stalled, the hub dropped them): pairing is off
        elif kind == "stop" and stop_sync is None and t >= t_detect - period_ns:
            stop_sync = syncs + 1
    t_safe = next((t for t, sw, _, _ in truth if t >= t_detect and not _enabled(sw)), None)
    return None if t_safe is None else max(0.0, (t_safe - t_detect) / period_ns)


def _host_stall(seen: _Seen, target: str, t_fault: int, t_until: int, period_ns: int) -> float:
    """The host's longest stall of the rig from STALL_BEFORE_S before the fault to `t_until`, ms: the largest of the
    observer's own wake-ups late (it shares the 2 cores with the rig), the plant's truth arriving after its stamp
    (the sim's lateness, where the fault leaves it running), and the gaps in the driver's SYNCs beyond its period
    (after the fault too where the fault leaves the driver and the hub running). A row measured across a stall of
    the host measures the host, not the rig: tests/system/test_fault_campaign.py runs it again."""
    t0 = t_fault - int(STALL_BEFORE_S * 1e9)
    pulse = [t for t in seen.pulse if t0 <= t <= t_until]
    worst = max((b - a for a, b in zip(pulse, pulse[1:])), default=0) - int(PULSE_S * 1e9)
    if target != "sim":
        worst = max([worst] + [a - st for a, st in seen.arrivals if t0 <= a <= t_until])
    sync_until = t_fault if target in ("driver", "canbus") else t_until
    syncs = [t for t, kind, _ in seen.bus if kind == "sync" and t0 <= t <= sync_until]
    worst = max([worst] + [b - a - period_ns for a, b in zip(syncs, syncs[1:])])
    return max(0.0, worst / 1e6)


def _enabled(sw: int) -> bool:
    return E.sw_state(sw) == E.SW_OPERATION_ENABLED


DRIVER_CODES = ("human_lost", "controller_lost", "router_lost", "command_timeout", "node_lost", "node_rebooted",
                "bus_lost", "drive_fault", "drive_state", "foreign_nmt", "foreign_pdo", "foreign_sdo", "foreign_sync",
                "foreign_tpdo", "foreign_master")


def run_fault(scn: Scenario, fault: Fault, workdir: Path, settle_s: float = 1.0, watch_s: float = 1.5,
              law: str = "impedance") -> Outcome:
    """Bring the split rig up, let it run `settle_s` with the driver running, apply the fault, watch `watch_s`,
    bring it down (every process by PID), and say what happened."""
    out = Outcome(fault.name)
    log = workdir / f"campaign-{fault.name.replace(' ', '_')}.mcap"
    period_ns = int(scn.period * 1e9)
    with RigProcesses(scn, law, log, placement="split") as rig:
        from rig.launcher import monitor_login
        obs = _Observer(scn, monitor_login(scn))
        resumed = False
        try:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and "running" not in obs.seen.status[-1:]:
                time.sleep(0.1)
            if "running" not in obs.seen.status[-1:]:
                out.applied = False
                out.note = f"the rig did not reach running (driver states {obs.seen.status[-3:]}; {obs.recent()})"
                return out
            t_running = time.time_ns()
            time.sleep(settle_s)
            with obs.lock:
                state = obs.seen.status[-1]
            if state != "running":
                out.applied = False
                out.note = f"the driver left running before the fault ({state}; {obs.recent()})"
                return out
            t_fault = time.time_ns()
            pid = None
            if fault.signal:
                name = fault.target
                pid = rig.procs[name].pid
                os.kill(pid, SIGNALS[fault.signal])
            else:
                obs.send(*fault.frame)
            time.sleep(watch_s)
            t_resume = time.time_ns()
            if fault.signal == "stop" and fault.target in ("sim", "human", "recorder"):
                os.kill(pid, signal.SIGCONT)   # what it does once it runs again: its drive, its hand, its log
                resumed = True
                time.sleep(1.0)
            # the end state is the drive's now, not a late process's old news: wait (3 s at most) for the plant's
            # truth, or the bus's TxPDO1, stamped after the watch (neither comes from a killed sim: no wait)
            t_end = time.time_ns() - 50_000_000
            deadline = time.monotonic() + (0.0 if (fault.target, fault.signal) == ("sim", "kill") else 3.0)
            while time.monotonic() < deadline:
                with obs.lock:
                    last = max([r[0] for r in obs.seen.truth[-1:]] + [r[0] for r in obs.seen.tpdo1[-1:]] + [0])
                if last >= t_end:
                    break
                time.sleep(0.05)
            s = obs.seen
            with obs.lock:
                events = [e for e in s.events if e[0] >= t_fault and e[1] in DRIVER_CODES
                          and (e[1] == "human_lost") == (fault.target == "human")]
                detections = [e for e in s.events
                              if e[1] in DRIVER_CODES and e[1] != "human_lost" and e[0] >= t_running]
                others = [f"{e[1]} at {(e[0] - t_fault) / 1e6:.0f} ms: {e[2][:80]}" for e in detections
                          if e[0] >= t_fault]
                before = [e for e in detections if e[0] < t_fault]
                emcy = [e for e in s.emcy if e[0] >= t_fault]
                truth = list(s.truth)
                tpdo = list(s.tpdo1)
                bus_all = list(s.bus)
                bus = [b for b in bus_all if b[0] >= t_fault]
        finally:
            try:
                obs.close()
            finally:
                if fault.signal == "stop" and not resumed and rig.procs[fault.target].poll() is None:
                    os.kill(rig.procs[fault.target].pid, signal.SIGCONT)
    if before:   # it went safe after its last status said running: what follows is not the fault's doing
        out.applied = False
        out.note = (f"the driver left running before the fault ({before[0][1]} {(t_fault - before[0][0]) / 1e6:.0f} ms "
                    f"before it: {before[0][2][:80]})")
        return out
    drive_dies = fault.target == "driver"
    t_stop_bus = next((t for t, kind, _ in bus if kind == "stop"), None)   # the driver's reaction on the wire
    if events and not (drive_dies and emcy and emcy[0][0] < events[0][0]):
        t_detect, out.detected_by = events[0][0], events[0][1]
    elif emcy and not (t_stop_bus is not None and t_stop_bus < emcy[0][0]):
        t_detect, out.detected_by = emcy[0][0], f"drive: EMCY 0x{emcy[0][1]:04X}"
    elif t_stop_bus is not None:   # zenoh is down: the driver's quick stop on the bus is what shows its detection
        t_detect, out.detected_by = t_stop_bus, "driver (its quick stop on the bus)"
    else:
        t_detect = None
    if t_detect is not None:
        out.detect_ms = (t_detect - t_fault) / 1e6
        if out.detected_by.startswith("drive:"):
            out.safe_cycles = 0.0   # the drive's own fault reaction starts with its EMCY
        else:
            out.safe_cycles = _cycles_to_safe(bus_all, truth, t_fault, t_detect, period_ns)
    t_until = t_fault + int(watch_s * 1e9) if t_detect is None else \
        t_detect + int(((out.safe_cycles or 0.0) + 2) * period_ns)
    with obs.lock:
        out.stall_ms = _host_stall(s, fault.target, t_fault, t_until, period_ns)
        t_from = t_fault - int(scn.driver.command_timeout_s * 1e9)
        out.late_commands = sum(1 for e in s.events if e[1] == "command_stale"
                                and t_from <= e[0] <= (t_detect if t_detect is not None else t_until))
    if fault.target == "sim" and fault.signal == "kill":
        out.drive_end, out.power_off = "gone with the sim (a power loss)", None
    else:
        end = [r for r in truth if r[0] >= t_fault]
        fresh_truth = bool(end) and (not tpdo or end[-1][0] >= tpdo[-1][0] - 100_000_000)
        if end and fresh_truth:
            _, sw, cur, tau_h = end[-1]
            out.drive_end = f"0x{sw:04X} ({E.SW_NAMES.get(E.sw_state(sw), '?')})"
            out.power_off = not _enabled(sw) and E.sw_state(sw) != E.SW_QUICK_STOP_ACTIVE and cur == 0.0
            if fault.target == "human":
                t_from = t_detect + 2 * period_ns if t_detect is not None else t_fault + 500_000_000
                window = [abs(r[3]) for r in end if t_from <= r[0] <= t_resume]
                out.hand_torque = max(window) if window else None
                out.note = (f"hand torque once released: max {out.hand_torque:.3g} N m over {len(window)} samples"
                            if window else "no truth")
        elif tpdo and tpdo[-1][0] >= t_fault:
            _, sw, cur = tpdo[-1]
            out.drive_end = f"0x{sw:04X} ({E.SW_NAMES.get(E.sw_state(sw), '?')}, on the bus)"
            out.power_off = not _enabled(sw) and cur == 0
    if fault.target in ("human", "recorder") and others:
        out.note += f"; the driver: {others[:2]}"
    if fault.target == "recorder" and fault.signal == "kill":
        try:
            messages, _ = read_log(log)
            last = max(m.log_time for m in messages)
            out.log_loss_ms = max(0.0, (t_fault - last) / 1e6)
        except (LogError, OSError, ValueError) as exc:
            out.note = f"log unreadable: {exc}"
    return out


def campaign_scenario(path: Path, workdir: Path, zenoh_port: int = 0, can_port: int = 0,
                      security: str | None = None) -> Scenario:
    """The campaign's rig: the scenario in a copy at a 2 ms control period (the split placement's 7 processes keep
    it on 2 cores; each process reads the file), a 100 ms heartbeat and a 0.3 s TxPDO timeout, 600 s long so that the fault, not the
    experiment's end, stops it; on free ports unless given."""
    import re
    from rig.launcher import choose_ports
    from rig.scenario import load
    text = Path(path).read_text()
    text = re.sub(r"(?m)^period = [0-9.e-]+", "period = 0.002", text, count=1)
    text = re.sub(r"(?m)^duration = [0-9.e-]+", "duration = 600.0", text, count=1)
    # a 100 ms heartbeat (the drive faults 300 ms after its master's last) and 0.3 s of TxPDO silence for a lost
    # node: this VM stalls 7 processes for up to ~0.25 s (docs/reference/control.md §1.8), which at 50 ms and 0.1 s
    # faults the drive or loses the node before any fault is injected
    text = re.sub(r"(?m)^\[driver\]\s*$", "[driver]\nheartbeat_ms = 100\npdo_timeout_s = 0.3", text, count=1)
    copy = workdir / "campaign.toml"
    copy.write_text(text)
    for f in Path(path).parent.glob("*.csv"):   # a scripted person's file beside it
        (workdir / f.name).write_bytes(f.read_bytes())
    scn = load(copy)
    choose_ports(scn, zenoh_port, can_port)
    scn.security = security
    return scn


def run_campaign(scn: Scenario, names, workdir: Path, progress=True) -> list[Outcome]:
    results = []
    line = Progress(enabled=progress, every_s=0.0)   # a fault takes seconds: each one a line in a file
    for i, name in enumerate(names, 1):
        line.show(f"  campaign {i}/{len(names)}: {name}")
        results.append(run_fault(scn, FAULTS[name], workdir))
    line.done()
    return results
