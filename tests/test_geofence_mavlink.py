"""The geofence and the lists as a MAVSDK user meets them (vehicles 76 and 77, the real processes on
the indoor sensors, MAVSDK on UDP): MAVSDK-Python's geofence example's polygon around home (and an
exclusion circle) uploads and downloads; a goto beyond it is refused with the reason; offboard
velocity east (the offboard example) breaches it and GF_ACTION's default, hold, stops the vehicle at
it, FENCE_STATUS saying so; landed where an exclusion circle is then uploaded, arming is refused
(PX4's pre-arm check). The other GF_ACTIONs, in one process: test_geofence_flight.py. Then a
QGroundControl .plan with a mission, a fence and rally points: what MAVSDK's import uploads downloads
the same, also after the bridge alone restarts and after every process does (the autopilot keeps
them in the vehicle's data directory)."""

from __future__ import annotations

import json
import math
import struct
import threading
from pathlib import Path

import pytest
from mavsdk.plugins.action import ActionError
from mavsdk.plugins.geofence import Circle, FenceType, Geofence, GeofenceData, Point, Polygon
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode as SdkMode
from pymavlink.dialects.v20 import development as A

from gcs_bridge import ned
from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient
from tests.procs import Proc
from tests.test_mavsdk import HOME, Drone, _fields, sitl, until  # noqa: F401  (sitl: the fixture)
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition

VID = 76
D_DEG = 0.0001  # the example's half-width: ~11.1 m north, ~7.5 m east at the home latitude


def polygon_around(lat: float, lon: float) -> Polygon:
    """MAVSDK-Python's examples/geofence.py polygon, as it builds it."""
    p1 = Point(lat - D_DEG, lon - D_DEG)
    p2 = Point(lat + D_DEG, lon - D_DEG)
    p3 = Point(lat + D_DEG, lon + D_DEG)
    p4 = Point(lat - D_DEG, lon + D_DEG)
    return Polygon([p1, p2, p3, p4], FenceType.INCLUSION)


def points(data: GeofenceData) -> list:
    return [[(round(p.latitude_deg, 7), round(p.longitude_deg, 7)) for p in poly.points] for poly in data.polygons] + \
        [(round(c.point.latitude_deg, 7), round(c.point.longitude_deg, 7), round(c.radius, 3)) for c in data.circles]


def test_upload_download_goto_refused_breach_holds_and_arming_refused_outside(sitl):
    d, ps = sitl(VID)
    fence = Geofence(d.system)
    statuses: list[dict] = []
    lock = threading.Lock()

    def on_fence(m, _ud):
        with lock:
            statuses.append(json.loads(m.fields_json))

    d.direct.subscribe_message("FENCE_STATUS", on_fence)
    home = d.telemetry.home()
    assert math.isfinite(home.latitude_deg)
    east_edge_m = ned.global_to_local_enu(home.latitude_deg, home.longitude_deg + D_DEG, HOME[2],
                                          HomePosition(*HOME))[0]  # the polygon's east side, ~7.5 m
    poly = polygon_around(home.latitude_deg, home.longitude_deg)
    lat_c, lon_c, _ = ned.local_enu_to_global((-4.0, 6.0, 0.0), HomePosition(*HOME))  # 4 m west, 6 m north
    data = GeofenceData([poly], [Circle(Point(lat_c, lon_c), 1.5, FenceType.EXCLUSION)])
    fence.upload_geofence(data)
    assert points(fence.download_geofence()) == points(data)
    assert until(lambda: any(s["breach_status"] == 0 for s in statuses), 10), statuses  # streamed, inside

    # up, then a goto 3 m beyond the east side: refused, with the reason
    assert until(lambda: d.telemetry.health().is_armable, 30)
    d.action.set_takeoff_altitude(2.0)
    d.action.arm()
    d.action.takeoff()
    assert until(lambda: d.telemetry.flight_mode() == SdkMode.HOLD and d.telemetry.in_air(), 60), sitl.logs()
    lat, lon, alt = ned.local_enu_to_global((east_edge_m + 3.0, 0.0, 2.0), HomePosition(*HOME))
    with pytest.raises(ActionError):
        d.action.goto_location(lat, lon, alt, math.nan)
    assert until(lambda: any("outside the geofence" in t for t in d.texts), 5), d.texts[-5:]

    # offboard east at 1 m/s (MAVSDK's offboard_velocity_ned example): the breach holds at the fence
    d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    d.offboard.start()
    d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))
    assert until(lambda: d.telemetry.flight_mode() == SdkMode.OFFBOARD, 10), d.texts[-5:]
    assert until(lambda: any(t.startswith("failsafe: geofence breached") and t.endswith(": hold") for t in d.texts),
                 60), (d.texts[-5:], sitl.logs())
    assert until(lambda: d.telemetry.flight_mode() == SdkMode.HOLD, 5), d.telemetry.flight_mode()
    assert until(lambda: math.hypot(*(lambda v: (v.north_m_s, v.east_m_s))(d.telemetry.velocity_ned())) < 0.05,
                 60), d.telemetry.velocity_ned()
    east = d.telemetry.position_velocity_ned().position.east_m
    print(f"breach hold: stopped {east:.3f} m east, the fence at {east_edge_m:.3f} m")
    assert east_edge_m - 0.6 < east < east_edge_m + 0.2, (east, east_edge_m)  # stopped at the fence
    with lock:
        got = [s for s in statuses if s["breach_count"] >= 1]
    assert got and got[-1]["breach_type"] == 3 and got[-1]["breach_time"] > 0, statuses[-3:]  # BOUNDARY

    # landed there; an exclusion circle around the vehicle (home stays outside it): arming is refused
    d.action.land()
    assert until(lambda: not d.telemetry.armed(), 90), sitl.logs()
    lat_v, lon_v, _ = ned.local_enu_to_global((east - 0.5, 0.0, 0.0), HomePosition(*HOME))
    fence.upload_geofence(GeofenceData([poly], [Circle(Point(lat_v, lon_v), 1.5, FenceType.EXCLUSION)]))
    n = len(d.texts)
    with pytest.raises(ActionError):
        d.action.arm()
    assert until(lambda: any("vehicle outside the geofence" in t for t in d.texts[n:]), 5), d.texts[-5:]
    fence.clear_geofence()
    assert points(fence.download_geofence()) == []
    d.action.arm()  # no fence: armable again
    assert until(d.telemetry.armed, 15)
    d.action.disarm()
    assert all(p.alive() for p in ps)


