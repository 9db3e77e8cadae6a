"""Shared fixtures."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest
from hypothesis import settings

from autopilot.kernels import ALL as AUTOPILOT
from plant.kernels import PLANT
from tricopter_common import jit, storage

# No per-example deadline: a property test's first example can load a JIT kernel, and a slow or
# loaded machine must not fail a test on its wall time (the suite asserts behaviour, not speed).
settings.register_profile("tricopter", deadline=None)
settings.load_profile("tricopter")


@pytest.fixture(scope="session")
def kernels() -> None:
    """Every kernel loaded (or compiled), for tests that call kernels directly."""
    jit.load(PLANT + AUTOPILOT)


# pytest-xdist (pyproject addopts: -n 2 --dist loadgroup): the modules that start processes, bind
# ports or time a whole SITL run one after another on one worker, as they would alone; every other
# module runs whole on either worker (its module fixtures once), next to them.
PROCESS_MODULES = frozenset({
    "test_cold_start", "test_ev_mavlink", "test_failsafe_speed", "test_faults_mavlink", "test_fleet_processes",
    "test_geofence_mavlink", "test_gimbal_mavlink", "test_heartbeat_burst", "test_view_processes",
    "test_hosts", "test_jit", "test_lifetime", "test_mavlink", "test_mavlink_links", "test_mavlink_mission",
    "test_mavlink_modes", "test_mavproxy", "test_mavsdk", "test_mavsdk_offboard", "test_processes",
    "test_pymavlink_offboard", "test_sensors_processes",
    "test_signing",
})


def pytest_collection_modifyitems(config, items) -> None:  # noqa: ARG001
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        item.add_marker(pytest.mark.xdist_group("processes" if module in PROCESS_MODULES else module))


_OWN_DATA_DIR: list[str] = []


def pytest_configure(config) -> None:  # noqa: ARG001
    """Every process a test starts keeps its files (flight logs, ...) in a data directory of this
    run, removed at its end: never the user's (tricopter_common/storage.py). Made once, by the
    first pytest process; the xdist workers inherit it."""
    if not os.environ.get("TRICOPTER_SITL_TEST_DATA"):
        d = tempfile.mkdtemp(prefix="tricopter-test-data-")
        os.environ["TRICOPTER_SITL_TEST_DATA"] = os.environ[storage.DATA_DIR_ENV] = d
        _OWN_DATA_DIR.append(d)


def pytest_unconfigure(config) -> None:  # noqa: ARG001
    for d in _OWN_DATA_DIR:  # only the process that made it
        shutil.rmtree(d, ignore_errors=True)


def _own_data_dir(d) -> object:
    """The data directory the processes started from here use (their parameters, lists and logs persist
    there, as a user's do in theirs): ``d``, set in this process's environment, which they inherit."""
    old = os.environ.get(storage.DATA_DIR_ENV)
    os.environ[storage.DATA_DIR_ENV] = str(d)
    return old


def _restore_data_dir(old) -> None:
    if old is None:
        os.environ.pop(storage.DATA_DIR_ENV, None)
    else:
        os.environ[storage.DATA_DIR_ENV] = old


@pytest.fixture(scope="module", autouse=True)
def _module_data_dir(tmp_path_factory):
    """Each module's processes their own data directory: a vehicle id used in two modules does not
    find the other's parameters or lists (a module's shared SITL keeps its own across its tests)."""
    old = _own_data_dir(tmp_path_factory.mktemp("data"))
    yield
    _restore_data_dir(old)


@pytest.fixture(autouse=True)
def _test_data_dir(_module_data_dir, tmp_path):
    """And each test's processes their own: a test that restarts the SITL finds what it left, the next
    test starts from the defaults."""
    old = _own_data_dir(tmp_path / "data")
    yield
    _restore_data_dir(old)
