"""`rig`: the command line of the Nancy wrist HIL rig. `rig --help` lists the commands."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from rig.placement import GROUP_SEP, groups as placement_groups
from rig.scenario import DEFAULT_SCENARIO

LOGS = Path("logs")   # relative to where the command runs
EXECUTORS = ("deterministic", "lockstep", "realtime")


class RigError(RuntimeError):
    pass


def _scenario(path):
    from rig.scenario import load
    return load(path)


SECURITY_ENV = "RIG_SECURITY"


def _security_option(parser) -> None:
    parser.add_argument("--security", metavar="DIR", help="zenoh credentials from `rig security init DIR` "
                        f"(default: the scenario's [zenoh] security, else ${SECURITY_ENV}, else no login)")


def _security_dir(args, scn) -> str | None:
    return getattr(args, "security", None) or scn.security or os.environ.get(SECURITY_ENV) or None


def _security(args, user: str, scn=None):
    """This process's zenoh login (None without credentials); a one-line error when they do not fit."""
    from rig.scenario import load
    from rig.security import SecurityError, session
    scn = scn or load(args.scenario)
    d = _security_dir(args, scn)
    if d is None:
        return None
    try:
        return session(d, user, scn.rig_id)
    except SecurityError as exc:
        raise RigError(str(exc)) from None


def cmd_security(args) -> int:
    """Zenoh credentials and access-control rules for a rig (rig/security.py)."""
    from rig.scenario import load
    from rig.security import ROUTER_CONFIG, SecurityError, generate
    scn = load(args.scenario)
    placements = [*(args.placement or []), scn.realtime.placement]   # users for their processes too
    try:
        users = generate(args.dir, scn.rig_id, placements=placements)
    except (SecurityError, OSError) as exc:
        raise RigError(str(exc)) from None
    print(f"zenoh credentials for rig {scn.rig_id!r} in {args.dir}: {len(users) - 1} users and the router; "
          f"use them with --security {args.dir} (or ${SECURITY_ENV}); compose: {ROUTER_CONFIG} with "
          f"docker compose -f docker-compose.yml -f compose.secure.yml up")
    return 0


