"""The wrist experiment's score from its log: peak and RMS interaction torque, final error, and the plot laid out
like the thesis's Figs. 6.13-6.14. `scn` is a loaded scenario (rig/scenario.py)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core import msgs, topics
from core.mcaplog import read_log


@dataclass
class Metrics:
    law: str
    peak_torque: float      # N m, peak |measured interaction torque| (sensor Tz)
    rms_torque: float       # N m
    final_error: float      # rad, |q(end) - final target|
    truth_rms_torque: float
    commands: int
    truncated: bool
    peak_motor_torque: float = math.nan   # N m, the drive's largest torque at the joint (truth)
    peak_hand_torque: float = math.nan    # N m, the hand's largest (truth)

    def row(self) -> str:
        return (f"{self.law:<12} {self.peak_torque:>10.4f} {self.rms_torque:>10.4f} {self.final_error:>12.5f} "
                f"{self.truth_rms_torque:>12.4f} {self.peak_motor_torque / self.peak_hand_torque:>11.2f} "
                f"{self.commands:>9d}")

    @staticmethod
    def header() -> str:
        return (f"{'law':<12} {'peak |T| Nm':>10} {'RMS T Nm':>10} {'final err rad':>12} "
                f"{'truth RMS Nm':>12} {'motor/hand':>11} {'commands':>9}")


def score(log: Path, scn, law: str) -> Metrics:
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
    truths = [t for t in (m.decode() for m in messages if m.topic == k_t) if t0 <= t.stamp_ns <= t1]
    truth = np.array([t.tau_human for t in truths])
    motor = np.array([t.tau_motor for t in truths])
    last = [s for s in states if s.stamp_ns <= t1][-1]
    commands = sum(1 for m in messages if m.topic == k_c)
    return Metrics(law=law, peak_torque=float(np.abs(tz).max()), rms_torque=float(np.sqrt(np.mean(tz ** 2))),
                   final_error=abs(last.position - scn.human.final_target),
                   truth_rms_torque=float(np.sqrt(np.mean(truth ** 2))) if truth.size else math.nan,
                   commands=commands, truncated=truncated,
                   peak_motor_torque=float(np.abs(motor).max()) if motor.size else math.nan,
                   peak_hand_torque=float(np.abs(truth).max()) if truth.size else math.nan)


def plot(logs: dict[str, Path], scn, out: Path) -> Path:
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


@dataclass
class SafeStateReport:
    """How much of a run the driver spent in its safe state (joint states flagged FLAG_SAFE_STATE), and why."""
    seconds: float
    of_seconds: float
    reasons: list

    def line(self, law: str) -> str:
        why = "; ".join(self.reasons[:3]) or "no event"
        return (f"{law}: the driver was in its safe state for {self.seconds:.2f} of {self.of_seconds:.2f} s of the "
                f"experiment ({why}): these numbers are not the law's")


def safe_state_time(log: Path, scn) -> SafeStateReport:
    """Seconds of the experiment window (from the first joint state, scn.duration long; an arm run's ends with its
    last trial) with the driver in its safe state, counted on the first joint's published states, and the driver's
    error events in that window."""
    messages, _ = read_log(log)
    joint = scn.driver.axes[0].joint
    k_s = topics.key(scn.rig_id, topics.JOINT_STATE, joint=joint)
    k_e = topics.key(scn.rig_id, topics.EVENTS, source="driver")
    states = [m.decode() for m in messages if m.topic == k_s]
    if not states:
        return SafeStateReport(0.0, 0.0, [])
    t0 = states[0].stamp_ns
    t1 = t0 + int(scn.duration * 1e9)
    k_trial = topics.key(scn.rig_id, topics.TRIAL)
    trials = [m.decode() for m in messages if m.topic == k_trial]
    if trials:   # an arm run ends with its last trial: the controller then releases the arm on purpose
        t1 = min(t1, trials[-1].start_stamp_ns + int(trials[-1].duration * 1e9))
    window = [s for s in states if s.stamp_ns <= t1]
    safe = sum(1 for s in window if s.flags & msgs.FLAG_SAFE_STATE)
    reasons = [f"{e.code}: {e.text}" for e in (m.decode() for m in messages if m.topic == k_e)
               if e.level >= 2 and t0 <= e.stamp_ns <= t1]
    return SafeStateReport(safe * scn.period, len(window) * scn.period, reasons)