def qgc_plan(path: Path) -> Path:
    """A QGroundControl .plan as its plan editor saves it: a takeoff and a waypoint, an inclusion polygon
    and an exclusion circle, two rally points (positions east, north [m] from home)."""
    home = HomePosition(*HOME)

    def geo(e, n):
        lat, lon, _ = ned.local_enu_to_global((e, n, 0.0), home)
        return [lat, lon]

    def item(seq, cmd, pos):
        return {"AMSLAltAboveTerrain": None, "Altitude": pos[2], "AltitudeMode": 1, "autoContinue": True,
                "command": cmd, "doJumpId": seq + 1, "frame": 3, "params": [0, 0, 0, None, *geo(*pos[:2]), pos[2]],
                "type": "SimpleItem"}

    doc = {"fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
           "geoFence": {"version": 2,
                        "polygons": [{"inclusion": True, "version": 1,
                                      "polygon": [geo(-20, -20), geo(20, -20), geo(20, 20), geo(-20, 20)]}],
                        "circles": [{"inclusion": False, "version": 1,
                                     "circle": {"center": geo(-10, 10), "radius": 3.0}}]},
           "mission": {"cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                       "plannedHomePosition": [HOME[0], HOME[1], HOME[2]], "vehicleType": 2, "version": 2,
                       "items": [item(0, 22, (0.0, 0.0, 3.0)), item(1, 16, (4.0, 2.0, 3.0))]},
           "rallyPoints": {"points": [[*geo(6, 0), 3.0], [*geo(-12, 0), 3.0]], "version": 2}}
    path.write_text(json.dumps(doc))
    return path


def downloads(d: Drone) -> tuple[list, list, list]:
    raw = MissionRaw(d.system)
    return ([_fields(m) for m in raw.download_mission()], [_fields(m) for m in raw.download_geofence()],
            [_fields(m) for m in raw.download_rallypoints()])


def test_a_plan_s_mission_fence_and_rally_points_download_the_same_after_restarts(sitl, tmp_path):
    d, ps = sitl(77)
    raw = MissionRaw(d.system)
    imported = raw.import_qgroundcontrol_mission(str(qgc_plan(tmp_path / "lab.plan")))
    assert (len(imported.mission_items), len(imported.geofence_items), len(imported.rally_items)) == (2, 5, 2)
    raw.upload_mission(imported.mission_items)
    raw.upload_geofence(imported.geofence_items)
    raw.upload_rally_points(imported.rally_items)
    sent = ([_fields(m) for m in imported.mission_items], [_fields(m) for m in imported.geofence_items],
            [_fields(m) for m in imported.rally_items])
    assert downloads(d) == sent
    # the bridge alone restarts: it takes the lists from the autopilot
    d.close()
    ps[2].stop()
    bridge = Proc("br77b", "gcs_bridge.process", ["--vehicle-id", "77", "--count", "1", "--tlog",
                                                 str(tmp_path / "b.tlog"), "--log-root", str(tmp_path / "ulog")],
                  tmp_path)
    ps.append(bridge)
    d2 = Drone(77)
    try:
        assert until(lambda: math.isfinite(d2.telemetry.position().latitude_deg), 60), sitl.logs()
        assert downloads(d2) == sent
    finally:
        d2.close()
    # every process restarts: the autopilot restores them from the vehicle's data directory
    for p in ps:
        p.stop()
    d3, _ = sitl(77)
    assert downloads(d3) == sent


# --- pymavlink: a breach of each GF_ACTION the MAVSDK test above does not take ---------------------------

PVID = 78
PTGT = PVID + 1
VEL_ONLY = 0b0000_1111_1100_0111  # SET_POSITION_TARGET_LOCAL_NED: velocity only


