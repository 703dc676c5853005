"""The fault campaign (rig/campaign.py, docs/safety.md §4): the split rig, one fault per run, watched from outside
(a zenoh monitor and a CAN node on the hub). Every fault ends with the drive's power stage off, or with the rig
going on where nothing threatens it (the hand, the log); detection and the cycles to the drive's safe state within
the driver's bounds."""
from __future__ import annotations

import pytest

from rig.campaign import FAULTS, campaign_scenario, run_fault
from tests.conftest import SCENARIO

pytestmark = pytest.mark.slow

SDO_PATH_MS = 250  # a stopped or reset node: the driver's SDO quick stop or the reset, seen in the plant's truth through
                   # the emulator's lateness (this VM stalls processes for up to ~0.25 s: docs/reference/control.md
                   # §1.8; 4-88 ms measured); a PDO path is counted in SYNCs on the bus instead


def _consumer_ms(scn) -> float:
    """When the drive's heartbeat consumer faults it: 3 heartbeat periods after the driver's last heartbeat."""
    return scn.driver.heartbeat_ms * scn.driver.heartbeat_timeout_factor


@pytest.fixture(scope="module")
def _campaign(tmp_path_factory):
    work = tmp_path_factory.mktemp("campaign")
    return campaign_scenario(SCENARIO, work), work


@pytest.fixture
def campaign(_campaign, realtime_host):
    """The campaign's rig; on a host too slow for the real-time rig (tests/conftest.py `realtime_host`, the measured
    cost printed, taken again before a fault when older than 20 s) its 7 processes stall past the watchdogs before
    and after the fault and the bounds measure the host: skipped there, as the other wall-clock tests are."""
    return _campaign


STALL_MS = 25        # a host stall of the rig around the fault beyond this (rig/campaign.py `_host_stall`; 5-18 ms
                     # in runs where nothing stalled, 68 ms where a row failed) measures the host: the fault runs
                     # again. For the bounds in cycles and the 50 ms detections
COARSE_STALL_MS = 100   # for the bounds with 100 ms or more to spare (the heartbeat consumer's, the hand's, the log's)
ATTEMPTS = 3
KILL_TEARDOWN_MS = 100   # a SIGKILLed process seen gone by its liveliness token, its socket closed by the kernel


def _run(campaign, name, stall_ms=STALL_MS, commands_matter=True):
    """One run of the fault whose rig the host did not stall around it, nor before it (a rig that never reached
    running, or left it before the fault was applied: the driver's own events say why), and, where the driver still
    raises events after the fault (`commands_matter`), whose controller's commands were not refused as stale around
    it: a command refused before the fault starts the command timeout early, so that it may run out before the lost
    node's watchdog (CI once met `kill sim` and `stop canbus` detected by the command timeout, 248 and 204 ms after
    the fault; beside a CPU hog here the commands came 22-24 ms late and were refused just before `kill sim`);
    skipped, with what each attempt met, after ATTEMPTS."""
    scn, work = campaign
    met = []
    for _ in range(ATTEMPTS):
        out = run_fault(scn, FAULTS[name], work)
        print(out.row())
        if not out.applied:
            met.append(out.note)     # the host, not the fault: the fault was not applied, so it is tried again
            continue
        if out.late_commands and commands_matter:   # the controller's commands came late before the fault
            met.append(f"{out.late_commands} stale-command events around the fault")
            continue
        if out.stall_ms <= stall_ms:
            return out
        met.append(f"a host stall of {round(out.stall_ms)} ms (> {stall_ms} ms) around the fault")
    pytest.skip(f"{name}: in each of {ATTEMPTS} runs the host, not the fault, decided: {met}")


@pytest.mark.parametrize("name", ["kill driver", "stop driver"])
def test_a_dead_or_hung_driver_leaves_the_drive_to_fault_itself(campaign, name):
    scn, _ = campaign
    # the driver, dead or frozen from the fault on, raises no event: late commands before it change nothing
    out = _run(campaign, name, COARSE_STALL_MS, commands_matter=False)
    assert out.detected_by == "drive: EMCY 0x8130", out.row()
    # the consumer counts from the last heartbeat (at most one heartbeat period before the fault)
    assert _consumer_ms(scn) - scn.driver.heartbeat_ms - 5 <= out.detect_ms <= _consumer_ms(scn) + 100, out.row()
    assert out.power_off is True and "fault" in out.drive_end, out.row()


