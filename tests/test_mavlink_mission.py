"""The mission microservice of the bridge, against the real processes, with a pymavlink client.

Upload, download (INT and legacy), clear, set current, refusals with their MAV_MISSION_RESULT,
and a mission flown in MISSION mode with MISSION_CURRENT / MISSION_ITEM_REACHED.
Vehicle ids 80-89.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from tests.procs import Proc
from tests.test_mavlink import Client
from tricopter_common.params import HomePosition

HOME = HomePosition()
A = mavlink


class DevClient(Client):
    """The test client, in the development dialect (the bridge's)."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190) -> None:
        super().__init__(port, sysid, compid)
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True

    def upload(self, target: int, items: list, mission_type: int = 0, timeout: float = 10.0):
        """Answer the vehicle's requests with `items` (MISSION_ITEM_INT messages); the final MISSION_ACK."""
        self.send(self.mav.mission_count_encode(target, 1, len(items), mission_type))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 2.0)
            if m is None or m.get_type() == "MISSION_ACK":
                return m
            self.send(items[m.seq])
        return None

    def download(self, target: int, legacy: bool = False, mission_type: int = 0):
        self.send(self.mav.mission_request_list_encode(target, 1, mission_type))
        cnt = self.recv("MISSION_COUNT", 3.0)
        assert cnt is not None
        out = []
        for seq in range(cnt.count):
            enc = self.mav.mission_request_encode if legacy else self.mav.mission_request_int_encode
            self.send(enc(target, 1, seq, mission_type))
            it = self.recv("MISSION_ITEM" if legacy else "MISSION_ITEM_INT", 3.0, cond=lambda m, s=seq: m.seq == s)
            assert it is not None, f"no item {seq}"
            out.append(it)
        self.send(self.mav.mission_ack_encode(target, 1, A.MAV_MISSION_ACCEPTED, mission_type))
        return out


def wp(c: DevClient, target: int, seq: int, east_m: float, north_m: float, rel_alt_m: float, hold_s: float = 0.0,
       accept_m: float = 0.3, yaw_deg: float = math.nan, command: int = A.MAV_CMD_NAV_WAYPOINT,
       frame: int = A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat, lon, _ = ned.local_enu_to_global((east_m, north_m, 0.0), HOME)
    return c.mav.mission_item_int_encode(target, 1, seq, frame, command, 0, 1, hold_s, accept_m, 0.0, yaw_deg,
                                         int(round(lat * 1e7)), int(round(lon * 1e7)), rel_alt_m)


@pytest.fixture
def sitl(tmp_path):
    started = []

    def make(vid: int, speed: str = "0", bridge_args=()):
        ps = [Proc(f"ap{vid}", "autopilot.process", ["--vehicle-id", str(vid)], tmp_path),
              Proc(f"pl{vid}", "plant.process", ["--vehicle-id", str(vid), "--speed", speed], tmp_path),
              Proc(f"br{vid}", "gcs_bridge.process", ["--vehicle-id", str(vid), *bridge_args], tmp_path)]
        started.extend(ps)
        c = DevClient(14540 + vid)
        started.append(c)
        hb = c.recv("HEARTBEAT", 60, cond=lambda m: m.system_status != A.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        c.drain()
        return c, ps

    yield make
    for x in started:
        if isinstance(x, DevClient):
            x.close()
    for x in started:
        if isinstance(x, Proc):
            x.stop()
            assert not x.alive()


def test_upload_download_and_fly_a_mission(sitl):
    c, ps = sitl(80)
    sysid = 81
    items = [wp(c, sysid, 0, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_TAKEOFF),
             wp(c, sysid, 1, 2.0, 0.0, 2.0, hold_s=0.5),
             wp(c, sysid, 2, 2.0, 2.0, 3.0, yaw_deg=90.0),
             wp(c, sysid, 3, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_LAND)]
    ack = c.upload(sysid, items)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED, (ack, [m.text for m in c.backlog if m.get_type() == "STATUSTEXT"])
    got = c.download(sysid)
    assert [(g.command, g.x, g.y, g.z) for g in got] == [(i.command, i.x, i.y, i.z) for i in items]
    legacy = c.download(sysid, legacy=True)
    assert abs(legacy[1].x - items[1].x * 1e-7) < 1e-5  # float32 degrees
    cur = c.recv("MISSION_CURRENT", 3.0)
    assert cur is not None and cur.total == 4 and cur.mission_state == A.MISSION_STATE_NOT_STARTED
    assert c.command(sysid, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    assert c.command(sysid, A.MAV_CMD_MISSION_START, 0, 3).result == A.MAV_RESULT_ACCEPTED
    reached = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(reached) < 4:
        m = c.recv("MISSION_ITEM_REACHED", 5.0)
        if m is not None:
            reached.append(m.seq)
    assert reached == [0, 1, 2, 3], reached
    cur = c.recv("MISSION_CURRENT", 3.0, cond=lambda m: m.mission_state == A.MISSION_STATE_COMPLETE)
    assert cur is not None
    hb = c.recv("HEARTBEAT", 5.0, cond=lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, "not disarmed after the landing item"
