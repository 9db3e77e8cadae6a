"""--realtime: the loop thread's scheduling policy, switched on and off for the calling thread
alone (Linux), and refused where it would starve the machine (a lockstep run)."""

from __future__ import annotations

import os
import threading

import pytest

from sitl import launcher
from tricopter_common.runtime import RT_PRIORITY, realtime_thread


def test_the_policy_is_the_calling_threads_and_threads_started_meanwhile_inherit_it():
    seen: dict[str, object] = {}

    def body() -> None:
        why = realtime_thread(True)
        seen["why"] = why
        if why:
            return
        seen["on"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        child = threading.Thread(target=lambda: seen.__setitem__("child", os.sched_getscheduler(0)))
        child.start()
        child.join()
        assert realtime_thread(False) == ""
        seen["off"] = os.sched_getscheduler(0)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    if seen["why"]:  # not root, no CAP_SYS_NICE: the reason says what to do
        assert "CAP_SYS_NICE" in seen["why"]
        pytest.skip(f"real-time scheduling not permitted here: {seen['why']}")
    assert seen["on"] == (os.SCHED_FIFO, RT_PRIORITY)
    assert seen["child"] == os.SCHED_FIFO  # e.g. Zenoh's threads, started after it
    assert seen["off"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this (the test's) thread never changed


def test_realtime_is_refused_for_a_lockstep_run(capsys):
    assert launcher.main(["--realtime", "--speed", "0"]) == 2
    assert "paced runs" in capsys.readouterr().err
