"""`rig replay` (issue 16): a log replayed onto zenoh into a fresh recorder gives a log with byte-identical payloads
in the same order, with the recorded timing; the processes are stopped by PID whatever happens."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import numpy as np

from core.mcaplog import read_log
from rig.assembly import run_deterministic
from rig.launcher import free_port
from rig.scenario import load
from tests.conftest import SCENARIO, log_count, wait_for


def _start(args, tmp_path, name):
    out = open(tmp_path / f"{name}.out", "w")
    return subprocess.Popen([sys.executable, "-m", "rig", *args], stdout=out, stderr=subprocess.STDOUT, text=True)


def _ready(tmp_path, name, proc, timeout=30.0):
    out = tmp_path / f"{name}.out"
    assert wait_for(lambda: "READY" in out.read_text() or proc.poll() is not None, timeout), f"{name} never ready"
    assert proc.poll() is None, out.read_text()


def test_a_log_replayed_into_a_recorder_comes_back_byte_for_byte_in_order(tmp_path, realtime_host):
    scn = load(SCENARIO)
    scn.duration = 2.0
    original = tmp_path / "original.mcap"
    run_deterministic(scn, "impedance", original)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = []
    try:
        router = _start(["service", "router", "--scenario", str(SCENARIO), "--listen", endpoint], tmp_path, "router")
        procs.append(router)
        _ready(tmp_path, "router", router)
        recorder = _start(["service", "recorder", "--scenario", str(SCENARIO), "--zenoh", endpoint,
                           "--log", str(tmp_path / "replayed.mcap")], tmp_path, "recorder")
        procs.append(recorder)
        _ready(tmp_path, "recorder", recorder)
        # the recorder's subscriptions reach the router: its own executor stats are in its log
        assert wait_for(lambda: log_count(tmp_path / "replayed.mcap", "/executor/recorder") > 0, 20.0)
        done = subprocess.run([sys.executable, "-m", "rig", "replay", str(original), "--zenoh", endpoint],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stdout + done.stderr
        m = re.search(r"played (\d+) of (\d+) items.*p50 (\d+) us, p99 (\d+) us, max (\d+) us", done.stdout)
        assert m and m.group(1) == m.group(2), done.stdout
        print(done.stdout)
        n = int(m.group(1))     # every replayed message reaches the recorder's log (its own stats, which it adds
        # every 0.1 s, counted out of the same read: two reads a flush apart had counted 2-5 messages short)
        assert wait_for(lambda: log_count(tmp_path / "replayed.mcap", "", but="/executor/recorder") >= n, 30.0, 0.25)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
                p.wait()
    a, _ = read_log(original)
    b = [x for x in read_log(tmp_path / "replayed.mcap")[0] if "/executor/" not in x.topic]   # the recorder's own stats
    assert len(a) > 20_000
    assert [(x.topic, x.data) for x in b] == [(x.topic, x.data) for x in a]
    ta = np.array([x.log_time for x in a], dtype=np.int64)
    tb = np.array([x.log_time for x in b], dtype=np.int64)
    err_us = np.abs((tb - tb[0]) - (ta - ta[0])) / 1e3
    print(f"log-time error against the recording: max {err_us.max():.1f} us")
    assert err_us.max() < 1000.0
