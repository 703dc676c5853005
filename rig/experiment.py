"""Experiments: build the components of a scenario, run them in either executor, score the log (DESIGN.md §8)."""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig import topics
from rig.mcaplog import read_log
from rig.runtime import DeterministicExecutor
from rig.scenario import Scenario

SERVICES = ("sim", "driver", "controller", "human", "recorder")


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
                                 period_s=scn.period)
    if name == "human":
        from services.human import HumanOperator
        return HumanOperator(scn.human, joint=scn.driver.axis.joint)
    if name == "recorder":
        from services.recorder import Recorder
        return Recorder(log_path, scn.flush_interval, metadata={"scenario": scn.name, "law": law, "seed": scn.seed})
    raise ValueError(f"unknown service {name!r} (known: {', '.join(SERVICES)})")


def _build_arm(scn: Scenario, name: str, law: str):
    arm, case = scn.arm, scn.arm.arm_case
    if name == "sim":
        from sim.arm_world import ArmWorld
        return ArmWorld(case.plant, case.environment(), arm.node_ids, arm.joints, drive=scn.arm_drive,
                        channel=scn.driver.channel, ft=scn.driver.ft, bus_bitrate=scn.bus.bitrate,
                        control_period_s=scn.period)
    from services.arm_controller import ArmControllerService
    return ArmControllerService(case, law, arm.joints, sensor=scn.driver.sensor, period_s=scn.period,
                                armature=scn.arm_drive.armature, velocity=arm.velocity,
                                velocity_bandwidth=arm.velocity_bandwidth)


def log_path_for(scn: Scenario, law: str, executor: str, out_dir: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return out_dir / f"{scn.name}-{law}-{executor}-{stamp}.mcap"


def run_deterministic(scn: Scenario, law: str, log_path: Path, progress: bool = False, extra=()) -> DeterministicExecutor:
    """All components in one process, simulated time; returns the executor (for its counters)."""
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate)
    from rig.launcher import services_for
    comps = [build(scn, n, law, log_path) for n in ("recorder", "sim", "controller", "human", "driver")
             if n in services_for(scn)]
    ex.add(*comps, *extra)
    driver = comps[-1]
    t_total = scn.duration + 1.0  # the driver boots in ~0.6 s of simulated time before the human starts

    def show(t_ns):
        print(f"\r  [{law}] simulated {t_ns / 1e9:5.1f} / {t_total:.1f} s  driver {driver.state}", end="", file=sys.stderr, flush=True)
    try:
        ex.run(int(t_total * 1e9), progress=show if progress else None)
    finally:
        ex.finish()
        if progress:
            print(file=sys.stderr)
    if driver.error is not None:
        raise driver.error
    return ex


@dataclass
class Metrics:
    law: str
    peak_torque: float      # N m, peak |measured interaction torque| (sensor Tz)
    rms_torque: float       # N m
    final_error: float      # rad, |q(end) - final target|
    truth_rms_torque: float
    commands: int
    truncated: bool

    def row(self) -> str:
        return (f"{self.law:<12} {self.peak_torque:>10.4f} {self.rms_torque:>10.4f} {self.final_error:>12.5f} "
                f"{self.truth_rms_torque:>12.4f} {self.commands:>9d}")

    @staticmethod
    def header() -> str:
        return (f"{'law':<12} {'peak |T| Nm':>10} {'RMS T Nm':>10} {'final err rad':>12} "
                f"{'truth RMS Nm':>12} {'commands':>9}")


def score(log: Path, scn: Scenario, law: str) -> Metrics:
    """Peak and RMS interaction torque over the experiment (from the first published state to its end)."""
    messages, truncated = read_log(log)
    joint = scn.driver.axis.joint
    k_w = topics.key(scn.rig_id, topics.WRENCH, sensor=scn.driver.sensor)
    k_s = topics.key(scn.rig_id, topics.JOINT_STATE, joint=joint)
    k_t = topics.key(scn.rig_id, topics.TRUTH, joint=joint)
    k_c = topics.key(scn.rig_id, topics.COMMAND, joint=joint)
    states = [m.decode() for m in messages if m.topic == k_s]
    if not states:
        raise RuntimeError(f"{log}: no joint state recorded: the driver never became ready")
    t0 = states[0].stamp_ns
    t1 = t0 + int(scn.duration * 1e9)
    tz = np.array([w.torque_z for w in (m.decode() for m in messages if m.topic == k_w) if t0 <= w.stamp_ns <= t1])
    truth = np.array([t.tau_human for t in (m.decode() for m in messages if m.topic == k_t) if t0 <= t.stamp_ns <= t1])
    last = [s for s in states if s.stamp_ns <= t1][-1]
    commands = sum(1 for m in messages if m.topic == k_c)
    return Metrics(law=law, peak_torque=float(np.abs(tz).max()), rms_torque=float(np.sqrt(np.mean(tz ** 2))),
                   final_error=abs(last.position - scn.human.final_target),
                   truth_rms_torque=float(np.sqrt(np.mean(truth ** 2))) if truth.size else math.nan,
                   commands=commands, truncated=truncated)


def plot(logs: dict[str, Path], scn: Scenario, out: Path) -> Path:
    """Joint angle and external torque per law, laid out like Figs. 6.13-6.14 of the thesis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_q, ax_t) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for law, log in logs.items():
        messages, _ = read_log(log)
        k_s = topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axis.joint)
        k_w = topics.key(scn.rig_id, topics.WRENCH, sensor=scn.driver.sensor)
        st = [m.decode() for m in messages if m.topic == k_s]
        wr = [m.decode() for m in messages if m.topic == k_w]
        t0 = st[0].stamp_ns
        ax_q.plot([(s.stamp_ns - t0) / 1e9 for s in st], [s.position for s in st], label=law)
        ax_t.plot([(w.stamp_ns - t0) / 1e9 for w in wr], [w.torque_z for w in wr], label=law, lw=0.6)
    for target in scn.human.targets:
        ax_q.axhline(target, ls="--", color="grey", lw=0.8)
    ax_q.set_ylabel("joint angle (rad)")
    ax_t.set_ylabel("external torque Tz (N m)")
    ax_t.set_xlabel("time (s)")
    ax_q.legend()
    ax_q.set_title(f"{scn.name}: joint angle and external torque (cf. thesis Figs. 6.13-6.14)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
