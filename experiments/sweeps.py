"""The chapter studies swept over variations of their cases: for each claim, in how many variations it holds.

A variation is a set of case changes (experiments/cases.py `varied`: {"ch6-periodic": {"environment.k_h": 90}}); the
study runs whole under it (`cases.overrides`), in a process pool. The grids span what a user of each method would
meet: the person's stiffness, damping, period and target (ch. 5, 6), the circle's radius and speed (ch. 5), the
measurement noise, its generator's seed and the trial length (ch. 2, 3), the environment's stiffness, damping and
contact time and the number of trials (ch. 4, the PUMA560), and in every study the arm (heavier, longer, with joint
friction, a model error) and the control rate (0.5 and 2 ms).

The runs go to a local process pool, or to a Dask cluster (`cluster`: a scheduler's address): Dask's `distributed`
is pip-installable Python, its client hands out a `concurrent.futures` executor, so the pool and the cluster are one
code path; Ray would bring its own object store and runtime for what is here a map of independent calls. Each run's
claims are cached under `out/cache/`, keyed by the study, its variation and a hash of the code and models it runs, so
an interrupted sweep resumes where it stopped and a changed law or plant runs again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from core.progress import Progress
from experiments import cases, studies
from experiments.fastpath import slug

def _both(names, **changes) -> dict:
    """The same changes in every case of `names` (a study whose claims compare its cases' runs)."""
    return {n: dict(changes) for n in names}


def _ch6_person(names=("ch6-p2p", "ch6-periodic", "ch6-nn"), **person) -> dict:
    """The same change of the person in the ch. 6 cases (their claims compare the cases' runs with each other)."""
    return _both(names, **{f"environment.{k}": v for k, v in person.items()})


def _plants_and_rates(names, length: dict | None = None) -> list[dict]:
    """The arm and the rate varied in every case of a study: heavier, longer (with `length`'s changes to the
    person, who holds the handle where the longer arm puts it), with joint friction, a model error (the law built on
    the thesis's arm while the arm is heavier), and the control period halved and doubled."""
    longer = {"arm.length": 1.2, **(length or {})}
    return [_both(names, **{"arm.mass": 2.0}), _both(names, **longer), _both(names, **{"arm.damping": 0.05}),
            _both(names, **{"arm.mass": 1.5, "law_model": "nominal"}),
            _both(names, dt=0.0005), _both(names, dt=0.002)]


SWEEPS: dict[str, list[dict]] = {
    "ch2": [{}, {"ch2-free": {"noise": 0.002}}, {"ch2-free": {"noise": 0.002, "seed": 1}},
            {"ch2-free": {"noise": 0.01}}, {"ch2-contact": {"noise": 0.0}}, {"ch2-contact": {"noise": 0.03}},
            {"ch2-contact": {"seed": 1}}, *_plants_and_rates(("ch2-free", "ch2-contact"))],
    "ch3": [{}, {"ch3-contact": {"noise": 0.0}}, {"ch3-contact": {"noise": 0.02}}, {"ch3-contact": {"seed": 1}},
            {"ch3-free": {"noise": 0.005}}, *_plants_and_rates(("ch3-free", "ch3-contact"))],
    "ch4": [{}, _both(("ch4-c50", "ch4-c3"), **{"environment.g_e": 10.0}),
            _both(("ch4-c50", "ch4-c3"), **{"environment.g_e": 40.0}),
            _both(("ch4-c50", "ch4-c3"), **{"environment.c_e": 0.5}),
            _both(("ch4-c50", "ch4-c3"), **{"environment.t_release": 2.0}),
            _both(("ch4-c50", "ch4-c3"), trials=12), *_plants_and_rates(("ch4-c50", "ch4-c3"))],
    "ch5": [{}, {"ch5-circle": {"environment.radius": 0.05}}, {"ch5-circle": {"environment.radius": 0.15}},
            {"ch5-circle": {"environment.rate": 0.2}}, {"ch5-circle": {"environment.k_h": 5.0}},
            {"ch5-circle": {"environment.k_h": 25.0}}, {"ch5-circle": {"environment.c_h": 2.0}},
            *_plants_and_rates(("ch5-circle",), {"environment.start": [0.24, 0.0]})],
    "ch6": [{}, _ch6_person(k_h=25.0), _ch6_person(k_h=90.0), _ch6_person(c_h=3.0),
            _ch6_person(("ch6-periodic", "ch6-nn"), amplitude=0.05),
            {"ch6-periodic": {"environment.period": 6.0, "trial_s": 30.0}, "ch6-nn": {"environment.period": 6.0,
                                                                                       "trial_s": 6.0}},
            {"ch6-p2p": {"environment.target": 0.3}},
            *_plants_and_rates(("ch6-p2p", "ch6-periodic", "ch6-nn"),
                               {"environment.offset": 0.24, "environment.target": 0.29})],
}


@dataclass
class SweptClaim:
    """One claim of a study over its variations: the variations it holds in, and what it measured in each."""
    chapter: str
    law: str
    claim: str
    outcomes: list   # (variation label, Claim)

    @property
    def held(self) -> int:
        return sum(c.holds for _, c in self.outcomes)

    def row(self) -> str:
        misses = "; ".join(f"{label}: {c.measured}" for label, c in self.outcomes if not c.holds) or "-"
        return (f"| {self.chapter} | {self.law} | {self.claim} | {self.held} of {len(self.outcomes)} | {misses} |")


HEADER = ("| ch. | law | thesis's claim | holds in | where it does not (what it measured) |\n"
          "|---|---|---|---|---|")


def label(variation: dict) -> str:
    """'environment.k_h = 25 (ch6-p2p, ch6-periodic)': each change once, with the cases it is made in."""
    where: dict = {}
    for name, ch in variation.items():
        for k, v in ch.items():
            where.setdefault((k, f"{v:g}" if isinstance(v, float) else str(v)), []).append(name)
    return ", ".join(f"{k} = {v} ({', '.join(names)})" for (k, v), names in where.items()) or "the chapter's parameters"


def _run_one(name: str, variation: dict) -> list:
    with cases.overrides(variation):
        return studies.run_study(name, None)


_CODE = ("core", "control", "plants", "sim", "experiments")


def code_fingerprint() -> str:
    """A hash of the packages and MuJoCo models a study's result depends on: a result cached by other code is not
    used."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in _CODE:
        for f in sorted(p for p in (root / pkg).rglob("*") if p.suffix in (".py", ".xml")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _cache_path(out: Path, name: str, variation: dict, code: str) -> Path:
    key = hashlib.sha256(json.dumps([name, variation, code], sort_keys=True).encode()).hexdigest()[:16]
    return out / "cache" / f"{name}-{key}.json"


def _load(path: Path) -> list | None:
    try:
        return [studies.Claim(**c) for c in json.loads(path.read_text())["claims"]]
    except (OSError, ValueError, KeyError, TypeError):   # absent, or cut short by the interruption: run it again
        return None


def _store(path: Path, name: str, variation: dict, claims: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"study": name, "variation": variation,
                               "claims": [dataclasses.asdict(c) for c in claims]}, indent=1))
    tmp.replace(path)      # whole or not at all


def _executor(workers: int, cluster):
    """A process pool of `workers`, or the executor of a Dask client (`cluster`: a scheduler's address such as
    tcp://10.0.0.5:8786, or a distributed.Client); (executor, the client to close or None)."""
    if cluster is None:
        return ProcessPoolExecutor(max_workers=max(1, workers)), None
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("a sweep on a cluster needs Dask's distributed: pip install 'nancy-rig[cluster]'") from None
    if not isinstance(cluster, str):
        return cluster.get_executor(), None
    try:
        client = Client(cluster, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"no Dask scheduler answered at {cluster}: {exc}") from None
    return client.get_executor(), client


def sweep(names, out: Path | None, workers: int = 2, grids: dict | None = None, cluster=None,
          fresh: bool = False) -> list[SweptClaim]:
    """Every named study (all swept ones when empty) over its grid, in `workers` processes or on a Dask `cluster`;
    the table (and a plot) under `out`, with each run's claims cached there (`fresh`: run every point again)."""
    grids = grids or SWEEPS
    names = list(names) or list(grids)
    bad = [n for n in names if n not in grids]
    if bad:
        raise ValueError(f"no sweep for {', '.join(bad)} (swept: {', '.join(grids)})")
    jobs = [(n, v) for n in names for v in grids[n]]
    for _, v in jobs:                    # every change checked before anything runs
        cases.check(v)
    t0 = time.perf_counter()
    results: dict = {}
    code = code_fingerprint()
    paths = {(n, k): _cache_path(out, n, v, code) for k, (n, v) in enumerate(jobs)} if out is not None else {}
    for key, path in paths.items():
        cached = None if fresh else _load(path)
        if cached is not None:
            results[key] = cached
    todo = [(n, k, v) for k, (n, v) in enumerate(jobs) if (n, k) not in results]
    cached = len(results)

    line = Progress(every_s=0.0)   # a run takes seconds to minutes: each one a line in a file

    def progress(done):
        line.show(f"  sweep: {done}/{len(jobs)} runs ({cached} from the cache, {time.perf_counter() - t0:.0f} s)")
    progress(cached)
    if todo:
        pool, client = _executor(workers, cluster)
        try:
            with pool:
                futures = {pool.submit(_run_one, n, v): (n, k, v) for n, k, v in todo}
                for done, fut in enumerate(as_completed(futures), cached + 1):
                    n, k, v = futures[fut]
                    results[(n, k)] = fut.result()
                    if out is not None:
                        _store(paths[(n, k)], n, v, results[(n, k)])
                    progress(done)
        finally:
            if client is not None:
                client.close()
    line.done()
    swept: dict = {}
    failed = []              # variations whose study stopped on a numerical failure: a miss of its every claim
    for k, (n, v) in enumerate(jobs):
        for c in results[(n, k)]:
            if c.claim == studies.FAILED_RUN:
                failed.append((n, label(v), c))
                continue
            key = (n, c.chapter, c.law, c.claim)
            swept.setdefault(key, SweptClaim(c.chapter, c.law, c.claim, []))
            swept[key].outcomes.append((label(v), c))
    for n, lab, c in failed:
        rows_n = [r for key, r in swept.items() if key[0] == n]
        for r in rows_n or [swept.setdefault((n, c.chapter, c.law, c.claim), SweptClaim(c.chapter, c.law, c.claim, []))]:
            r.outcomes.append((lab, c))
    rows = list(swept.values())
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        grid_text = "\n".join(f"- {n}: " + "; ".join(label(v) for v in grids[n]) for n in names)
        (out / "sweep.md").write_text(f"Variations:\n{grid_text}\n\n{HEADER}\n" + "\n".join(r.row() for r in rows) + "\n")
        _plot(rows, out / "sweep.png")
        for r in rows:
            if any(c.bound for _, c in r.outcomes):
                _plot_claim(r, out / f"ch{r.chapter}-{slug(r.law)[:24]}-{slug(r.claim)[:40]}.png")
    return rows


def _plot_claim(row: SweptClaim, path: Path) -> None:
    """One claim over its grid: its measured value in each variation against the band the thesis's words give."""
    plt = studies._plt()
    labels = [lab for lab, _ in row.outcomes]
    values = [c.value if c.bound else math.nan for _, c in row.outcomes]
    lo, hi = next(c.bound for _, c in row.outcomes if c.bound)
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(labels) + 1.6))
    y = range(len(labels))
    finite = [v for v in values if math.isfinite(v)]
    right = hi if math.isfinite(hi) else 1.5 * max(finite + [lo, 1e-12])   # an open bound drawn to past the values
    ax.axvspan(lo, right, color="tab:green", alpha=0.15, label=f"the claim's bound [{lo:g}, {hi:g}]")
    for k, (v, (_, c)) in enumerate(zip(values, row.outcomes)):
        if math.isfinite(v):
            ax.plot(v, k, "o", color="tab:green" if c.holds else "tab:red")
        else:
            ax.text(lo, k, "  no finite value (the run failed)", va="center", fontsize=7, color="tab:red")
    ax.set_yticks(list(y), [lab[:70] for lab in labels], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("measured value (see the claim)")
    ax.set_title(f"ch. {row.chapter} {row.law[:40]}: {row.claim[:70]}", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot(rows: list[SweptClaim], path: Path) -> None:
    plt = studies._plt()
    fig, ax = plt.subplots(figsize=(11, 0.35 * len(rows) + 1.2))
    frac = [r.held / len(r.outcomes) for r in rows]
    ax.barh(range(len(rows)), frac, color=["tab:green" if f == 1 else "tab:orange" if f > 0 else "tab:red" for f in frac])
    ax.set_yticks(range(len(rows)), [f"ch. {r.chapter} {r.law[:28]}: {r.claim[:48]}" for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("fraction of the variations in which the claim holds")
    ax.set_title("The thesis's claims under variations of their cases (experiments/sweeps.py)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
