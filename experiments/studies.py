"""The thesis's simulation studies, chapter by chapter, on the fast path (experiments/fastpath.py): each returns the claims
it checks (the thesis's claim, the measured value, whether it holds) and, given a directory, writes a figure
set laid out like the chapter's figures. `rig studies` runs them and prints the table.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control import learning as L
from experiments import cases
from experiments.fastpath import rms, run_trials, slug, total_variation, write_trials


@dataclass
class Claim:
    """One of the thesis's claims as a study measured it. A claim with a number: `value` and the `bound` (lo, hi)
    the thesis's words give it; it holds only with the value finite and within (and whatever else it needs)."""
    chapter: str
    law: str
    case: str
    claim: str
    measured: str
    holds: bool
    value: float = math.nan
    bound: tuple = ()

    @classmethod
    def scored(cls, chapter, law, case, claim, measured, value: float, lo: float, hi: float, also: bool = True):
        """The claim that `value` lies in [lo, hi] (and `also`)."""
        value = float(value)
        return cls(chapter, law, case, claim, measured, bool(math.isfinite(value) and lo <= value <= hi and also),
                   value, (lo, hi))

    def within(self) -> bool:
        """Its value lies within its bound (False for a claim without one)."""
        return bool(self.bound) and math.isfinite(self.value) and self.bound[0] <= self.value <= self.bound[1]

    def row(self) -> str:
        return f"| {self.chapter} | {self.law} | {self.case} | {self.claim} | {self.measured} | {'yes' if self.holds else 'NO'} |"


HEADER = "| ch. | law | case | thesis's claim | measured | holds |\n|---|---|---|---|---|---|"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, out: Path | None, name: str):
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
    _plt().close(fig)


def _trials(out: Path | None, case: str, sim, law, env, duration: float, trials: int, **kw) -> list:
    """run_trials, and the trials logged to out/<case>-<law>.mcap (one TrialSample per control sample)."""
    tr = run_trials(sim, law, env, duration, trials, **kw)
    if out is not None:
        write_trials(out / f"{slug(case)}-{law.name}.mcap", out.name, case, law.name, tr)
    return tr


def _w_peaks(trials, ref, md, cd, gd):
    """Peak |w| per trial over the samples the pointwise laws can learn: the table entry of the trial's last
    sample is updated with z_bar one sample later (control/learning.py), which falls outside the trial, so the
    torque there is never learned and w at t_f stays at its k = 1 value."""
    return [float(np.abs(L.impedance_error(t, ref, md, cd, gd)[:-1]).max()) for t in trials]


def _plot_learning(trials, ref, md, cd, gd, ks, title, out, name):
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for t in trials:
        if t.k in ks:
            w = L.impedance_error(t, ref, md, cd, gd)
            ax[0].plot(t.t, np.linalg.norm(w, axis=1), label=f"k={t.k}")
            ax[1].plot(t.t, np.linalg.norm(t.q - ref.q[:len(t.t)], axis=1), label=f"k={t.k}")
            ax[2].plot(t.t, t.tau[:, 0], lw=0.7, label=f"k={t.k}")
    ax[0].set_ylabel("||w|| (N m)")
    ax[1].set_ylabel("||q - q_0|| (rad)")
    ax[2].set_ylabel("tau_1 (N m)")
    ax[2].set_xlabel("time (s)")
    ax[0].legend()
    ax[0].set_title(title)
    _save(fig, out, name)


# Ch. 2 ------------------------------------------------------------------------------------------------------
# The cases, their laws and parameters are defined once in experiments/cases.py (the rig runs the same ones).
# Law 1's S (none in the thesis): S^-1 = 200, capped sample by sample at half the sampled-data bound
# (control/learning.py rate_scale), so the rate is high where ||Y|| is small (the start of the move) and
# bounded where it is large. K = 5: with (2.67)'s K = 50 the first trial's |w| is already near the floor of the
# start transient (ratio 0.70 at k = 80), with K = 1 the capped law still diverges. Measured at k = 80:
# S^-1 = 20 -> ratio 0.14, 200 -> 0.075, 2000 -> 0.064.


