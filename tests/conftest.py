"""Shared fixtures."""

from __future__ import annotations

import pytest

from autopilot.kernels import ALL as AUTOPILOT
from plant.kernels import PLANT
from tricopter_common import jit


@pytest.fixture(scope="session")
def kernels() -> None:
    """Every kernel loaded (or compiled), for tests that call kernels directly."""
    jit.load(PLANT + AUTOPILOT)
