"""A child process that ends with the process that started it.

The launcher and the tests start the SITL processes in their own process groups, so a signal to
the terminal's group does not reach them twice, and stop them by group. A parent that is killed
outright (SIGKILL, or an abort in a client library's native code) runs no cleanup, and its
children would fly on, holding their ports, for ever. A parent that sets ``PARENT_ENV`` in the
child's environment (:func:`child_env`) asks the child to have the kernel send it SIGTERM when
the parent dies (Linux ``PR_SET_PDEATHSIG``); the child's ordinary SIGTERM handling then stops it
cleanly. A process started by hand (no variable) is not tied to its shell.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PARENT_ENV = "TRICOPTER_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's environment) with PARENT_ENV naming this process."""
    out = dict(os.environ if env is None else env)
    out[PARENT_ENV] = str(os.getpid())
    return out


def exit_with_parent() -> bool:
    """If PARENT_ENV names this process's parent, SIGTERM this process when the parent dies; if
    the parent is already gone, exit now. Returns whether it is armed (False on other OSes, or
    without the variable)."""
    want = os.environ.pop(PARENT_ENV, "")  # not inherited further: a grandchild is not tied to us
    if not want or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if str(os.getppid()) != want:  # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)
    return True
