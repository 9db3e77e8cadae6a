"""Shared fixtures."""

from __future__ import annotations

import pytest
from hypothesis import settings

from autopilot.kernels import ALL as AUTOPILOT
from plant.kernels import PLANT
from tricopter_common import jit

# No per-example deadline: a property test's first example can load a JIT kernel, and a slow or
# loaded machine must not fail a test on its wall time (the suite asserts behaviour, not speed).
settings.register_profile("tricopter", deadline=None)
settings.load_profile("tricopter")


@pytest.fixture(scope="session")
def kernels() -> None:
    """Every kernel loaded (or compiled), for tests that call kernels directly."""
    jit.load(PLANT + AUTOPILOT)
