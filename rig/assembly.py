"""Assembly: the components of a scenario, built once for every executor, and a deterministic run of them."""
from __future__ import annotations

import time
from pathlib import Path

from core.progress import Progress, pace
from executors.deterministic import DeterministicExecutor
from rig.scenario import Scenario

SERVICES = ("sim", "driver", "controller", "human", "recorder")
DETERMINISTIC_ORDER = ("recorder", "sim", "controller", "human", "driver")   # the order of setup (lockstep: the same)
boot_margin_s = 1.0   # simulated s beyond the experiment: the driver boots in ~0.6 s before the human starts


def realtime_runner(scn: Scenario, transport, process: str, lead: bool = True, spin: bool | None = None, **kw):
    """A real-time runner on the scenario's timing: its seed, control period, overrun bound, bus bit rate, message
    latency and view period; `lead=False` for a process that must keep to the wall clock (no run-ahead),
    `spin=False` for one off the loop (no polling; default: as `lead`). `kw`: the runner's other options."""
    spin = lead if spin is None else spin
    from executors.realtime import RealtimeRunner
    return RealtimeRunner(scn.rig_id, transport, seed=scn.seed, process=process,
                          lead_s=scn.realtime.lead if lead else 0.0, cycle_s=scn.period, overrun_s=scn.overrun_s,
                          bitrate=scn.bus.bitrate, latency=scn.latency.message, view_s=scn.realtime.view,
                          spin_s=scn.realtime.spin if spin else 0.0, **kw)


def build(scn: Scenario, name: str, law: str, log_path: Path | None = None):
    """One component of the rig, the same object for both executors."""
    if scn.arm is not None and name in ("sim", "controller"):
        return _build_arm(scn, name, law)
    if name == "sim":
        if len(scn.driver.axes) > 1:  # several nodes: a bench of independent axes (no hand, no F/T board)
            from sim.drives import AxisBench
            return AxisBench([a.node_id for a in scn.driver.axes], scn.plant, channel=scn.driver.channel)
        from sim.world import SimWorld
        return SimWorld(scn.plant, node_id=scn.driver.axis.node_id, channel=scn.driver.channel,
                        joint=scn.driver.axis.joint, ft=scn.driver.ft,
                        bus_bitrate=scn.bus.bitrate)
    if name == "driver":
        from drivers.driver import Driver
        return Driver(scn.driver)
    if name == "controller":
        from services.controller import ControllerService
        return ControllerService(scn.make_law(law), joint=scn.driver.axis.joint, sensor=scn.driver.sensor,
                                 period_s=scn.period, compute=scn.latency.controller)
    if name == "human":
        from services.human import HumanOperator
        return HumanOperator(scn.human, joint=scn.driver.axis.joint)
    if name == "recorder":
        from services.recorder import Recorder
        return Recorder(log_path, scn.flush_interval, metadata=log_metadata(scn, law))
    raise ValueError(f"unknown service {name!r} (known: {', '.join(SERVICES)})")


def log_metadata(scn: Scenario, law: str) -> dict:
    """What a log says of its run, enough to run it again (rig/rerun.py): the scenario file's text and the values
    a caller may have changed after loading it (duration, seed)."""
    try:
        text = scn.path.read_text()
    except OSError:
        text = ""
    return {"scenario": scn.name, "law": law, "seed": scn.seed, "duration": repr(scn.duration),
            "scenario_toml": text}


def _build_arm(scn: Scenario, name: str, law: str):
    arm, case = scn.arm, scn.arm.arm_case
    if name == "sim":
        from sim.arm_world import ArmWorld
        from experiments.cases import plant_file
        return ArmWorld(case.plant, case.environment(), arm.node_ids, arm.joints, drive=scn.arm_drive,
                        channel=scn.driver.channel, ft=scn.driver.ft, bus_bitrate=scn.bus.bitrate,
                        control_period_s=scn.period, model_file=plant_file(case))
    from control import model as cm
    from experiments.cases import build_law, law_model
    from services.arm_controller import ArmControllerService, ArmTrials
    rm = cm.with_armature(law_model(case), scn.arm_drive.armature)
    plan = ArmTrials(case.name, case.trials, case.trial_s, case.environment().space, case.rebias_at_s)
    return ArmControllerService(build_law(case, law, rm, scn.period, delay=1), rm, plan, arm.joints, sensor=scn.driver.sensor,
                                period_s=scn.period, velocity=arm.velocity, velocity_bandwidth=arm.velocity_bandwidth)


def log_path_for(scn: Scenario, law: str, executor: str, out_dir: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return out_dir / f"{scn.name}-{law}-{executor}-{stamp}.mcap"


def run_deterministic(scn: Scenario, law: str, log_path: Path, progress: bool = False, extra=(),
                      services=None, executor_type=DeterministicExecutor) -> DeterministicExecutor:
    """All components in one process, simulated time; returns the executor (for its counters). `services`: the
    components to build (default: the scenario's); `extra` ones are added beside them (a replayed person);
    `executor_type`: a DeterministicExecutor subclass (the bench's metered one)."""
    ex = executor_type(scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate, latency=scn.latency.message)
    from rig.placement import services_for
    wanted = services_for(scn) if services is None else services
    comps = [build(scn, n, law, log_path) for n in DETERMINISTIC_ORDER if n in wanted]
    ex.add(*comps, *extra)
    driver = comps[-1]
    t_total = scn.duration + boot_margin_s

    line = Progress(enabled=progress)
    wall = time.perf_counter()

    def show(t_ns: int) -> None:
        line.show(f"  [{law}] simulated {t_ns / 1e9:5.1f} / {t_total:.1f} s  driver {driver.state}  "
                  f"{pace(t_ns / 1e9, t_total, time.perf_counter() - wall)}")
    try:
        ex.run(int(t_total * 1e9), progress=show if progress else None)
    finally:
        ex.finish()
        line.done()
    if driver.error is not None:
        raise driver.error
    return ex
