"""MAVProxy 1.8 (headless) as the ground station on the bridge's GCS link (UDP 14550).

MAVProxy runs as in the field: `mavproxy.py --master=udpin:127.0.0.1:14550 --no-state --daemon`, stdin
from /dev/null, in its own process group. A daemon MAVProxy reads no commands, so the test hands it
commands through MAVProxy's own command language: `--cmd "repeat add 0.2 script FILE"` runs FILE every
0.2 s if it exists, and each command file ends by deleting itself (`shell rm -f FILE`), so every batch
runs exactly once. What MAVProxy prints is checked in its output; what the vehicle did is checked by an
independent pymavlink listener on the API link (UDP 14540+N).

Modes: MAVProxy has no names for a GENERIC autopilot. For MAV_TYPE_TRICOPTER it offers ArduCopter's
names and numbers, which the bridge reads as PX4 main modes (AUTO = 3 = POSCTL, RTL = 6 = offboard,
LAND = 9 = none): do not use them. What works is numbers: `mode N` with N the whole PX4 custom_mode that
MAVProxy prints as `Mode(N)` (main << 16 | sub << 24, e.g. LAND 100925440), or a bare PX4 main mode
without a sub-mode (2 = ALTCTL and 3 = POSCTL, which need the sticks, as PX4's; 6 = offboard).
"""

from __future__ import annotations

import os
import re
import struct
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.params import SPECS
from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import Client
from tests.procs import Proc
from tricopter_common.messages import FlightMode

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class MavProxy:
    """A headless MAVProxy on the GCS link, with a one-shot command channel (see the module docstring)."""

    def __init__(self, log_dir: Path) -> None:
        self.cmd_file = log_dir / "mavproxy-cmd.scr"
        self.proc = Proc("mavproxy", "MAVProxy.mavproxy",
                         ["--master=udpin:127.0.0.1:14550", "--no-state", "--daemon",
                          "--cmd", f"repeat add 0.2 script {self.cmd_file}"], log_dir)

    def out(self) -> str:
        return self.proc.log()

    def expect(self, pattern: str, timeout: float, since: int = 0) -> re.Match:
        """Wait for a regex in MAVProxy's output after character `since`."""
        deadline = time.monotonic() + timeout
        while True:
            m = re.search(pattern, self.out()[since:])
            if m or time.monotonic() > deadline:
                assert m, f"MAVProxy did not print {pattern!r}:\n{self.out()[-3000:]}"
                return m
            assert self.proc.alive(), self.out()[-3000:]
            time.sleep(0.05)

    def run(self, *commands: str, timeout: float = 5.0) -> int:
        """Have MAVProxy run the commands once; returns the output position before they ran."""
        since = len(self.out())
        tmp = self.cmd_file.with_suffix(".tmp")
        tmp.write_text("".join(f"{c}\n" for c in commands) + f"@shell rm -f {self.cmd_file}\n")
        os.replace(tmp, self.cmd_file)
        deadline = time.monotonic() + timeout
        while self.cmd_file.exists():
            assert time.monotonic() < deadline, f"MAVProxy did not run {commands}:\n{self.out()[-3000:]}"
            time.sleep(0.05)
        return since


@pytest.fixture
def sitl(tmp_path, monkeypatch):
    """Vehicle `vid` (autopilot, plant at `speed`, bridge), an API-link listener, then MAVProxy."""
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")  # MAVProxy's output goes to a file and is read live
    started: list = []

    def make(vid: int, speed: str):
        indoor = ["--sensors", "indoor"]  # as tricopter-sitl flies by default (the autopilot on its estimate)
        ps = [Proc(f"ap{vid}", "autopilot.process", ["--vehicle-id", str(vid), *indoor], tmp_path),
              Proc(f"pl{vid}", "plant.process", ["--vehicle-id", str(vid), "--speed", speed, *indoor], tmp_path),
              Proc(f"br{vid}", "gcs_bridge.process", ["--vehicle-id", str(vid), "--tlog", str(tmp_path / "v.tlog")],
                   tmp_path)]
        started.extend(ps)
        listener = Client(14540 + vid)
        started.append(listener)
        hb = listener.recv("HEARTBEAT", 60, cond=lambda m: m.system_status != mavlink.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        mp = MavProxy(tmp_path)
        started.append(mp.proc)
        m = mp.expect(r"Detected vehicle (\d+):(\d+)", 60)
        assert (int(m[1]), int(m[2])) == (vid + 1, 1)
        return mp, listener, ps

    try:
        yield make
    finally:
        for x in started:
            if isinstance(x, Client):
                x.close()
        procs = [x for x in reversed(started) if isinstance(x, Proc)]  # MAVProxy first
        for p in procs:
            p.stop()
        assert not any(p.alive() for p in procs)


def flush(listener: Client) -> None:
    """Forget everything the listener has received so far: what it matches next was sent after this.
    (A listener that has not read for a while also has a full receive buffer, which drops new messages.)"""
    listener.sock.setblocking(False)
    try:
        for _ in range(100000):
            listener.sock.recvfrom(65536)
    except BlockingIOError:
        pass
    finally:
        listener.sock.settimeout(0.2)
    listener.backlog.clear()


def param_read(listener: Client, target: int, name: str):
    flush(listener)  # a receive buffer left full drops the answer
    listener.send(listener.mav.param_request_read_encode(target, 1, name.encode(), -1))
    return listener.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name)


def param_when(listener: Client, target: int, name: str, cond, timeout: float = 5.0):
    """Read a parameter on the API link until cond(PARAM_VALUE) (a set from MAVProxy takes a moment)."""
    deadline = time.monotonic() + timeout
    while True:
        pv = param_read(listener, target, name)
        if (pv is not None and cond(pv)) or time.monotonic() > deadline:
            return pv
        time.sleep(0.1)


