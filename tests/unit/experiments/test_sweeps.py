"""`rig studies --sweep`: a study run whole under each variation of its cases, in a process pool; per claim, the
variations it holds in and what it measured where it does not."""
from __future__ import annotations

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


def test_a_sweep_of_an_unknown_study_or_a_bad_change_is_refused_before_anything_runs():
    with pytest.raises(ValueError, match=r"no sweep for ch9 \(swept: ch2, ch3, ch5, ch6\)"):
        sweeps.sweep(["ch9"], None)
    with pytest.raises(ValueError, match="unknown parameter 'kh'"):
        sweeps.sweep(["ch6"], None, grids={"ch6": [{"ch6-p2p": {"environment.kh": 1.0}}]})