def test_a_driver_ending_on_sigint_quick_stops_the_drive_then_leaves_it_to_fault(campaign):
    scn, _ = campaign
    out = _run(campaign, "SIGINT driver")
    assert out.detected_by == "driver (its quick stop on the bus)" and out.detect_ms <= 50, out.row()
    # by SDO (no SYNC comes after the driver's end): seen in the plant's truth, the emulator's lateness included
    assert out.safe_cycles is not None and out.safe_cycles * scn.period * 1e3 <= SDO_PATH_MS, out.row()
    assert out.power_off is True and "fault" in out.drive_end, out.row()


@pytest.mark.parametrize("name", ["kill controller", "stop controller", "kill router", "stop router"])
def test_a_lost_controller_stops_the_drive_within_three_cycles_of_detection(campaign, name):
    scn, _ = campaign
    out = _run(campaign, name)
    # with the router gone the driver's events cannot leave its process: its quick stop on the bus shows it
    assert out.detected_by in ("controller_lost", "command_timeout", "driver (its quick stop on the bus)") or \
        (out.detected_by == "router_lost" and name.endswith("router")), out.row()   # the driver's own link gone
    # across processes the driver watches the commands by command_timeout_s (docs/safety.md §1)
    # (counted from the last command that arrived, which a stalled host may have delivered well before the fault)
    assert 0 < out.detect_ms <= scn.driver.command_timeout_s * 1e3 + 150, out.row()
    if name == "kill controller":   # its zenoh session closes with it: the driver hears its liveliness token go
        # when the kernel has torn the killed process down and closed its socket: 9-53 ms in 17 runs here, the
        # teardown sharing the 2 cores with the loaded rig; well before the command timeout's 250 ms
        assert out.detected_by == "controller_lost" and out.detect_ms <= KILL_TEARDOWN_MS, out.row()
    assert out.safe_cycles is not None and out.safe_cycles <= 3, out.row()
    assert out.power_off is True, out.row()


@pytest.mark.parametrize("name", ["kill sim", "stop sim", "kill canbus", "stop canbus"])
def test_a_lost_drive_or_bus_is_detected_and_the_drive_ends_off(campaign, name):
    scn, _ = campaign
    out = _run(campaign, name)
    assert out.detected_by in ("node_lost", "bus_lost"), out.row()
    assert 0 < out.detect_ms <= scn.driver.pdo_timeout_s * 1e3 + 3 * scn.period * 1e3 + 50, out.row()
    if name == "kill sim":
        assert out.power_off is None   # the drive died with its process: nothing is left to switch off
        return
    assert out.power_off is True and "fault" in out.drive_end, out.row()
    if "canbus" in name:   # the driver cannot reach the drive: its heartbeat consumer faults it, counted from the fault
        assert out.detect_ms + out.safe_cycles * scn.period * 1e3 <= _consumer_ms(scn) + 100, out.row()


@pytest.mark.parametrize("name", ["NMT stop node 1", "NMT reset node 1", "controlword 0x0000"])
def test_an_outside_master_on_the_bus_puts_the_driver_in_its_safe_state(campaign, name):
    scn, _ = campaign
    out = _run(campaign, name)
    assert out.detected_by in ("foreign_nmt", "foreign_pdo"), out.row()
    assert 0 <= out.detect_ms <= 50, out.row()
    # a node stopped (or reset) by NMT sends no TxPDO: the driver's SDO quick stop after NMT pre-operational (or the
    # reset itself) is seen in the plant's truth, the emulator's lateness included; a controlword by the next SYNC
    assert out.safe_cycles is not None, out.row()
    if name == "controlword 0x0000":
        assert out.safe_cycles <= 3, out.row()
    else:
        assert out.safe_cycles * scn.period * 1e3 <= SDO_PATH_MS, out.row()
    assert out.power_off is True, out.row()


@pytest.mark.parametrize("name", ["kill human", "stop human"])
def test_a_dead_or_hung_human_emulator_releases_the_hand(campaign, name):
    out = _run(campaign, name, COARSE_STALL_MS)
    assert out.detected_by == "human_lost" and 450 <= out.detect_ms <= 700, out.row()   # sim.world INTENT_LOST_S
    assert out.hand_torque is not None and out.hand_torque < 1e-9, out.row()   # released, not extrapolated


@pytest.mark.parametrize("name", ["kill recorder", "stop recorder"])
def test_a_dead_or_hung_recorder_loses_at_most_its_flush_interval(campaign, name):
    scn, _ = campaign
    out = _run(campaign, name, COARSE_STALL_MS)
    assert out.detected_by == "-", out.row()   # the rig goes on
    if name == "kill recorder":
        assert out.log_loss_ms is not None and out.log_loss_ms <= scn.flush_interval * 1e3 + 100, out.row()
