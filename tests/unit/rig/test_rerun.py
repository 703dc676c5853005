"""Counterfactual re-runs and the controller regression against a log (rig/rerun.py, issue 16): the same law and seed
give the log's payloads back; another law gives the comparison; the controller as it is reproduces its own commands
exactly, and a changed parameter shows a measured difference."""
from __future__ import annotations

import collections
import subprocess
import sys

import pytest

from core.mcaplog import read_log, read_metadata
from rig.rerun import regress, rerun
from tests.conftest import short_log

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return short_log(tmp_path_factory.mktemp("rerun"), "zero_force")


def _by_topic(path):
    out = collections.defaultdict(list)
    for m in read_log(path)[0]:
        out[m.topic].append((m.log_time, m.publish_time, m.data))
    return out


def test_the_log_carries_its_scenario(log):
    meta = read_metadata(log)
    assert meta["law"] == "zero_force" and float(meta["duration"]) == 2.0 and "[controller]" in meta["scenario_toml"]


def test_a_rerun_with_the_emulated_person_reproduces_the_log_byte_for_byte(log, tmp_path):
    new, _, law = rerun(log, tmp_path / "again.mcap", human="emulator")
    a, b = read_log(log)[0], read_log(new)[0]
    assert law == "zero_force" and len(a) > 20_000
    assert [(m.topic, m.log_time, m.data) for m in a] == [(m.topic, m.log_time, m.data) for m in b]


def test_a_rerun_with_the_recorded_person_gives_every_topics_payloads_back(log, tmp_path):
    """The recorded intention replayed at its stamps: each topic's payloads and times as recorded (messages of
    different topics at the same nanosecond may interleave in another order)."""
    new, _, _ = rerun(log, tmp_path / "again.mcap", human="log")
    assert _by_topic(new) == _by_topic(log)


def test_a_rerun_with_another_law_writes_the_comparison(log, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rig", "rerun", str(log), "--law", "impedance", "--quiet",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "its re-run (impedance" in proc.stdout and "\nre-run " in proc.stdout and "RMS |T| re-run / recorded" in proc.stdout
    assert list(tmp_path.glob("*-rerun-impedance.png")) and list(tmp_path.glob("*-rerun-impedance.mcap"))
    ratio = float(proc.stdout.split("RMS |T| re-run / recorded: ")[1].split()[0])
    assert ratio != 1.0 and 0.5 < ratio < 2.0


def test_the_regression_is_zero_for_the_law_that_made_the_log_and_measured_for_a_change(log):
    same = regress(log)
    assert same.answered == same.commands > 1000
    assert same.first_difference_ns is None and same.max["position"] == 0.0
    changed = regress(log, assignments=["gamma=0.12"])
    assert changed.answered == changed.commands
    assert 1e-5 < changed.rms["position"] < 0.5 and changed.first_difference_ns is not None
    with pytest.raises(Exception, match="not a number"):
        regress(log, assignments=["gamma=fast"])


def test_rig_report_scores_a_log_against_the_scenario_and_law_it_ran(tmp_path, capsys):
    """`rig report LOG` takes the log's own scenario and law: a forward-back run is scored on its own targets, as
    `score` gives with the scenario from its metadata. Before, the point-to-point scenario scored every log and the
    row was labelled '?'."""
    from experiments.wrist_report import score
    from rig.assembly import run_deterministic
    from rig.cli import main
    from rig.rerun import logged_scenario
    from rig.scenario import load
    scn = load("wrist_forward_back")
    scn.duration = 2.0
    path = tmp_path / "fb.mcap"
    run_deterministic(scn, "impedance", path)
    rows = {}
    for extra in ([], ["--scenario", "wrist_point_to_point", "--law", "impedance"]):
        assert main(["report", str(path), *extra]) == 0
        rows[bool(extra)] = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("impedance"))
    own = score(path, logged_scenario(path)[0], "impedance").row()
    assert rows[False] == own and rows[True] != own, rows
