"""The thesis's Nancy experiments on the wrist rig (`rig studies --nancy`, docs/nancy.md): ch. 5.5 (intention
estimation), ch. 6.5 cases 1-3 (zero-force regulation), each a shipped scenario run through the whole rig in the
deterministic executor (MuJoCo wrist, emulated EPOS2 and ATI on CAN, driver, controller, the simulated person,
recorder), scored from its MCAP log against the thesis's words, with figures laid out like the thesis's.

Each claim has the rig's reading (the scenario file, its choices disclosed there and in docs/nancy.md) and, where a
choice was needed, the thesis's letter beside it, so what the choice changes is measured, not asserted.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from experiments.studies import Claim, write_table

ADAPTING_RATE = 1.0   # 1/s: the adapting person of ch. 6.5's third case (its intention drifts toward the wrist) [assumed]


@dataclass(frozen=True)
class Run:
    """One run of a shipped scenario with one law; `law_set` and `person_set` override its law's parameters and its
    [human] table."""
    scenario: str
    law: str
    law_set: dict = field(default_factory=dict)
    person_set: dict = field(default_factory=dict)


RUNS = {
    "ch5-p2p-impedance": Run("nancy_ch5_point_to_point", "impedance"),
    "ch5-p2p-intention": Run("nancy_ch5_point_to_point", "intention"),
    "ch5-p2p-intention-letter": Run("nancy_ch5_point_to_point", "intention", {"force_filter_hz": 0.0}),
    "ch5-fb-impedance": Run("nancy_ch5_forward_back", "impedance"),
    "ch5-fb-intention": Run("nancy_ch5_forward_back", "intention"),
    "ch6-p2p-zero_force": Run("nancy_ch6_point_to_point", "zero_force"),
    "ch6-fb-zero_force": Run("nancy_ch6_forward_back", "zero_force"),
    "ch6-periodic": Run("nancy_ch6_periodic", "zero_force"),
    "ch6-periodic-letter": Run("nancy_ch6_periodic", "zero_force", {"q_filter_hz": 0.0}),
    "ch6-periodic-stiff-person": Run("nancy_ch6_periodic", "zero_force", {}, {"stiffness": 5.0, "damping": 0.1}),
    "ch6-nn-impedance": Run("nancy_ch6_nonperiodic", "impedance"),
    "ch6-nn-stationary": Run("nancy_ch6_nonperiodic", "zero_force"),
    "ch6-nn-adapting": Run("nancy_ch6_nonperiodic", "zero_force", {}, {"adaptation_rate": ADAPTING_RATE}),
    "ch4-case1": Run("nancy_ch4_impedance_learning", "impedance_learning"),
    "ch4-case2": Run("nancy_ch4_impedance_learning", "impedance_learning", {"cost": [1.0, 0.0, 1.0]}),
}

# experiment -> the runs its claims and its figure use
EXPERIMENTS = {
    "ch4-impedance-learning": ("ch4-case1", "ch4-case2"),
    "ch5-point-to-point": ("ch5-p2p-impedance", "ch5-p2p-intention", "ch5-p2p-intention-letter"),
    "ch5-forward-back": ("ch5-fb-impedance", "ch5-fb-intention"),
    "ch6-point-to-point": ("ch5-p2p-impedance", "ch6-p2p-zero_force"),
    "ch6-forward-back": ("ch5-fb-impedance", "ch6-fb-zero_force"),
    "ch6-periodic": ("ch6-periodic", "ch6-periodic-letter", "ch6-periodic-stiff-person"),
    "ch6-nonperiodic": ("ch6-nn-impedance", "ch6-nn-stationary", "ch6-nn-adapting"),
}


@dataclass
class Series:
    """What a run's log says, from the first joint state on (t in s): the measured torque Tz, the wrist's angle,
    the person's intention as sent and as planned, and the scenario's experiment length."""
    t_w: np.ndarray
    tz: np.ndarray
    t_q: np.ndarray
    q: np.ndarray
    t_h: np.ndarray
    q_h: np.ndarray
    planned: np.ndarray
    duration: float
    targets: tuple
    safe_s: float
    t_c: np.ndarray = field(default_factory=lambda: np.zeros(0))   # the controller's state: stamps, s
    params: dict = field(default_factory=dict)                     # and its law's signals by name
    unstable: str = ""                                             # the world's plant_unstable event, if any

    def window(self, a: float, b: float) -> np.ndarray:
        return self.tz[(self.t_w >= a) & (self.t_w < b)]

    def rms(self, a: float = 0.0, b: float = math.inf) -> float:
        w = self.window(a, b)
        return float(np.sqrt(np.mean(w ** 2))) if w.size else math.nan

    def peak(self, a: float = 0.0, b: float = math.inf) -> float:
        w = self.window(a, b)
        return float(np.abs(w).max()) if w.size else math.nan

    def t_reach(self, level: float, after: float = 0.0) -> float:
        """First time after `after` the wrist passes `level` (rad, in the direction from its angle then)."""
        sl = self.t_q >= after
        q0 = self.q[sl][0]
        hit = np.nonzero((self.q[sl] - level) * np.sign(level - q0) >= 0)[0]
        return float(self.t_q[sl][hit[0]]) if hit.size else math.inf

    @property
    def finite(self) -> bool:
        """The run stayed finite, under the drive's current limit's torque, never in the safe state, and its
        simulated plant never diverged."""
        return bool(np.all(np.isfinite(self.tz)) and np.abs(self.tz).max() < 5.0 and self.safe_s == 0.0
                    and not self.unstable)


def scenario_for(run: Run):
    """The run's scenario: the shipped file with the run's overrides (bus frames not recorded: the studies read the
    topics only)."""
    from rig import scenario as S
    scn = S.load(run.scenario)
    params = {k: dict(v) for k, v in scn.law_params.items()}
    params.setdefault(run.law, {}).update(run.law_set)
    scn = dataclasses.replace(scn, law_params=params, human=dataclasses.replace(scn.human, **run.person_set))
    scn.driver.record_bus = False
    scn.make_law(run.law)   # refuse a bad override here, in one line
    return scn


def read_series(log: Path, scn) -> Series:
    from core import topics
    from core.mcaplog import read_log
    from experiments.events import first_instability
    from experiments.wrist_report import safe_state_time
    messages, _ = read_log(log)
    k_s = topics.key(scn.rig_id, topics.JOINT_STATE, joint=scn.driver.axis.joint)
    k_w = topics.key(scn.rig_id, topics.WRENCH, sensor=scn.driver.sensor)
    k_h = topics.key(scn.rig_id, topics.HUMAN_INTENT)
    st = [m.decode() for m in messages if m.topic == k_s]
    if not st:
        raise RuntimeError(f"{log}: no joint state: the driver never became ready")
    t0 = st[0].stamp_ns
    wr = [m.decode() for m in messages if m.topic == k_w]
    hi = [m.decode() for m in messages if m.topic == k_h and m.decode().stamp_ns >= t0]
    cs = [m.decode() for m in messages if m.topic == topics.key(scn.rig_id, topics.CONTROLLER_STATE)]
    names = cs[0].param_names if cs else []

    def rel(xs):
        return (np.array([x.stamp_ns for x in xs], float) - t0) / 1e9
    return Series(t_w=rel(wr), tz=np.array([w.torque_z for w in wr]), t_q=rel(st), q=np.array([s.position for s in st]),
                  t_h=rel(hi), q_h=np.array([h.intention for h in hi]), planned=np.array([h.planned for h in hi]),
                  duration=scn.duration, targets=tuple(scn.human.targets), safe_s=safe_state_time(log, scn).seconds,
                  t_c=rel(cs), params={n: np.array([c.params[i] for c in cs]) for i, n in enumerate(names)},
                  unstable=first_instability(messages) or "")


def per_iteration(s: Series, k: int, contact=(5.0, 16.0), cycle: float = 20.0) -> dict:
    """Impedance learning's iteration k: the mean cost over the iteration, and over the contact window the mean
    |e_x| (e_x = q_0 - q measured), the mean G_d and C_d, the peak |f|."""
    it = (s.params["k"] == k) & np.isfinite(s.params["G_d"])
    s_in = s.t_c - cycle * k
    con = it & (s_in >= contact[0]) & (s_in < contact[1])
    if not con.any():
        return {"cost": math.nan, "e_x": math.nan, "G_d": math.nan, "C_d": math.nan}
    return {"cost": float(np.mean(s.params["cost"][it])), "e_x": float(np.mean(np.abs(s.params["e_x"][con]))),
            "G_d": float(np.mean(s.params["G_d"][con])), "C_d": float(np.mean(s.params["C_d"][con]))}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"no TOML form for {v!r}")


def _set_in_table(text: str, table: str, changes: dict) -> str:
    """`text` (a scenario's TOML) with `key = value` of `changes` set in [table]: a key's line replaced where the table
    has it, else added under the header; the table added at the end when the file has none."""
    if not changes:
        return text
    lines = text.splitlines()
    head = next((i for i, ln in enumerate(lines) if ln.split("#", 1)[0].strip() == f"[{table}]"), None)
    if head is None:
        return text.rstrip("\n") + f"\n\n[{table}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in changes.items())
    end = next((i for i in range(head + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
    remaining = dict(changes)
    for i in range(head + 1, end):
        key = lines[i].split("=", 1)[0].strip()
        if "=" in lines[i] and key in remaining:
            lines[i] = f"{key} = {_toml_value(remaining.pop(key))}"
    lines[head + 1:head + 1] = [f"{k} = {_toml_value(v)}" for k, v in remaining.items()]
    return "\n".join(lines) + "\n"


def scenario_text(run: Run) -> str:
    """The run's scenario as TOML, for processes that read it from a file (the real-time rig): the shipped file with
    the run's law and person changes and the bus not recorded, as `scenario_for` makes it in memory."""
    from rig import scenario as S
    text = S.load(run.scenario).path.read_text()
    text = _set_in_table(text, f"controller.params.{run.law}", run.law_set)
    text = _set_in_table(text, "human", run.person_set)
    return _set_in_table(text, "driver", {"record_bus": False})


@dataclass
class RealtimeResult:
    """A run through the real-time rig: whether it kept its loop (experiments/timing.py) and the verdict's line."""
    valid: bool
    verdict: str


def execute_realtime(name: str, work: Path, pin: bool = False) -> tuple[str, Series, float, RealtimeResult]:
    """Run one of RUNS through the real-time rig (the fast-loop placement, its own processes, on loopback ports of
    its own; SCHED_FIFO when the launcher's RT_PRIORITY_ENV is set), its series, the wall time and its timing."""
    from experiments.timing import timing
    from rig import scenario as S
    from rig.launcher import choose_ports, run_realtime
    run = RUNS[name]
    path = work / f"{name}.toml"
    path.write_text(scenario_text(run))
    scn = S.load(path)
    choose_ports(scn, 0, 0)
    log = work / f"{name}.mcap"
    t = time.perf_counter()
    run_realtime(scn, run.law, log, progress=False, pin=pin)
    wall = time.perf_counter() - t
    tm = timing(log, scn)
    result = RealtimeResult(False, "no executor timing in the log") if tm is None else RealtimeResult(tm.valid, tm.verdict())
    return name, read_series(log, scn), wall, result


def execute(name: str, work: Path) -> tuple[str, Series, float]:
    """Run one of RUNS (in a worker process); its series and the wall time it took."""
    from rig.assembly import run_deterministic
    run = RUNS[name]
    scn = scenario_for(run)
    log = work / f"{name}.mcap"
    t = time.perf_counter()
    run_deterministic(scn, run.law, log)
    return name, read_series(log, scn), time.perf_counter() - t


def run_all_realtime(names=None, work: Path | None = None, pin: bool = False, progress: bool = True,
                     retries: int = 0):
    """The named runs (all when None) one after another through the real-time rig: ({name: Series} of the runs that
    kept their loop, {name: [RealtimeResult of each attempt]}). A run that did not keep its loop is run again, up to
    `retries` times (a host's slow minute is not the rig's result; every attempt is reported); an invalid run's
    series is left out, so no claim is scored on it."""
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    names = list(RUNS) if names is None else list(names)
    unknown = set(names) - set(RUNS)
    if unknown:
        raise ValueError(f"unknown Nancy run(s) {', '.join(sorted(unknown))} (known: {', '.join(RUNS)})")
    series, results = {}, {}
    with tempfile.TemporaryDirectory() as d:
        for i, n in enumerate(names):
            for attempt in range(retries + 1):
                name, sr, wall, res = execute_realtime(n, Path(work or d), pin)
                results.setdefault(name, []).append(res)
                if progress:
                    print(f"  [{i + 1}/{len(names)}] {name} (attempt {attempt + 1}): {sr.duration:.1f} s in "
                          f"{wall:.1f} s wall; {res.verdict}", file=sys.stderr, flush=True)
                if res.valid:
                    series[name] = sr
                    break
    return series, results


def run_all(names=None, workers: int | None = None, work: Path | None = None, progress: bool = True) -> dict[str, Series]:
    """Run the named runs (all when None) in a pool of `workers` processes (default: the CPUs, at most 4)."""
    names = list(RUNS) if names is None else list(names)
    unknown = set(names) - set(RUNS)
    if unknown:
        raise ValueError(f"unknown Nancy run(s) {', '.join(sorted(unknown))} (known: {', '.join(RUNS)})")
    workers = workers or min(4, os.cpu_count() or 1)
    out: dict[str, Series] = {}
    with tempfile.TemporaryDirectory() as d:
        where = Path(work or d)
        # the longest first, so the pool ends together
        order = sorted(names, key=lambda n: -scenario_for(RUNS[n]).duration)
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(execute, n, where) for n in order]
            for i, fut in enumerate(futures):
                name, series, wall = fut.result()
                out[name] = series
                if progress:
                    print(f"  [{i + 1}/{len(futures)}] {name}: {series.duration:.1f} s simulated in {wall:.1f} s",
                          file=sys.stderr, flush=True)
    return out