def _case_law(case: str, law: str, rm):
    c = cases.get(case)
    return cases.build_law(c, law, rm), cases.rest_trajectory(c, rm, c.trial_s, c.dt)


def _plant(c: cases.ArmCase):
    """The case's simulated arm and the model its laws are built on."""
    return cases.plant(c), cases.law_model(c)


def ch2(out: Path | None = None) -> list[Claim]:
    """Law 1 (regressor) on the planar arm of §2.4.1, free motion and constant contact force 0.1 with noise 0.01
    (plant, trials, T, noise: the cases ch2-free and ch2-contact)."""
    cf = cases.get("ch2-free")
    sim, rm = _plant(cf)
    law, ref = _case_law("ch2-free", "learning_regressor", rm)
    md, cd, gd = cases.CH2_IMPEDANCE
    claims = []
    trials = cf.trials
    free = _trials(out, "free motion", sim, law, cf.environment(), cf.trial_s, trials, keep_learned=True,
                   noise=cf.noise, seed=cf.seed)
    wp = _w_peaks(free, ref, md, cd, gd)
    ratio = wp[-1] / wp[0]
    claims.append(Claim.scored("2", "learning_regressor (2.18)-(2.26)", "free motion",
                               f"w shrinks with k, <= 10 % of its k=1 peak by k={trials}",
                               f"peak |w| {wp[0]:.4f} -> {wp[-1]:.4f} N m (ratio {ratio:.2f})", ratio, 0.0, 0.1))
    # "theta_hat^60 and theta_hat^80 are almost the same" (§2.4.2): their RMS difference against theta_hat^80's
    theta = [t.learned[0] for t in free]
    k_mid = max(1, round(trials * 0.75))
    settle = rms(theta[-1] - theta[k_mid - 1]) / rms(theta[-1])
    claims.append(Claim.scored("2", "learning_regressor", "free motion",
                               f"the estimates theta_hat settle (k={k_mid} vs k={trials}: within 5 %)",
                               f"RMS(theta^{trials} - theta^{k_mid}) = {settle:.2%} of RMS(theta^{trials}); change per "
                               f"iteration {rms(theta[1] - theta[0]):.2e} (k=2) -> {rms(theta[-1] - theta[-2]):.2e}",
                               settle, 0.0, 0.05))
    _plot_learning(free, ref, md, cd, gd, {1, 20, 60, trials}, "Ch. 2, first case (cf. Figs. 2.2-2.5)", out, "ch2_free.png")
    # §2.4's own study runs law 2 ((2.45), (2.48)) with (2.66)-(2.67): K = 50, S_0 = 0.05. Sampled, its switching
    # term theta_hat_0 [|q_r''|, |q'||q_r'|, 1] sgn(z_bar) cannot supply the start's feed-forward (z_bar ~ 0 there:
    # the k = 1 peak is M_d q_0'' of the first samples) and, its layer widened to keep the sampled loop stable, it
    # acts as at most ~3.5 N m s/rad of damping beside K = 50. Measured: peak |w| unchanged at 1 kHz and at 10 kHz
    # (0.00175 -> 0.00173, RMS 0.00092 -> 0.00064 over 80 trials); with the layer fixed at 0.01 or 0.1 it chatters
    # (w 0.009 -> 3-4 N m by k = 20-80). The study's other ch. 2 claims run law 1, whose feed-forward Y theta_hat can.
    bound = _trials(out, "free motion", sim, _case_law("ch2-free", "learning_bound", rm)[0],
                    cf.environment(), cf.trial_s, trials, noise=cf.noise, seed=cf.seed)
    wb = _w_peaks(bound, ref, md, cd, gd)
    rb = [rms(np.linalg.norm(L.impedance_error(t, ref, md, cd, gd), axis=1)) for t in (bound[0], bound[-1])]
    claims.append(Claim.scored("2", "learning_bound (2.45)-(2.48), (2.66)-(2.67)", "free motion",
                               f"with §2.4's own law and gains, w shrinks to a tenth of its k=1 peak by k={trials}",
                               f"peak |w| {wb[0]:.4f} -> {wb[-1]:.4f} N m (ratio {wb[-1] / wb[0]:.2f}), RMS "
                               f"{rb[0]:.5f} -> {rb[1]:.5f}", wb[-1] / wb[0], 0.0, 0.1))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(range(2, len(theta) + 1), [rms(b - a) for a, b in zip(theta, theta[1:])], "o-", ms=3)
    ax.set_xlabel("iteration k")
    ax.set_ylabel("RMS(theta^k - theta^(k-1))")
    ax.set_title("Ch. 2, first case: the estimates settle (cf. Figs. 2.4-2.5)", fontsize=9)
    _save(fig, out, "ch2_theta.png")
    c = cases.get("ch2-contact")
    sim_c, rm_c = _plant(c)
    contact = _trials(out, "contact", sim_c, _case_law(c.name, "learning_regressor", rm_c)[0], c.environment(),
                      c.trial_s, c.trials, noise=c.noise, seed=c.seed)
    e_free = float(np.abs(free[-1].q - ref.q).max())
    e_contact = float(np.abs(contact[-1].q - cases.rest_trajectory(c, rm_c, c.trial_s, c.dt).q).max())
    claims.append(Claim.scored("2", "learning_regressor", "contact 0.1 + noise 0.01",
                               "the arm drifts away from q_0 (compliance): tracking error over twice free motion's",
                               f"max |q - q_0| {e_contact:.4f} rad vs {e_free:.5f} rad free",
                               e_contact / e_free if e_free > 0 else math.nan, 2.0, math.inf))
    _plot_learning(contact, ref, md, cd, gd, {1, 10, 20}, "Ch. 2, second case (cf. Figs. 2.6-2.8)", out, "ch2_contact.png")
    return claims


