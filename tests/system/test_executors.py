"""The executors against each other: lockstep across processes gives the deterministic executor's payloads; the
real-time fast-loop placement records every cycle and every physics step; an overloaded real-time run is
reported invalid with its missed cycles, never as a result. Processes are stopped by PID, also on failure."""
import os
import re
import subprocess
import sys
import time

from mcap.reader import make_reader

from core import msgs, topics
from core.transport import ZenohTransport
from rig.assembly import run_deterministic
from rig.launcher import RigProcesses, run_lockstep, run_realtime
from rig.scenario import load


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_lockstep_with_one_process_per_component_gives_the_deterministic_payloads(rig_scenario, tmp_path):
    scn = load(rig_scenario)
    scn.duration = 1.0
    run_deterministic(scn, "zero_force", tmp_path / "det.mcap")
    co = run_lockstep(scn, "zero_force", tmp_path / "lockstep.mcap", progress=False)
    det, ls = _messages(tmp_path / "det.mcap"), _messages(tmp_path / "lockstep.mcap")
    assert len(co.remotes) == 5 and co.round_trips > 10_000      # five processes, stepped event by event
    topics_seen = {t for t, *_ in det}
    assert {"nancy/wrist/joint/wrist/state", "nancy/wrist/truth/wrist", "nancy/wrist/human/intent"} <= topics_seen
    assert len(det) > 5000 and ls == det       # every message: topic, log and publish time, sequence, payload bytes


def test_lockstep_with_components_grouped_by_the_placement_gives_the_same_payloads(rig_scenario, tmp_path):
    scn = load(rig_scenario)
    scn.duration = 1.0
    run_deterministic(scn, "zero_force", tmp_path / "det.mcap")
    co = run_lockstep(scn, "zero_force", tmp_path / "lockstep.mcap", progress=False,
                      placement="sim,driver/controller,human")
    assert sorted(r.names for r in co.remotes) == [["controller", "human"], ["recorder"], ["sim", "driver"]]
    det, ls = _messages(tmp_path / "det.mcap"), _messages(tmp_path / "lockstep.mcap")
    assert len(det) > 5000 and ls == det


def test_a_grouping_placement_runs_the_person_beside_the_loop(rig_scenario, tmp_path):
    scn = load(rig_scenario)
    scn.duration = 1.5
    log = tmp_path / "grouped.mcap"
    outputs = run_realtime(scn, "impedance", log, progress=False, placement="sim,controller,driver/human")
    assert list(outputs) == ["router", "recorder", "human", "sim,controller,driver"]
    by = {}
    for t, _, _, _, data in _messages(log):
        by.setdefault(t, []).append(data)
    stats = {msgs.ExecutorStats.decode(p).process for t, ps in by.items() if "/executor/" in t for p in ps}
    assert stats == {"recorder", "human", "sim+controller+driver"}
    assert len(by["nancy/wrist/joint/wrist/state"]) > 500 and len(by["nancy/wrist/human/intent"]) > 100


def test_fastloop_run_records_every_cycle_and_step_and_outside_viewers_get_decimated_keys(rig_scenario, tmp_path, realtime_host):
    scn = load(rig_scenario)
    log = tmp_path / "fast.mcap"
    seen = []
    with RigProcesses(scn, "impedance", log) as rig:     # the scenario's placement: fastloop
        assert list(rig.procs) == ["router", "recorder", "sim,controller,human,driver"]
        viewer = ZenohTransport(scn.zenoh_endpoint)
        try:
            viewer.subscribe(topics.key(scn.rig_id, topics.JOINT_STATE, joint="wrist"),
                             lambda k, p: seen.append(time.monotonic()), decimated=True)   # as a plain zenoh subscriber
            deadline = time.monotonic() + 30
            while len(seen) < 5 and time.monotonic() < deadline:
                time.sleep(0.05)
            t0, n0 = time.monotonic(), len(seen)
            time.sleep(2.0)
            rate = (len(seen) - n0) / (time.monotonic() - t0)
        finally:
            viewer.close()
        assert all(rig.alive().values())
    assert 5 <= rate <= 15       # one decimated copy per key and view ([realtime] view, 0.1 s), not 1 kHz
    by = {}
    for t, _, _, _, data in _messages(log):
        by.setdefault(t, []).append(data)
    states = [msgs.JointState.decode(p) for p in by["nancy/wrist/joint/wrist/state"]]
    seqs = sorted(s.seq for s in states)
    assert len(states) > 2000 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))   # no cycle lost on the way
    truth = sorted(msgs.Truth.decode(p).stamp_ns for p in by["nancy/wrist/truth/wrist"])
    assert {b - a for a, b in zip(truth, truth[1:])} == {1_000_000}     # every physics step, 1 ms apart, none skipped
    stats = {msgs.ExecutorStats.decode(p).process for t, ps in by.items() if "/executor/" in t for p in ps}
    assert stats == {"recorder", "sim+controller+human+driver"}
    intents = [msgs.HumanIntent.decode(p) for p in by["nancy/wrist/human/intent"]]
    assert max(i.intention for i in intents) > 0.05     # the human's script started from the driver's ready event


