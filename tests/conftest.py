from pathlib import Path

import pytest

from rig.launcher import free_port

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "rig" / "scenarios" / "wrist_point_to_point.toml"


@pytest.fixture
def rig_scenario(tmp_path):
    """The point-to-point scenario on free loopback ports (so tests never collide with a running rig)."""
    zport, cport = free_port(), free_port()
    text = SCENARIO.read_text().replace('channel = "127.0.0.1:29536"', f'channel = "127.0.0.1:{cport}"')
    text += f'\n[zenoh]\nendpoint = "tcp/127.0.0.1:{zport}"\n'
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


REALTIME_MAX_LOOP_US = 600   # CPU per 1 ms cycle of the fast loop in one process above which 1 kHz cannot be kept
REALTIME_MAX_MISSED = 0.05   # fraction of that loop's cycles missed above which the host is not giving it the CPU now
REALTIME_GATE_REUSE_S = 20.0   # a measure this recent stands for the host now; an older one is taken again
_gate: dict = {}


@pytest.fixture
def realtime_host():
    """Skip a test whose assertions need the real-time rig to keep its 1 kHz loop, on a host too slow for it now.
    The measure is what the loop itself needs: the fast loop's components and the person in the real-time runner
    in this process for 1 s (rig/bench.py `realtime_loop_cost`), so a change that makes the code cheaper lets the
    tests run where they now can (the deterministic executor's speed, the former measure, rose 16-19 % with the
    recorder's own MCAP writer while the loop's cost barely moved, and the tests ran where they could not pass).
    On 12-18 this cost was 527-576 us without the person, and the real-time tests passed (the loop kept 1 kHz with
    0.04 % of cycles missed); on 12-23 and 12-24 it was 754-850 us with the person, and every real-time run missed
    7 % of its cycles or more; in that hour's CI the former gate let the real-time tests run and 5 of 25 failed,
    while this cost measured 724-735 us (and once below 650 us, after which a real-time test failed). The threshold
    lies below, with a margin for the host's changes from minute to minute; the number is printed. The host is
    measured again before a test when the last measure is more than REALTIME_GATE_REUSE_S old: this VM's speed
    halves and doubles within minutes, and a gate taken once at the session's start let the fault campaign run
    into a slow quarter of an hour (2 of its runs failed on a host's stall). A measure that skips is not reused:
    skipping takes no time, so one unlucky second (101 of 1 999 cycles missed, where the next four seconds missed
    none) skipped all 23 real-time tests that followed it; each now measures the host again first. A loop that
    needs little CPU but still misses its cycles (1 665 of 1 916 at 587 us, a VM whose host gives it no time)
    skips too."""
    import time
    from rig.bench import realtime_loop_cost   # it times the run only, not the imports or the build
    if time.monotonic() - _gate.get("at", -1e9) > REALTIME_GATE_REUSE_S or not _gate.get("fit", False):
        us, missed, cycles = realtime_loop_cost(1.0)
        fit = us <= REALTIME_MAX_LOOP_US and missed <= REALTIME_MAX_MISSED * cycles
        _gate.update(at=time.monotonic(), us=us, missed=missed, cycles=cycles, fit=fit)
        print(f"\nhost: the fast loop needs {us:.0f} us of CPU per 1 ms cycle here ({missed} of {cycles} cycles missed)")
    us, missed, cycles = _gate["us"], _gate["missed"], _gate["cycles"]
    if us > REALTIME_MAX_LOOP_US:
        pytest.skip(f"this host needs {us:.0f} us of CPU per 1 ms cycle for the fast loop (> {REALTIME_MAX_LOOP_US} "
                    f"us): the real-time rig cannot keep its 1 kHz loop here, so this test would measure the host")
    if missed > REALTIME_MAX_MISSED * cycles:
        pytest.skip(f"the fast loop missed {missed} of {cycles} cycles here (> {REALTIME_MAX_MISSED:.0%}) at {us:.0f} us "
                    f"of CPU per cycle: the host is not giving it the CPU now, so this test would measure the host")
    return us


def wait_for(condition, timeout_s: float, every_s: float = 0.05) -> bool:
    """Poll `condition()` until it holds or `timeout_s` passes (processes and sockets give nothing to block on)."""
    import time
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(every_s)
    return True


def log_count(path: Path, suffix: str, but: str | None = None) -> int:
    """Messages on keys ending in `suffix` (and not in `but`) in a log being written (0 while it has none), from one
    read of the file: two reads would see different flushes of the writer."""
    from core.mcaplog import LogError, read_log
    try:
        return sum(1 for m in read_log(path)[0] if m.topic.endswith(suffix) and not (but and m.topic.endswith(but)))
    except (LogError, OSError):
        return 0


def short_log(directory: Path, law: str, duration: float = 2.0) -> Path:
    """A deterministic run of the point-to-point scenario, `duration` s long, logged under `directory`."""
    from rig.assembly import run_deterministic
    from rig.scenario import load
    scn = load(SCENARIO)
    scn.duration = duration
    path = directory / f"{law}.mcap"
    run_deterministic(scn, law, path)
    return path


def pytest_collection_modifyitems(config, items):
    """Everything under tests/system/ (processes, zenoh, the wall clock) carries the `system` marker:
    `pytest -m "not system"` is the quick subset."""
    system = Path(__file__).resolve().parent / "system"
    for item in items:
        if system in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.system)