def test_mavproxy_connects_and_downloads_and_sets_parameters(sitl):
    vid = 75
    tgt = vid + 1
    mp, listener, ps = sitl(vid, speed="0")
    count = param_read(listener, tgt, "POS_KX").param_count
    # MAVProxy tries MAVFTP (@PARAM/param.pck) first: the bridge NAKs at once, so the parameter protocol
    # follows without MAVProxy's ~10 s FTP timeout
    detected = time.monotonic()
    m = mp.expect(r"Received (\d+) parameters", 15)
    took = time.monotonic() - detected
    print(f"MAVProxy: {m[1]} parameters {took:.1f} s after the first read")
    assert int(m[1]) == count == len(SPECS)
    assert took < 10  # under MAVProxy's FTP timeout: it did not wait for it
    assert "FTP: request timed out" not in mp.out()
    assert f"Mode({custom_mode(FlightMode.IDLE)})" in mp.out()  # MAVProxy shows the PX4 custom_mode number
    since = mp.run("param show POS_KX")
    mp.expect(r"POS_KX\s+100\.0\b", 5, since)

    since = mp.run("param set POS_KX 90")
    assert param_when(listener, tgt, "POS_KX", lambda m: m.param_value != 100.0).param_value == pytest.approx(90.0)
    since = mp.run("param show POS_KX")
    mp.expect(r"POS_KX\s+90\.0\b", 5, since)
    # refused (out of range): the vehicle says why, MAVProxy reports the failed set, the value stays
    since = mp.run("param set POS_KX 1e9")
    mp.expect(r"AP: param POS_KX: .*outside", 5, since)
    mp.expect(r"Failed to set POS_KX", 10, since)
    assert param_read(listener, tgt, "POS_KX").param_value == pytest.approx(90.0)
    # an INT32 parameter: MAVProxy sends the value as REAL32 (C cast), which the bridge accepts. (MAVProxy
    # decodes byte-wise integers only from PX4 autopilots, so it shows the echo as a tiny float and
    # reports the set as failed: not checked here.)
    mp.run("param set COM_OBL_RC_ACT 1")
    pv = param_when(listener, tgt, "COM_OBL_RC_ACT", lambda m: m.param_value != 0.0)
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1
    assert all(p.alive() for p in ps)


def test_mavproxy_arms_takes_off_switches_modes_and_lands(sitl):
    # paced (--speed 1): MAVProxy's heartbeat and this command channel run on wall time, while the autopilot's
    # GCS link-loss failsafe (COM_DL_LOSS_T = 10 s) runs on simulated time
    vid = 76
    mp, listener, ps = sitl(vid, speed="1")

    def heartbeat(cond, timeout):
        return listener.recv("HEARTBEAT", timeout, cond=cond)

    def mode_is(mode):
        return lambda m: m.custom_mode == custom_mode(mode)

    def now(mtype, cond=None):  # a message sent from now on
        flush(listener)
        m = listener.recv(mtype, 10, cond=cond)
        assert m is not None, mtype
        return m

    def at_sim(t_ms: float):  # LOCAL_POSITION_NED at the vehicle's simulated time t_ms, or just after
        return listener.recv("LOCAL_POSITION_NED", 30, cond=lambda m: m.time_boot_ms >= t_ms)

    def run(*commands):  # each waits for a new state after the last one was confirmed
        flush(listener)
        return mp.run(*commands)

    since = run("arm throttle")
    mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 5, since)
    assert heartbeat(lambda m: m.base_mode & ARMED, 15) is not None
    mp.expect(r"\bARMED", 15, since)
    since = run("disarm")
    mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 5, since)
    assert heartbeat(lambda m: not m.base_mode & ARMED, 15) is not None
    mp.expect(r"DISARMED", 15, since)

    # MAVProxy's takeoff sends NAV_TAKEOFF with the height in param7, read as relative (< home altitude)
    since = run("arm throttle", "takeoff 2")
    mp.expect(r"NAV_TAKEOFF: ACCEPTED", 5, since)
    assert heartbeat(mode_is(FlightMode.TAKEOFF), 15) is not None
    assert heartbeat(mode_is(FlightMode.HOLD), 60) is not None  # takeoff complete
    lp = now("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-2.15, abs=0.05)

    land = custom_mode(FlightMode.LAND)
    since = run(f"mode {land}")  # a whole PX4 custom_mode, as MAVProxy displays it
    mp.expect(r"DO_SET_MODE: ACCEPTED", 5, since)
    assert heartbeat(mode_is(FlightMode.LAND), 3) is not None
    mp.expect(rf"Mode\({land}\)", 3, since)
    assert listener.recv("LOCAL_POSITION_NED", 10, cond=lambda m: m.z > -1.9) is not None  # descending
    since = run(f"mode {custom_mode(FlightMode.HOLD)}")  # PX4's AUTO.LOITER: stops the descent
    mp.expect(r"DO_SET_MODE: ACCEPTED", 5, since)
    hold = heartbeat(mode_is(FlightMode.HOLD), 15)
    assert hold is not None
    assert now("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    t_hold = now("LOCAL_POSITION_NED").time_boot_ms
    first = at_sim(t_hold + 1500)  # braked by then (simulated time), and still 1 s later
    later = at_sim(t_hold + 2500)
    assert first is not None and later is not None
    assert later.z == pytest.approx(first.z, abs=0.05) and first.z < -0.5  # held on the way down
    since = run(f"mode {land}")
    assert heartbeat(mode_is(FlightMode.LAND), 3) is not None
    assert heartbeat(lambda m: not m.base_mode & ARMED, 90) is not None  # touchdown: the autopilot disarms
    mp.expect(r"DISARMED", 15, since)
    assert now("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert all(p.alive() for p in ps)
