"""Shared simulation fixture: one small world per test module."""

import pytest
from sim_test_helpers import small_world_config

from sim.world import SimWorld


@pytest.fixture(scope="module")
def world():
    w = SimWorld(small_world_config())
    yield w
    w.close()
