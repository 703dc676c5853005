"""The real-time executor: real processes, zenoh on loopback, the virtual CAN across processes. Every process started
here is stopped by PID (RigProcesses.stop), also when the test fails."""
import os
import signal
import subprocess
import sys
import time

import canopen

from devices import epos2 as E
from core import msgs, topics
from rig.launcher import RigProcesses
from core.mcaplog import read_log, sequence_gaps
from rig.scenario import load
from core.transport import ZenohTransport


def _wait(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


SPLIT_PERIOD_S = 0.004   # the split placement keeps 250 Hz on 2 cores (`./run bench`: up to 333 Hz, one node); at 1 kHz
                         # a 1.6x host leaves the driver without commands, in its safe state


def test_outside_canopen_master_and_zenoh_subscriber_join_a_running_rig(rig_scenario, tmp_path, realtime_host):
    rig_scenario.write_text(rig_scenario.read_text().replace("period = 0.001", f"period = {SPLIT_PERIOD_S}"))
    scn = load(rig_scenario)
    assert scn.period == SPLIT_PERIOD_S
    with RigProcesses(scn, "impedance", tmp_path / "rig.mcap", placement="split") as rig:
        sub = ZenohTransport(scn.zenoh_endpoint)
        states = []
        sub.subscribe(topics.key(scn.rig_id, topics.JOINT_STATE, joint="wrist"), lambda k, p: states.append(p))
        try:
            _wait(lambda: len(states) > 50, 30, "joint states over zenoh")
            js = msgs.JointState.decode(states[-1])
            assert js.name == "wrist" and E.sw_state(js.statusword) == E.SW_OPERATION_ENABLED
            network = canopen.Network()
            network.connect(interface="rigcan", channel=scn.bus.channel)
            try:
                node = network.add_node(1, str(E.EDS_PATH))
                seen = {"sync": 0, "tpdo1": 0}
                network.subscribe(0x80, lambda *a: seen.__setitem__("sync", seen["sync"] + 1))
                network.subscribe(0x181, lambda *a: seen.__setitem__("tpdo1", seen["tpdo1"] + 1))
                assert node.sdo[0x1000].raw == E.DEVICE_TYPE
                assert node.sdo[0x1018][1].raw == E.VENDOR_ID
                assert node.sdo[0x1018][2].raw == E.PRODUCT_CODE
                assert node.sdo[0x1008].raw == "EPOS2 70/10"   # segmented upload
                seen.update(sync=0, tpdo1=0)
                time.sleep(1.0)
                cycles = 1.0 / SPLIT_PERIOD_S   # the master hears every SYNC and TxPDO1 of that second, none twice
                assert 0.7 * cycles < seen["sync"] <= 1.1 * cycles + 1, seen
                assert 0.7 * cycles < seen["tpdo1"] <= 1.1 * cycles + 1, seen
            finally:
                network.disconnect()
        finally:
            sub.close()
        assert all(rig.alive().values())


def test_an_operator_sees_why_the_driver_is_safe_and_re_arms_it_in_the_split_placement(rig_scenario, tmp_path,
                                                                                     realtime_host):
    """One process per component, each message put on its own key: the controller's process hung (SIGSTOP) until
    the driver takes its safe state for the missing commands, then resumed. `rig status` prints the state and its
    reason, `rig acknowledge` re-arms the drive and says the driver answered, and the commands resume; acknowledging
    a running driver sends nothing."""
    rig_scenario.write_text(rig_scenario.read_text().replace("period = 0.001", f"period = {SPLIT_PERIOD_S}"))
    scn = load(rig_scenario)
    with RigProcesses(scn, "impedance", tmp_path / "rig.mcap", placement="split") as rig:
        sub = ZenohTransport(scn.zenoh_endpoint)
        status = []
        sub.subscribe(topics.key(scn.rig_id, topics.DRIVER_STATUS), lambda k, p: status.append(msgs.DriverStatus.decode(p)))
        try:
            _wait(lambda: status and status[-1].state == "running", 30, "the driver running")
            assert status[-1].reason == ""
            idle = _rig_cli("acknowledge", rig_scenario)
            assert idle.returncode == 0 and idle.stdout.startswith("nothing to acknowledge: driver running: "), idle
            controller = rig.procs[rig.process_of("controller")]
            os.kill(controller.pid, signal.SIGSTOP)
            try:
                _wait(lambda: status[-1].state == "safe", 10, "the driver safe without commands")
            finally:
                os.kill(controller.pid, signal.SIGCONT)
            reason = status[-1].reason
            assert reason in ("command timeout", "controller lost"), reason
            shown = _rig_cli("status", rig_scenario)
            assert shown.returncode == 0 and shown.stdout.startswith(f"driver safe ({reason}): "), shown
            ack = _rig_cli("acknowledge", rig_scenario, "--text", "checked")
            assert ack.returncode == 0, (ack.stdout, ack.stderr)
            assert f"safe state ({reason}) acknowledged: recovering (checked)" in ack.stdout, ack.stdout
            assert f"driver: recovered from: {reason}" in ack.stdout, ack.stdout
            _wait(lambda: status[-1].state == "running", 10, "running again")
        finally:
            sub.close()
        assert all(rig.alive().values())


def test_recorder_killed_with_sigkill_loses_at_most_the_last_flush(rig_scenario, tmp_path):
    scn = load(rig_scenario)
    log = tmp_path / "killed.mcap"
    with RigProcesses(scn, "impedance", log, components=("recorder", "sim"), placement="split") as rig:
        sub = ZenohTransport(scn.zenoh_endpoint)
        truth = []
        sub.subscribe(topics.key(scn.rig_id, topics.TRUTH, joint="wrist"),
                      lambda k, p: truth.append((time.time_ns(), p)))
        try:
            _wait(lambda: len(truth) > 1500, 30, "truth messages")
            rec = rig.procs["recorder"]
            t_kill = time.time_ns()
            os.kill(rec.pid, signal.SIGKILL)
            rec.wait(5)
        finally:
            sub.close()
    messages, truncated = read_log(log)
    assert truncated
    got = [m.data for m in messages if m.topic.endswith("truth/wrist")]
    sent = [p for _, p in truth]
    index = {p: i for i, p in enumerate(sent)}
    first = next(i for i, p in enumerate(got) if p in index)  # the recorder started before this subscriber
    got = got[first:]
    start = index[got[0]]
    assert sent[start:start + len(got)] == got  # every recorded message, unchanged and in order
    lost_window_ns = int((scn.flush_interval + 0.15) * 1e9)  # one flush interval plus delivery slack
    must_have = [p for t, p in truth[start:] if t < t_kill - lost_window_ns]
    assert len(got) >= len(must_have) > 500


def test_rig_devices_serves_an_outside_master_on_the_port_it_prints(tmp_path):
    """`rig devices --can-port 0`: the emulated EPOS2 and ATI board alone on the virtual bus, no driver; the canopen
    library as the master reads the identity, runs NMT and the CiA 402 state machine; SIGINT ends the process."""
    import re
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "rig", "devices", "--can-port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        m = re.search(r"READY devices on rigcan (127\.0\.0\.1:\d+) at 1000000 bit/s: EPOS2 node\(s\) 1, ATI netcanoem "
                      r"base 0x02; EDS (\S+)", line)
        assert m, line
        network = canopen.Network()
        network.connect(interface="rigcan", channel=m.group(1))
        try:
            node = network.add_node(1, m.group(2))
            assert node.sdo[0x1018][1].raw == E.VENDOR_ID and node.sdo[0x1000].raw == E.DEVICE_TYPE
            assert E.sw_state(node.sdo[0x6041].raw) == E.SW_SWITCH_ON_DISABLED   # nobody enabled it
            node.nmt.state = "OPERATIONAL"
            for cw in (E.CW_SHUTDOWN, E.CW_SWITCH_ON):
                node.sdo[0x6040].raw = cw
            _wait(lambda: E.sw_state(node.sdo[0x6041].raw) == E.SW_SWITCHED_ON, 2.0, "switched on")
            node.sdo[0x6040].raw = E.CW_DISABLE_VOLTAGE
            _wait(lambda: E.sw_state(node.sdo[0x6041].raw) == E.SW_SWITCH_ON_DISABLED, 2.0, "disabled again")
        finally:
            network.disconnect()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def _rig_cli(command: str, scenario, *more: str) -> subprocess.CompletedProcess:
    """`rig <command> --scenario S ...` as an operator runs it, bounded in time."""
    return subprocess.run([sys.executable, "-m", "rig", command, "--scenario", str(scenario), *more],
                          capture_output=True, text=True, timeout=60)