# Ch. 3 ------------------------------------------------------------------------------------------------------
# The thesis's rates of §3.3, capped sample by sample at half the sampled-data bound (with the rates as printed
# both laws diverge at 1 kHz: w 0.09 -> 1.7e3 N m by k = 30), and the same fixed smooth threshold for both laws'
# sgn (Remark 16). experiments/cases.py gives the boundary layer and what other widths measured.


def _chatter_onset(tv: list[float]) -> int | None:
    """The first iteration whose torque's total variation exceeds twice the first trial's (None: never)."""
    return next((k for k, v in enumerate(tv, 1) if v > 2 * tv[0]), None)


def ch3(out: Path | None = None) -> list[Claim]:
    """Law 4 (RBF NN) against law 2 on the planar arm of §3.3; (3.30) reference, (3.31) impedance (plant, trials,
    T, noise: the cases ch3-free and ch3-contact)."""
    md, cd, gd = cases.CH3_IMPEDANCE
    claims = []
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(12, 7))
    for col, (case, name) in enumerate((("free motion", "ch3-free"), ("contact 0.02 + noise 0.01", "ch3-contact"))):
        c = cases.get(name)
        sim, rm = _plant(c)
        env, noise, trials = c.environment(), c.noise, c.trials
        nn_law, ref = _case_law(name, "nn_learning", rm)
        nn = _trials(out, case, sim, nn_law, env, c.trial_s, trials, noise=noise, seed=c.seed)
        wp = _w_peaks(nn, ref, md, cd, gd)
        # §3.3's words: free, "at k = 30 the impedance errors ... almost go to zero" (read as ch. 2's "around zero":
        # within 10 % of the k = 1 peak); in contact, "the impedance error becomes smaller" (by more than 10 %, so
        # that run-to-run noise does not count as learning) [assumed margin]
        ratio = wp[-1] / wp[0]
        hi, words = (0.1, "almost zero: <= 10 %") if name == "ch3-free" else (0.9, "smaller: <= 90 %")
        claims.append(Claim.scored("3", "nn_learning (3.7)-(3.10)", case, f"w {words} of its k=1 peak by k={trials}",
                                   f"peak |w| {wp[0]:.4f} -> {wp[-1]:.4f} N m (ratio {ratio:.2f})", ratio, 0.0, hi,
                                   bool(np.all(np.isfinite(wp)))))
        bound = _case_law(name, "learning_bound", rm)[0]
        try:
            bd = _trials(out, case, sim, bound, c.environment(), c.trial_s, trials, noise=noise, seed=c.seed)
            tv_b = [total_variation(t.tau) for t in bd]
        except FloatingPointError:
            bd, tv_b = None, [math.inf]
        tv_n = [total_variation(t.tau) for t in nn]
        onset = _chatter_onset(tv_b)
        claims.append(Claim.scored("3", "nn_learning vs learning_bound (2.45)", case,
                                   "law 4's torque chatters less than law 2's (total variation of tau at the last k, "
                                   "ratio < 1)",
                                   f"TV {tv_n[-1]:.4g} vs {tv_b[-1]:.4g} N m (law 2's TV doubles from k = {onset}; "
                                   f"law 4's k = 1 -> {trials}: {tv_n[0]:.4g} -> {tv_n[-1]:.4g})",
                                   tv_n[-1] / tv_b[-1] if math.isfinite(tv_b[-1]) and tv_b[-1] > 0 else math.nan,
                                   0.0, 1.0, wp[-1] < wp[0]))
        _plot_learning(nn, ref, md, cd, gd, {1, 10, trials}, f"Ch. 3, NN law, {case} (cf. Figs. 3.1-3.10)", out,
                       f"ch3_{'free' if name == 'ch3-free' else 'contact'}.png")
        ax[0, col].plot(nn[-1].t, nn[-1].tau[:, 0], lw=0.7, label="law 4 (NN)")
        if bd is not None:
            ax[0, col].plot(bd[-1].t, bd[-1].tau[:, 0], lw=0.7, label="law 2 (bounds)")
        ax[0, col].set_title(f"{case}: tau_1 at k = {trials} (cf. Figs. 3.5, 3.10-3.12)", fontsize=9)
        ax[0, col].set_xlabel("time (s)")
        ax[0, col].set_ylabel("tau_1 (N m)")
        ax[1, col].semilogy(range(1, len(tv_n) + 1), tv_n, "o-", ms=3, label="law 4 (NN)")
        ax[1, col].semilogy(range(1, len(tv_b) + 1), tv_b, "s-", ms=3, label="law 2 (bounds)")
        ax[1, col].set_xlabel("iteration k")
        ax[1, col].set_ylabel("total variation of tau (N m)")
        for a in ax[:, col]:
            a.legend(fontsize=7)
    _save(fig, out, "ch3_chatter.png")
    return claims


