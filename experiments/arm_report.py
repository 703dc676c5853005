"""Scoring and plots of an arm experiment's log (sim/arm_world.py + services/arm_controller.py on the rig).

The trials are cut from the log by the controller's `TrialStart` messages; the ground truth (`ArmTruth`, one per
control sample on the trial's sample instants) is scored against the case: for the iterative chapters (2-3) the
impedance error w of (2.9) from the true q, q', q'' against the case's rest trajectory, and the tracking error;
for every case the RMS of the interaction force and, where a human limb pushes, the distance to its intention.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control import learning as L
from control import model as cm
from core import topics
from experiments import cases as arm_cases
from core.mcaplog import read_log
from experiments.fastpath import Trial


@dataclass
class TrialMetrics:
    trial: int
    samples: int
    rms_force: float       # RMS |f| (N m per joint for joint-space cases, N at the handle for task-space ones)
    peak_w: float          # peak |w| of (2.9), N m (iterative cases; nan otherwise)
    rms_w: float
    tracking_error: float  # max |q - q_0| (rad, iterative cases) or RMS |x - x_h| (m, a human's intention)

    def row(self) -> str:
        return (f"{self.trial:>5d} {self.samples:>7d} {self.rms_force:>10.4f} {self.peak_w:>9.4f} {self.rms_w:>9.4f} "
                f"{self.tracking_error:>12.6f}")

    @staticmethod
    def header(case: arm_cases.ArmCase) -> str:
        err = "max|q-q0| rad" if case.chapter in ("2", "3", "4") else "RMS|x-x_h| m"
        return f"{'trial':>5} {'samples':>7} {'RMS |f|':>10} {'peak |w|':>9} {'RMS |w|':>9} {err:>12}"


def trials_from_log(log: Path, scn) -> tuple[list[Trial], bool]:
    """The trials of an arm run as the fast path's Trial (ground truth on the control samples; f_meas = f), from
    its TrialStart and ArmTruth messages; the flag says the log was truncated."""
    messages, truncated = read_log(log)
    k_trial = topics.key(scn.rig_id, topics.TRIAL)
    k_truth = topics.key(scn.rig_id, topics.ARM_TRUTH, arm="arm")
    starts = [m.decode() for m in messages if m.topic == k_trial]
    truth = [m.decode() for m in messages if m.topic == k_truth]
    if not starts:
        raise RuntimeError(f"{log}: no trial started (the driver never became ready, or the controller never ran)")
    stamps = np.array([m.stamp_ns for m in truth], dtype=np.int64)
    period = scn.period
    out = []
    for j, st in enumerate(starts):
        end = starts[j + 1].start_stamp_ns if j + 1 < len(starts) else stamps[-1] + 1
        n = int(round(st.duration / period))
        want = st.start_stamp_ns + np.round(np.arange(n) * period * 1e9).astype(np.int64)
        want = want[want < end]
        hi = np.clip(np.searchsorted(stamps, want), 1, len(stamps) - 1)
        idx = np.where(np.abs(stamps[hi - 1] - want) <= np.abs(stamps[hi] - want), hi - 1, hi)  # the nearest
        idx = idx[np.abs(stamps[idx] - want) <= period * 1e9 / 2]
        if len(idx) < 2:
            continue
        q, v, x, f = (np.array([getattr(truth[i], name) for i in idx]) for name in ("q", "v", "x", "f"))
        a = np.vstack([np.diff(v, axis=0) / period, np.zeros((1, v.shape[1]))])
        tau = np.array([truth[i].tau_motor for i in idx])
        out.append(Trial(st.trial, np.arange(len(idx)) * period, q, v, a, x, np.gradient(x, period, axis=0),
                              tau, f, f))
    return out, truncated


def trial_metrics(case: arm_cases.ArmCase, tr, ref, env) -> TrialMetrics:
    """The metrics of one trial (an experiments.fastpath.Trial, from the fast path or from a rig log);
    ref: arm_cases.joint_reference of the case (None for the human cases)."""
    n = len(tr.t)
    rms_f = float(math.sqrt(np.mean(np.sum(tr.f ** 2, axis=1))))
    peak_w = rms_w = err = math.nan
    if ref is not None:
        if case.chapter in ("2", "3"):
            w = L.impedance_error(tr, L.Reference(*(r[:n] for r in ref)), *arm_cases.impedance_of(case))
            peak_w, rms_w = float(np.abs(w).max()), float(np.sqrt(np.mean(w ** 2)))
        err = float(np.abs(tr.q - ref[0][:n]).max())
    elif hasattr(env, "intention"):
        x_h = np.array([env.intention(t) for t in tr.t])
        axes = list(env.axes)
        err = float(math.sqrt(np.mean(np.sum((tr.x[:, axes] - x_h[:, axes]) ** 2, axis=1))))
    return TrialMetrics(tr.k, n, rms_f, peak_w, rms_w, err)


def _reference(scn):
    """The case's joint reference on the control samples (None for the human cases) and its environment."""
    case = scn.arm.arm_case
    rm = cm.with_armature(arm_cases.law_model(case), scn.arm_drive.armature)
    return arm_cases.joint_reference(case, rm, scn.period), case.environment()