def test_a_router_outage_makes_the_fast_loop_safe_and_its_log_has_no_gap(rig_scenario, tmp_path):
    """The router stopped for 3 s (longer than the 2 s zenoh lease: every session loses it) while the fast loop runs
    in one process: the driver takes its safe state for the router link lost (its own process's token went; no
    operator or recorder reached it), not for a lost controller; the loop holds its batches and sends them again
    once the router is back, the recorder drops the ones it had, so every physics step's truth is in the log, and
    the events of the outage with it. `rig status` then says the driver is safe and why, and `rig acknowledge`
    re-arms it and says so."""
    scn = load(rig_scenario)
    log = tmp_path / "outage.mcap"
    with RigProcesses(scn, "impedance", log, placement="fastloop") as rig:
        sub = ZenohTransport(scn.zenoh_endpoint)
        status = []
        sub.subscribe(topics.key(scn.rig_id, topics.DRIVER_STATUS), lambda k, p: status.append(msgs.DriverStatus.decode(p)),
                      decimated=True)
        try:
            _wait(lambda: status and status[-1].state == "running", 30, "the driver running")
            time.sleep(1.0)
            router = rig.procs["router"]
            os.kill(router.pid, signal.SIGSTOP)
            try:
                time.sleep(3.0)
            finally:
                os.kill(router.pid, signal.SIGCONT)
            n = len(status)
            _wait(lambda: len(status) > n + 10, 30, "the driver's status after the outage")
            assert status[-1].state == "safe" and status[-1].reason == "router lost"
            shown = _rig_cli("status", rig_scenario)   # the operator's view: the state, and why, from the batches
            assert shown.returncode == 0 and shown.stdout.startswith("driver safe (router lost): "), shown
            ack = _rig_cli("acknowledge", rig_scenario, "--text", "outage over")
            assert ack.returncode == 0, (ack.stdout, ack.stderr)
            assert "safe state (router lost) acknowledged: recovering (outage over)" in ack.stdout, ack.stdout
            assert "driver: recovered from: router lost" in ack.stdout, ack.stdout
            _wait(lambda: status[-1].state == "running" and status[-1].reason == "", 10, "running again")
            n = len(status)   # a second of the re-armed run in the log (the driver's status comes at 10 Hz here)
            _wait(lambda: len(status) > n + 10 and status[-1].state == "running", 10, "a second running again")
        finally:
            sub.close()
        assert all(rig.alive().values())
    messages, _ = read_log(log)
    loop = "sim+controller+human+driver"
    events = [m.decode() for m in messages if "/events/" in m.topic]
    codes = [(e.source, e.code) for e in events]
    assert (loop, "batches_held") in codes and (loop, "batches_resent") in codes, codes
    assert ("driver", "router_lost") in codes, codes
    assert not [e for e in events if e.code in ("batches_lost", "controller_lost")], codes
    states = [m.decode().state for m in messages if m.topic == topics.key(scn.rig_id, topics.DRIVER_STATUS)]
    changes = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert changes[:3] == ["configuring", "running", "safe"] and changes[-1] == "running" and \
        set(changes[3:-1]) <= {"recovering", "ready"}, changes
    truth = sorted(m.decode().stamp_ns for m in messages if m.topic == topics.key(scn.rig_id, topics.TRUTH, joint="wrist"))
    step_ns = int(scn.plant.physics_dt * 1e9)
    gaps = [b - a for a, b in zip(truth, truth[1:])]
    assert (truth[-1] - truth[0]) > 6e9 and max(gaps) == step_ns and min(gaps) == step_ns   # every step, once
    assert sequence_gaps(messages) == {}   # and every message of every topic (the split placement lost 6 129)


