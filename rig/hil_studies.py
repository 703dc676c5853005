"""The thesis's arm studies on the rig (`rig studies --rig`): each arm case of experiments/cases.py run through the
whole rig in the deterministic executor (the MuJoCo arm with one emulated EPOS2 per joint and the ATI sensor on
CAN, the driver, the arm controller service, the recorder), scored from its MCAP log against ground truth, with
the fast path's value for the same case as the reference. Claims are the chapter's, stated for what the rig
measures (with measured velocities and forces the peak of w is noise-bound; its RMS and the tracking error are
the learning's measure here).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments import arm_report
from experiments.studies import Claim, window_rms, write_table
from sim.environments import ConstantForce

# (case, laws run, trials): the learning laws over their trials, the baselines over one
RIG_RUNS = (("ch2-free-rig", ("learning_regressor", "learning_bound", "high_gain", "pd_position"), 10),
            ("ch3-free-rig", ("nn_learning", "learning_bound"), 10),
            ("ch3-contact-rig", ("nn_learning",), 10),
            ("ch4-planar-rig", ("impedance_learning",), 6),
            ("ch5-circle-rig", ("intention_impedance", "zero_stiffness"), 1),
            ("ch6-p2p-rig", ("zero_force_p2p",), 1),
            ("ch6-periodic-rig", ("zero_force_periodic", "zero_force_p2p"), 1),
            ("ch6-nn-rig", ("zero_force_nn", "zero_force_p2p"), 1))
LEARNING = {"learning_regressor", "learning_bound", "nn_learning", "impedance_learning"}


def _scenario(d: Path, case: str, laws, trials: int):
    from rig.scenario import write_arm_scenario
    return write_arm_scenario(d / f"{case}.toml", case, laws, trials=trials, seed=1)


def _signal_per_trial(log: Path, scn, name: str) -> list[float]:
    """The mean per trial of one signal the law logs (ArmControllerState.params)."""
    from core import topics
    from core.mcaplog import read_log
    key = topics.key(scn.rig_id, topics.ARM_CONTROLLER)
    states = [m.decode() for m in read_log(log)[0] if m.topic == key]
    by_trial: dict[int, list[float]] = {}
    for st in states:
        by_trial.setdefault(st.trial, []).append(st.params[st.param_names.index(name)])
    return [float(np.mean(v)) for _, v in sorted(by_trial.items())]


def run_case(case: str, laws, trials: int, out: Path | None, work: Path) -> list[Claim]:
    from rig.assembly import run_deterministic
    scn = _scenario(work, case, laws, trials)
    c = scn.arm.arm_case
    rows, logs, runs = {}, {}, {}
    for law in laws:
        logs[law] = work / f"{case}-{law}.mcap"
        run_deterministic(scn, law, logs[law])
        runs[law] = arm_report.trials_from_log(logs[law], scn)[0]
        rows[law] = arm_report.metrics_of(runs[law], scn)
    if out is not None:
        arm_report.plot(runs, scn, out / f"{case}.png")
    claims = []
    for law, r in rows.items():
        first, last = r[0], r[-1]
        if c.chapter in ("2", "3") and law in LEARNING and isinstance(c.environment(), ConstantForce):
            # in contact the arm is meant to leave q_0 (the impedance complies): the learning's measure is w alone
            ok = last.peak_w < first.peak_w and last.rms_w <= 0.8 * first.rms_w
            claims.append(Claim(c.chapter, law, case, f"w shrinks over {len(r)} trials under the alignment condition "
                                f"(peak falls, RMS to <= 0.8)",
                                f"peak |w| {first.peak_w:.4f} -> {last.peak_w:.4f}, RMS |w| {first.rms_w:.4f} -> "
                                f"{last.rms_w:.4f} N m; max |q - q0| {last.tracking_error * 1e3:.2f} mrad", ok))
        elif c.chapter in ("2", "3") and law in LEARNING:
            ok = last.tracking_error <= 0.5 * first.tracking_error and last.rms_w < first.rms_w
            claims.append(Claim(c.chapter, law, case, f"learning under the alignment condition: tracking error and "
                                f"RMS w fall over {len(r)} trials",
                                f"max |q - q0| {first.tracking_error * 1e3:.2f} -> {last.tracking_error * 1e3:.2f} mrad, "
                                f"RMS |w| {first.rms_w:.4f} -> {last.rms_w:.4f} N m", ok))
        elif c.chapter in ("2", "3"):
            claims.append(Claim(c.chapter, law, case, "(no learning: reference for the learning laws)",
                                f"max |q - q0| {last.tracking_error * 1e3:.2f} mrad, RMS |w| {last.rms_w:.4f} N m", True))
        elif c.chapter == "4":
            # against its twin with the impedance fixed: the inner loop's k_hat learns across trials too
            twin_scn = _scenario(work, case.replace("-rig", "-fixed-rig"), laws, trials)
            twin_log = work / f"{twin_scn.name}-{law}.mcap"
            run_deterministic(twin_scn, law, twin_log)
            cost = _signal_per_trial(logs[law], scn, "cost")
            fixed = _signal_per_trial(twin_log, twin_scn, "cost")
            claims.append(Claim(c.chapter, law, case, "the cost decreases over iterations (C = [50, 0, 1])",
                                f"mean cost {cost[0]:.3f} -> {cost[-1]:.3f} ({fixed[-1]:.3f} with the impedance fixed); "
                                f"max |q - q0| {first.tracking_error:.4f} -> {last.tracking_error:.4f} rad",
                                cost[-1] < cost[0] and cost[-1] < fixed[-1]))
        elif case == "ch6-p2p-rig":
            (tr,) = runs[law]
            f0, f1 = window_rms(tr, 0.0, 1.0), window_rms(tr, c.trial_s - 1.0, c.trial_s)
            claims.append(Claim("6", law, case, "the force goes to zero",
                                f"RMS f {f0:.3f} N (first s) -> {f1:.4f} N (last s)", f1 < 0.05 * f0))
    if case == "ch6-periodic-rig":
        T = c.environment.period                     # the person's period: T of (6.14)
        n = int(round(c.trial_s / T))
        per = [window_rms(runs["zero_force_periodic"][0], T * j, T * (j + 1)) for j in range(n)]
        res = [window_rms(runs["zero_force_p2p"][0], T * j, T * (j + 1)) for j in range(n)]
        claims += [Claim("6", "zero_force_periodic (6.14)", case, "the force falls period after period",
                         "RMS f per period " + ", ".join(f"{p:.3f}" for p in per) + " N",
                         all(math.isfinite(p) for p in per) and all(b < a for a, b in zip(per, per[1:]))
                         and per[-1] < 0.2 * per[0]),
                   Claim("6", "zero_force_p2p (6.8)", case, "a residual force remains",
                         f"RMS f {res[0]:.3f} N (first period) -> {res[-1]:.3f} N (last); largest {max(res):.3f}",
                         all(math.isfinite(r) for r in res) and 0.5 * res[0] < res[-1] and max(res) < 2.0 * res[0])]
    if case == "ch6-nn-rig":
        nn, p2p = (window_rms(runs[law][0], 0.0, c.trial_s) for law in ("zero_force_nn", "zero_force_p2p"))
        claims.append(Claim("6", "zero_force_nn (6.24)", case, "follows x_h with small force",
                            f"RMS f {nn:.3f} N vs {p2p:.3f} N with (6.8)", nn < 0.5 * p2p))
    if c.chapter == "5":
        a, b = rows["intention_impedance"][0], rows["zero_stiffness"][0]
        claims.append(Claim.scored("5", "intention_impedance vs zero_stiffness", case,
                                   "interaction force about 1/10 of zero stiffness's (0.05-0.2); tracks the circle",
                                   f"RMS |f| {a.rms_force:.4f} vs {b.rms_force:.4f} N (ratio "
                                   f"{a.rms_force / b.rms_force:.3f}), RMS |x - x_h| {a.tracking_error * 1e3:.1f} vs "
                                   f"{b.tracking_error * 1e3:.1f} mm", a.rms_force / b.rms_force, 0.05, 0.2,
                                   a.tracking_error < b.tracking_error))
    from experiments.events import plant_instability
    unstable = "; ".join(f"{law}: {why}" for law in laws if (why := plant_instability(logs[law])))
    if unstable:   # a diverged plant's numbers are not the law's: none of the case's claims can hold
        claims = [dataclasses.replace(cl, holds=False, measured=f"INVALID ({unstable}) {cl.measured}") for cl in claims]
    return claims


def run(names, out: Path | None) -> list[Claim]:
    """Run the named rig cases (all when empty), write the figures and table.md under `out`, return the claims."""
    runs = [r for r in RIG_RUNS if not names or r[0] in names]
    unknown = set(names or ()) - {r[0] for r in RIG_RUNS}
    if unknown:
        raise ValueError(f"unknown rig case {', '.join(sorted(unknown))} (known: {', '.join(r[0] for r in RIG_RUNS)})")
    claims = []
    with tempfile.TemporaryDirectory() as d:
        for case, laws, trials in runs:
            t = time.perf_counter()
            print(f"  {case} ({', '.join(laws)}) ...", end="", file=sys.stderr, flush=True)
            claims += run_case(case, laws, trials, out, Path(d))
            print(f" {time.perf_counter() - t:.1f} s", file=sys.stderr)
    write_table(claims, out)
    return claims