# Ch. 4 ------------------------------------------------------------------------------------------------------
# The inner loop's adaptive gains k_hat of (4.28) carry over from trial to trial and keep growing for tens of
# trials (the PUMA's Coulomb friction, ~25 N m on joint 1, and gravity against S_1^-1 |y| from k_hat(0) = 0): on
# their own they cut the cost 7.34 -> 1.20 in 8 trials with the impedance fixed. So every run has a twin with the
# impedance fixed at C_x^0, G_x^0 (alpha beta_C = alpha beta_G = 0) and the same inner loop, and the claims compare
# the learning run with its twin at the last trial: the difference is what (4.25) does. Much of it is learned in
# the first trial, where joint 2 sags under gravity into the environment (-0.28 rad, -4.7 N m) before k_hat has
# grown. Measured with 10 warm-up trials of the inner loop first (impedance fixed): every comparison with the twin
# still goes the thesis's way (C = [50, 0, 1]: cost 0.930 vs 0.968, RMS e 8.71 vs 9.48 mrad; C = [3, 0, 1]: C_x
# 9.94 -> 9.52, RMS f 0.2375 vs 0.2404 N m), but C = [3, 0, 1]'s own cost then rises 0.307 -> 0.312 with the
# inner loop's drift (its twin's 0.318).


