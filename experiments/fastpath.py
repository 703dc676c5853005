"""The fast path: one plant, one environment and one law stepped in a plain loop at 1 kHz, trial after trial.

This is the simulation-study executor of the thesis's chapters (the multi-process rig runs the Nancy wrist).
The plant is MuJoCo from the plant's MJCF (sim/arm_plant.py, plants/); the law sees only measured signals and its own
Pinocchio model. Iterative laws keep their learned state across trials; between trials the runner applies
the resetting condition (back to q(0), q' = 0) or the alignment condition (start where the last trial
stopped; thesis Remark 11, Lemma 1 (2.40)) and stops early once a trial's error measure is within a bound.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from control.interface import ArmLaw, Obs
from core.progress import Progress
from sim.arm_plant import ArmSim
from sim.plant import InstabilityWatch
from sim.environments import Environment


@dataclass
class Trial:
    k: int
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    tau: np.ndarray
    f: np.ndarray         # true interaction force
    f_meas: np.ndarray    # measured
    logs: dict = field(default_factory=dict)   # per-step signals the law exposes (law.log), one row per sample
    learned: list = field(default_factory=list)  # the law's learned tables after the trial (keep_learned)


def run_trials(sim: ArmSim, law: ArmLaw, env: Environment, duration: float, trials: int,
               noise: float = 0.0, condition: str = "reset", stop: Callable[[Trial], bool] | None = None,
               seed: int = 0, progress: bool = False, keep_learned: bool = False, delay: int = 0) -> list[Trial]:
    """Run `trials` repetitions of `duration` seconds. `noise` is the amplitude of the uniform force
    measurement noise (Assumption 1). condition: "reset" (resetting condition) or "align" (alignment
    condition (2.40)). `stop(trial)` ends the run early when it returns True (the stop rule on the error bound).
    keep_learned: each Trial keeps a copy of the law's learned tables (`law.learned()`) as they end the trial.
    delay: samples between a measurement and the torque it causes (the rig has one: the command of a sample acts at
    the next SYNC); with a delay the law's velocity feedback is explicit, as on the rig, instead of integrated
    implicitly by the simulator. Zero torque until the first command arrives."""
    if condition not in ("reset", "align"):
        raise ValueError(f"condition must be 'reset' or 'align', got {condition!r}")
    if duration <= 0 or trials < 1:
        raise ValueError(f"need duration > 0 and trials >= 1 (got {duration}, {trials})")
    if delay < 0:
        raise ValueError(f"delay is a number of samples >= 0, got {delay}")
    rng = np.random.default_rng(seed)
    if hasattr(law, "alignment"):
        law.alignment = condition == "align"
    n = int(round(duration / sim.dt))
    nv = sim.nv
    out: list[Trial] = []
    line = Progress(enabled=progress)
    sim.reset()
    for k in range(1, trials + 1):
        if condition == "reset" or k == 1:
            sim.reset()
        else:
            q_end, v_end = sim.q, sim.v
            sim.reset(q_end, v_end)
        law.start_trial(k, n, sim.dt)
        sim.set_velocity_gain(getattr(law, "velocity_gain", 0.0) if delay == 0 else 0.0)
        pending = [np.zeros(nv)] * delay
        sim.prepare()
        x0, _ = sim.ee()
        nf = len(env.force(0.0, sim.q, sim.v, sim.qacc, x0, np.zeros_like(x0)))
        rec = {key: np.zeros((n, dim)) for key, dim in
               (("q", nv), ("v", nv), ("a", nv), ("x", len(x0)), ("xd", len(x0)), ("tau", nv), ("f", nf), ("fm", nf))}
        r_q, r_v, r_a, r_x, r_xd, r_tau, r_f, r_fm = rec.values()
        logs: dict[str, np.ndarray] = {}   # n samples per signal; NaN where the law did not log it
        joint = env.space == "joint"
        dt, prepare, ee, force, law_step, sim_step = sim.dt, sim.prepare, sim.ee, env.force, law.step, sim.step
        data, isfinite = sim.data, np.isfinite
        unstable = InstabilityWatch(data)
        logged = hasattr(law, "log")
        for i in range(n):
            t = i * dt
            prepare()
            q, v = data.qpos.copy(), data.qvel.copy()
            x, x_dot = ee()
            f = force(t, q, v, sim.qacc, x, x_dot)
            f_meas = f + rng.uniform(-noise, noise, f.shape) if noise > 0 else f.copy()
            try:
                tau = np.asarray(law_step(Obs(i, t, q, v, x, x_dot, f_meas)), float)
            except np.linalg.LinAlgError as exc:   # e.g. a Jacobian inverted at the arm's singular configuration
                raise FloatingPointError(f"{law.name}: {exc} at trial {k}, t = {t:.3f} s, q = {np.round(q, 4)}") from None
            if delay:
                pending.append(tau)
                tau = pending.pop(0)
            if joint:
                sim_step(tau, tau_env=-f)
            else:
                sim_step(tau, f_env=-f)
            # MuJoCo flags a non-finite or huge torque (mjWARN_BADCTRL) and a diverged state, resets and goes on:
            # its counters are the per-sample check, of every torque applied
            if unstable.new():
                if not isfinite(tau).all():
                    raise FloatingPointError(f"{law.name}: non-finite torque at trial {k}, t = {t:.3f} s")
                raise FloatingPointError(f"{law.name}: the plant's simulation went unstable (MuJoCo: a non-"
                                         f"finite or huge {unstable.what()}) at trial {k}, t = {t:.3f} s, "
                                         f"q = {np.round(q, 4)}, |tau| {np.abs(tau).max():.3g} N m")
            r_q[i], r_v[i], r_a[i], r_x[i], r_xd[i], r_tau[i], r_f[i], r_fm[i] = q, v, sim.qacc, x, x_dot, tau, f, f_meas
            if logged:   # a copy of what the law exposes, into one column per signal
                for key, val in law.log.items():
                    col = logs.get(key)
                    if col is None:
                        col = logs[key] = np.full((n,) + np.shape(val), np.nan)
                    col[i] = val
        law.end_trial()
        trial = Trial(k, np.arange(n) * sim.dt, rec["q"], rec["v"], rec["a"], rec["x"], rec["xd"], rec["tau"],
                      rec["f"], rec["fm"], logs,
                      [np.array(x) for x in getattr(law, "learned", list)()] if keep_learned else [])
        out.append(trial)
        line.show(f"  {law.name}: trial {k}/{trials}")
        if stop is not None and stop(trial):
            break
    line.done()
    return out


def slug(text: str) -> str:
    """A name for files and key expressions: runs of anything but letters, digits, '.', '-' become one '_'."""
    import re
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_")


def write_trials(path, study: str, case: str, law_name: str, trials: list[Trial]) -> int:
    """The trials of one run as an MCAP log (one TrialSample per control sample on nancy/studies/study/<study>/
    <case>, on one time line: trial k starts at (k - 1) T); returns the number of messages."""
    from core import msgs, topics
    from core.mcaplog import LogWriter
    if not trials:
        return 0
    key = topics.key("studies", topics.STUDY, study=study, case=slug(case))
    n = len(trials[0].t)
    dt = float(trials[0].t[1] - trials[0].t[0]) if n > 1 else 1e-3
    writer = LogWriter(path, metadata={"study": study, "case": case, "law": law_name, "trials": len(trials)})
    try:
        for tr in trials:
            stamps = np.rint((((tr.k - 1) * n + np.arange(len(tr.t))) * dt) * 1e9).astype(np.int64)   # as round() does
            payloads = msgs.TrialSample.encode_many(len(tr.t), stamp_ns=stamps, trial=tr.k, t=tr.t, q=tr.q, v=tr.v,
                                                    x=tr.x, tau=tr.tau, f=tr.f, f_meas=tr.f_meas, law=law_name)
            for stamp, payload in zip(stamps.tolist(), payloads):
                writer.write(key, payload, stamp)
    finally:
        writer.close()
    return writer.messages


def total_variation(x: np.ndarray) -> float:
    """Sum of |x[i+1] - x[i]| over time and components: the chattering measure of ch. 3."""
    return float(np.abs(np.diff(x, axis=0)).sum())


def rms(x) -> float:
    x = np.asarray(x, float)
    return float(math.sqrt(np.mean(x ** 2))) if x.size else math.nan
