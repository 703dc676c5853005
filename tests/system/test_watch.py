"""Every process of a real-time run watched (issue 14): a service that hangs (SIGSTOP) fails the run within about a
second of going silent, and the launcher still brings every process down."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import log_count, wait_for


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def test_a_hung_service_fails_the_run(rig_scenario, tmp_path):
    rig_scenario.write_text(rig_scenario.read_text().replace("duration = 7.0", "duration = 20.0"))
    run = subprocess.Popen([sys.executable, "-m", "rig", "run", str(rig_scenario), "--executor", "realtime",
                            "--law", "impedance", "--no-plot", "--quiet", "--out", str(tmp_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    side = None
    try:
        def find_side():
            nonlocal side
            side = next((c for c in _children(run.pid) if " service recorder " in _cmdline(c)), None)
            return side is not None or run.poll() is not None
        assert wait_for(find_side, 40.0, 0.2) and side is not None, "no recorder service started"
        # the run is under way: a second of joint states in its log
        assert wait_for(lambda: any(log_count(p, "joint/wrist/state") > 1000 for p in tmp_path.glob("*.mcap")), 60.0, 0.5)
        t_stop = time.monotonic()
        os.kill(side, signal.SIGSTOP)        # the recorder's process, beside the loop, hangs
        out, _ = run.communicate(timeout=60)
        elapsed = time.monotonic() - t_stop
        assert run.returncode != 0, out
        assert "alive but silent" in out and "recorder" in out, out
        assert elapsed < 15                   # failed within seconds, everything stopped (not the 20 s experiment)
        assert not Path(f"/proc/{side}").exists() or "Z" in Path(f"/proc/{side}/stat").read_text().split()[2]
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        if side is not None and Path(f"/proc/{side}").exists():
            try:
                os.kill(side, signal.SIGKILL)
            except ProcessLookupError:
                pass
