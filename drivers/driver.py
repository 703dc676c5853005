"""The driver: the only component that talks CAN. CANopen master of one or more EPOS2 nodes, ATI driver, SYNC
producer, safety limits and watchdogs. Publishes joint states and the wrench in SI units; applies joint commands.

Per control period k (all on the same bus, queued in this order, sent by arbitration):
  READ_SG to the ATI; SYNC -> every EPOS2 applies the RxPDOs received during cycle k-1 and samples its TxPDOs;
  per node TxPDO1 (statusword, position, current) and TxPDO2 (velocity, mode), the two READ_SG replies ->
  one JointState per joint and the Wrench, stamped with the SYNC time; the controller's commands for cycle k ->
  validated, limited -> RxPDO1 (controlword + the mode's set-point, drivers.epos2.CYCLIC_MODES), applied at SYNC k+1.

The cycle's worst-case bus time is computed at construction and a cycle that does not fit is refused
(BusLoadError). Faults: a drive in Fault, a lost node (heartbeat or TxPDO silence) or a node that reboots puts
every axis in the safe state (quick stop, then disable); with `recover`, the driver then fault-resets,
re-boots the node when its boot-up frame comes, re-enables and waits for the controller to re-arm.

The driver is the lifecycle (DriverState) and the wiring of its parts: the axes (drivers/epos2.py), the cycle's
bookkeeping (drivers/cycle.py), the safety supervisor (drivers/supervisor.py: which commands pass, when to take the
safe state, the safe state itself) and the F/T pipeline (drivers/ft_pipeline.py).

The same code runs against a real bus: the CAN channel is configuration (rigcan, socketcan, pcan, ...).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field


from core import msgs, topics
from devices import epos2 as E
from drivers.cycle import CycleClock
from drivers.epos2 import Axis, AxisConfig, CycleInputs, cycle_bus_time
from drivers.ft import FtConfig
from drivers.ft_pipeline import FtPipeline
from drivers.sequence import Sequence, Wait
from drivers.supervisor import DISABLE_AFTER_S, SILENT_CYCLES, SafetySupervisor, foreign_frame

__all__ = ["AxisConfig", "BusLoadError", "Driver", "DriverConfig", "check_bus_load", "check_config"]
from core.component import Component
from core.conventions import CONTROL_PERIOD_S


class DriverState(str, enum.Enum):
    """The driver's lifecycle (as ros2_control's explicit lifecycle): booting -> configuring -> enabling ->
    [biasing] -> [homing] -> ready -> running; any fault -> safe -> [recovering -> ready]; failed is final.
    A `str` enum: it compares equal to its name and travels as that text in DriverStatus."""
    BOOTING = "booting"          # reset the nodes, wait for their boot-up frames
    CONFIGURING = "configuring"  # identify, map the PDOs, write limits and gains, NMT start
    ENABLING = "enabling"        # CiA 402 to operation enabled, holding the present position
    BIASING = "biasing"          # the F/T sensor's bias from unloaded readings
    HOMING = "homing"            # the homing method, when configured
    READY = "ready"              # cycling and publishing; waiting for the controller's first command
    RUNNING = "running"          # commands are applied
    SAFE = "safe"                # quick stop, then disable: a fault, a lost node, a stale or missing command
    RECOVERING = "recovering"    # fault reset, re-boot of a node, re-enable
    FAILED = "failed"            # a device error the driver cannot recover from

    def __str__(self) -> str:
        return self.value


EXPLAINED = frozenset({DriverState.SAFE, DriverState.RECOVERING, DriverState.FAILED})   # DriverStatus gives the reason
PUBLISHING = frozenset({DriverState.READY, DriverState.RUNNING, DriverState.SAFE})   # sensor sets go out
COMMANDABLE = frozenset({DriverState.READY, DriverState.RUNNING})                    # commands are taken
WATCHED = frozenset({DriverState.READY, DriverState.RUNNING, DriverState.ENABLING, DriverState.BIASING,
                     DriverState.HOMING})                                              # nodes are supervised
SETTING_UP = frozenset({DriverState.BOOTING, DriverState.CONFIGURING, DriverState.FAILED})  # a boot-up is expected


MAX_RPDOS_PER_CYCLE = 2   # per axis: the answer to the cycle's state and one correction; the newest of any more goes
RPDO_DEADLINE_S = 200e-6  # out this long before the next SYNC (an 8-byte frame at 1 Mbit/s takes up to 135 us)
RECOVERY_POLICIES = ("acknowledge", "auto", "never")
MAX_WATCHDOG_S = 1.0      # the longest wait any watchdog may have before the safe state (the command timeout, the
                          # TxPDO timeout, the heartbeat consumers both ways): 4-7 x the defaults (0.25, 0.1, 0.15 s);
                          # a watchdog of minutes is one switched off in all but name, so it is refused, not taken
MAX_ARMING_S = 60.0       # enabled and never commanded: disabled after at most this
FOREIGN_REACTIONS = ("safe", "report")


@dataclass
class DriverConfig:
    axes: list[AxisConfig] = field(default_factory=lambda: [AxisConfig()])
    channel: str = "can0"
    period_s: float = CONTROL_PERIOD_S
    bitrate: int = 1_000_000
    max_bus_load: float = 0.9         # refuse a cycle whose worst-case bus time exceeds this share of the period
    record_bus: bool = True           # every frame on the bus (the driver's own too) on can/<channel>/frames
    sensor: str | None = "wrist_ft"   # None: no ATI board on this bus
    heartbeat_ms: int = 50               # producer heartbeat the driver sets on each node (0x1017), and its own
    master_node_id: int = 127            # the driver's heartbeat (0x700 + id) every drive watches (0x1016): a
                                         # driver that dies, hangs or ends leaves the drives to fault and disable
    heartbeat_timeout_factor: float = 3.0  # a node silent this many heartbeat periods is lost
    pdo_timeout_s: float = 0.1        # an axis whose TxPDO1 stays away this long (over >= 3 SYNCs) is lost
    command_timeout_s: float = 0.25   # once armed: no valid command for this long -> quick stop (this VM class
                                      # stalls processes for up to ~0.25 s: docs/reference/control.md §1.8)
    controller_loss_cycles: int = 3   # once running: this many control cycles in a row with no valid command -> safe
                                      # state (the controller is gone; command_timeout_s is the backstop)
    max_command_age_s: float = 0.02   # a command answering older state is stale and rejected
    arming_timeout_s: float = 10.0    # enabled but never commanded for this long -> disable
    recover: str = "acknowledge"      # after a drive fault, a lost or rebooted node: "acknowledge" (fault reset /
                                      # re-boot, re-enable on an operator's driver/acknowledge), "auto" (by itself after
                                      # recovery_delay_s), "never"; foreign traffic and a lost controller: never "auto"
    foreign_traffic: str = "safe"     # NMT, SYNC, SDO or RxPDO from another master, a TxPDO surplus: "safe" (the safe
                                      # state) or "report" (an event only, said at start)
    recovery_delay_s: float = 0.3        # s between the safe state and the fault reset
    boot_timeout_s: float = 2.0          # s to wait for a node's boot-up frame
    sdo_timeout_s: float = 0.5        # per SDO exchange; > the ~0.25 s process stalls of this VM class (canopen: 0.3 s)
    status_period_s: float = 0.5         # s between driver/status messages
    eds: str | None = None            # EDS/DCF for every node without its own AxisConfig.eds
    ft: FtConfig = field(default_factory=FtConfig)  # the F/T sensor on this bus (when `sensor` is set)

    @property
    def axis(self) -> AxisConfig:
        """The first axis (the wrist rig has one)."""
        return self.axes[0]

    @axis.setter
    def axis(self, value: AxisConfig) -> None:
        self.axes[0:1] = [value]


class BusLoadError(ValueError):
    """The chosen control cycle does not fit the CAN bus."""


def check_bus_load(cfg: DriverConfig) -> float:
    """Worst-case bus load of one cycle; raises BusLoadError with the numbers when it exceeds cfg.max_bus_load."""
    t_bus = cycle_bus_time(cfg.axes, cfg.ft.exchange if cfg.sensor else (), cfg.bitrate, cfg.heartbeat_ms, cfg.period_s)
    load = t_bus / cfg.period_s
    if load > cfg.max_bus_load:
        n = len(cfg.axes)
        raise BusLoadError(
            f"driver: a {cfg.period_s * 1e3:.3f} ms cycle with {n} EPOS2 node{'s' * (n > 1)}"
            f"{' and the ATI board' if cfg.sensor else ''} needs {t_bus * 1e6:.0f} us of bus time at "
            f"{cfg.bitrate / 1e3:.0f} kbit/s (worst-case stuffing): {load:.0%} of the cycle, above the "
            f"{cfg.max_bus_load:.0%} limit. Choose period >= {t_bus / cfg.max_bus_load * 1e3:.3f} ms, fewer nodes or a faster bus.")
    return load


def check_config(cfg: DriverConfig) -> float:
    """What the driver refuses to start with (ValueError, one line): joints or node ids twice, a master node id
    outside 1..127 or a drive's, an unknown recovery policy or reaction to foreign traffic, the interpolated position
    mode off whole milliseconds, a status period under 1 ms, command windows shorter than the cycle, a cycle that does
    not fit the bus, a watchdog longer than MAX_WATCHDOG_S; returns the cycle's worst-case bus load."""
    joints = [a.joint for a in cfg.axes]
    nodes = [a.node_id for a in cfg.axes]
    if len(set(joints)) != len(joints) or len(set(nodes)) != len(nodes):
        raise ValueError(f"driver: joints {joints} and node ids {nodes} must be unique")
    if any(a.mode == "interpolated_position" for a in cfg.axes) and \
            abs(cfg.period_s * 1e3 - round(cfg.period_s * 1e3)) > 1e-9:
        raise ValueError("driver: the interpolated position mode needs a period of whole milliseconds")
    if not 1 <= cfg.master_node_id <= 127 or cfg.master_node_id in nodes:
        raise ValueError(f"driver: master_node_id {cfg.master_node_id} must be 1..127 and not a drive's node id {nodes}")
    if cfg.recover not in RECOVERY_POLICIES:
        raise ValueError(f"driver: recover {cfg.recover!r} is not one of {', '.join(RECOVERY_POLICIES)}")
    if cfg.foreign_traffic not in FOREIGN_REACTIONS:
        raise ValueError(f"driver: foreign_traffic {cfg.foreign_traffic!r} is not one of {', '.join(FOREIGN_REACTIONS)}")
    if not cfg.status_period_s >= 1e-3:
        raise ValueError(f"driver: status_period_s must be at least 1 ms, got {cfg.status_period_s!r}")
    # a command answers the state of the cycle before: shorter windows refuse every command, and the drive stays safe
    if not (cfg.command_timeout_s >= 2 * cfg.period_s and cfg.max_command_age_s >= cfg.period_s):
        raise ValueError(f"driver: command_timeout_s must be at least 2 control periods and max_command_age_s one "
                         f"({2 * cfg.period_s * 1e3:g} and {cfg.period_s * 1e3:g} ms), got {cfg.command_timeout_s!r} "
                         f"and {cfg.max_command_age_s!r} s")
    waits = (("command_timeout_s", cfg.command_timeout_s, 0.0), ("pdo_timeout_s", cfg.pdo_timeout_s, 0.0),
             ("heartbeat_ms x heartbeat_timeout_factor", cfg.heartbeat_ms * cfg.heartbeat_timeout_factor / 1e3, 0.0),
             # one period over: `rig serve` rounds the command timeout's cycles up (loss_cycles_across_processes)
             ("controller_loss_cycles x the period", cfg.controller_loss_cycles * cfg.period_s, cfg.period_s + 1e-9))
    for name, wait, slack in waits:
        if not wait <= MAX_WATCHDOG_S + slack:
            raise ValueError(f"driver: {name} must wait at most {MAX_WATCHDOG_S:g} s before the safe state (a longer "
                             f"watchdog is one switched off), got {wait:g} s")
    if not cfg.max_command_age_s <= cfg.command_timeout_s:
        raise ValueError(f"driver: max_command_age_s must be at most command_timeout_s ({cfg.command_timeout_s:g} s): "
                         f"an older command would keep a timed-out drive moving, got {cfg.max_command_age_s!r} s")
    for a in cfg.axes:   # a window wider than the whole travel never trips: the drive's following-error fault off
        travel_qc = (a.position_max - a.position_min + 2 * a.limit_margin) * a.qc_per_rad
        if not a.max_following_error < travel_qc:
            raise ValueError(f"driver: axis {a.joint!r} max_following_error {a.max_following_error} qc must be below "
                             f"the joint's travel, {travel_qc:.0f} qc ({a.position_min:g}..{a.position_max:g} rad and "
                             f"the limit margins): a wider window never trips")
    if not cfg.arming_timeout_s <= MAX_ARMING_S:
        raise ValueError(f"driver: arming_timeout_s must be at most {MAX_ARMING_S:g} s (enabled, never commanded), "
                         f"got {cfg.arming_timeout_s!r} s")
    return check_bus_load(cfg)


