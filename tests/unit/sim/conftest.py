"""Fixtures of the emulated devices' tests."""
from __future__ import annotations

import pytest

from devices import epos2 as E
from executors.deterministic import DeterministicExecutor
from sim.world import SimWorld


@pytest.fixture
def booted_world():
    """The wrist's world (EPOS2 + ATI board) on a deterministic executor, just past the EPOS2's boot; `.ex` is
    the executor."""
    ex = DeterministicExecutor("devices", seed=1)
    world = SimWorld()
    ex.add(world)
    ex.run(int((E.BOOT_TIME_S + 0.01) * 1e9))
    world.ex = ex
    return world