def _param(c, name: str, value: float, is_int: bool = True) -> None:
    v = struct.unpack("<f", struct.pack("<i", int(value)))[0] if is_int else float(value)
    c.send(c.mav.param_set_encode(PTGT, 1, name.encode(), v, A.MAV_PARAM_TYPE_INT32 if is_int else
                                  A.MAV_PARAM_TYPE_REAL32))
    assert c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name and m.param_value == v) is not None, name


def _mode(m, mode) -> bool:
    return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == custom_mode(mode)


def _east_until(c, done, what: str) -> None:
    """Offboard velocity east at 1 m/s, 20 Hz on the vehicle's ATTITUDE stream, until done(msg) for a
    message received from now on (bounded: 60 s of simulated time)."""
    c.backlog.clear()
    for _ in range(1200):
        c.send(c.mav.set_position_target_local_ned_encode(0, PTGT, 1, A.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                                                          0.0, 1.0, 0.0, 0, 0, 0, 0, 0))
        if c.recv_next("ATTITUDE", 5) is None:
            break
        if any(done(m) for m in c.backlog):
            return
        if not any(_mode(m, FlightMode.OFFBOARD) for m in c.backlog[-50:]):
            c.send(c.mav.command_long_encode(PTGT, 1, A.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
        c.backlog = [m for m in c.backlog if m.get_type() in ("STATUSTEXT", "HEARTBEAT")][-500:]
    raise AssertionError(f"no {what}: {c.texts()[-6:]}")


@pytest.fixture
def px_vehicle(tmp_path):
    sens = ["--sensors", "indoor"]
    ps = [Proc("ap", "autopilot.process", ["--vehicle-id", str(PVID), *sens], tmp_path),
          Proc("pl", "plant.process", ["--vehicle-id", str(PVID), "--speed", "0", *sens], tmp_path),
          Proc("br", "gcs_bridge.process", ["--vehicle-id", str(PVID)], tmp_path)]
    c = DevClient(14540 + PVID)
    try:
        hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.system_status != A.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        yield c, ps
    finally:
        c.close()
        for p in ps:
            p.stop()
            assert not p.alive()


def test_pymavlink_a_breach_warns_returns_or_lands_as_gf_action_says(px_vehicle):
    """GF_MAX_HOR_DIST 4 m. GF_ACTION 1: the warning only, offboard flies on past it, then back inside
    (a reposition home; "back inside"); 3: RETURN, home, landed and disarmed; 5 (after a new takeoff):
    LAND where it is, disarmed outside home. Each breach is told once."""
    c, ps = px_vehicle
    _param(c, "GF_MAX_HOR_DIST", 4.0, is_int=False)
    _param(c, "GF_ACTION", 1)

    def up() -> None:
        ack = c.command(PTGT, A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, (ack, c.texts()[-5:])
        ack = c.command(PTGT, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME[2] + 2.0)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
        assert c.recv("HEARTBEAT", 90, cond=lambda m: _mode(m, FlightMode.HOLD)) is not None

    def breached(m) -> bool:  # a whole text: one of up to 50 bytes, or a long one's last chunk (joined)
        return m.get_type() == "STATUSTEXT" and "geofence breached" in m.text and \
            (not m.id or len(m.text.encode()) > 50)

    up()
    _east_until(c, breached, "warning")
    warn = [m.text for m in c.backlog if breached(m)]
    assert len(warn) == 1 and not warn[0].startswith("failsafe"), warn
    # on past the fence (the warning's action is only that), then home: back inside
    _east_until(c, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.y > 5.0, "flight past the fence")
    lat, lon, alt = ned.local_enu_to_global((0.0, 0.0, 2.15), HomePosition(*HOME))
    ack = c.command(PTGT, A.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, float(lat), float(lon), float(alt))
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, (ack, c.texts()[-5:])
    assert c.text("geofence: back inside", 60) is not None, c.texts()[-5:]

    _param(c, "GF_ACTION", 3)  # return: home, land, disarm
    _east_until(c, breached, "breach")
    assert c.recv("HEARTBEAT", 10, cond=lambda m: _mode(m, FlightMode.RETURN)) is not None, c.texts()[-5:]
    hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.get_srcComponent() == 1
                and not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, c.texts()[-5:]
    lp = c.recv_next("LOCAL_POSITION_NED", 5)  # now, on the ground (not an older one received)
    assert lp is not None and math.hypot(lp.x, lp.y) < 0.5, lp  # landed at home

    _param(c, "GF_ACTION", 5)  # land where it is
    up()
    _east_until(c, breached, "breach")
    assert c.recv("HEARTBEAT", 10, cond=lambda m: _mode(m, FlightMode.LAND)) is not None, c.texts()[-5:]
    hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.get_srcComponent() == 1
                and not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, c.texts()[-5:]
    lp = c.recv_next("LOCAL_POSITION_NED", 5)  # now, on the ground (not an older one received)
    assert lp is not None and 3.0 < lp.y < 4.2, lp  # down near the fence, not at home
    assert all(p.alive() for p in ps)
