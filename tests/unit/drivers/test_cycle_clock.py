"""The driver's cycle bookkeeping (drivers/cycle.py): the DriverStatus figures of the SYNC period and of the
sensor-to-command latency, from a known cadence and known answers."""
from __future__ import annotations

import pytest

from drivers.cycle import CycleClock

US = 1_000


def _run(syncs_us, answers_us):
    """SYNCs at `syncs_us`, each cycle's sensor set published 50 us after its SYNC and answered `answers_us[i]` us after
    that (None: not answered)."""
    clock = CycleClock()
    for t, answer in zip(syncs_us, answers_us):
        clock.begin(t * US)
        clock.started(t * US)
        clock.published(t * US + 50 * US)
        if answer is not None:
            clock.command_answers(t * US, t * US + 50 * US + answer * US)
    return clock.status("running", 0, 0, 0)


def test_the_status_gives_the_latencys_p50_p99_and_max_and_the_sync_periods_range():
    syncs = [0, 1000, 2000, 3050, 4000, 5000, 6000]           # periods 1000, 1000, 1050, 950, 1000, 1000
    st = _run(syncs, [200, 200, 300, None, 200, 900, 200])
    assert st.latency_samples == 6
    assert st.latency_p50_us == pytest.approx(200.5) and st.latency_max_us == 900.0
    assert st.latency_p99_us == pytest.approx(900.0)             # the 6th of 6, never above the maximum
    assert st.period_p50_us == pytest.approx(1000.5) and st.period_p99_us == pytest.approx(1050.0)
    assert st.period_min_us == 950.0 and st.period_max_us == 1050.0


def test_a_command_for_a_set_the_driver_no_longer_knows_is_not_counted():
    clock = CycleClock()
    clock.begin(0)
    clock.started(0)
    clock.published(50 * US)
    clock.command_answers(12345, 100 * US)     # answers no sensor set this driver published
    st = clock.status("running", 0, 0, 0)
    assert st.latency_samples == 0 and st.latency_max_us == 0.0 and st.period_min_us == 0.0
