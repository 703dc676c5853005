"""A simulated plant that diverges is said so, never silently restarted: MuJoCo resets a diverged state to the
model's initial one and goes on (its auto-reset); sim/plant.py `InstabilityWatch` catches each such step, the worlds
publish a `plant_unstable` event, and `rig run` calls the run invalid (exit 1) instead of scoring it."""
import math

import pytest

from core import topics
from core.mcaplog import read_log
from plants.params import WristParams
from sim.plant import InstabilityWatch, WristPlant
from tests.conftest import SCENARIO


def test_the_watch_sees_each_bad_step_once_even_across_mujocos_own_reset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # MuJoCo's default handler would have written MUJOCO_LOG.TXT here
    plant = WristPlant(WristParams())
    plant.reset(0.3)
    watch = InstabilityWatch(plant.data)
    plant.step(0.1, 0.0)
    assert not watch.new() and watch.what() == "nothing"
    plant.step(math.nan, 0.0)          # a non-finite motor torque: MuJoCo zeroes it (mjWARN_BADCTRL)
    assert watch.new() and watch.what() == "actuator input (index 0)"
    assert plant.q == pytest.approx(0.3, abs=1e-3)
    plant.step(0.1, 0.0)
    assert not watch.new()             # counted once
    plant.step(0.0, 1e12)              # a hand torque MuJoCo cannot integrate: it resets the state to q = 0
    assert plant.q == 0.0
    # the reset cleared the actuator count before counting the acceleration: the sum is the same, the watch sees it
    assert watch.new() and watch.what() == "acceleration (index 0)"
    assert "went unstable at 1.500 s (MuJoCo: a non-finite or huge acceleration (index 0)); the world holds the plant" in \
        watch.event_text(1.5)
    plant.reset(0.3)                   # the world's own reset starts the counts again: nothing new
    assert not watch.new()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def _shove(monkeypatch, after_s: float = 2.5):
    """The hand pushes 1e12 N m from `after_s` after the world starts (the driver boots in its first second)."""
    from sim.world import SimWorld
    real = SimWorld.human_torque

    def shove(self, now):
        tau, q_h = real(self, now)
        return (1e12 if now - self.t0 > after_s * 1e9 else tau), q_h
    monkeypatch.setattr(SimWorld, "human_torque", shove)


def test_a_world_whose_plant_diverged_says_so_and_rig_run_does_not_score_it(tmp_path, monkeypatch, capsys):
    from experiments.events import plant_instability
    from rig.assembly import run_deterministic
    from rig.cli import main
    from rig.scenario import load
    scn = load(SCENARIO)
    scn.duration = 2.0   # + the 1 s boot: the wrist is moving at 2.5 s
    clean = tmp_path / "clean.mcap"
    run_deterministic(scn, "impedance", clean)
    assert plant_instability(clean) is None
    _shove(monkeypatch)
    shoved = tmp_path / "shoved.mcap"
    run_deterministic(scn, "impedance", shoved)
    why = plant_instability(shoved)
    assert why is not None and why.startswith("the plant's simulation went unstable at 2.50")
    events = [m.decode() for m in read_log(shoved)[0] if m.topic == topics.key(scn.rig_id, topics.EVENTS, source="sim")]
    unstable = [e for e in events if e.code == "plant_unstable"]
    assert len(unstable) == 1 and unstable[0].level == 2 and 2.5e9 < unstable[0].stamp_ns < 2.6e9
    # held still where it was, not teleported to the model's q = 0 by MuJoCo's reset
    truth = [m.decode() for m in read_log(shoved)[0] if m.topic == topics.key(scn.rig_id, topics.TRUTH, joint="wrist")]
    after = [tr for tr in truth if tr.stamp_ns > unstable[0].stamp_ns]
    before = [tr for tr in truth if tr.stamp_ns < unstable[0].stamp_ns]
    assert after and abs(before[-1].q) > 0.05 and all(tr.q == after[0].q and tr.q_dot == 0.0 for tr in after)
    assert abs(after[0].q - before[-1].q) < 1e-3
    assert main(["report", str(shoved), "--law", "impedance"]) == 1   # the metrics, and why they are not physics
    captured = capsys.readouterr()
    assert "impedance" in captured.out and "error: this run is invalid: the plant's simulation went unstable" in captured.err
    assert main(["log", "info", str(shoved)]) == 0   # errors first in the log's events
    lines = capsys.readouterr().out.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith("events: "))
    assert lines[i].endswith("1 of them a warning or an error")
    assert lines[i + 1].split()[:4] == ["1", "sim", "plant_unstable", "(error),"] and " at 2.50" in lines[i + 1]
    assert any(line.split()[:4] == ["1", "driver", "ft_biased", "(info),"] for line in lines[i + 2:])
    path = tmp_path / "short.toml"
    path.write_text(SCENARIO.read_text().replace("duration = ", "duration = 2.0  # was ", 1))
    assert main(["run", str(path), "--law", "impedance", "--out", str(tmp_path / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "error: the impedance run is invalid: the plant's simulation went unstable at 2.50" in err, err


def test_the_arm_world_says_so_too(tmp_path, monkeypatch):
    """The arm's world: an environment torque of 1e12 N m 0.3 s into the trial (t_env, the environment's clock)."""
    import numpy as np
    from experiments.events import plant_instability
    from rig.assembly import run_deterministic
    from rig.scenario import write_arm_scenario
    from sim.environments import FreeMotion
    monkeypatch.setattr(FreeMotion, "force", lambda self, t, *_: np.full(self.n, 1e12 if t > 0.3 else 0.0))
    scn = write_arm_scenario(tmp_path / "arm.toml", "ch3-free-rig", ["pd_position"], trials=1, trial_s=1.0)
    run_deterministic(scn, "pd_position", tmp_path / "arm.mcap")
    why = plant_instability(tmp_path / "arm.mcap")
    assert why is not None and "MuJoCo: a non-finite or huge acceleration" in why, why
    truth = [m.decode() for m in read_log(tmp_path / "arm.mcap")[0] if m.topic == topics.key(scn.rig_id, topics.ARM_TRUTH, arm="arm")]
    held = [tr for tr in truth if tr.t_env > 0.35]
    assert held and all(tr.q == held[0].q and tr.v == [0.0, 0.0] for tr in held)
    assert min(abs(a) for a in held[0].q) > 0.05   # not the straight (singular) arm MuJoCo's reset would give


def test_a_study_case_whose_plant_diverged_holds_no_claim(tmp_path, monkeypatch):
    """`rig studies --rig`: the case's claims fail and say why instead of scoring a held plant."""
    import numpy as np
    from rig.hil_studies import run_case
    from sim.environments import FreeMotion
    (clean,) = run_case("ch3-free-rig", ("pd_position",), 1, None, tmp_path)
    assert clean.holds and not clean.measured.startswith("INVALID")
    monkeypatch.setattr(FreeMotion, "force", lambda self, t, *_: np.full(self.n, 1e12 if t > 0.3 else 0.0))
    (claim,) = run_case("ch3-free-rig", ("pd_position",), 1, None, tmp_path)
    assert not claim.holds and claim.measured.startswith("INVALID (pd_position: the plant's simulation went unstable")