def test_an_overloaded_realtime_run_is_reported_invalid_with_its_missed_cycles(rig_scenario, tmp_path, realtime_host):
    text = rig_scenario.read_text().replace("duration = 7.0", "duration = 1.5")
    overloaded = tmp_path / "overloaded.toml"
    overloaded.write_text(text + "\n[plant]\nphysics_dt = 0.00002\n")   # 50 kHz physics: ~5x the loop's CPU
    wall = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "rig", "run", str(overloaded), "--executor", "realtime", "--law",
                          "impedance", "--no-plot", "--quiet", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - wall
    assert out.returncode == 1, out.stdout + out.stderr
    verdict = next(line for line in out.stdout.splitlines() if line.startswith(("INVALID", "valid")))
    assert verdict.startswith("INVALID: sim+controller+human+driver missed "), verdict
    missed, cycles = (int(x) for x in verdict.split("missed ")[1].split(" control")[0].split(" of "))
    # the overloaded loop covers as much of the 2.5 s (boot included) as the host gives it (500, 700, 800 on slow hosts)
    assert 200 <= cycles <= 2200 and missed > 0.1 * cycles
    # beside the verdict, what the hypervisor took meanwhile (Linux reports the steal column since 2.6.11): at most
    # every CPU for the whole command
    stolen = re.search(r"^host steal during the run: (\d+) ms \(the hypervisor's, /proc/stat\)$", out.stdout, re.M)
    assert stolen and 0 <= int(stolen.group(1)) <= wall * 1e3 * os.cpu_count(), out.stdout
    assert "the impedance run is invalid" in out.stderr
    assert "RMS T Nm" not in out.stdout        # no metrics table for an invalid run


def test_a_nancy_run_through_the_realtime_rig_is_scored_only_when_it_kept_its_loop(tmp_path, monkeypatch):
    """rig/nancy.py through the real-time rig: the run's scenario goes to the processes as a file, on ports of its
    own, and comes back with a verdict; its series is scored only if the loop kept real time. A retry runs an invalid
    run again and reports both attempts. Host-independent: the test checks the bookkeeping either way."""
    from rig import nancy
    seen = []
    real = nancy.execute_realtime

    def recorded(name, work, pin=False):
        out = real(name, work, pin)
        seen.append(out[3])
        return out
    monkeypatch.setattr(nancy, "execute_realtime", recorded)
    series, results = nancy.run_all_realtime(["ch6-p2p-zero_force"], work=tmp_path, progress=False, retries=1)
    attempts = results["ch6-p2p-zero_force"]
    assert attempts == seen and 1 <= len(attempts) <= 2
    assert all(a.verdict.startswith("valid" if a.valid else "INVALID") for a in attempts)
    assert len(attempts) == 1 or not attempts[0].valid          # retried only after an invalid attempt
    assert ("ch6-p2p-zero_force" in series) == attempts[-1].valid
    if attempts[-1].valid:
        s = series["ch6-p2p-zero_force"]
        assert 6000 <= len(s.t_w) <= 8000 and s.finite            # 7 s of wrenches at ~1 kHz from the log
        assert 0.05 < s.rms() < 0.3                              # the deterministic run: 0.119 N m
    assert (tmp_path / "ch6-p2p-zero_force.toml").exists()
