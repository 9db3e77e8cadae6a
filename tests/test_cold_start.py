"""The first start, as a new user makes it: `tricopter-sitl` with an empty JIT cache.

The launcher reaches "ready to arm" with no traceback while the kernels compile, showing their
progress; a client that asks for everything at the very first heartbeat it sees gets complete
answers; a takeoff sent while the flight kernels still compile is answered IN_PROGRESS, then
flown. Vehicle id 46 (its API link: UDP 14586).
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from tests.mavlink_client import A, DevClient
from tests.procs import ROOT

VID = 46


@pytest.mark.slow
def test_first_start_with_an_empty_jit_cache(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    c = DevClient(14540 + VID)
    p = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(VID), "--log-dir",
                          str(tmp_path / "logs")], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, start_new_session=True)
    try:
        hb = c.recv("HEARTBEAT", 240)  # however long the compile takes here
        assert hb is not None, "no heartbeat"
        assert hb.system_status == A.MAV_STATE_STANDBY, hb  # its first heartbeat: already ready
        target = hb.get_srcSystem()
        # everything a ground station asks for at once
        c.send(c.mav.param_request_list_encode(target, 1))
        c.send(c.mav.mission_request_list_encode(target, 1, A.MAV_MISSION_TYPE_MISSION))
        c.send(c.mav.command_long_encode(target, 1, A.MAV_CMD_REQUEST_MESSAGE, 0,
                                         A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        c.send(c.mav.command_long_encode(target, 1, A.MAV_CMD_REQUEST_MESSAGE, 1,
                                         A.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
        params: dict[str, object] = {}
        count = None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (count is None or len(params) < count):
            m = c.recv("PARAM_VALUE", 5)
            if m is None:
                break
            params[m.param_id], count = m, m.param_count
        assert count and len(params) == count, f"{len(params)} of {count} parameters"
        assert c.recv("MISSION_COUNT", 10) is not None
        assert c.recv("AUTOPILOT_VERSION", 10) is not None
        assert c.recv("HOME_POSITION", 10) is not None
        # a takeoff now: the flight kernels may still be compiling (IN_PROGRESS first), then it flies
        assert c.command(target, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
        c.send(c.mav.command_long_encode(target, 1, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan,
                                         488.0 + 1.0))
        acks = []
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            ack = c.recv("COMMAND_ACK", 10, cond=lambda m: m.command == A.MAV_CMD_NAV_TAKEOFF)
            assert ack is not None, f"no final ACK; got {[a.result for a in acks]}"
            acks.append(ack)
            if ack.result != A.MAV_RESULT_IN_PROGRESS:
                break
        assert acks[-1].result == A.MAV_RESULT_ACCEPTED, [a.result for a in acks]
        assert all(a.result == A.MAV_RESULT_IN_PROGRESS and (a.progress <= 100 or a.progress == 255)
                   for a in acks[:-1])
        assert c.recv("EXTENDED_SYS_STATE", 60,
                      cond=lambda m: m.landed_state == A.MAV_LANDED_STATE_IN_AIR) is not None
        print(f"takeoff acknowledged after {len(acks) - 1} IN_PROGRESS")
    finally:
        c.close()
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            out = p.communicate(timeout=30)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out = p.communicate()[0].decode(errors="replace")
    assert p.returncode == 0, out
    assert "Traceback" not in out and "Error" not in out, out
    m = re.search(r"ready to arm after ([0-9.]+) s", out)
    assert m, out
    assert "compiling flight kernels (first start only)" in out and "kernels compiled in" in out, out
    print(f"cold start: ready to arm after {m.group(1)} s")
