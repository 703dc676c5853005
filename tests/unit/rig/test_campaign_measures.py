"""The fault campaign's measures on hand-made traces (rig/campaign.py): cycles to safe counted in SYNCs on the bus,
and the host's stall of the rig around a fault."""
from __future__ import annotations

import pytest

from devices import epos2 as E
from rig.campaign import PULSE_S, STALL_BEFORE_S, _cycles_to_safe, _host_stall, _Seen

P = 2_000_000            # the campaign's 2 ms period, ns
ON, OFF = 0x0337, 0x0340   # statuswords as the emulated EPOS2 sends them: operation enabled, switch on disabled


def _bus(n: int, off_from: int | None = None, stop_before: int | None = None, late: int = 0):
    """n SYNCs P apart; the drive answers from SYNC 4 on (the first 3 came before it was operational), each SYNC by
    a TxPDO1 right after it, from SYNC 10 on `late` SYNCs later (its process stalled); the drive out of operation
    enabled from SYNC `off_from` (1-based) on, the driver's stop sent just before SYNC `stop_before`."""
    bus, pending = [], []
    for k in range(1, n + 1):
        t = k * P
        if stop_before == k:
            bus.append((t - P // 2, "stop", E.CW_QUICK_STOP))
        bus.append((t, "sync", 0))
        if k >= 4:
            pending.append(k)
        while pending and k - pending[0] >= (late if pending[0] >= 10 else 0):
            j = pending.pop(0)
            bus.append((t + 100_000, "sw", OFF if off_from is not None and j >= off_from else ON))
    return bus


@pytest.mark.parametrize("late", [0, 3])
def test_the_drive_stopped_by_the_driver_counts_the_syncs_from_its_stop(late):
    assert E.sw_state(ON) == E.SW_OPERATION_ENABLED and E.sw_state(OFF) == E.SW_SWITCH_ON_DISABLED
    # the stop goes out before SYNC 20, the drive takes it at SYNC 20 and shows it in its answer to SYNC 21
    bus = _bus(40, off_from=21, stop_before=20, late=late)
    cycles = _cycles_to_safe(bus, [], t_fault=15 * P, t_detect=19 * P + P // 4, period_ns=P)
    assert cycles == 2.0


@pytest.mark.parametrize("late", [0, 3])
def test_a_drive_the_fault_itself_disabled_counts_from_the_detection(late):
    # an outside master's controlword: the drive is out of operation enabled from SYNC 18, before the driver's stop
    # (before SYNC 20); the driver detected it after SYNC 17: one cycle, whatever the drive's lateness on the bus
    bus = _bus(40, off_from=18, stop_before=20, late=late)
    assert _cycles_to_safe(bus, [], t_fault=17 * P + P // 8, t_detect=17 * P + P // 4, period_ns=P) == 1.0
    # detected only after the drive's answer showed it: 0
    assert _cycles_to_safe(bus, [], t_fault=17 * P + P // 8, t_detect=19 * P + P // 2, period_ns=P) == 0.0


def test_a_drive_off_long_after_the_fault_but_paired_before_the_stop_is_a_pairing_lost_not_zero_cycles():
    # a hung controller: the fault at SYNC 5, the driver's stop before SYNC 30; the drive's answer showing the stop
    # paired with SYNC 28 (it missed SYNCs: the pairing is off), so the SYNC count cannot say: the plant's truth does
    bus = _bus(40, off_from=28, stop_before=30)
    truth = [(k * P, ON if k < 31 else OFF, 0.0, 0.0) for k in range(1, 41)]
    assert _cycles_to_safe(bus, truth, t_fault=5 * P + P // 8, t_detect=29 * P + P // 4, period_ns=P) == \
        pytest.approx(31 - 29.25)


def test_without_txpdos_the_plants_truth_counts_in_periods():
    truth = [(k * P, ON if k < 30 else OFF, 0.0, 0.0) for k in range(1, 50)]
    assert _cycles_to_safe([], truth, t_fault=20 * P, t_detect=22 * P, period_ns=P) == 8.0


def _seen(pulse_gap_at=None, gap_ns=0, late_ns=0, sync_gap_at=None):
    s = _Seen()
    t, k = 0, 0
    while t < 2_000_000_000:
        s.pulse.append(t)
        t += int(PULSE_S * 1e9) + (gap_ns if pulse_gap_at is not None and k == pulse_gap_at else 0)
        k += 1
    for k in range(1, 1000):
        t = k * P + (gap_ns if sync_gap_at is not None and k >= sync_gap_at else 0)
        s.bus.append((t, "sync", 0))
        s.arrivals.append((t + 1_000_000 + late_ns, t))
    return s


def test_an_unstalled_rig_measures_its_own_lateness_only():
    stall = _host_stall(_seen(), "controller", 1_000_000_000, 1_100_000_000, P)
    assert 0.9 <= stall <= 1.1   # the truth 1 ms after its stamp


@pytest.mark.parametrize("where", ["pulse", "sync"])
def test_a_stall_of_the_observer_or_the_driver_is_measured(where):
    kw = {"pulse_gap_at": 950} if where == "pulse" else {"sync_gap_at": 480}
    stall = _host_stall(_seen(gap_ns=40_000_000, **kw), "controller", 1_000_000_000, 1_100_000_000, P)
    assert 39.0 <= stall <= 41.0


def test_a_stall_outside_the_window_is_not_counted():
    t_fault = 1_000_000_000
    before = int((t_fault - STALL_BEFORE_S * 1e9) / (PULSE_S * 1e9)) - 50   # a pulse 50 ms before the window opens
    stall = _host_stall(_seen(pulse_gap_at=before, gap_ns=40_000_000), "controller", t_fault, t_fault + 100_000_000, P)
    assert stall <= 1.1


def test_a_late_plant_counts_unless_the_fault_is_the_plants():
    s = _seen(late_ns=30_000_000)
    assert 30.9 <= _host_stall(s, "controller", 1_000_000_000, 1_100_000_000, P) <= 31.1
    assert _host_stall(s, "sim", 1_000_000_000, 1_100_000_000, P) <= 0.1


def test_the_drivers_syncs_end_with_a_dead_driver_without_counting_as_a_stall():
    s = _seen()
    s.bus = [b for b in s.bus if b[0] <= 1_000_000_000]   # the driver killed at 1 s: no SYNC after
    assert _host_stall(s, "driver", 1_000_000_000, 1_400_000_000, P) <= 1.1
