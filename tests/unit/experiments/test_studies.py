"""Reproduction of the thesis's simulation studies (experiments/studies.py) on the fast path: every claim the
study checks, with the thesis's numbers and the measured ones."""
import pytest

pytestmark = pytest.mark.slow   # every chapter's study, about 60 s

from experiments import studies


@pytest.fixture(scope="module")
def claims(tmp_path_factory):
    out = tmp_path_factory.mktemp("studies")
    result = studies.run([], out)
    claims = {(c.chapter, c.case, c.claim): c for c in result}
    assert len(claims) == len(result), "two claims with the same chapter, case and text"
    return claims, out


def _find(claims, chapter, text):
    found = [c for key, c in claims[0].items() if key[0] == chapter and text in key[2] + " " + key[1]]
    assert found, f"no ch. {chapter} claim matching {text!r}"
    return found


@pytest.mark.parametrize("chapter, text", [
    ("2", "10 %"),
    ("2", "drifts away"),
    ("2", "settle"),
    ("3", "w smaller"),
    ("3", "chatters less"),
    ("4", "cost decreases"),
    ("4", "stiffness and damping rise"),
    ("4", "fall in contact"),
    ("5", "1/10"),
    ("5", "tracks the intended circle"),
    ("6", "force goes to zero"),
    ("6", "residual force"),
    ("6", "period after period"),
    ("6", "small force"),
])
def test_claim_holds(claims, chapter, text):
    for c in _find(claims, chapter, text):
        assert c.holds, f"ch. {c.chapter} {c.law} [{c.case}]: {c.claim}: measured {c.measured}"


@pytest.mark.xfail(strict=True, reason="sampled at 1 kHz, law 2's switching term sgn(z_bar) theta_hat_0 cannot supply the "
                   "feed-forward of the start (z_bar ~ 0 there) and K = 50 already holds z_bar at its floor: measured "
                   "peak |w| 0.0085 -> 0.0085 N m by k = 80 (ratio 0.99); at 10 kHz 0.00175 -> 0.00173; with the "
                   "boundary layer fixed instead of widened with the gain it chatters (w 0.009 -> 3-4 N m)")
def test_ch2_with_the_thesis_law_2(claims):
    """§2.4 runs law 2 with (2.66)-(2.67); the ch. 2 claim above holds with law 1."""
    for c in _find(claims, "2", "§2.4's own law"):
        assert c.holds, f"{c.claim}: measured {c.measured}"


@pytest.mark.xfail(strict=True, reason="with every centre mu_i = 0 (as §6.4 gives) and width 20, each of the 10 nodes' "
                   "s_i ~ 1: the network is one integrator of f with gain ~10 gamma; (6.8) at gamma x 10 measures "
                   "1.020 N RMS against the NN's 0.997 N: the NN's advantage over (6.8) is its gain, nothing is "
                   "approximated")
def test_ch6_the_nn_beats_6_8_at_its_own_gain(claims):
    (c,) = _find(claims, "6", "advantage is its approximation")
    nn, twin = (float(x.split(" N")[0]) for x in c.measured.replace("RMS f ", "").split(" vs "))
    assert 0.9 < nn / twin < 1.1          # the measurement itself: the two within 10 % (0.98 measured)
    assert c.holds, f"{c.claim}: measured {c.measured}"


@pytest.mark.xfail(strict=True, reason="§3.3: 'at k = 30, the impedance errors at two directions almost go to zero' "
                   "(free motion); law 4 at the thesis's rates capped at mu = 0.5 halves it: peak |w| 0.0907 -> "
                   "0.0458 N m (ratio 0.50) by k = 30, against the 10 % that ch. 2's law 1 reaches by k = 80")
def test_ch3_free_motion_w_almost_zero_by_k_30(claims):
    (c,) = _find(claims, "3", "almost zero")
    ratio = float(c.measured.split("ratio ")[1].rstrip(")"))
    assert 0.3 < ratio < 0.7            # the measurement itself (0.50)
    assert c.holds, f"{c.claim}: measured {c.measured}"


def test_the_claims_with_a_number_hold_only_inside_their_bounds(claims):
    bounded = {key: c for key, c in claims[0].items() if c.bound}
    assert len(bounded) == len(claims[0]) == 19, sorted(set(claims[0]) - set(bounded))   # every claim has its number
    for key, c in bounded.items():
        assert not c.holds or c.within(), f"{key}: holds with {c.value} outside {c.bound}"
    ratio = {key[0]: c.value for key, c in bounded.items() if "about 1/10" in key[2]}
    assert 0.14 < ratio["5"] < 0.15                   # the ch. 5 ratio the table prints (0.147)


def test_figures_and_table_written(claims):
    out = claims[1]
    for chapter, files in {"ch2": ["ch2_free.png", "ch2_contact.png", "ch2_theta.png"], "ch3": ["ch3_free.png", "ch3_contact.png", "ch3_chatter.png"],
                           "ch4": ["ch4_c50.png", "ch4_c3.png"], "ch5": ["ch5.png"], "ch6": ["ch6.png"]}.items():
        for f in files:
            p = out / chapter / f
            assert p.exists() and p.stat().st_size > 10_000, p
    from core.mcaplog import read_log
    logs = {chapter: sorted((out / chapter).glob("*.mcap")) for chapter in ("ch2", "ch3", "ch4", "ch5", "ch6")}
    assert all(logs.values()), logs
    messages, truncated = read_log(out / "ch2" / "contact-learning_regressor.mcap")
    assert not truncated and len(messages) == 20 * 1000  # 20 trials of 1 s at 1 kHz
    last = messages[-1].decode()
    assert messages[-1].topic == "nancy/studies/study/ch2/contact" and last.trial == 20 and len(last.q) == 2
    assert messages[-1].publish_time == round((19 * 1000 + 999) * 1e6)
    table = (out / "table.md").read_text()
    assert table.count("\n| ") == len(claims[0]) and "zero_force periodic (6.14)" in table


def test_unknown_study_is_a_clear_error():
    with pytest.raises(ValueError, match="known: ch2"):
        studies.run(["ch9"], None)