def test_subscribe_keys_hears_a_key_put_on_its_own_and_inside_a_batch():
    """`ZenohTransport.subscribe_keys`, what `rig status`, `rig acknowledge` and the launcher watch a run with: a
    driver status put on its key (the split placement) and one inside the fast loop's batch are both heard, once
    each; a batch's other keys are not."""
    from core.transport import encode_batch
    from rig.launcher import free_port
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport(endpoint, mode="router")
    sender, watcher = ZenohTransport(endpoint), ZenohTransport(endpoint)
    try:
        key, other = topics.key("r", topics.DRIVER_STATUS), topics.key("r", topics.CLOCK)
        heard = []
        watcher.subscribe_keys([key], topics.batches("r"), lambda k, p: heard.append((k, p)))
        batch_key = topics.batches("r").replace("*", "sim")
        matched = [sender.matching(k) for k in (key, batch_key)]
        _wait(lambda: all(m.matched for m in matched), 10, "the subscriptions at the router")
        sender.put(key, b"alone")
        sender.put(batch_key, encode_batch([(other, 1, b"no"), (key, 2, b"batched")]))
        sender.put(batch_key, encode_batch([(key, 3, b"last")]))   # after it on the same publisher: all before it came
        _wait(lambda: (key, b"last") in heard, 10, "the last status")
        assert sorted(heard) == [(key, b"alone"), (key, b"batched"), (key, b"last")]
    finally:
        for t in (watcher, sender, router):
            t.close()


