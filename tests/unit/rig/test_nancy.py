"""The thesis's Nancy experiments on the wrist rig (rig/nancy.py, docs/nancy.md): the claims table on the
deterministic executor, one test per claim, and the claims' bounds checked on both sides with synthetic runs.

The runs go in a pool of two processes, once for the module (about two minutes on two cores). The report's own
(`rig studies --nancy`): the two diagnostic runs of the periodic case (the letter, the stiff person: 150 s of CPU)
and ch. 4.4's two cases (11 iterations of 20 s each: 380 s of CPU); the wrist's impedance learning law is tested
against its equations in tests/unit/control/test_wrist_learning.py."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rig import nancy


@pytest.fixture(scope="module")
def measured():
    series = nancy.run_all(TESTED, workers=2, progress=False)
    return {(c.case, c.law): c for c in nancy.claims(series)}, series


def _claim(measured, case_start: str, law_start: str):
    claims, _ = measured
    found = [c for (case, law), c in claims.items() if case.startswith(case_start) and law.startswith(law_start)]
    assert len(found) == 1, f"expected one claim for {case_start} / {law_start}, got {[c.row() for c in found]}"
    return found[0]


REPORT_ONLY = ("ch6-periodic-letter", "ch6-periodic-stiff-person", "ch4-case1", "ch4-case2")
TESTED = [n for n in nancy.RUNS if n not in REPORT_ONLY]

CLAIMS = [
    ("point-to-point (Figs. 6.13", "zero_force (6.8)", None),
    ("forward-back (Figs. 6.15", "zero_force (6.8)", None),
    ("periodic", "zero_force (6.14), gamma 0.36: the rig's", None),
    ("point-to-point (Figs. 5.17", "intention (5.3)", "alpha p = 0.1 rad/(N m s) in SI units: the estimate moves "
     "too little in a 2 s move to change the torque (docs/nancy.md §2)"),
    ("point-to-point", "intention, the letter", "raw f in a unit-width node makes x_0 jitter with the sensor's "
     "noise: the wrist oscillates"),
    ("forward-back (Figs. 5.19", "intention (5.3)", "as the point-to-point case: the adaptation is too slow to matter"),
    ("non-periodic (Figs. 6.19", "zero_force NN", None),
    ("non-periodic, a stationary", "zero_force NN", "the stationary person's residual is larger than the adapting "
     "one's: adaptation toward the robot lowers the torque in this model"),
]


@pytest.mark.slow
@pytest.mark.parametrize("case, law", [
    pytest.param(case, law, id=f"{case[:24]}|{law[:28]}",
                 marks=() if why_not is None else pytest.mark.xfail(strict=True, reason=f"does not hold on the rig: {why_not}"))
    for case, law, why_not in CLAIMS])
def test_nancy_claim(measured, case, law):
    c = _claim(measured, case, law)
    assert c.holds, c.row()


@pytest.mark.slow
def test_every_run_is_scored_and_stays_finite(measured):
    claims, series = measured
    assert set(series) == set(TESTED) and len(claims) == 8
    for name, s in series.items():
        assert s.tz.size > 0.9 * s.duration * 1000 and np.all(np.isfinite(s.tz)), name
        assert s.safe_s == 0.0, f"{name}: the driver went to its safe state"


def _series(duration=7.0, peak=0.3, end=0.0, q_end=0.5, reach=2.7, targets=(0.5,)):
    t = np.arange(0, duration, 0.001)
    tz = np.where(t < duration - 1.0, peak * np.sin(np.pi * t / (duration - 1.0)), end)
    q = np.clip((t - 1.0) / (reach - 1.0) * 0.9 * q_end, 0, None)
    q = np.where(t >= reach, q_end, q)
    return nancy.Series(t_w=t, tz=tz, t_q=t, q=q, t_h=t, q_h=q, planned=q, duration=duration, targets=targets,
                        safe_s=0.0)


def test_the_point_to_point_bounds_fail_on_either_side():
    """(6.8)'s claim: smaller than impedance control, to zero at the end, the same angle; a run that does not go to
    zero, is not smaller, ends elsewhere, diverges, hits the safe state or had its simulated plant diverge fails."""
    imp = _series(peak=0.3)
    ok = {"ch5-p2p-impedance": imp, "ch6-p2p-zero_force": _series(peak=0.2)}
    (c,) = nancy.claims(ok)
    assert c.holds
    for bad in (_series(peak=0.31), _series(peak=0.2, end=0.05), _series(peak=0.2, q_end=0.45),
                dataclasses.replace(_series(peak=0.2), safe_s=0.1),
                dataclasses.replace(_series(peak=0.2), unstable="the plant's simulation went unstable at 3.000 s")):
        assert not nancy.claims({"ch5-p2p-impedance": imp, "ch6-p2p-zero_force": bad})[0].holds
    nan = _series(peak=0.2)
    nan.tz[100] = np.nan
    assert not nancy.claims({"ch5-p2p-impedance": imp, "ch6-p2p-zero_force": nan})[0].holds


def test_the_periodic_bounds_are_two_sided():
    """(6.14)'s claim: 0.2-0.8 N m in iteration 1, below 0.1 N m (and above 0) at the 6th, falling."""
    def run(peaks):
        t = np.arange(0, 75.6, 0.001)
        tz = np.zeros_like(t)
        for k, p in enumerate(peaks):
            tz[int((12.6 * k + 3) * 1000)] = p
        s = dataclasses.replace(_series(duration=75.6), t_w=t, tz=tz)
        return nancy.claims({"ch6-periodic": s})[0].holds
    assert run([0.4, 0.3, 0.2, 0.15, 0.12, 0.08])
    assert not run([0.9, 0.3, 0.2, 0.15, 0.12, 0.08])   # far above the thesis's 0.4
    assert not run([0.1, 0.09, 0.08, 0.07, 0.06, 0.05])  # far below
    assert not run([0.4, 0.3, 0.2, 0.15, 0.12, 0.11])   # not below 0.1 at the 6th
    assert not run([0.4, 0.3, 0.05, 0.15, 0.12, 0.08])  # the 6th above the 3rd: not falling
    assert not run([0.4, 0.3, 0.2, 0.15, 0.12, 0.0])    # exactly nothing: not a measured run


def test_each_runs_scenario_as_a_file_is_the_scenario_it_runs_in_memory(tmp_path):
    """The real-time rig's processes read a run's scenario from a file (rig/nancy.py scenario_text): it loads to the
    law parameters, the person and the unrecorded bus of `scenario_for`, for every run, a new table included."""
    from rig import scenario as S
    for name, run in nancy.RUNS.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(nancy.scenario_text(run))
        from_file, in_memory = S.load(path), nancy.scenario_for(run)
        assert from_file.law_params == in_memory.law_params, name
        assert from_file.human == in_memory.human, name
        assert from_file.driver.record_bus is False and in_memory.driver.record_bus is False
    text = nancy._set_in_table("[a]\nx = 1  # kept\n[a.b]\ny = 2\n", "a", {"x": 2.5, "z": [1.0, "q"], "w": True})
    assert text == '[a]\nz = [1.0, "q"]\nw = true\nx = 2.5\n[a.b]\ny = 2\n'
    assert nancy._set_in_table("[a]\n", "c.d", {"k": 1}) == "[a]\n\n[c.d]\nk = 1\n"