def ch4(out: Path | None = None) -> list[Claim]:
    """Impedance learning (4.25)-(4.28) on the PUMA560 of §4.3 (plant, trials, T, the environment and the cost
    weights: the cases ch4-c50, in which the thesis has the arm stiffen, and ch4-c3, in which it complies)."""
    claims = []
    plt = _plt()
    for name, stiffens in (("ch4-c50", True), ("ch4-c3", False)):
        c = cases.get(name)
        sim, rm = _plant(c)
        q0 = cases.joint_reference(c, rm, sim.dt)[0]
        env = c.environment()
        contact = slice(0, int(round(min(env.t_release, c.trial_s) / sim.dt)))
        runs = {}
        for learned in (True, False):
            law = cases.build_law(c, "impedance_learning", rm, sim.dt)
            if not learned:
                law.ab_c = law.ab_g = 0.0
            c1 = law.cost[0]
            tag = f"C = [{', '.join(f'{w:g}' for w in law.cost)}]"
            runs[learned] = _trials(out, tag + ("" if learned else ", fixed impedance"), sim, law,
                                    c.environment(), c.trial_s, c.trials)
        tr, twin = runs[True], runs[False]
        cost = [float(t.logs["cost"].mean()) for t in tr]
        cost_fixed = float(twin[-1].logs["cost"].mean())
        g1 = [float(t.logs["G_x"][contact].mean()) for t in tr]     # over the contact and the six joints
        c1s = [float(t.logs["C_x"][contact].mean()) for t in tr]
        err = {k: rms((q0[contact] - r[-1].q[contact]).ravel()) for k, r in runs.items()}
        force = {k: rms(r[-1].f[contact].ravel()) for k, r in runs.items()}
        finite = all(math.isfinite(x) for x in [*cost, cost_fixed, *g1, *c1s, *err.values(), *force.values()])
        claims.append(Claim.scored("4", "impedance_learning (4.25)-(4.28)", tag,
                                   "the cost decreases over iterations, below its twin's with the impedance fixed",
                                   f"mean cost {cost[0]:.3f} -> {cost[-1]:.3f} ({cost_fixed:.3f} with the impedance "
                                   f"fixed)", cost[-1] / cost_fixed if cost_fixed > 0 else math.nan, 0.0, 1.0,
                                   finite and cost[-1] < cost[0]))
        diff = (f"RMS e {err[True] * 1e3:.3f} vs {err[False] * 1e3:.3f} mrad and RMS f {force[True]:.4f} vs "
                f"{force[False]:.4f} N m in contact with the impedance fixed")
        if stiffens:
            ok = finite and c1s[-1] > c1s[0] and err[True] < err[False] and force[True] > force[False]
            claims.append(Claim.scored("4", "impedance_learning", tag,
                                       "stiffness and damping rise in contact, tracking error falls",
                                       f"G_x {g1[0]:.3f} -> {g1[-1]:.3f}, C_x {c1s[0]:.3f} -> {c1s[-1]:.3f}; {diff}",
                                       g1[-1] / g1[0] if g1[0] > 0 else math.nan, 1.0, math.inf, ok))
        else:
            ok = finite and c1s[-1] < c1s[0] and force[True] < force[False] and err[True] > err[False]
            claims.append(Claim.scored("4", "impedance_learning", tag,
                                       "stiffness and damping fall in contact, force falls",
                                       f"G_x {g1[0]:.3f} -> {g1[-1]:.3f}, C_x {c1s[0]:.3f} -> {c1s[-1]:.3f}; {diff}",
                                       g1[-1] / g1[0] if g1[0] > 0 else math.nan, 0.0, 1.0, ok))
        fig, ax = plt.subplots(3, 2, figsize=(10, 10))
        ax[0, 0].plot(range(1, len(cost) + 1), cost, "o-", label="impedance learned")
        ax[0, 0].plot(range(1, len(twin) + 1), [float(t.logs["cost"].mean()) for t in twin], "s--",
                      label="impedance fixed (same inner loop)")
        ax[0, 0].set_xlabel("iteration k")
        ax[0, 0].set_ylabel("mean cost")
        ax[0, 0].legend(fontsize=7)
        j = 1   # joint 2: joint 1's impedance moves least (the largest M_x, and its error is mostly friction)
        for t in tr:
            if t.k in (1, len(tr) // 2, len(tr)):
                ax[0, 1].plot(t.t, t.q[:, j] - q0[:, j], label=f"k={t.k}")
                ax[1, 0].plot(t.t, t.f[:, j], label=f"k={t.k}")
                ax[1, 1].plot(t.t, t.logs["G_x"][:, j], label=f"G_x k={t.k}")
                ax[1, 1].plot(t.t, t.logs["C_x"][:, j], "--", label=f"C_x k={t.k}")
        ax[0, 1].plot(twin[-1].t, twin[-1].q[:, j] - q0[:, j], "k:", label=f"fixed, k={twin[-1].k}")
        ax[1, 0].plot(twin[-1].t, twin[-1].f[:, j], "k:", label=f"fixed, k={twin[-1].k}")
        # what (4.25) changed: the learning run minus its twin at the last trial, every joint
        for jj in range(tr[-1].q.shape[1]):
            ax[2, 0].plot(tr[-1].t, (tr[-1].q[:, jj] - twin[-1].q[:, jj]) * 1e3, lw=0.8, label=f"joint {jj + 1}")
            ax[2, 1].plot(tr[-1].t, tr[-1].f[:, jj] - twin[-1].f[:, jj], lw=0.8, label=f"joint {jj + 1}")
        ax[2, 0].set_ylabel(f"q learned - q fixed, k={tr[-1].k} (mrad)")
        ax[2, 1].set_ylabel(f"f learned - f fixed, k={tr[-1].k} (N m)")
        ax[0, 1].set_ylabel(f"joint {j + 1} tracking error (rad)")
        ax[1, 0].set_ylabel(f"joint {j + 1} force (N m)")
        ax[1, 1].set_ylabel(f"joint {j + 1} impedance")
        for a in (ax[0, 1], ax[1, 0], ax[1, 1], ax[2, 0], ax[2, 1]):
            a.set_xlabel("time (s)")
            a.set_xlim(0, 2)
            a.legend(fontsize=7)
        fig.suptitle(f"Ch. 4, {tag} (cf. Figs. 4.2-4.7)")
        _save(fig, out, f"ch4_c{int(c1)}.png")
    return claims


# Ch. 5 ------------------------------------------------------------------------------------------------------
def ch5(out: Path | None = None) -> list[Claim]:
    runs = {}
    c = cases.get("ch5-circle")
    for intention in (False, True):
        sim, rm = _plant(c)
        law = cases.build_law(c, "intention_impedance" if intention else "zero_stiffness", rm)
        runs[intention] = _trials(out, "circle, intention" if intention else "circle, zero stiffness", sim,
                                  law, c.environment(), c.trial_s, 1, noise=c.noise, seed=c.seed)[0]
    f = {k: rms(np.linalg.norm(t.f, axis=1)) for k, t in runs.items()}
    xh = np.array([c.environment.x_h(t) for t in runs[True].t])
    err = {k: rms(np.linalg.norm(t.x - xh, axis=1)) for k, t in runs.items()}
    circle = f"circle r = {c.environment.radius:g} m"
    # §5.4: "about 1/10": within a factor of two of it either way, and both runs finite
    ratio = f[True] / f[False]
    claims = [Claim.scored("5", "intention (5.3)-(5.9) + adaptive impedance (5.13)-(5.14)", circle,
                           "interaction force about 1/10 of zero-stiffness impedance control's (0.05-0.2)",
                           f"RMS |f| {f[True]:.4f} vs {f[False]:.4f} N (ratio {ratio:.3f})", ratio, 0.05, 0.2),
              Claim.scored("5", "intention", circle, "the arm tracks the intended circle (error below half the "
                           "baseline's)", f"RMS |x - x_h| {err[True] * 1000:.2f} mm vs {err[False] * 1000:.2f} mm baseline",
                           err[True] / err[False] if err[False] > 0 else math.nan, 0.0, 0.5)]
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.5))
    ax[0].plot(xh[:, 0], xh[:, 1], "k--", label="intention x_h")
    for k, t in runs.items():
        lab = "with intention estimation" if k else "zero-stiffness impedance"
        ax[0].plot(t.x[:, 0], t.x[:, 1], label=lab)
        ax[1].plot(t.t, t.x[:, 0], label=lab)
        ax[2].plot(t.t, np.linalg.norm(t.f, axis=1), label=lab)
    ax[1].plot(runs[True].t, xh[:, 0], "k--", label="x_h")
    ax[0].set_xlabel("X (m)")
    ax[0].set_ylabel("Y (m)")
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("X (m)")
    ax[2].set_xlabel("time (s)")
    ax[2].set_ylabel("|f| (N)")
    for a in ax:
        a.legend(fontsize=7)
    fig.suptitle("Ch. 5 (cf. Figs. 5.4-5.15)")
    _save(fig, out, "ch5.png")
    return claims