def metrics_of(trials: list, scn) -> list[TrialMetrics]:
    """The per-trial metrics of an arm run's trials (from trials_from_log)."""
    ref, env = _reference(scn)
    return [trial_metrics(scn.arm.arm_case, tr, ref, env) for tr in trials]


def score(log: Path, scn) -> tuple[list[TrialMetrics], bool]:
    trials, truncated = trials_from_log(log, scn)
    return metrics_of(trials, scn), truncated


def plot(runs: dict[str, list], scn, out: Path) -> Path:
    """Per law (runs: law -> its trials, from trials_from_log): the impedance error norm (iterative cases) or the force norm over time for the first and last
    trials, and the per-trial metric, laid out like the thesis's learning figures (Figs. 2.2-2.5, 3.1-3.4, 5.x, 6.x)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    case = scn.arm.arm_case
    ref, env = _reference(scn)
    with_w = case.chapter in ("2", "3")
    iterative = case.chapter in ("2", "3", "4")
    fig, ax = plt.subplots(len(runs), 2, figsize=(11, 3.6 * len(runs)), squeeze=False)
    for row, (law, trials) in enumerate(runs.items()):
        metrics = [trial_metrics(case, tr, ref, env) for tr in trials]
        for tr in (trials[0], trials[-1]) if len(trials) > 1 else trials:
            if with_w:
                n = len(tr.t)
                w = L.impedance_error(tr, L.Reference(*(r[:n] for r in ref)), *arm_cases.impedance_of(case))
                ax[row, 0].plot(tr.t, np.linalg.norm(w, axis=1), lw=0.7, label=f"k={tr.k}")
            else:
                ax[row, 0].plot(tr.t, np.linalg.norm(tr.f, axis=1), lw=0.7, label=f"k={tr.k}")
        ax[row, 0].set_ylabel("||w|| (N m)" if with_w else "||f||")
        ax[row, 0].set_xlabel("time in trial (s)")
        ax[row, 0].set_title(f"{law} on the rig ({case.name})", fontsize=9)
        ax[row, 0].legend(fontsize=7)
        ks = [m.trial for m in metrics]
        if iterative:
            if with_w:
                ax[row, 1].plot(ks, [m.rms_w for m in metrics], "o-", label="RMS |w| (N m)")
            else:
                ax[row, 1].plot(ks, [m.rms_force for m in metrics], "o-", label="RMS |f| (N m)")
            ax[row, 1].plot(ks, [m.tracking_error * 100 for m in metrics], "s-", label="max |q - q0| (10 mrad)")
            ax[row, 1].set_xlabel("trial k")
        elif hasattr(env, "intention"):
            tr = trials[-1]
            x_h = np.array([env.intention(t) for t in tr.t])
            for axis in env.axes:
                name = "XY"[axis]
                ax[row, 1].plot(tr.t, x_h[:, axis], "k--", lw=0.8, label=f"{name}_h (intention)")
                ax[row, 1].plot(tr.t, tr.x[:, axis], label=f"{name} (handle)")
            ax[row, 1].set_xlabel("time in trial (s)")
            ax[row, 1].set_ylabel("m")
        else:
            ax[row, 1].plot(ks, [m.rms_force for m in metrics], "o-", label="RMS |f|")
            ax[row, 1].set_xlabel("trial k")
        ax[row, 1].legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
