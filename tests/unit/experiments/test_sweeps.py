"""`rig studies --sweep`: a study run whole under each variation of its cases, in a process pool; per claim, the
variations it holds in and what it measured where it does not."""
from __future__ import annotations

import os

import pytest

from experiments import sweeps

pytestmark = pytest.mark.slow   # two ch. 6 studies, ~20 s on 2 cores


def test_a_stiffer_person_breaks_the_residual_claim_and_the_sweep_says_where(tmp_path):
    grid = {"ch6": [{}, sweeps._ch6_person(k_h=90.0)]}
    rows = {r.claim: r for r in sweeps.sweep(["ch6"], tmp_path, workers=2, grids=grid)}
    assert len(rows) == 5 and all(len(r.outcomes) == 2 for r in rows.values())
    residual = rows["a residual force remains"]
    assert residual.held == 1                                   # the chapter's parameters: yes; K_h = 90: no
    (label, claim), = [(lab, c) for lab, c in residual.outcomes if not c.holds]
    assert label == "environment.k_h = 90 (ch6-p2p, ch6-periodic, ch6-nn)"
    assert "diverged: periodic (6.8)" in claim.measured and "went unstable" in claim.measured   # (6.8) diverges
    assert rows["the force goes to zero"].held == 2             # the point-to-point run still scored, and holds
    assert rows["the force falls period after period"].held == 2   # (6.14): gamma K_h = 0.9 < 2 still converges
    table = (tmp_path / "sweep.md").read_text()
    assert "| 6 | zero_force (6.8) | a residual force remains | 1 of 2 | environment.k_h = 90" in table
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    per_claim = sorted(p.name for p in tmp_path.glob("ch6-*.png"))   # a figure per claim with a number
    assert len(per_claim) == 5 and all((tmp_path / n).stat().st_size > 5_000 for n in per_claim), per_claim


def test_a_sweep_of_an_unknown_study_or_a_bad_change_is_refused_before_anything_runs():
    with pytest.raises(ValueError, match=r"no sweep for ch9 \(swept: ch2, ch3, ch4, ch5, ch6\)"):
        sweeps.sweep(["ch9"], None)
    with pytest.raises(ValueError, match="unknown parameter 'kh'"):
        sweeps.sweep(["ch6"], None, grids={"ch6": [{"ch6-p2p": {"environment.kh": 1.0}}]})


def _stub_run(name, variation):
    """A study that records its call (a line in the file $SWEEP_STUB_CALLS: it may run in another process) and returns
    one claim on the varied stiffness (no simulation)."""
    from experiments import cases, studies
    with open(os.environ["SWEEP_STUB_CALLS"], "a") as f:
        f.write(f"{name}\n")
    with cases.overrides(variation):
        k_h = cases.get("ch6-p2p").environment.k_h
    return [studies.Claim("6", "zero_force (6.8)", "p2p", "the force goes to zero", f"K_h {k_h:g}", k_h < 60)]


GRID = {"ch6": [{}, sweeps._ch6_person(k_h=90.0), sweeps._ch6_person(k_h=25.0)]}


@pytest.mark.parametrize("fresh", [False, True])
def test_an_interrupted_sweep_resumes_from_its_cache_and_fresh_runs_every_point(tmp_path, monkeypatch, fresh):
    calls = tmp_path / "calls"
    monkeypatch.setenv("SWEEP_STUB_CALLS", str(calls))
    monkeypatch.setattr(sweeps, "_run_one", _stub_run)

    def runs():
        n = len(calls.read_text().split()) if calls.exists() else 0
        calls.unlink(missing_ok=True)
        return n
    first = sweeps.sweep(["ch6"], tmp_path, workers=1, grids=GRID)
    assert [len(r.outcomes) for r in first] == [3] and first[0].held == 2 and runs() == 3
    cache = sorted((tmp_path / "cache").glob("ch6-*.json"))
    assert len(cache) == 3
    cache[0].write_text(cache[0].read_text()[:20])          # a point cut short by the interruption
    again = sweeps.sweep(["ch6"], tmp_path, workers=1, grids=GRID, fresh=fresh)
    assert runs() == (3 if fresh else 1)                       # only the broken point runs again
    assert [c.measured for _, c in again[0].outcomes] == [c.measured for _, c in first[0].outcomes]
    monkeypatch.setattr(sweeps, "code_fingerprint", lambda: "other code")
    sweeps.sweep(["ch6"], tmp_path, workers=1, grids=GRID)
    assert runs() == 3                                         # a result of other code is not used


def test_a_sweep_runs_its_points_on_a_dask_cluster_as_in_the_pool(tmp_path):
    import distributed        # a test dependency (pyproject.toml): the cluster path is always checked
    grid = {"ch6": [{"ch6-p2p": {"environment.k_h": 90.0}}]}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
        rows = sweeps.sweep(["ch6"], tmp_path / "dask", grids=grid, cluster=lc.scheduler_address)
    pool = sweeps.sweep(["ch6"], tmp_path / "pool", workers=1, grids=grid)
    assert [(r.claim, [c.measured for _, c in r.outcomes]) for r in rows] == \
        [(r.claim, [c.measured for _, c in r.outcomes]) for r in pool]
    assert len(rows) == 5


def test_a_cluster_sweep_without_dask_says_what_to_install(monkeypatch):
    import builtins
    real = builtins.__import__

    def no_dask(name, *a, **kw):
        if name == "distributed":
            raise ImportError(name)
        return real(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(ValueError, match=r"needs Dask's distributed: pip install 'nancy-rig\[cluster\]'"):
        sweeps.sweep(["ch6"], None, grids=GRID, cluster="tcp://127.0.0.1:1")


def test_a_cluster_that_does_not_answer_is_one_line(tmp_path):
    from rig.launcher import free_port
    with pytest.raises(ValueError, match=r"no Dask scheduler answered at tcp://127\.0\.0\.1:\d+"):
        sweeps.sweep(["ch6"], tmp_path, grids=GRID, cluster=f"tcp://127.0.0.1:{free_port()}")