# --- the claims -----------------------------------------------------------------------------------------------

def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf


def claims(s: dict[str, Series]) -> list[Claim]:
    """The thesis's claims of ch. 4.4, 5.5 and 6.5, scored from the runs; two-sided where the thesis gives a number,
    and a run that diverges, saturates or hits the safe state fails its claim."""
    out = []
    for key, weight, claim, sign in (("ch4-case1", 10, "tracking error and cost fall, G_d and C_d rise", +1),
                                     ("ch4-case2", 1, "tracking error grows, G_d falls (more compliant), cost falls", -1)):
        if key not in s:
            continue
        it = [per_iteration(s[key], k) for k in (0, 5, 10)]
        e, g, c, cost = ([x[n] for x in it] for n in ("e_x", "G_d", "C_d", "cost"))
        trend = (e[2] < e[0] and g[2] > g[0] and c[2] > c[0]) if sign > 0 else (e[2] > e[0] and g[2] < g[0])
        out.append(Claim("4.4", f"impedance learning (4.25), Upsilon = norm({weight} e_x - int e_f)",
                         f"the hand as environment, case {1 if sign > 0 else 2} (Figs. {'4.9-4.10' if sign > 0 else '4.11-4.12'})",
                         claim + " from k = 0 to 10",
                         f"k = 0, 5, 10: mean abs e_x {e[0]:.4f}, {e[1]:.4f}, {e[2]:.4f} rad; G_d {g[0]:.3f}, {g[1]:.3f}, "
                         f"{g[2]:.3f}; C_d {c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}; cost {cost[0]:.4f}, {cost[1]:.4f}, "
                         f"{cost[2]:.4f}", s[key].finite and trend and cost[2] < cost[0]))
    for imp_key, key, case, claim, target, low, high in (
            ("ch5-p2p-impedance", "ch5-p2p-intention", "point-to-point (Figs. 5.17-5.18)",
             "a faster response than impedance control, much less torque (RMS ratio <= 0.5)", "the target", 0.0, 0.5),
            ("ch5-fb-impedance", "ch5-fb-intention", "forward-back (Figs. 5.19-5.20)",
             "a faster response; torque about one fourth of impedance control's (ratio 0.125-0.5)", "target 1", 0.125,
             0.5)):
        if {imp_key, key} <= s.keys():
            imp, ie = s[imp_key], s[key]
            r = _ratio(ie.rms(), imp.rms())
            ta, tb = ie.t_reach(0.9 * ie.targets[0]), imp.t_reach(0.9 * imp.targets[0])
            out.append(Claim("5.5", "intention (5.3)-(5.9)", case, claim,
                             f"RMS T {ie.rms():.4f} vs {imp.rms():.4f} N m (ratio {r:.3f}); 90 % of {target} at "
                             f"{ta:.3f} vs {tb:.3f} s", ie.finite and low < r <= high and ta < tb))
    if "ch5-p2p-intention-letter" in s:
        le, imp = s["ch5-p2p-intention-letter"], s["ch5-p2p-impedance"]
        out.append(Claim("5.5", "intention, the letter (raw f in r)", "point-to-point",
                         "the same, without the rig's low-pass of f in the network input",
                         f"RMS T {le.rms():.4f} vs {imp.rms():.4f} N m (ratio {_ratio(le.rms(), imp.rms()):.3f}), peak "
                         f"{le.peak():.3f} N m", le.finite and 0 < _ratio(le.rms(), imp.rms()) <= 0.5))
    if {"ch5-p2p-impedance", "ch6-p2p-zero_force"} <= s.keys():
        imp, zf = s["ch5-p2p-impedance"], s["ch6-p2p-zero_force"]
        end = zf.duration
        final = zf.peak(end - 1.0, end)
        r = _ratio(zf.rms(), imp.rms())
        dq = abs(zf.q[-1] - imp.q[-1])
        out.append(Claim("6.5", "zero_force (6.8), gamma 0.06", "point-to-point (Figs. 6.13-6.14)",
                         "the torque goes to zero (< 0.02 N m in the last s) and is smaller than impedance control's; "
                         "the joint angle similar (within 0.02 rad at the end)",
                         f"last s peak {final:.4f} N m; RMS T {zf.rms():.4f} vs {imp.rms():.4f} N m (ratio {r:.3f}); "
                         f"end angles {zf.q[-1]:.4f} vs {imp.q[-1]:.4f} rad",
                         zf.finite and final < 0.02 and r < 1.0 and dq < 0.02))
    if "ch6-fb-zero_force" in s:
        zf = s["ch6-fb-zero_force"]
        # the person reverses at the end of the first hold: the torque's peak over the return move
        t_back = 1.0 + 2.0 + 2.0
        rev = zf.peak(t_back, t_back + 2.0)
        out.append(Claim("6.5", "zero_force (6.8), gamma 0.06", "forward-back (Figs. 6.15-6.16)",
                         "around 0.3 N m needed when the motion changes direction (0.15-0.6 N m)",
                         f"peak abs T over the return move {rev:.4f} N m (over the forward move "
                         f"{zf.peak(1.0, 3.0):.4f})", zf.finite and 0.15 <= rev <= 0.6))
    for key, what in (("ch6-periodic", "the rig's reading: (6.4) to the letter, Q-filter 2 Hz, K_h 0.8"),
                      ("ch6-periodic-letter", "without the Q-filter"),
                      ("ch6-periodic-stiff-person", "the default person, K_h = 5 N m/rad")):
        if key not in s:
            continue
        p = s[key]
        per = [p.peak(12.6 * k, 12.6 * (k + 1)) for k in range(6)]
        out.append(Claim("6.5", f"zero_force (6.14), gamma 0.36: {what}", "periodic, 12.6 s (Figs. 6.17-6.18)",
                         "about 0.4 N m in the first iteration (0.2-0.8), below 0.1 N m at the 6th, falling",
                         "peak abs T per iteration " + ", ".join(f"{x:.3f}" for x in per) + " N m",
                         p.finite and 0.2 <= per[0] <= 0.8 and 0 < per[5] < 0.1 and per[5] < per[2] < per[0]))
    if {"ch6-nn-impedance", "ch6-nn-stationary", "ch6-nn-adapting"} <= s.keys():
        imp, st, ad = s["ch6-nn-impedance"], s["ch6-nn-stationary"], s["ch6-nn-adapting"]
        a, b = 2 / 3 * st.duration, st.duration   # the residual: the last third
        res_st, res_ad, res_imp = st.rms(a, b), ad.rms(a, b), imp.rms(a, b)
        out.append(Claim("6.5", "zero_force NN (6.24), gamma 0.01", "non-periodic (Figs. 6.19-6.20)",
                         "smaller torque than impedance control; with the adapting person a residual of about 0.1 N m "
                         "(0.05-0.2, RMS over the last third)",
                         f"residual RMS T adapting {res_ad:.4f}, impedance control {res_imp:.4f} N m",
                         ad.finite and 0.05 <= res_ad <= 0.2 and res_ad < res_imp))
        out.append(Claim("6.5", "zero_force NN (6.24), gamma 0.01", "non-periodic, a stationary person",
                         "Theorem 9: the residual falls toward zero when the intention ignores the robot "
                         "(below half the adapting person's)",
                         f"residual RMS T stationary {res_st:.4f} vs adapting {res_ad:.4f} N m",
                         st.finite and res_st < 0.5 * res_ad))
    return out


