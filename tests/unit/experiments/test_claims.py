"""A claim with a number holds only with the number finite and inside the bound the thesis's words give it, so a
measurement moved past the bound, or a run that went non-finite, fails it (experiments/studies.py Claim.scored)."""
from __future__ import annotations

import math

import pytest

from experiments.studies import Claim


@pytest.mark.parametrize("lo, hi", [(0.0, 0.1), (0.05, 0.2), (0.5, 2.0)])
def test_a_scored_claim_holds_inside_its_bound_and_fails_past_either_side(lo, hi):
    def claim(value, also=True):
        return Claim.scored("5", "law", "case", "claim", "measured", value, lo, hi, also)
    assert claim(0.5 * (lo + hi)).holds and claim(lo).holds and claim(hi).holds
    assert not claim(hi * 1.001 + 1e-9).holds                    # past the upper bound
    assert not claim(lo - 1e-9 - 0.001 * abs(lo)).holds          # past the lower bound
    for bad in (math.nan, math.inf, -math.inf):                  # a run that diverged
        assert not claim(bad).holds and not claim(bad).within()
    assert not claim(0.5 * (lo + hi), also=False).holds         # and what else the claim needs
    assert claim(0.5 * (lo + hi), also=False).within()


def test_a_claim_without_a_number_has_no_bound():
    c = Claim("2", "law", "case", "the arm drifts", "0.0123 rad vs 0.00001", True)
    assert c.bound == () and math.isnan(c.value) and not c.within()