# Ch. 6 ------------------------------------------------------------------------------------------------------
def _ch6_run(out, case: str, arm_case: str, law: str, diverged: list, build=None):
    """One trial of a ch. 6 case, or None (its reason appended to `diverged`) when it fails numerically: the
    claims on that run fail, the others are still scored."""
    c = cases.get(arm_case)
    sim, rm = _plant(c)
    try:
        return _trials(out, case, sim, (build or cases.build_law)(c, law, rm), c.environment(), c.trial_s, 1)[0]
    except FloatingPointError as exc:
        diverged.append(f"{case}: {exc}")
        return None


def _window(tr, a, b):
    return math.inf if tr is None else window_rms(tr, a, b)


def window_rms(t, a, b):
    """RMS of the force along X between a and b seconds of a trial."""
    sl = (t.t >= a - 1e-9) & (t.t < b - 1e-9)
    return rms(t.f[sl, 0])


def ch6(out: Path | None = None) -> list[Claim]:
    diverged: list[str] = []
    p2p = _ch6_run(out, "point-to-point (6.8)", "ch6-p2p", "zero_force_p2p", diverged)
    per_68 = _ch6_run(out, "periodic (6.8)", "ch6-periodic", "zero_force_p2p", diverged)
    per_614 = _ch6_run(out, "periodic (6.14)", "ch6-periodic", "zero_force_periodic", diverged)
    nn = _ch6_run(out, "one period NN (6.24)", "ch6-nn", "zero_force_nn", diverged)
    # the NN examined: with every centre mu_i = 0 (as §6.4 gives) and width 20, each node's s_i ~ 1 wherever the arm
    # goes, so the network is one integrator of f with gain gamma sum s_i^2 ~ gamma x nodes: (6.8) at that gain
    c_nn = cases.get("ch6-nn")
    nodes = cases.build_law(c_nn, "zero_force_nn", cases.law_model(c_nn)).outer[0].nodes

    def at_nn_gain(case, law, rm):
        twin = cases.build_law(case, law, rm)
        twin.outer[0] = dataclasses.replace(twin.outer[0], gamma=twin.outer[0].gamma * nodes)
        return twin
    twin = _ch6_run(out, f"one period, (6.8) at gamma x {nodes}", "ch6-nn", "zero_force_p2p", diverged, at_nn_gain)
    c_p2p, c_per = cases.get("ch6-p2p"), cases.get("ch6-periodic")
    period, end = c_per.environment.period, c_p2p.trial_s       # the person's period: T of (6.14) and the windows
    n_periods = int(round(c_per.trial_s / period))
    first, last = _window(p2p, 0, 1), _window(p2p, end - 1, end)
    periods = [_window(per_614, period * j, period * (j + 1)) for j in range(n_periods)]
    per68 = [_window(per_68, period * j, period * (j + 1)) for j in range(n_periods)]
    res68, c68_first = per68[-1], per68[0]
    nn_rms, twin_rms = _window(nn, 0, c_nn.trial_s), _window(twin, 0, c_nn.trial_s)

    def finite(*values):   # a diverged run holds nothing
        return all(math.isfinite(v) for v in values)

    def ratio(a, b):
        return a / b if finite(a, b) and b > 0 else math.nan
    why = f" (diverged: {'; '.join(diverged)})" if diverged else ""
    claims = [
        Claim.scored("6", "zero_force (6.4)-(6.8)", f"point-to-point x_h = {c_p2p.environment.target:g}",
                     "the force goes to zero", f"RMS f {first:.3f} N (first s) -> {last:.4f} N (last s)"
                     + why * (p2p is None), ratio(last, first), 0.0, 0.05),
        Claim.scored("6", "zero_force (6.8)", f"periodic, T = {period:g} s", "a residual force remains",
                     f"RMS f {c68_first:.3f} N (first period) -> {res68:.3f} N (last); largest {max(per68):.3f}"
                     + why * (per_68 is None), ratio(res68, c68_first), 0.5, 2.0,     # remains, bounded
                     finite(*per68) and max(per68) < 2.0 * c68_first),
        Claim.scored("6", "zero_force periodic (6.14)", "periodic", "the force falls period after period",
                     "RMS f per period " + ", ".join(f"{p:.3f}" for p in periods) + " N" + why * (per_614 is None),
                     ratio(periods[-1], periods[0]), 0.0, 0.2,
                     finite(*periods) and all(b < a for a, b in zip(periods, periods[1:]))),
        Claim.scored("6", "zero_force NN (6.24)", "one period (non-periodic)", "follows x_h with small force",
                     f"RMS f {nn_rms:.3f} N vs {c68_first:.3f} N with (6.8)" + why * (nn is None or per_68 is None),
                     ratio(nn_rms, c68_first), 0.0, 0.5),
        Claim.scored("6", "zero_force NN (6.24) vs (6.8) at its gain", "one period (non-periodic)",
                     f"the NN's advantage is its approximation: below (6.8) with gamma x {nodes} (its {nodes} nodes, "
                     "one centre)", f"RMS f {nn_rms:.3f} N vs {twin_rms:.3f} N" + why * (nn is None or twin is None),
                     ratio(nn_rms, twin_rms), 0.0, 0.9),
    ]
    plt = _plt()
    fig, ax = plt.subplots(4, 2, figsize=(12, 11))
    for row, (tr, lab, person) in enumerate(((p2p, "point-to-point, (6.8)", c_p2p.environment),
                                             (per_68, "periodic, (6.8)", c_per.environment),
                                             (per_614, "periodic, (6.14)", c_per.environment),
                                             (nn, "non-periodic, NN (6.24)", cases.get("ch6-nn").environment))):
        if tr is None:
            ax[row, 0].set_title(f"{lab}: diverged", fontsize=9)
            continue
        ax[row, 0].plot(tr.t, [person.x_h(t)[0] for t in tr.t], "k--", label="x_h (human)")
        ax[row, 0].plot(tr.t, tr.logs["x_d"][:, 0], label="x_d (robot desired)")
        ax[row, 0].plot(tr.t, tr.x[:, 0], label="x (actual)")
        ax[row, 0].set_ylabel("X (m)")
        ax[row, 0].set_title(lab, fontsize=9)
        ax[row, 0].legend(fontsize=7)
        ax[row, 1].plot(tr.t, tr.f[:, 0])
        ax[row, 1].set_ylabel("f (N)")
    ax[-1, 0].set_xlabel("time (s)")
    ax[-1, 1].set_xlabel("time (s)")
    fig.suptitle("Ch. 6 zero-force regulation (cf. Figs. 6.2-6.12)")
    _save(fig, out, "ch6.png")
    return claims