# --- the figures ----------------------------------------------------------------------------------------------

LABELS = {"impedance": "impedance control (zero stiffness)", "intention": "intention estimation", "letter": "the letter",
          "zero_force": "zero-force regulation", "stationary": "NN, stationary person", "adapting": "NN, adapting person",
          "stiff-person": "K_h = 5 N m/rad"}


def _label(name: str) -> str:
    for key in ("letter", "stiff-person", "stationary", "adapting", "impedance", "intention", "zero_force"):
        if name.endswith(key) or f"-{key}" in name:
            return LABELS[key]
    return "(6.14), Q-filter, K_h = 0.8"


def plot(experiment: str, s: dict[str, Series], out: Path) -> Path:
    """Joint angle and external torque per run, laid out like the thesis's figure pairs; the periodic case adds the
    torque of each iteration over the period; the non-periodic one the person's intention as planned and as sent."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = [n for n in EXPERIMENTS[experiment] if n in s]
    if experiment == "ch4-impedance-learning":
        return _plot_ch4(s, names, out, plt)
    rows = 3 if experiment in ("ch6-periodic", "ch6-nonperiodic") else 2
    fig, ax = plt.subplots(rows, 1, figsize=(9, 2.6 * rows + 0.6))
    for n in names:
        x = s[n]
        ax[0].plot(x.t_q, x.q, label=_label(n), lw=1.0)
        ax[1].plot(x.t_w, x.tz, label=_label(n), lw=0.5)
    for target in s[names[0]].targets:
        ax[0].axhline(target, ls="--", color="grey", lw=0.8)
    ax[0].set_ylabel("joint angle (rad)")
    ax[1].set_ylabel("external torque Tz (N m)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend(fontsize=8)
    if experiment == "ch6-periodic":
        x = s[names[0]]
        for k in range(6):
            sl = (x.t_w >= 12.6 * k) & (x.t_w < 12.6 * (k + 1))
            ax[2].plot(x.t_w[sl] - 12.6 * k, x.tz[sl], lw=0.6, label=f"iteration {k + 1}")
        ax[2].set_xlabel("time in the period (s)")
        ax[2].set_ylabel("Tz (N m), rig's reading")
        ax[2].legend(fontsize=7, ncol=3)
    if experiment == "ch6-nonperiodic":
        for n in names[1:]:
            x = s[n]
            ax[2].plot(x.t_h, x.q_h, lw=0.8, label=f"intention sent, {_label(n)}")
        ax[2].plot(s[names[1]].t_h, s[names[1]].planned, "k--", lw=0.8, label="intention planned")
        ax[2].set_ylabel("q_h (rad)")
        ax[2].set_xlabel("time (s)")
        ax[2].legend(fontsize=7)
    ax[0].set_title(f"Nancy {experiment} on the rig (cf. the thesis's figures named in docs/nancy.md)")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{experiment}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_ch4(s: dict[str, Series], names, out: Path, plt) -> Path:
    """Figs. 4.9-4.12's layout per case: cost and G_d over the iteration, tracking error and force, k = 0, 5, 10."""
    fig, ax = plt.subplots(len(names), 4, figsize=(15, 3.2 * len(names)), squeeze=False)
    for row, n in enumerate(names):
        x = s[n]
        for k in (0, 5, 10):
            it = (x.params["k"] == k) & np.isfinite(x.params["G_d"])
            t = x.t_c[it] - 20.0 * k
            ax[row, 0].plot(t, x.params["cost"][it], lw=0.6, label=f"k = {k}")
            ax[row, 1].plot(t, x.params["G_d"][it], lw=0.8, label=f"k = {k}")
            ax[row, 2].plot(t, x.params["e_x"][it], lw=0.8, label=f"k = {k}")
            sl = (x.t_w >= 20.0 * k) & (x.t_w < 20.0 * k + 18.0)
            ax[row, 3].plot(x.t_w[sl] - 20.0 * k, -x.tz[sl], lw=0.5, label=f"k = {k}")
        case = "case 1, ||10 e_x - int e_f||" if n.endswith("1") else "case 2, ||e_x - int e_f||"
        for a, label in zip(ax[row], ("cost", "G_d (N m/rad)", "tracking error q_0 - q (rad)", "f (N m)")):
            a.set_title(f"{case}: {label}", fontsize=9)
            a.set_xlabel("time in the iteration (s)")
            a.legend(fontsize=7)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ch4-impedance-learning.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def run(out: Path | None, experiments=None, workers: int | None = None, executor: str = "deterministic",
        pin: bool = False, retries: int = 0) -> list[Claim]:
    """Run the named experiments (all when empty), write their figures and table.md under `out`, return the claims.
    executor "realtime": through the real-time rig, one run after another, an invalid one again up to `retries`
    times; a run that did not keep its loop scores no claim (every attempt's verdict in out/timing.md)."""
    wanted = list(experiments or EXPERIMENTS)
    unknown = set(wanted) - set(EXPERIMENTS)
    if unknown:
        raise ValueError(f"unknown Nancy experiment {', '.join(sorted(unknown))} (known: {', '.join(EXPERIMENTS)})")
    if executor not in ("deterministic", "realtime"):
        raise ValueError(f"the Nancy experiments run in the deterministic or the realtime executor, not {executor!r}")
    names = sorted({n for e in wanted for n in EXPERIMENTS[e]})
    if executor == "realtime":
        series, results = run_all_realtime(names, pin=pin, retries=retries)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "timing.md").write_text("| run | attempt | real-time verdict |\n|---|---|---|\n" + "".join(
                f"| {n} | {k} | {r.verdict} |\n" for n, rs in results.items() for k, r in enumerate(rs, 1)))
    else:
        series = run_all(names, workers)
    if out is not None:
        for e in wanted:
            if all(n in series for n in EXPERIMENTS[e]):
                plot(e, series, out)
    found = claims(series)
    write_table(found, out)
    return found