def test_a_command_without_a_router_at_its_endpoint_says_so_in_one_line(tmp_path, capsys):
    """No router listens at the endpoint: `rig status`, `rig viewer` and `rig replay` each end with one line that
    names it, exit code 2, no traceback."""
    from rig.assembly import run_deterministic
    from rig.cli import main
    from rig.launcher import free_port
    from tests.conftest import SCENARIO
    scn = load(SCENARIO)
    scn.duration = 0.2
    log = tmp_path / "short.mcap"
    run_deterministic(scn, "impedance", log, progress=False)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for argv in (["status", "--zenoh", endpoint], ["viewer", "--port", "0", "--zenoh", endpoint],
                 ["replay", str(log), "--zenoh", endpoint]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [err[0]] and err[0].startswith(f"error: cannot reach the zenoh router at {endpoint}: "), (argv, err)
        assert "Traceback" not in err[0] and " at /" not in err[0]


def test_a_reader_that_goes_early_ends_the_command_quietly():
    """`rig eds | head -1`: the pipe closes before the output is written; the command ends with 141, as a shell's
    writer that SIGPIPE ended, and writes no traceback, buffered or not."""
    for unbuffered in (True, False):
        env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
        if unbuffered:
            env["PYTHONUNBUFFERED"] = "1"
        r, w = os.pipe()
        proc = subprocess.Popen([sys.executable, "-m", "rig", "eds"], stdout=w, stderr=subprocess.PIPE, env=env)
        os.close(w)
        os.close(r)        # the reader is gone before the command writes a line
        try:
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 141 and err == b"", (unbuffered, proc.returncode, err[-500:])


def test_the_run_script_takes_paths_relative_to_where_it_is_called(tmp_path):
    """`path/to/run eds --out my.eds` from another directory writes my.eds there, as the installed `rig` would."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    if not (root / ".venv" / "bin" / "python").exists():
        import pytest
        pytest.skip("no .venv in the checkout: ./run would first install one")
    out = subprocess.run([str(root / "run"), "eds", "--out", "my.eds"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert (tmp_path / "my.eds").read_text().startswith("[FileInfo]")
    assert not (root / "my.eds").exists()