def cmd_compose(args) -> int:
    """A compose file (or its secure override) for a placement, from the launcher's plan (rig/compose.py)."""
    from rig.compose import compose_text, secure_text
    text = secure_text(args.placement) if args.secure else compose_text(args.placement)
    if args.out:
        Path(args.out).write_text(text)
        use = f"-f COMPOSE_FILE -f {args.out}" if args.secure else f"-f {args.out}"
        print(f"wrote {args.out}: docker compose {use} up", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def cmd_run(args) -> int:
    from rig.assembly import log_path_for, run_deterministic
    scn = _scenario(args.scenario)
    laws = args.law or scn.laws
    out = Path(args.out)
    from rig.launcher import choose_ports
    try:
        for note in choose_ports(scn, args.zenoh_port, args.can_port):
            print(f"  ports: {note}", file=sys.stderr)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    scn.security = _security_dir(args, scn)
    if scn.security:
        _security(args, "monitor", scn)   # the credentials fit this rig: one line now, not in every process
        scn.security = str(Path(scn.security).resolve())
    services = None
    if getattr(args, "hardware", False):
        from rig.placement import hardware_services
        try:
            services = hardware_services(scn)
        except ValueError as exc:
            raise RigError(str(exc)) from None
        args.executor = "realtime"
    if getattr(args, "rt_priority", None) is not None:
        import os
        from rig.launcher import RT_PRIORITY_ENV
        os.environ[RT_PRIORITY_ENV] = str(args.rt_priority)  # the services started from here inherit it
    logs, stolen = {}, {}   # stolen: law -> the host's steal time over its real-time run, ms (None: not reported)
    for law in laws:
        if law not in scn.known_laws:
            raise RigError(f"unknown law {law!r} (known: {', '.join(scn.known_laws)})")
        log = log_path_for(scn, law, args.executor, out)
        t = time.perf_counter()
        if args.executor == "deterministic":
            run_deterministic(scn, law, log, progress=not args.quiet)
        elif args.executor == "lockstep":
            from rig.launcher import run_lockstep
            run_lockstep(scn, law, log, progress=not args.quiet, placement=getattr(args, "placement", None) or "split")
        else:
            from rig.bench import steal_s
            from rig.launcher import run_realtime
            steal0 = steal_s()
            run_realtime(scn, law, log, progress=not args.quiet, components=services,
                         placement=getattr(args, "placement", None), pin=getattr(args, "pin", False))
            steal1 = steal_s()
            stolen[law] = None if steal0 is None or steal1 is None else (steal1 - steal0) * 1e3
        logs[law] = log
        print(f"  {law}: {log} ({time.perf_counter() - t:.1f} s wall)", file=sys.stderr)
    from experiments.events import plant_instability
    from experiments.wrist_report import safe_state_time
    unstable = {law: why for law, why in ((law, plant_instability(log)) for law, log in logs.items()) if why}
    for law, why in unstable.items():
        print(f"error: the {law} run is invalid: {why}; its metrics are not shown (the law, the period or "
              f"[plant] physics_dt drove the simulated plant past what MuJoCo integrates)", file=sys.stderr)
    if unstable:
        return 1
    unsafe = [r.line(law) for law, r in ((law, safe_state_time(log, scn)) for law, log in logs.items()) if r.seconds > 0]
    invalid = _timing_results(scn, logs, stolen) if args.executor == "realtime" else []
    if invalid and not getattr(args, "hardware", False):
        for law in invalid:
            print(f"error: the {law} run is invalid: the real-time loop did not keep up (above); its metrics are "
                  f"not shown. The deterministic executor's do not depend on the host: --executor deterministic",
                  file=sys.stderr)
        return 1
    if scn.arm is not None:
        rc = _arm_results(scn, logs, args, out)
    else:
        rc = _wrist_results(scn, logs, args, out)
    for line in unsafe:
        print(f"error: {line}", file=sys.stderr)
    return 1 if unsafe or invalid else rc


def _timing_results(scn, logs: dict, stolen: dict) -> list[str]:
    """Print each real-time run's timing per process and the host's steal time over it (`stolen`, ms or None);
    return the laws whose run is invalid."""
    from experiments.timing import ProcessTiming, timing
    invalid = []
    for law, log in logs.items():
        t = timing(log, scn)
        print(f"\ntiming of the {law} run (experiment window; a cycle is missed when an event ran more than "
              f"{scn.overrun_s * 1e3:g} ms late; lateness p50 and p99 over each process's whole run)")
        if t is None:
            print("  no executor timing in the log")
            invalid.append(law)
            continue
        print(ProcessTiming.header())
        for p in t.processes:
            print(p.row())
        print(t.verdict())
        if stolen.get(law) is not None:   # the hypervisor ran something else: no set-up of the rig wins it back
            print(f"host steal during the run: {stolen[law]:.0f} ms (the hypervisor's, /proc/stat)")
        if not t.valid:
            invalid.append(law)
    return invalid


def _wrist_results(scn, logs: dict, args, out: Path) -> int:
    from experiments.wrist_report import Metrics, plot, score
    metrics = [score(log, scn, law) for law, log in logs.items()]
    print(f"\n{scn.name} ({args.executor} executor, {scn.duration:.1f} s, target {scn.human.final_target} rad)")
    print(Metrics.header())
    for m in metrics:
        print(m.row())
    if len(metrics) >= 2:
        by = {m.law: m for m in metrics}
        if "impedance" in by and "zero_force" in by:
            ratio = by["zero_force"].rms_torque / by["impedance"].rms_torque
            verdict = "less" if ratio < 1 else "MORE"
            print(f"zero-force regulation needs {ratio:.3f} x the RMS torque of zero-stiffness impedance control "
                  f"({verdict}; thesis Figs. 6.13-6.14: less)")
    if not args.no_plot:
        png = plot(logs, scn, out / f"{scn.name}-{args.executor}.png")
        print(f"plot: {png}")
    return 0


def _arm_results(scn, logs: dict, args, out: Path) -> int:
    from experiments import arm_report
    case = scn.arm.arm_case
    print(f"\n{scn.name}: arm case {case.name} ({case.description}), {args.executor} executor, "
          f"{case.trials} trial(s) of {case.trial_s:.1f} s")
    runs = {}
    for law, log in logs.items():
        runs[law], truncated = arm_report.trials_from_log(log, scn)
        print(f"\n{law}{' (log truncated, recovered)' if truncated else ''}")
        print(arm_report.TrialMetrics.header(case))
        for r in arm_report.metrics_of(runs[law], scn):
            print(r.row())
    if not args.no_plot:
        print(f"plot: {arm_report.plot(runs, scn, out / f'{scn.name}-{args.executor}.png')}")
    return 0


def cmd_demo(args) -> int:
    args.scenario = str(DEFAULT_SCENARIO)
    args.law = None
    return cmd_run(args)


def cmd_service(args) -> int:
    """One process of the real-time executor (what the launcher and docker-compose start)."""
    from rig.scenario import load
    scn = load(args.scenario)
    if args.zenoh:
        scn.zenoh_endpoint = args.zenoh
    if args.can_channel:
        scn.bus.channel = args.can_channel
    stop = {"flag": False}
    from rig.launcher import apply_cpu_affinity, apply_rt_priority
    try:
        notes = [apply_cpu_affinity(), apply_rt_priority()]
    except ValueError as exc:
        raise RigError(str(exc)) from None
    for note in filter(None, notes):
        print(f"{args.name}: {note}", file=sys.stderr, flush=True)
    if args.name == "router":
        import zenoh
        from core.transport import config
        from rig.security import SecurityError, router
        endpoint = args.listen or scn.zenoh_endpoint
        d = _security_dir(args, scn)
        try:
            security = router(d, scn.rig_id) if d else None
        except SecurityError as exc:
            raise RigError(str(exc)) from None
        session = zenoh.open(config("router", endpoint, security=security))
        signal.signal(signal.SIGINT, lambda *a: stop.update(flag=True))
        signal.signal(signal.SIGTERM, lambda *a: stop.update(flag=True))
        print(f"READY router {endpoint}" + (" (logins and access control on)" if security else ""), flush=True)
        while not stop["flag"]:
            time.sleep(0.1)
        session.close()
        return 0
    from rig.assembly import realtime_runner
    from core.transport import ZenohTransport
    from rig.placement import COMPONENTS
    from rig.placement import Process
    names = ("canbus",) if args.name == "canbus" else tuple(n for n in args.name.split(",") if n)
    unknown = [n for n in names if n not in COMPONENTS + ("canbus",)]
    if unknown or not names or len(set(names)) != len(names):
        raise RigError(f"service {args.name!r}: router, canbus, or components from {', '.join(COMPONENTS)} "
                       f"separated by commas, each once")
    proc = Process(names, batch_s=args.batch)
    if args.lockstep:
        return _serve_lockstep(scn, args, names, proc.name)
    if "driver" in names and "controller" not in names:
        # the commands come from another process, on the wall clock: the command timeout is then the watch
        from drivers.driver import loss_cycles_across_processes
        cycles = loss_cycles_across_processes(scn.driver)
        print(f"{proc.name}: the controller runs in another process: controller loss after {cycles} unanswered "
              f"cycles ({scn.driver.command_timeout_s:g} s)", file=sys.stderr, flush=True)
        scn.driver.controller_loss_cycles = cycles
    in_process_can = proc.in_process_can and scn.bus.interface == "rigcan"
    from rig.placement import spin_refusal
    refusal = in_process_can and spin_refusal(scn.realtime, scn.path, fifo=os.sched_getscheduler(0) == os.SCHED_FIFO)
    if refusal:
        raise RigError(refusal)
    from rig.security import user_of
    transport = ZenohTransport(scn.zenoh_endpoint, service=proc.name, rig_id=scn.rig_id,
                               security=_security(args, user_of(args.name), scn))
    runner = realtime_runner(scn, transport, proc.name, lead=in_process_can and proc.runs_ahead, spin=in_process_can,
                             batch_s=proc.batch_s,
                             can_factory=None if in_process_can else (lambda _channel: scn.bus.open()))
    if args.name == "canbus":
        from canbus.rigcan import CanHub
        comps = [CanHub(listen=args.listen or scn.bus.channel, bitrate=scn.bus.bitrate)]
    else:
        from rig.assembly import build
        comps = [build(scn, n, args.law, Path(args.log)) for n in names]
    signal.signal(signal.SIGINT, lambda *a: runner.stop())
    signal.signal(signal.SIGTERM, lambda *a: runner.stop())
    import gc
    gc.collect()
    gc.freeze()                        # what the build made (models, tables) is never scanned again
    gc.set_threshold(50_000, 50, 100)  # young collections ~20x rarer: fewer pauses in the loop
    try:
        runner.add(*comps)
        print(f"READY {proc.name}", flush=True)
        while not runner._stop.is_set():
            runner.run(until_ns=runner.clock.now_ns() + 200_000_000)
            for comp in comps:
                if getattr(comp, "error", None) is not None:
                    raise comp.error
    finally:
        runner.finish()
        transport.close()
    return 0


def _serve_lockstep(scn, args, names, process: str) -> int:
    """One process of the lockstep executor: its components, run when the coordinator says (executors/lockstep.py)."""
    from executors.lockstep import LockstepHost
    from rig.assembly import build
    if "canbus" in names:
        raise RigError("the lockstep executor models the CAN segment itself: no canbus process")
    comps = [build(scn, n, args.law, Path(args.log)) for n in names]
    host = LockstepHost(args.lockstep, scn.rig_id, seed=scn.seed, process=process)
    host.add(*comps)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the coordinator ends the run (Ctrl-C reaches it too)
    host.serve()
    errors = [f"{c.name}: {c.error}" for c in comps if getattr(c, "error", None) is not None]
    if errors:
        print("; ".join(errors), flush=True)
        return 1
    return 0


def cmd_devices(args) -> int:
    """The emulated devices alone (world, EPOS2, ATI board, the CAN hub; no driver) for an outside CANopen master."""
    from canbus.rigcan import CanHub
    from executors.realtime import RealtimeRunner
    from devices import epos2
    from rig.assembly import build
    from rig.launcher import choose_ports
    scn = _scenario(args.scenario)
    if scn.bus.interface != "rigcan":
        raise RigError(f"{scn.path}: rig devices puts the emulated devices on the rig's virtual bus; [bus] is "
                       f"{scn.bus.interface}")
    try:
        choose_ports(scn, can_port=args.can_port)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    runner = RealtimeRunner(scn.rig_id, None, seed=scn.seed, can_factory=lambda _channel: scn.bus.open(),
                            process="devices", cycle_s=scn.period)
    hub = CanHub(listen=scn.bus.channel, bitrate=scn.bus.bitrate)
    world = build(scn, "sim", scn.laws[0])
    try:
        runner.add(hub, world)
    except OSError as exc:
        raise RigError(f"cannot listen on {scn.bus.channel}: {exc.strerror or exc} (choose another with --can-port)") from None
    signal.signal(signal.SIGINT, lambda *a: runner.stop())
    signal.signal(signal.SIGTERM, lambda *a: runner.stop())
    deadline = runner.clock.now_ns() + 5_000_000_000   # the wall clock: the model's lags it after a stall
    while any(d.nmt_state is None for d in world.epos2_nodes) and runner.clock.now_ns() < deadline:
        runner.run(until_ns=runner.clock.now_ns() + 20_000_000)   # READY once every node has sent its boot-up frame
    nodes = ", ".join(str(a.node_id) for a in scn.driver.axes)
    ft = "" if not scn.driver.sensor else f", ATI {scn.driver.ft.protocol} base 0x{scn.driver.ft.base_id:02X}"
    print(f"READY devices on rigcan {scn.bus.channel} at {scn.bus.bitrate} bit/s: EPOS2 node(s) {nodes}{ft}; "
          f"EDS {epos2.EDS_PATH}", flush=True)
    print(f"  python-can: can.Bus(interface=\"rigcan\", channel=\"{scn.bus.channel}\"); Ctrl-C stops", flush=True)
    try:
        runner.run()
    finally:
        runner.finish()
    return 0


def cmd_tune(args) -> int:
    """Regulation tuning of the scenario's axis through CANopen (drivers/tuning.py), emulated or on hardware."""
    from drivers.tuning import Limits, Targets, TuningError
    from experiments import tuning_report as R
    from rig.tune import SessionError, tune, write_outputs
    scn = _scenario(args.scenario)
    limits = Limits(max_current=args.max_current, travel=args.travel, max_velocity=args.max_velocity,
                    heartbeat_timeout_s=args.heartbeat_timeout)
    nodes = [a.node_id for a in scn.driver.axes]
    per_axis = {}
    for name, values in (("current_bandwidth_hz", args.current_bandwidth), ("velocity_bandwidth_hz",
                         args.velocity_bandwidth), ("position_bandwidth_hz", args.position_bandwidth),
                         ("damping", args.damping)):
        if len(values) not in (1, len(nodes)):
            raise RigError(f"--{name.removesuffix('_hz').replace('_', '-')}: {len(values)} values for {len(nodes)} "
                           f"axes (one for every axis, or one per axis in the order of nodes {nodes})")
        per_axis[name] = values * len(nodes) if len(values) == 1 else values
    targets = {nid: Targets(**{name: v[k] for name, v in per_axis.items()}) for k, nid in enumerate(nodes)}
    where = f"the real drive on {scn.bus.interface} {scn.bus.channel}" if args.hardware else "the emulated drive"
    print(f"rig tune: {scn.name}, {where}; the axis moves up to {limits.travel} rad either way, at most "
          f"{limits.max_velocity} rad/s and {limits.max_current} A", flush=True)
    try:
        results = tune(scn, limits, targets, hardware=args.hardware, node_id=args.node,
                       progress=lambda text: print(f"  {text}", flush=True))
    except SessionError as exc:
        raise RigError(f"tuning did not start, no drive was enabled: {exc}") from None
    except (TuningError, ValueError) as exc:
        raise RigError(f"tuning stopped, drives disabled: {exc}") from None
    for result, node_id, truth in results:
        print(f"node {node_id}:")
        print("\n".join(R.identified_table(result, truth)))
        print("\n".join(R.response_table(result)))
        paths = write_outputs(result, scn, node_id, Path(args.out), truth)
        print(R.axis_gains_toml(result), end="")
        print(f"plot: {paths['plot']}\nDCF: {paths['dcf']}\naxis gains: {paths['toml']}")
    return 0


def _can_ids(text: str) -> set[int]:
    try:
        return {int(x, 0) for x in text.split(",") if x.strip()}
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: CAN ids as a comma-separated list, e.g. 0x080,0x201") from None


def cmd_replay(args) -> int:
    """A log's messages onto zenoh and its CAN frames onto a python-can bus, at the recorded timing."""
    from rig.replay import Selection, replay
    if not args.zenoh and not args.can:
        raise RigError("replay to what? --zenoh ENDPOINT (the messages) and/or --can INTERFACE:CHANNEL (the frames)")
    bus = None
    if args.can:
        import can
        interface, _, channel = args.can.partition(":")
        try:
            bus = can.Bus(interface=interface, channel=channel or None, bitrate=args.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise RigError(f"cannot open CAN {args.can}: {exc}") from None
    sel = Selection(start_s=args.start, end_s=args.end, topics=args.topic or [], can_ids=args.can_ids)
    try:
        out = replay(Path(args.log), sel, args.rate, args.loop, args.zenoh, bus, progress=print)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    finally:
        if bus is not None:
            bus.shutdown()
    loops = f", {out['loops']} loops" if out["loops"] else ""
    print(f"played {out['played']} of {out['items']} items{loops}; "
          f"late against the recorded timing: p50 {out['late_p50_us']:.0f} us, p99 {out['late_p99_us']:.0f} us, "
          f"max {out['late_max_us']:.0f} us")
    return 0


def cmd_rerun(args) -> int:
    """The log's run again, with another law or other parameters, and the two side by side."""
    from core.mcaplog import LogError
    from experiments.wrist_report import Metrics, plot, score
    from rig.rerun import rerun
    from rig.scenario import ScenarioError
    log = Path(args.log)
    out_dir = Path(args.out)
    try:
        new, scn, law = rerun(log, out_dir / f"{log.stem}-rerun-{args.law or 'same'}.mcap", law=args.law,
                              assignments=args.set or [], human=args.human, progress=not args.quiet)
    except (LogError, ScenarioError, ValueError) as exc:
        raise RigError(str(exc)) from None
    rows = {"recorded": score(log, scn, "recorded"), f"re-run {law}": score(new, scn, "re-run")}
    print(f"\n{scn.name}: the log against its re-run ({law}{', ' + ', '.join(args.set) if args.set else ''}; "
          f"person: {args.human})")
    print(Metrics.header())
    for m in rows.values():
        print(m.row())
    a, b = rows.values()
    print(f"RMS |T| re-run / recorded: {b.rms_torque / a.rms_torque:.3f}")
    fig = plot({"recorded": log, f"re-run {law}": new}, scn, out_dir / f"{log.stem}-rerun-{law}.png")
    print(f"log: {new}\nplot: {fig}")
    return 0


def cmd_regress(args) -> int:
    """The log's sensor stream through the controller as it is now; its commands against the recorded ones."""
    from core.mcaplog import LogError
    from rig.rerun import regress
    from rig.scenario import ScenarioError
    try:
        r = regress(Path(args.log), law=args.law, assignments=args.set or [])
    except (LogError, ScenarioError, ValueError) as exc:
        raise RigError(str(exc)) from None
    print("\n".join(r.lines()))
    return 0


def cmd_viewer(args) -> int:
    """The Foxglove live view of a running rig (or of a replay): its own process on the rig's zenoh."""
    from core.transport import ZenohTransport
    from executors.realtime import RealtimeRunner
    from rig.scenario import load
    from services.viewer import FoxgloveBridge
    scn = load(args.scenario)
    endpoint = args.zenoh or scn.zenoh_endpoint
    transport = ZenohTransport(endpoint, service="viewer", rig_id=scn.rig_id, security=_security(args, "viewer", scn))
    runner = RealtimeRunner(scn.rig_id, transport, process="viewer", stats_period_s=None)
    bridge = FoxgloveBridge(host=args.host, port=args.port)
    signal.signal(signal.SIGINT, lambda *a: runner.stop())
    signal.signal(signal.SIGTERM, lambda *a: runner.stop())
    try:
        try:
            runner.add(bridge)
        except (OSError, RuntimeError) as exc:
            raise RigError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
        print(f"READY viewer ws://{args.host}:{bridge.port} (Foxglove: open connection, Foxglove WebSocket) on "
              f"zenoh {endpoint}, rig {scn.rig_id}", flush=True)
        runner.run()
    finally:
        runner.finish()
        transport.close()
    print(f"viewer: forwarded {bridge.forwarded} messages on {len(bridge.channels)} channels")
    return 0


def _operator_session(args, user: str):
    """The scenario and a zenoh session on its router as `user`, or a one-line error."""
    from core.transport import ZenohTransport
    scn = _scenario(args.scenario)
    endpoint = args.zenoh or scn.zenoh_endpoint
    return scn, endpoint, ZenohTransport(endpoint, service=user, rig_id=scn.rig_id, security=_security(args, user, scn))


def _first_status(watch, scn, endpoint: str, timeout_s: float):
    from core import topics
    if not watch.wait(lambda w: w.status is not None, timeout_s):
        raise RigError(f"no driver status on {topics.key(scn.rig_id, topics.DRIVER_STATUS)} within {timeout_s:g} s: "
                       f"is the rig running, with its router at {endpoint}?")
    return watch.status


def cmd_status(args) -> int:
    """The driver's state, the reason of a safe state and its cycle counters, from its driver/status messages."""
    from rig.operator import DriverWatch, status_line
    scn, endpoint, transport = _operator_session(args, "viewer")
    try:
        watch = DriverWatch(transport, scn.rig_id)
        last = _first_status(watch, scn, endpoint, args.timeout)
        print(status_line(last), flush=True)
        while args.watch:
            if watch.wait(lambda w: w.status is not last, 3600.0):
                last = watch.status
                print(status_line(last), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        transport.close()
    return 0


def cmd_acknowledge(args) -> int:
    """An operator acknowledges the driver's safe state (driver recover = "acknowledge"): it recovers. Says what the
    driver did with it: recovered (to ready, or running once the controller commands), ignored it, or not answered."""
    import time as _time
    from core import msgs, topics
    from drivers.driver import DriverState
    from rig.operator import DriverWatch, status_line
    scn, endpoint, transport = _operator_session(args, "operator")
    try:
        watch = DriverWatch(transport, scn.rig_id)
        before = _first_status(watch, scn, endpoint, args.timeout)
        if before.state == DriverState.FAILED:
            print(f"a failed driver takes no acknowledgement, only a restart: {status_line(before)}")
            return 1
        if before.state != DriverState.SAFE:
            print(f"nothing to acknowledge: {status_line(before)}")
            return 0
        key = topics.key(scn.rig_id, topics.ACKNOWLEDGE)
        seen = len(watch.events)
        transport.put(key, msgs.Acknowledge.encode(msgs.Acknowledge(stamp_ns=_time.time_ns(), text=args.text)),
                      msgs.Acknowledge)
        answers = ("acknowledged", "acknowledge_ignored")

        def answer(w):
            return next((e for e in w.events[seen:] if e.code in answers), None)
        if not watch.wait(lambda w: answer(w) is not None, args.wait):
            raise RigError(f"the driver did not answer the acknowledgement on {key} within {args.wait:g} s "
                           f"(its state: {status_line(watch.status)})")
        got = answer(watch)
        print(f"driver: {got.text}")
        if got.code == "acknowledge_ignored":
            return 1
        after = len(watch.events)

        def ready(w):   # the recovery's end: the driver's "ready" event ("recovered from: ...")
            return next((e for e in w.events[after:] if e.code == "ready"), None)
        if not watch.wait(lambda w: ready(w) is not None, args.wait):
            raise RigError(f"acknowledged, but not re-armed within {args.wait:g} s: {status_line(watch.status)}")
        print(f"driver: {ready(watch).text}")
        watch.wait(lambda w: w.status.stamp_ns > ready(w).stamp_ns, 2.0)   # the status after it, if one comes soon
        print(status_line(watch.status))
        return 0
    finally:
        transport.close()


def cmd_campaign(args) -> int:
    """The fault campaign (rig/campaign.py, docs/safety.md §4): one split-placement rig per fault, a table."""
    import tempfile
    from rig.campaign import FAULTS, Outcome, campaign_scenario, run_campaign
    names = args.only or list(FAULTS)
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        raise RigError(f"unknown fault(s) {unknown}; known: {', '.join(FAULTS)}")
    with tempfile.TemporaryDirectory(prefix="rig-campaign-") as tmp:
        scn = campaign_scenario(args.scenario, Path(tmp), security=args.security)
        results = run_campaign(scn, names, Path(tmp), progress=not args.quiet)
    print(Outcome.HEADER)
    for r in results:
        print(r.row())
    return 0


def cmd_report(args) -> int:
    from experiments.events import plant_instability
    from experiments.wrist_report import Metrics, plot, score
    if args.scenario is not None:
        scn = _scenario(args.scenario)
    else:   # the scenario and the law the log ran (before, the default wrist scenario scored every log)
        from core.mcaplog import LogError
        from rig.rerun import logged_scenario
        try:
            scn, meta = logged_scenario(Path(args.log))
        except LogError as exc:
            raise RigError(f"{exc}; give --scenario") from None
        args.law = args.law or meta.get("law")
    unstable = plant_instability(Path(args.log))
    if scn.arm is not None:
        args.executor, args.no_plot = "log", False
        rc = _arm_results(scn, {args.law or "log": Path(args.log)}, args, Path(args.log).parent)
    else:
        m = score(Path(args.log), scn, args.law or "?")
        print(Metrics.header())
        print(m.row())
        if m.truncated:
            print("(log was truncated and recovered)")
        png = plot({args.law or "log": Path(args.log)}, scn, Path(args.log).with_suffix(".png"))
        print(f"plot: {png}")
        rc = 0
    if unstable:
        print(f"error: this run is invalid: {unstable}", file=sys.stderr)
        return 1
    return rc


def _board_frame_names(log: Path) -> dict:
    """The F/T board's identifiers by name, from the log's own scenario (none for a log without one: its ids show
    as numbers)."""
    from core.mcaplog import LogError
    from rig.rerun import logged_scenario
    from rig.scenario import ScenarioError
    try:
        scn, _ = logged_scenario(log)
    except (LogError, ScenarioError, OSError):
        return {}
    return scn.driver.ft.frame_names()


def cmd_log(args) -> int:
    from core.mcaplog import other_schema_types, read_log, read_log_report, recover, sequence_gaps
    from experiments import bus_report
    if args.action == "info":
        messages, report = read_log_report(args.path)
        counts = {}
        for m in messages:
            counts[m.topic] = counts.get(m.topic, 0) + 1
        gaps = sequence_gaps(messages)
        print(f"{args.path}: {len(messages)} messages{f' ({report.line()})' if report.truncated else ''}")
        for topic, n in sorted(counts.items()):
            missing = f"  ({gaps[topic]} missing: gaps in its publisher's numbers)" if topic in gaps else ""
            print(f"  {n:>8}  {topic}{missing}")
        print(f"missing messages: {sum(gaps.values())} on {len(gaps)} topic(s)" if gaps else
              "missing messages: none (every topic's numbers run without a gap)")
        older = sorted(other_schema_types(messages))
        if older:
            print(f"schemas: {', '.join(older)} written by another version of the rig (read by the log's own "
                  f"schema; fields added since at their defaults)")
        from experiments.events import event_lines
        for line in event_lines(messages):
            print(line)
        for line in bus_report.census_lines(messages, _board_frame_names(Path(args.path))):
            print(line)
    elif args.action == "export":
        if not args.out:
            raise RigError("log export needs an output file: rig log export IN.mcap OUT.{log,asc,blf,csv} [--topic KEY]")
        messages, _ = read_log(args.path)
        out = Path(args.out)
        try:
            if args.topic:
                n = bus_report.export_topic_csv(messages, args.topic, out)
                print(f"{n} messages of {args.topic} into {out}")
            else:
                fr = bus_report.frames(messages)
                if not fr:
                    raise RigError(f"{args.path} holds no CAN frames (recorded with [driver] record_bus = true)")
                n = bus_report.export_can(fr, out)
                print(f"{n} CAN frames into {out}")
        except ValueError as exc:
            raise RigError(str(exc)) from None
    else:
        if not args.out:
            raise RigError("log recover needs an output path: rig log recover IN.mcap OUT.mcap")
        n = recover(args.path, args.out)
        print(f"recovered {n} messages into {args.out}")
    return 0


def cmd_eds(args) -> int:
    from devices import epos2
    print(epos2.write_eds(Path(args.out) if args.out else epos2.EDS_PATH))
    return 0


def cmd_bench(args) -> int:
    from rig.bench import main as bench_main
    if args.soak_setup is not None and args.soak is None:
        raise RigError("--soak-setup is the soak's set-up: give --soak S as well")
    try:
        return bench_main(quick=args.quick, only=[n for n in (args.only or "").split(",") if n], soak_s=args.soak,
                          soak_setup=args.soak_setup)
    except ValueError as exc:
        raise RigError(str(exc)) from None


def _case_overrides(path: Path) -> dict[str, dict]:
    """A TOML file of case changes, one table per case ([ch6-periodic] "environment.k_h" = 80, or nested tables
    [ch6-periodic.environment] k_h = 80), as {case: {dotted path: value}}."""
    import tomllib
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise RigError(f"--overrides {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"--overrides {path}: not valid TOML ({exc})") from None

    def flat(table: dict, prefix: str = "") -> dict:
        out = {}
        for key, value in table.items():
            if isinstance(value, dict):
                out.update(flat(value, f"{prefix}{key}."))
            else:
                out[f"{prefix}{key}"] = value
        return out
    bad = [k for k, v in raw.items() if not isinstance(v, dict)]
    if bad:
        raise RigError(f"--overrides {path}: {', '.join(bad)}: give changes in a table per case, e.g. [ch6-periodic]")
    return {name: flat(table) for name, table in raw.items()}


def cmd_studies(args) -> int:
    from experiments import studies
    names = [n for n in (args.only or "").split(",") if n]
    if args.rig and args.nancy:
        raise RigError("--rig and --nancy are two different studies: give one")
    if (args.cluster or args.fresh) and not args.sweep:
        raise RigError("--cluster and --fresh are options of --sweep")
    if args.sweep and (args.rig or args.nancy or args.set or args.overrides):
        raise RigError("--sweep runs the fast-path studies over their own grids (experiments/sweeps.py): "
                       "not with --rig, --nancy, --set or --overrides")
    args.out = args.out or ("figures/rig" if args.rig else "figures/nancy" if args.nancy else
                            "figures/sweep" if args.sweep else "figures")
    if args.sweep:
        from experiments import sweeps
        try:
            rows = sweeps.sweep(names, Path(args.out), workers=args.workers or 2, cluster=args.cluster,
                                fresh=args.fresh)
        except ValueError as exc:
            raise RigError(str(exc)) from None
        print(sweeps.HEADER)
        for r in rows:
            print(r.row())
        full = sum(r.held == len(r.outcomes) for r in rows)
        print(f"{full} of {len(rows)} claims hold in every variation; sweep.md and sweep.png in {args.out}")
        return 0
    from experiments import cases
    try:
        changes = cases.parse_settings(args.set or [])
        for path in args.overrides or []:
            for name, ch in _case_overrides(Path(path)).items():
                changes.setdefault(name, {}).update(ch)
        if args.limits:
            with cases.overrides(changes):
                rows = cases.limits([n for n in names if n in cases.CASES] or None)
            print(cases.LIMITS_HEADER)
            print("\n".join(rows))
            print(f"{len(rows)} loops, the smallest margin {min(float(r.split('|')[7]) for r in rows):.3g} "
                  f"(docs/stability.md)")
            return 0
        if (args.executor != "deterministic" or args.pin or args.rt_priority is not None or args.retries) \
                and not args.nancy:
            raise RigError("--executor, --rt-priority, --pin and --retries are options of --nancy (the arm studies run "
                           "on the fast path; --rig runs them through the deterministic rig)")
        if args.retries and args.executor != "realtime":
            raise RigError("--retries repeats a real-time run that did not keep its loop: give --executor realtime")
        if changes and args.nancy:
            raise RigError("--set and --overrides vary the arm cases; the Nancy experiments are scenarios "
                           "(edit their TOML)")
        with cases.overrides(changes):
            if args.nancy:
                from rig import nancy
                if args.rt_priority is not None:
                    import os
                    from rig.launcher import RT_PRIORITY_ENV
                    os.environ[RT_PRIORITY_ENV] = str(args.rt_priority)   # the rig's processes inherit it
                claims = nancy.run(Path(args.out), names, workers=args.workers, executor=args.executor, pin=args.pin,
                                   retries=args.retries)
            elif args.rig:
                from rig import hil_studies
                claims = hil_studies.run(names, Path(args.out))
            else:
                claims = studies.run(names, Path(args.out))
    except ValueError as exc:
        raise RigError(str(exc)) from None
    for name, ch in changes.items():
        print("with " + ", ".join(f"{name}.{k} = {v!r}" for k, v in ch.items()))
    print(studies.HEADER)
    for c in claims:
        print(c.row())
    held = sum(c.holds for c in claims)
    print(f"{held} of {len(claims)} claims hold; figures and table.md in {args.out}")
    return 0


def _positive_floats(text: str) -> list[float]:
    return [_positive_float(part.strip()) for part in text.split(",")]


def _port(text: str) -> int:
    """A TCP port, 0 (a free one) .. 65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port: 0 (a free one) .. 65535")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a positive finite number")
    return value


def _law_options(p) -> None:
    p.add_argument("--law", help="the law to run (default: the log's)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="a parameter of the law (repeatable)")


def _placement(text: str) -> str:
    """--placement: a named placement or groups of components (rig/placement.py), checked here."""
    try:
        placement_groups(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _port_options(p) -> None:
    _security_option(p)
    p.add_argument("--zenoh-port", type=_port, metavar="N",
                   help="real-time executor: the zenoh router on 127.0.0.1:N (0: a free port); default: the scenario's")
    p.add_argument("--can-port", type=_port, metavar="N",
                   help="real-time executor: the virtual CAN hub on 127.0.0.1:N (0: a free port); default: the scenario's")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig", description="Nancy wrist HIL rig (Li, NUS 2013): emulated EPOS2 70/10 "
                                "and ATI Mini40 on CAN, CANopen driver, thesis controllers, zenoh, MCAP.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario file with each of its laws and print the metrics table")
    r.add_argument("scenario")
    r.add_argument("--executor", choices=EXECUTORS, default="deterministic",
                   help="deterministic: one process, simulated time; lockstep: one process per component on one "
                        "virtual clock (the same payloads); realtime: wall-clock time, --placement")
    r.add_argument("--law", action="append", help="law to run (repeatable; default: the scenario's laws)")
    r.add_argument("--rt-priority", type=int, metavar="N",
                   help="run every rig process at SCHED_FIFO priority N (1-99; needs root or CAP_SYS_NICE)")
    r.add_argument("--pin", action="store_true", help="real-time executor: the control loop's process alone on the "
                   "last CPU, the other processes on the rest ($RIG_CPUS per process)")
    r.add_argument("--hardware", action="store_true",
                   help="real drive and sensor on the scenario's [bus]: router, recorder, controller, driver only")
    r.add_argument("--placement", type=_placement, help="real-time and lockstep executors: which components share a "
                   "process (fastloop: sim, controller, driver and human in one; split: one per component; or groups as "
                   f"sim,driver{GROUP_SEP}controller, the others alone); default: the scenario's [realtime]")
    r.add_argument("--out", default=str(LOGS))
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--no-plot", action="store_true")
    _port_options(r)
    r.set_defaults(fn=cmd_run)
    d = sub.add_parser("demo", help="the point-to-point wrist experiment, both laws, through all rig processes")
    d.add_argument("--executor", choices=EXECUTORS, default="deterministic")
    d.add_argument("--placement", type=_placement, help="as for rig run")
    d.add_argument("--out", default=str(LOGS))
    d.add_argument("--quiet", action="store_true")
    d.add_argument("--no-plot", action="store_true")
    _port_options(d)
    d.set_defaults(fn=cmd_demo)
    dv = sub.add_parser("devices", help="the emulated EPOS2 and ATI board alone on the virtual CAN bus (no driver), "
                                        "for your own CANopen master")
    dv.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO))
    dv.add_argument("--can-port", type=_port, metavar="N", help="the hub's loopback port (0: a free one); default: "
                                                                 "the scenario's [bus] channel")
    dv.set_defaults(fn=cmd_devices)
    s = sub.add_parser("service", help="run one process of the real-time executor (used by the launcher and docker compose)")
    s.add_argument("name", help="router, canbus, or the components the process hosts, comma-separated "
                                "(sim, driver, controller, human, recorder; e.g. sim,controller,human,driver)")
    s.add_argument("--lockstep", metavar="SOCKET", help="lockstep executor: serve the coordinator on this Unix socket")
    s.add_argument("--batch", type=float, default=0.0, metavar="S",
                   help="send this process's messages to the others in one zenoh sample every S s (0: each at once)")
    s.add_argument("--scenario", required=True)
    s.add_argument("--law", default="zero_force")
    s.add_argument("--log", default=str(LOGS / "rig.mcap"))
    s.add_argument("--zenoh", help="zenoh endpoint (router: listen; others: connect)")
    s.add_argument("--can-channel", help="CAN channel, overriding the scenario's [bus] channel")
    s.add_argument("--listen", help="listen address of the router or the CAN hub")
    _security_option(s)
    s.set_defaults(fn=cmd_service)
    sc = sub.add_parser("security", help="zenoh logins and access control: `rig security init DIR` makes a password "
                                         "per process and the rules by role (docs/safety.md)")
    sc.add_argument("action", choices=("init",))
    sc.add_argument("dir", help="the credentials directory (created, mode 0700)")
    sc.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="for the rig id (and a user per process of "
                                                                       "its [realtime] placement)")
    sc.add_argument("--placement", type=_placement, action="append", help="a user per process of this placement "
                    "too (groups as sim,driver/controller; the named placements always have theirs; repeatable)")
    sc.set_defaults(fn=cmd_security)
    co = sub.add_parser("compose", help="write the docker compose file of a placement: the launcher's processes "
                                        "and commands (docker-compose.yml and compose.split.yml are its output)")
    co.add_argument("--placement", type=_placement, default="fastloop",
                    help="fastloop (default), split, or groups as sim,driver/controller")
    co.add_argument("--secure", action="store_true", help="the override with the logins instead (compose.secure.yml)")
    co.add_argument("--out", metavar="FILE", help="write here instead of standard output")
    co.set_defaults(fn=cmd_compose)
    tu = sub.add_parser("tune", help="regulation tuning of the scenario's EPOS2 axis through CANopen: identification, "
                                     "gains, verification steps, a plot, a DCF (emulated drive unless --hardware)")
    tu.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO))
    tu.add_argument("--hardware", action="store_true", help="the real drive on the scenario's [bus]: it moves the motor")
    tu.add_argument("--node", type=int, help="one axis's node id (default: every axis, the last one first)")
    tu.add_argument("--out", default=str(LOGS / "tune"))
    per_axis = "; a comma-separated list gives one per axis, in the scenario's [[driver.axis]] order"
    tu.add_argument("--current-bandwidth", type=_positive_floats, default=[1000.0], metavar="HZ", help=per_axis[2:])
    tu.add_argument("--velocity-bandwidth", type=_positive_floats, default=[20.0], metavar="HZ", help=per_axis[2:])
    tu.add_argument("--position-bandwidth", type=_positive_floats, default=[8.0], metavar="HZ", help=per_axis[2:])
    tu.add_argument("--damping", type=_positive_floats, default=[0.7], help="of the position loop" + per_axis)
    tu.add_argument("--max-current", type=_positive_float, default=2.0, metavar="A", help="the drive's limit while tuning")
    tu.add_argument("--travel", type=_positive_float, default=0.3, metavar="RAD", help="either side of the start")
    tu.add_argument("--max-velocity", type=_positive_float, default=1.0, metavar="RAD_S", help="at the joint")
    tu.add_argument("--heartbeat-timeout", type=_positive_float, default=0.25, metavar="S",
                    help="the drive faults when the tuner's heartbeat stops this long")
    tu.set_defaults(fn=cmd_tune)
    ry = sub.add_parser("replay", help="a log's messages onto zenoh and its CAN frames onto a bus (canplayer), at "
                                       "the recorded timing")
    ry.add_argument("log")
    ry.add_argument("--zenoh", metavar="ENDPOINT", help="publish the messages through this zenoh router "
                    "(e.g. tcp/127.0.0.1:7447)")
    ry.add_argument("--can", metavar="INTERFACE:CHANNEL", help="play the CAN frames onto this python-can bus "
                    "(rigcan:127.0.0.1:29536, socketcan:can0, pcan:PCAN_USBBUS1, ...)")
    ry.add_argument("--bitrate", type=int, default=1_000_000)
    ry.add_argument("--can-ids", type=_can_ids, metavar="IDS", help="only these frames (e.g. 0x000,0x080,0x201,0x601)")
    ry.add_argument("--rate", type=float, default=1.0, help="times the recorded speed (0: as fast as possible)")
    ry.add_argument("--start", type=float, default=0.0, metavar="S", help="from this many s after the log's start")
    ry.add_argument("--end", type=float, metavar="S", help="up to this many s after the log's start")
    ry.add_argument("--topic", action="append", metavar="PATTERN",
                    help="only keys matching (repeatable; e.g. 'joint/**' or a full key expression)")
    ry.add_argument("--loop", action="store_true", help="start over at the end (q or Ctrl-C stops)")
    ry.set_defaults(fn=cmd_replay)
    rr = sub.add_parser("rerun", help="a log's run again (its scenario, seed and person) with another law or "
                                       "parameters, deterministic; the two side by side")
    rr.add_argument("log")
    _law_options(rr)
    rr.add_argument("--human", choices=("log", "emulator"), default="log",
                    help="the person: the log's recorded intention (default) or the human emulator again")
    rr.add_argument("--out", default=str(LOGS))
    rr.add_argument("--quiet", action="store_true")
    rr.set_defaults(fn=cmd_rerun)
    rg = sub.add_parser("regress", help="a log's joint states and wrenches through the controller as the code is "
                                        "now: its commands against the recorded ones")
    rg.add_argument("log")
    _law_options(rg)
    rg.set_defaults(fn=cmd_regress)
    vw = sub.add_parser("viewer", help="the Foxglove live view: a WebSocket server bridging the rig's topics "
                                       "(its own process, off the fast loop)")
    vw.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="for the rig id and the zenoh endpoint")
    vw.add_argument("--zenoh", metavar="ENDPOINT", help="the rig's router (default: the scenario's)")
    vw.add_argument("--host", default="127.0.0.1")
    vw.add_argument("--port", type=_port, default=8765, help="the WebSocket port (0: a free one)")
    _security_option(vw)
    vw.set_defaults(fn=cmd_viewer)
    ak = sub.add_parser("acknowledge", help="acknowledge the driver's safe state after a fault: it re-arms the drives "
                                            "(driver recover = \"acknowledge\", the default)")
    ak.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="for the rig id and the zenoh endpoint")
    ak.add_argument("--zenoh", metavar="ENDPOINT", help="the rig's router (default: the scenario's)")
    ak.add_argument("--text", default="", help="who acknowledges and why (in the driver's event)")
    ak.add_argument("--timeout", type=_positive_float, default=3.0, help="s to wait for the driver's status (default 3)")
    ak.add_argument("--wait", type=_positive_float, default=10.0, help="s to wait for the driver's answer and for it to be "
                                                             "re-armed (default 10)")
    _security_option(ak)
    ak.set_defaults(fn=cmd_acknowledge)
    st = sub.add_parser("status", help="the driver's state (and why it is safe), cycles, missed cycles, latency")
    st.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="for the rig id and the zenoh endpoint")
    st.add_argument("--zenoh", metavar="ENDPOINT", help="the rig's router (default: the scenario's)")
    st.add_argument("--timeout", type=_positive_float, default=3.0, help="s to wait for the driver's status (default 3)")
    st.add_argument("--watch", action="store_true", help="print each new status until Ctrl-C")
    _security_option(st)
    st.set_defaults(fn=cmd_status)
    cp = sub.add_parser("campaign", help="the fault campaign: kill -9 / SIGSTOP of each process, an outside CAN "
                                         "master; what the drive did, as a table (docs/safety.md §4)")
    cp.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    cp.add_argument("--only", action="append", metavar="FAULT", help="this fault only (repeatable), e.g. 'kill driver'")
    cp.add_argument("--quiet", action="store_true")
    _security_option(cp)
    cp.set_defaults(fn=cmd_campaign)
    rp = sub.add_parser("report", help="metrics and a plot from a log")
    rp.add_argument("log")
    rp.add_argument("--scenario", help="score against this scenario (default: the one the log ran)")
    rp.add_argument("--law", help="the row's label (default: the law the log ran)")
    rp.set_defaults(fn=cmd_report)
    lg = sub.add_parser("log", help="inspect or recover an MCAP log")
    lg.add_argument("action", choices=("info", "recover", "export"),
                    help="info: messages per topic, those missing (gaps in their publishers' numbers) and the CAN "
                         "census; recover: rewrite a truncated log; export: the CAN frames to OUT by its suffix (.log "
                         "candump, .asc, .blf, .csv), or --topic KEY to CSV")
    lg.add_argument("path")
    lg.add_argument("out", nargs="?")
    lg.add_argument("--topic", help="export: this topic's messages as CSV (a key as `rig log info` lists it)")
    lg.set_defaults(fn=cmd_log)
    e = sub.add_parser("eds", help="write the EDS of the emulated EPOS2 70/10")
    e.add_argument("--out")
    e.set_defaults(fn=cmd_eds)
    st = sub.add_parser("studies", help="the thesis's simulation studies (ch. 2-6): figures and a claims table")
    st.add_argument("--only", help="comma-separated subset of ch2,ch3,ch4,ch5,ch6 (with --rig: of the rig cases)")
    st.add_argument("--rig", action="store_true", help="the arm cases through the whole rig (deterministic executor): "
                    "CAN, EPOS2 drives, the handle's F/T sensor, the driver and the arm controller service")
    st.add_argument("--nancy", action="store_true", help="the thesis's Nancy experiments (ch. 5.5, 6.5) on the wrist rig, "
                    "with the simulated person (docs/nancy.md); --only takes experiment names, e.g. ch6-periodic")
    st.add_argument("--workers", type=int, default=None, help="--nancy, --sweep: processes running the experiments "
                    "(default: --nancy the CPUs, at most 4; --sweep 2)")
    st.add_argument("--out", default=None, help="figures and table.md (default figures, --rig figures/rig, --nancy "
                    "figures/nancy)")
    st.add_argument("--sweep", action="store_true", help="each study over a grid of variations of its cases "
                    "(experiments/sweeps.py): in how many each claim holds")
    st.add_argument("--cluster", metavar="ADDRESS", help="--sweep: run the points on a Dask cluster, e.g. "
                    "tcp://10.0.0.5:8786 (its workers need this project installed; pip install 'nancy-rig[cluster]')")
    st.add_argument("--fresh", action="store_true", help="--sweep: run every point again (default: a point whose "
                    "result is cached under OUT/cache by the same code is read back)")
    st.add_argument("--executor", choices=("deterministic", "realtime"), default="deterministic",
                    help="--nancy: realtime runs each experiment through the real-time rig, one after another (a run "
                         "that does not keep its loop scores no claim; out/timing.md)")
    st.add_argument("--rt-priority", type=int, metavar="N", help="--nancy --executor realtime: SCHED_FIFO priority N")
    st.add_argument("--pin", action="store_true", help="--nancy --executor realtime: the loop's process on its own CPU")
    st.add_argument("--retries", type=int, default=0, metavar="N", help="--nancy --executor realtime: run a run that "
                    "did not keep its loop again, up to N times (every attempt in timing.md)")
    st.add_argument("--limits", action="store_true", help="print each law's sampled loops with their limits and "
                    "margins (docs/stability.md) instead of running; --only takes case names")
    st.add_argument("--set", action="append", metavar="CASE.PARAMETER=VALUE", help="vary an arm case (experiments/"
                    "cases.py), e.g. ch6-periodic.environment.k_h=80, ch6-periodic.trial_s=30, ch3-free.noise=0.01; "
                    "repeatable")
    st.add_argument("--overrides", action="append", metavar="FILE", help="a TOML file of case changes, a table per "
                    "case ([ch6-periodic.environment] k_h = 80)")
    st.set_defaults(fn=cmd_studies)
    b = sub.add_parser("bench", help="benchmarks: executor speed, control rate, latency, memory")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--only", help="comma-separated parts: deterministic, anatomy, logwriter, fastpath, runner, ati, sync, arms, lockstep, realtime, "
                                  "hog (the real-time and lockstep runs beside a CPU hog on every core); and only when "
                                  "named, instructions (the deterministic executor's instructions per ms, valgrind)")
    b.add_argument("--soak", type=float, metavar="S", help="only the real-time soak: S s of the fast loop (600: the "
                   "10-minute soak), missed-cycle bursts and RSS growth")
    b.add_argument("--soak-setup", metavar="SETUP",
                   help="the soak's real-time set-up: fifo (SCHED_FIFO 10, the loop pinned; the default where the user "
                        "may), pin (pinned, normal priority), spin (pinned and polling its waits, [realtime] spin = "
                        "0.001), normal")
    b.set_defaults(fn=cmd_bench)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    from core.transport import TransportError
    from drivers.sequence import DeviceError
    from rig.scenario import ScenarioError
    try:
        rc = args.fn(args)
        sys.stdout.flush()   # a closed pipe shows here, not in the interpreter's last flush
        return rc
    except FileNotFoundError as exc:
        print(f"error: {exc.filename}: no such file" if exc.filename else f"error: {exc}", file=sys.stderr)
        return 2
    except (ScenarioError, DeviceError, RigError, TransportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # the reader went (`rig log info LOG | head`): the rest of the output goes nowhere
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141            # what a shell reports for a writer a SIGPIPE ended


if __name__ == "__main__":
    sys.exit(main())