STUDIES = {"ch2": ch2, "ch3": ch3, "ch4": ch4, "ch5": ch5, "ch6": ch6}


FAILED_RUN = "its runs stay finite"   # the claim a study that failed numerically stands for


def run_study(name: str, out: Path | None) -> list[Claim]:
    """One study's claims; a run that diverged or met a singularity fails them, with the reason."""
    try:
        return STUDIES[name](out)
    except FloatingPointError as exc:
        return [Claim(name[2:], name, "all its cases", FAILED_RUN, str(exc), False)]


def run(names, out: Path | None) -> list[Claim]:
    """Run the named studies (all when empty), write the figures and table.md under `out`, return the claims."""
    names = list(names) or list(STUDIES)
    bad = [n for n in names if n not in STUDIES]
    if bad:
        raise ValueError(f"unknown study {', '.join(bad)} (known: {', '.join(STUDIES)})")
    claims = []
    for name in names:
        t = time.perf_counter()
        print(f"  {name} ...", end="", file=sys.stderr, flush=True)
        claims += run_study(name, out / name if out is not None else None)
        print(f" {time.perf_counter() - t:.1f} s", file=sys.stderr)
    write_table(claims, out)
    return claims


def write_table(claims: list[Claim], out: Path | None) -> None:
    """The claims as out/table.md (nothing without `out`)."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.md").write_text(HEADER + "\n" + "\n".join(c.row() for c in claims) + "\n")