def loss_cycles_across_processes(cfg: DriverConfig) -> int:
    """controller_loss_cycles for a controller in another process, on the wall clock: the command timeout's, rounded
    up (the host stalls processes for up to ~15 ms, docs/benchmarks.md: three unanswered cycles there are no evidence
    of a lost controller)."""
    return max(cfg.controller_loss_cycles, math.ceil(cfg.command_timeout_s / cfg.period_s))


class Driver(Component):
    name = "driver"

    def __init__(self, config: DriverConfig = DriverConfig()):
        self.cfg = config
        self.bus_load = check_config(config)
        # the object dictionaries parsed now, not in `setup`: an EDS takes ~20 ms to parse, and a real-time runner's
        # clock runs from the moment it sets its components up (its first cycles would start that late)
        self._ods = {a.node_id: E.load_od(a.node_id, a.eds or config.eds or E.EDS_PATH) for a in config.axes}
        self.state = DriverState.BOOTING
        self.axes: list[Axis] = []
        self.clock = CycleClock()
        self.ft: FtPipeline | None = None
        self.supervisor: SafetySupervisor | None = None
        self.armed = False
        self.last_command_ns = None
        self.safe_reason = ""
        self.recoveries = 0
        self._seq = None
        self._cycling = False
        self._recovery_pending = False
        self._recovery_gen = 0
        self.foreign_frames = 0
        self.error: Exception | None = None

    # what the rest of the rig reads
    cycle = property(lambda self: self.clock.cycle)
    missed_cycles = property(lambda self: self.clock.missed)
    rejected = property(lambda self: self.supervisor.rejected)
    limited = property(lambda self: self.supervisor.limited)
    stale = property(lambda self: self.supervisor.stale)
    ft_replies_lost = property(lambda self: self.ft.replies_lost if self.ft is not None else 0)

    # single-axis conveniences (the wrist rig)
    @property
    def statusword(self) -> int:
        return self.axes[0].statusword

    @property
    def target_qc(self) -> int:
        return self.axes[0].target_qc

    # -- set-up ---------------------------------------------------------------------------------
    def setup(self, ctx):
        self.ctx = ctx
        self.port = ctx.can(self.cfg.channel)
        for a in self.cfg.axes:
            axis = Axis(a, self.port, self._ods[a.node_id], ctx.now_ns, self.cfg.sdo_timeout_s)
            self.axes.append(axis)
            ctx.subscribe(ctx.key(topics.COMMAND, joint=a.joint), lambda key, cmd, ax=axis: self.on_command(ax, cmd),
                          latest=True)   # a flood from outside: the newest waiting command wins, none queue up
        self._by_cob = {}
        for ax in self.axes:
            self._by_cob[ax.cob_tp1] = self._by_cob[ax.cob_tp2] = ax
        self.master = self.axes[0].master
        self.supervisor = SafetySupervisor(self.cfg, ctx)
        if self.cfg.sensor:
            self.ft = FtPipeline(self.cfg.ft, self.cfg.sensor, self.port, ctx, 1.0 / self.cfg.period_s)
        self.port.on_frame(self.on_frame)
        self.bus_frames = 0
        self.unanswered_cycles = 0
        if self.cfg.record_bus:   # a listener node of its own: it sees the driver's frames as well, at their bus time
            self.k_frames = ctx.key(topics.CAN_FRAMES, channel=self.cfg.channel)
            ctx.can(self.cfg.channel, node="bus-tap").on_frame(self._on_bus_frame)
        if hasattr(self.port, "on_error"):   # a real bus (python-can) can fail; the in-process segment cannot
            self.port.on_error(self._bus_lost)
        self.k_state = {ax.cfg.joint: ctx.key(topics.JOINT_STATE, joint=ax.cfg.joint) for ax in self.axes}
        self.k_wrench = ctx.key(topics.WRENCH, sensor=self.cfg.sensor) if self.cfg.sensor else None
        self.k_status = ctx.key(topics.DRIVER_STATUS)
        if self.cfg.sensor:
            ctx.subscribe(ctx.key(topics.FT_BIAS, sensor=self.cfg.sensor), self.on_bias_request)
        ctx.subscribe(ctx.key(topics.ACKNOWLEDGE), self.on_acknowledge)
        ctx.subscribe(ctx.key(topics.PEER, process="*"), self.on_peer)
        self._nodes = frozenset(a.node_id for a in self.cfg.axes)
        self._run(self._boot())
        ctx.call_every(int(self.cfg.status_period_s * 1e9), self._publish_status)
        ctx.call_every(int(self.cfg.heartbeat_ms * 1e6), self._heartbeat)

    @property
    def master_timeout_ms(self) -> int:
        """How long a drive waits for the driver's heartbeat before it faults (EMCY 0x8130)."""
        return int(round(self.cfg.heartbeat_ms * self.cfg.heartbeat_timeout_factor))

    def _heartbeat(self):
        """The driver's own heartbeat: while it comes, the drives trust their master."""
        self.master.send(E.COB_HEARTBEAT + self.cfg.master_node_id, bytes([E.NMT_STATE_OPERATIONAL]))

    def finish(self):
        """The driver ends (a normal end, a signal): every reachable drive quick-stops now; its heartbeat stops with
        the driver, so the drives' consumer (0x1016) faults them and their fault reaction disables them."""
        if self.state not in SETTING_UP:   # past configuring, the drives may be enabled
            for ax in self.axes:
                if not ax.lost:   # by SDO: a synchronous RxPDO would wait for a SYNC that no longer comes
                    ax.master.request_download(0x6040, 0, E.CW_QUICK_STOP)

    def _run(self, gen):
        if self._seq is not None:
            self._seq.cancel()
        self._seq = Sequence(self.ctx, gen, on_done=lambda _: None, on_error=self._fatal)

    def _fatal(self, err: Exception):
        """A device error ends the driver (failed is final), and every axis takes the safe state first: an error in
        the enabling, homing or a recovery can come with other axes already enabled."""
        self.error = err
        self.ctx.event(2, "device_error", str(err))
        reason = f"device error: {err}"
        self._safe_state(reason, during_recovery=True)
        self.safe_reason = reason   # also when it was safe already
        self.state = DriverState.FAILED

    def _boot(self):
        for ax in self.axes:
            ax.master.nmt(E.NMT_RESET_NODE)
            ax.booted = False
        self.state = DriverState.CONFIGURING
        for ax in self.axes:
            yield from self._configure(ax)
        if self.ft is not None:
            yield from self.ft.start()
        for ax in self.axes:
            self._start_node(ax)
        self.state = DriverState.ENABLING
        if self.cfg.foreign_traffic == "report":
            self.ctx.event(1, "foreign_traffic_reported", "frames from another master on the bus are only reported: "
                                                          "the driver does not take its safe state on them")
        self.ctx.call_every(int(self.cfg.period_s * 1e9), self._cycle_start)
        self._cycling = True
        yield from self._enable_all()
        biased = self.ft is not None and self.cfg.ft.bias_at_start and not self.ft.biased
        if biased:
            self.state = DriverState.BIASING
            self.ft.start_bias(self.cfg.ft.bias_samples)
            yield Wait(lambda msg: self.ft.bias_wanted == 0, 5.0, "ATI: no gauge data for the bias")
        self._ready("drive" + "s" * (len(self.axes) > 1) + " enabled in " + ", ".join(f"{a.joint}: {a.mode}" for a in self.cfg.axes)
                    + (f"; F/T bias taken from {self.cfg.ft.bias_samples} readings" if biased else ""))

    # -- F/T bias ----------------------------------------------------------------------------------
    def on_bias_request(self, key, req):
        if self.ft is None or self.ft.bias_wanted:
            return
        if self.state not in PUBLISHING:
            self.ctx.event(1, "ft_bias_refused", f"F/T bias requested in driver state {self.state}: not taken")
            return
        self.ft.start_bias(req.samples or self.cfg.ft.bias_samples)

    def _start_node(self, ax: Axis):
        """NMT start; from here each SYNC earns the node one TxPDO1 and one TxPDO2 (a surplus is someone else's). A node
        operational all along (its last heartbeat said so, and its TxPDO1s came within the cycles a lagging node may
        take; a stopped one sends none) keeps its count: the answers to the SYNCs before are still on their way, as
        many as it lags behind (on a recovery). Any other starts afresh: once cycling, the last SYNC's pair may still
        be on its way, one of each in hand."""
        answering = (self._cycling and ax.tpdo_credit is not None and ax.nmt_state == E.NMT_STATE_OPERATIONAL
                     and ax.silent_cycles < SILENT_CYCLES and not (ax.lost or ax.rebooted))
        ax.master.nmt(E.NMT_START)
        if not answering:
            ax.tpdo_credit = [1, 1] if self._cycling else [0, 0]

    def _configure(self, ax: Axis):
        device_type, product, revision = yield from ax.boot(self.cfg.heartbeat_ms, self.cfg.boot_timeout_s,
                                                            self.cfg.master_node_id, self.master_timeout_ms)
        ax.lost = False
        ax.last_heartbeat_ns = self.ctx.now_ns()
        self.ctx.event(0, "identified", f"EPOS2 node {ax.cfg.node_id} ({ax.cfg.joint}): device type 0x{device_type:08X}, "
                                        f"product 0x{product:08X}, revision 0x{revision:08X}")

    def _enable_all(self):
        for ax in self.axes:
            yield Wait(lambda msg, ax=ax: ax.position_qc is not None, 0.5, f"node {ax.cfg.node_id}: no TxPDO after NMT start")
        # a drive's heartbeat consumer (0x1016) starts watching at the first heartbeat it hears once configured: one
        # now, before any drive is enabled, so that a driver dying right after enabling still leaves it to fault
        self._heartbeat()
        for ax in self.axes:
            yield from ax.enable_steps()
        for ax in self.axes:
            if ax.cfg.homing_method is not None and not ax.statusword & E.SW_HOMED:
                self.state = DriverState.HOMING
                yield from ax.home()

    def _ready(self, text: str):
        self.state = DriverState.READY
        self.armed = False
        self.ready_ns = self.ctx.now_ns()
        self.ctx.event(0, "ready", text)

    # -- cyclic ---------------------------------------------------------------------------------
    def _cycle_start(self):
        now = self.ctx.now_ns()
        if self.clock.begin(now):
            if not self._complete() and self.state in COMMANDABLE:
                self.clock.missed += 1
                if self.ft is not None and not self.ft.fresh:
                    self._ft_reply_lost()
        for ax in self.axes:
            if ax.got.tpdo1:
                ax.silent_cycles = 0
                ax.last_tpdo_ns = now
            else:
                ax.silent_cycles += 1
        self._watchdogs(now)
        # the controller had the last cycle's sensor set and did not answer it (a driver without states to publish
        # is the drive's or the bus's problem, watched by node_lost)
        unanswered = (self.state is DriverState.RUNNING and self.clock.published_this_cycle
                      and not any(ax.got.answered for ax in self.axes))
        self.unanswered_cycles = self.unanswered_cycles + 1 if unanswered else 0
        for ax in self.axes:
            if not ax.got.rpdo_sent:   # no command answered the last cycle: the axis holds its set-point
                self._send_rpdo(ax)
            ax.got = CycleInputs()
            ax.cycle_start_qc = ax.target_qc
        if self.unanswered_cycles >= self.cfg.controller_loss_cycles:
            self.ctx.event(2, "controller_lost", f"{self.unanswered_cycles} control cycles without a command")
            self.unanswered_cycles = 0
            self._safe_state("controller lost")
        self.clock.started(now)
        # the F/T request first: its turnaround then overlaps the SYNC and the TxPDOs (it would otherwise wait
        # behind them by arbitration and end the cycle late)
        if self.ft is not None:
            self.ft.new_cycle()
        self.master.send(E.COB_SYNC)
        for ax in self.axes:
            if ax.tpdo_credit is not None:
                ax.tpdo_credit[0] += 1
                ax.tpdo_credit[1] += 1
        self.ctx.call_at(now + int((self.cfg.period_s - RPDO_DEADLINE_S) * 1e9), self._send_pending)

    def _send_pending(self):
        """The newest set-point of an axis that got more commands this cycle than it may send at once: out before
        the next SYNC, so it is the one the drive applies there."""
        for ax in self.axes:
            if ax.got.pending:
                self._send_rpdo(ax)

    def _drives_complete(self) -> bool:
        return all(ax.got.complete for ax in self.axes)

    def _complete(self) -> bool:
        return self._drives_complete() and (self.ft is None or self.ft.fresh)

    def _publish_once(self, stale_wrench: bool = False):
        """Publish this cycle's sensor set, at most once per cycle."""
        if not self.clock.published_this_cycle:
            self.clock.published_this_cycle = True
            self._publish_sensors(stale_wrench)

    def _send_rpdo(self, ax: Axis):
        for msg in ax.rpdo_frames():
            msg.timestamp = self.ctx.now_ns() / 1e9
            self.port.send(msg)
        ax.got.rpdo_sent = True
        ax.got.rpdos += 1
        ax.got.pending = False

    def on_frame(self, msg):
        cob = msg.arbitration_id
        ax = self._by_cob.get(cob)
        if ax is not None and ax.on_tpdo(msg):
            if ax.tpdo_credit is not None:
                credit = ax.tpdo_credit
                i = cob != ax.cob_tp1
                credit[i] -= 1
                if credit[i] < 0:   # more TxPDOs than SYNCs since NMT start: a second sender on the drive's COB-ID
                    credit[i] = 0
                    self._foreign("foreign_tpdo", f"TxPDO 0x{cob:03X} of node {ax.cfg.node_id} more often than the "
                                                  f"SYNCs that trigger it (another node sends with its COB-ID)", None)
            if cob == ax.cob_tp1 and self.state in COMMANDABLE:
                if ax.in_fault:
                    self._drive_fault(ax)
                elif ax.state != E.SW_OPERATION_ENABLED:
                    self._drive_left_operation(ax)
        elif E.COB_HEARTBEAT < cob <= E.COB_HEARTBEAT + 127 and len(msg.data) == 1 and not msg.is_remote_frame \
                and cob != E.COB_HEARTBEAT + self.cfg.master_node_id:
            self._on_heartbeat(cob - E.COB_HEARTBEAT, msg.data[0])
        elif E.COB_EMCY < cob <= E.COB_EMCY + 127 and len(msg.data) == 8:
            self._on_emcy(cob - E.COB_EMCY, msg)
        elif not (self.ft is not None and self.ft.on_frame(msg, lambda: self.axes[0].angle)):
            foreign = foreign_frame(msg, self._nodes, self.cfg.master_node_id)
            if foreign is not None:
                self._foreign(*foreign)
        if self._cycling and self._complete():
            self._publish_once()
        if not self._seq.done:
            self._seq.on_frame(msg)

    def _axis_of(self, node: int) -> Axis | None:
        return next((ax for ax in self.axes if ax.cfg.node_id == node), None)

    def _on_heartbeat(self, node: int, state: int):
        ax = self._axis_of(node)
        if ax is None:
            return
        ax.last_heartbeat_ns = self.ctx.now_ns()
        ax.nmt_state = state
        if state == E.NMT_STATE_BOOTUP:
            ax.booted = True
            if ax.expect_bootup:   # the driver's own reset, in a recovery
                ax.expect_bootup = False
            elif self.state not in SETTING_UP:  # a node came back after a reset or power loss
                ax.lost = ax.rebooted = True
                self.ctx.event(2, "node_rebooted", f"EPOS2 node {node} ({ax.cfg.joint}) sent a boot-up frame while {self.state}")
                self._safe_state(f"node {node} rebooted")
                self._schedule_recovery()

    def _on_emcy(self, node: int, msg):
        ax = self._axis_of(node)
        code = msg.data[0] | msg.data[1] << 8
        name = E.emcy_name(code)
        if ax is not None:
            ax.last_emcy = (code, name)
        self.ctx.event(2 if code else 0, "emcy", f"EPOS2 node {node} EMCY 0x{code:04X} ({name}), error register 0x{msg.data[2]:02X}")

    def _publish_sensors(self, stale_wrench: bool = False):
        if self.state not in PUBLISHING:
            return
        flags = msgs.FLAG_SAFE_STATE if self.state is DriverState.SAFE else 0
        for ax in self.axes:
            a = ax.cfg
            self.ctx.publish(self.k_state[a.joint], msgs.JointState(
                stamp_ns=self.clock.sync_ns, name=a.joint, position=ax.angle,
                velocity=ax.velocity_rpm / a.rpm_per_rad_s, effort=ax.current_ma / 1000.0 * a.torque_per_amp,
                current=ax.current_ma / 1000.0, statusword=ax.statusword, mode=ax.mode_display, flags=flags))
        if self.ft is not None:
            self.ctx.publish(self.k_wrench, self.ft.wrench(self.clock.sync_ns, flags, self.axes[0].angle, stale_wrench))
        self.clock.published(self.ctx.now_ns())

    def _ft_reply_lost(self):
        """The F/T reply of the cycle that just ended did not come: count, tell, publish the last reading flagged."""
        self.ft.reply_lost(self.clock.cycle)
        if self.ft.gauges is not None and self._drives_complete():
            self._publish_once(stale_wrench=True)

    # -- commands and supervision ------------------------------------------------------------------
    def on_command(self, ax: Axis, cmd):
        now = self.ctx.now_ns()
        value = self.supervisor.admit(ax, cmd, now, self.state in COMMANDABLE, self.state)
        if value is None:
            return
        if ax is self.axes[0]:
            self.clock.command_answers(cmd.source_stamp_ns, now)
        ax.got.answered = True
        note = ax.apply_command(value, self.cfg.period_s)
        if note:
            self.supervisor.reject("limited", note)
        self.armed = True
        self.state = DriverState.RUNNING
        self.last_command_ns = now
        if ax.got.rpdos < MAX_RPDOS_PER_CYCLE:
            self._send_rpdo(ax)
        else:   # a flood of commands does not flood the bus: the newest set-point goes out before the next SYNC
            ax.got.pending = True

    def _watchdogs(self, now):
        sup, c = self.supervisor, self.cfg
        timed_out = self.state is DriverState.RUNNING and sup.command_timeout(now, self.last_command_ns)
        if self.state in WATCHED:
            lost = sup.lost_node(self.axes, now)
            if lost is None and timed_out:
                # the controller answers sensor sets, and a silent node leaves the driver none to publish: a node
                # silent since before the commands stopped is what was lost, whichever watchdog runs out first (and
                # is recovered as a lost node); one only late now leaves it the command timeout
                lost = sup.silent_node(self.axes, now, self.last_command_ns)
            if lost is not None:
                ax, why = lost
                self.ctx.event(2, "node_lost", f"EPOS2 node {ax.cfg.node_id} ({ax.cfg.joint}): {why}")
                ax.lost = True
                self._safe_state(f"node {ax.cfg.node_id} lost")
                self._schedule_recovery()
                return
        if timed_out:
            self.ctx.event(2, "command_timeout", f"no valid command for {(now - self.last_command_ns) / 1e6:.0f} ms")
            self._safe_state("command timeout")
        elif self.state is DriverState.READY and sup.arming_timeout(now, self.ready_ns):
            self.ctx.event(1, "arming_timeout", f"no command within {c.arming_timeout_s:.1f} s of enabling")
            self._safe_state("never armed")

    def _drive_fault(self, ax: Axis):
        code = f"EMCY 0x{ax.last_emcy[0]:04X} ({ax.last_emcy[1]})" if ax.last_emcy else "no EMCY seen"
        self.ctx.event(2, "drive_fault", f"EPOS2 node {ax.cfg.node_id} ({ax.cfg.joint}) in fault: statusword "
                                         f"0x{ax.statusword:04X}, {code}")
        self._safe_state(f"node {ax.cfg.node_id} fault")
        self._schedule_recovery()

    def _drive_left_operation(self, ax: Axis):
        """A drive that left operation enabled without the driver asking (another node's controlword, an NMT command
        from elsewhere, a local stop): nothing the driver sends is applied as it believes, so it takes its safe state."""
        self.ctx.event(2, "drive_state", f"EPOS2 node {ax.cfg.node_id} ({ax.cfg.joint}) left operation enabled: "
                                         f"statusword 0x{ax.statusword:04X} while the driver is {self.state}")
        self._safe_state(f"node {ax.cfg.node_id} left operation enabled")

    def _bus_lost(self, text: str):
        """The CAN interface failed: nothing reaches the drives any more; they fault on their own when the driver's
        heartbeat stops (0x1016, `master_timeout_ms`). The driver says so and takes its safe state."""
        self.ctx.event(2, "bus_lost", f"CAN bus {self.cfg.channel} failed ({text}): the drives stop on their "
                                      f"heartbeat consumer within {self.master_timeout_ms} ms")
        self._safe_state(f"CAN bus failed: {text}")

    def _safe_state(self, reason: str, during_recovery: bool = False):
        """Every axis: quick stop now, disable the power stage once the quick-stop ramp is done (0.2 s later).
        A recovery in progress goes on unless `during_recovery` (foreign traffic): then it stops here."""
        if self.state in (DriverState.SAFE, DriverState.FAILED) or \
                (self.state is DriverState.RECOVERING and not during_recovery):
            return
        self.state = DriverState.SAFE
        self.safe_reason = reason
        self.safe_ns = self.ctx.now_ns()
        self._seq.cancel()  # a boot or enabling in progress must not go on commanding the drives
        self.supervisor.stop(self.axes, self._send_rpdo, lambda: self.state in (DriverState.SAFE, DriverState.FAILED))

    def _schedule_recovery(self):
        """A drive fault, a lost or rebooted node: the policy says whether the driver may bring the drives back by
        itself ("auto"), on an operator's acknowledgement ("acknowledge", the default) or not at all ("never")."""
        if self.state is not DriverState.SAFE:
            return
        if self.cfg.recover == "auto":
            self._start_recovery()
        elif self.cfg.recover == "acknowledge":
            self.ctx.event(1, "acknowledge_needed", f"safe state ({self.safe_reason}): the drives are re-enabled "
                                                    f"on an acknowledgement (rig acknowledge)")

    def _start_recovery(self):
        if not self._recovery_pending:
            self._recovery_pending = True
            gen = self._recovery_gen

            def go():
                if gen == self._recovery_gen and self.state is DriverState.SAFE:
                    self._run(self._recover())
            self.ctx.call_at(self.ctx.now_ns() + int(max(self.cfg.recovery_delay_s, 0.25) * 1e9), go)

    def on_acknowledge(self, key, ack):
        """An operator acknowledges the safe state, whatever its cause: fault reset, re-boot, re-enable, ready
        (unless recover = "never"; a device error is final: the driver is failed, not safe)."""
        if self.state is DriverState.SAFE and self.cfg.recover != "never":
            self.ctx.event(0, "acknowledged", f"safe state ({self.safe_reason}) acknowledged: recovering"
                                              + (f" ({ack.text})" if ack.text else ""))
            self._start_recovery()
        else:
            why = "recover = 'never'" if self.state is DriverState.SAFE else f"the driver is {self.state}, not safe"
            self.ctx.event(1, "acknowledge_ignored", f"acknowledgement ignored: {why}")

    def on_peer(self, key, peer):
        """A process left the rig (its zenoh session closed: it died or ended; a hung one after the lease): when it
        hosts the controller, the commands are gone now, not after command_timeout_s. This process's own token going
        is its link to the router lost: no operator, monitor or recorder reaches the driver any more."""
        if peer.alive or self.state not in COMMANDABLE:
            return
        if peer.process == self.ctx.process:
            self.ctx.event(2, "router_lost", f"this process ({peer.process!r}) lost its link to the rig's router: no "
                                             f"operator, monitor or recorder reaches the driver")
            self._safe_state("router lost")
        elif "controller" in peer.process.split("+"):
            self.ctx.event(2, "controller_lost", f"the controller's process {peer.process!r} left the rig")
            self._safe_state("controller lost")

    def _foreign(self, code: str, text: str, node: int | None):
        """A frame only this driver may send came from someone else: an event, and by default the safe state (and
        the nodes an NMT command reached stopped by SDO from pre-operational: a stopped node takes no PDO)."""
        self.foreign_frames += 1
        act = self.cfg.foreign_traffic == "safe" and self.state not in SETTING_UP
        self.ctx.event(2, code, text + ("; safe state" if act else "; reported only"))
        if not act:
            return
        self._recovery_gen += 1   # a recovery waiting for its delay or under way does not go on
        self._recovery_pending = False
        self._safe_state(f"foreign traffic: {text}", during_recovery=True)
        if code == "foreign_nmt":
            for ax in self.axes:
                if node in (0, ax.cfg.node_id):
                    self._stop_by_sdo(ax)
        elif code == "foreign_sdo":   # it may have written the node's dictionary: the recovery configures it afresh
            for ax in self.axes:
                if node == ax.cfg.node_id:
                    ax.tampered = True

    def _stop_by_sdo(self, ax: Axis):
        """Quick stop, then disable, by SDO after NMT pre-operational: reaches a node another master stopped or put
        in pre-operational, where PDOs are not taken (docs/reference/epos2.md §1.10)."""
        ax.master.nmt(E.NMT_PREOP)
        ax.master.request_download(0x6040, 0, E.CW_QUICK_STOP)
        self.ctx.call_at(self.ctx.now_ns() + int(DISABLE_AFTER_S * 1e9),
                         lambda: ax.master.request_download(0x6040, 0, E.CW_DISABLE_VOLTAGE))

    def _recover(self):
        """Re-boot lost nodes (on their boot-up frame), fault-reset and re-enable every axis, then ready."""
        self.state = DriverState.RECOVERING
        for ax in self.axes:
            if ax.tampered and not ax.rebooted:   # back to its defaults (NMT reset node), then this driver's settings
                ax.expect_bootup, ax.booted, ax.rebooted, ax.tampered = True, False, True, False
                ax.master.nmt(E.NMT_RESET_NODE)
            if ax.lost and not ax.rebooted:   # wait until it is heard again: a boot-up frame, a heartbeat or a TxPDO
                # (a rebooted node is back already, and may stay silent: a reset turns its heartbeat off)
                t_lost = self.ctx.now_ns()
                yield Wait(lambda msg, ax=ax: ax.rebooted or (ax.last_heartbeat_ns or 0) > t_lost or ax.got.tpdo1,
                           3600.0, f"node {ax.cfg.node_id} did not come back")
            if ax.rebooted:
                ax.master.nmt(E.NMT_PREOP)  # PDO mapping needs pre-operational; a rebooted node is there already
                yield from self._configure(ax)
                ax.position_qc = None
            self._start_node(ax)   # also a node another master stopped or put in pre-operational
            ax.lost = ax.rebooted = False
            ax.last_heartbeat_ns = ax.last_tpdo_ns = self.ctx.now_ns()  # supervision starts afresh
        yield from self._enable_all()
        self.recoveries += 1
        self._recovery_pending = False
        self._ready(f"recovered from: {self.safe_reason}")

    def _publish_status(self):
        sup = self.supervisor
        reason = self.safe_reason if self.state in EXPLAINED else ""
        status = self.clock.status(self.state, sup.rejected, sup.limited, sup.stale, reason)
        status.bus_frames = self.bus_frames
        self.ctx.publish(self.k_status, status)

    def _on_bus_frame(self, msg):
        """A frame on the bus, for the log (ROS 2 can_msgs/msg/Frame, stamped with the time it was on the bus)."""
        self.bus_frames += 1
        self.ctx.publish_raw(self.k_frames, msgs.CanFrame.encode_can(self.ctx.now_ns(), self.cfg.channel, msg), msgs.CanFrame)
