"""A SITL process started with PARENT_ENV ends when its parent is killed (tricopter_common/lifetime.py)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

from tests.procs import wait
from tricopter_common.lifetime import PARENT_ENV, child_env, exit_with_parent

ROOT = Path(__file__).resolve().parents[1]

# The parent starts the child (as the launcher does) and prints its pid; the child arms the guard,
# says so, and sleeps in a StopFlag loop like the processes' main loops.
PARENT = r"""
import subprocess, sys, time
sys.path.insert(0, sys.argv[1])
from tricopter_common.lifetime import child_env
c = subprocess.Popen([sys.executable, "-c", sys.argv[2], sys.argv[1]], env=child_env(), start_new_session=True)
print(c.pid, flush=True)
time.sleep(60)
"""
CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
from tricopter_common.runtime import StopFlag
stop = StopFlag()
print("armed", flush=True)
for _ in range(600):
    if stop:
        sys.exit(0)
    time.sleep(0.1)
sys.exit(3)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (reaped by init later) has ended too
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_child_ends_when_its_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(ROOT), CHILD], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    child = int(parent.stdout.readline())
    try:
        assert wait(lambda: _alive(child), 10)
        # the child prints "armed" to our pipe (bounded: the parent ends, closing it, after 60 s)
        assert parent.stdout.readline().strip() == "armed"
        parent.kill()  # SIGKILL: no cleanup in the parent at all
        parent.wait(10)
        assert wait(lambda: not _alive(child), 30), "the child outlived its killed parent"
    finally:
        parent.kill()
        parent.wait(10)
        with contextlib.suppress(ProcessLookupError):
            os.kill(child, signal.SIGKILL)


def test_without_the_variable_nothing_is_tied(monkeypatch):
    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert exit_with_parent() is False
    assert child_env({"A": "1"}) == {"A": "1", PARENT_ENV: str(os.getpid())}
