"""The mission microservice of the bridge, against the real processes, with a pymavlink client.

Upload, download (INT and legacy), clear, set current, refusals with their MAV_MISSION_RESULT,
timeouts, concurrent clients, and missions flown in MISSION mode with MISSION_CURRENT /
MISSION_ITEM_REACHED (https://mavlink.io/en/services/mission.html).
Vehicle ids 80-89 (GCS-link ports 24680-24689 where a second client is needed).
"""

from __future__ import annotations

import collections
import math
import time

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from tests.mavlink_client import DevClient, SimClock, sitl  # noqa: F401  (the fixture)
from tricopter_common.params import HomePosition

HOME = HomePosition()
A = mavlink
MISSION, FENCE, RALLY = A.MAV_MISSION_TYPE_MISSION, A.MAV_MISSION_TYPE_FENCE, A.MAV_MISSION_TYPE_RALLY


def wp(c: DevClient, target: int, seq: int, east_m: float, north_m: float, rel_alt_m: float, hold_s: float = 0.0,
       accept_m: float = 0.3, yaw_deg: float = math.nan, command: int = A.MAV_CMD_NAV_WAYPOINT,
       frame: int = A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat, lon, _ = ned.local_enu_to_global((east_m, north_m, 0.0), HOME)
    return c.mav.mission_item_int_encode(target, 1, seq, frame, command, 0, 1, hold_s, accept_m, 0.0, yaw_deg,
                                         int(round(lat * 1e7)), int(round(lon * 1e7)), rel_alt_m)


def item(c: DevClient, target: int, seq: int, command: int, p=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0,
         z: float = 0.0, frame: int = A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mission_type: int = MISSION):
    return c.mav.mission_item_int_encode(target, 1, seq, frame, command, 0, 1, *p, x, y, z, mission_type)


def square(c: DevClient, target: int) -> list:
    """A small four-item mission (takeoff, two waypoints, land), for the protocol tests."""
    return [wp(c, target, 0, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_TAKEOFF),
            wp(c, target, 1, 2.0, 0.0, 2.0, hold_s=0.5),
            wp(c, target, 2, 2.0, 2.0, 3.0, yaw_deg=90.0),
            wp(c, target, 3, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_LAND)]


def same_items(got: list, sent: list) -> bool:
    key = lambda m: (m.seq, m.frame, m.command, m.autocontinue, m.x, m.y, m.z)  # noqa: E731
    return [key(g) for g in got] == [key(s) for s in sent]


def test_upload_download_and_fly_a_mission(sitl):
    c, ps = sitl(80)
    sysid = 81
    items = square(c, sysid)
    ack = c.upload(sysid, items)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED, (ack, c.texts())
    c.send(items[-1])  # as a client that missed the final ACK resends the last item: the ACK again
    again = c.recv("MISSION_ACK", 3)
    assert again is not None and again.type == A.MAV_MISSION_ACCEPTED
    got = c.download(sysid)
    assert [(g.command, g.x, g.y, g.z) for g in got] == [(i.command, i.x, i.y, i.z) for i in items]
    legacy = c.download(sysid, legacy=True)
    assert abs(legacy[1].x - items[1].x * 1e-7) < 1e-5  # float32 degrees
    cur = c.recv("MISSION_CURRENT", 10.0, cond=lambda m: m.total == 4)
    assert cur is not None and cur.mission_state == A.MISSION_STATE_NOT_STARTED
    assert c.command(sysid, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    assert c.command(sysid, A.MAV_CMD_MISSION_START, 0, 3).result == A.MAV_RESULT_ACCEPTED
    reached = []
    deadline = time.monotonic() + 600  # ~20 s of simulated time: generous for a slow machine
    while time.monotonic() < deadline and len(reached) < 4:
        m = c.recv("MISSION_ITEM_REACHED", 30.0)
        if m is not None:
            reached.append(m.seq)
    assert reached == [0, 1, 2, 3], reached
    cur = c.recv("MISSION_CURRENT", 3.0, cond=lambda m: m.mission_state == A.MISSION_STATE_COMPLETE)
    assert cur is not None
    hb = c.recv("HEARTBEAT", 5.0, cond=lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, "not disarmed after the landing item"


def test_legacy_items_clear_all_and_fence_rally(sitl):
    c, ps = sitl(81)
    sysid = 82
    # an upload answered with legacy MISSION_ITEM (float degrees) to the vehicle's MISSION_REQUEST_INT
    ints = square(c, sysid)
    legacy = [c.mav.mission_item_encode(sysid, 1, i.seq, A.MAV_FRAME_GLOBAL_RELATIVE_ALT, i.command, 0, 1,
                                        i.param1, i.param2, i.param3, i.param4, i.x * 1e-7, i.y * 1e-7, i.z)
              for i in ints]
    ack = c.upload(sysid, legacy)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED, (ack, c.texts())
    got = c.download(sysid)
    assert len(got) == 4 and [g.command for g in got] == [i.command for i in ints]
    # float32 degrees: a resolution of ~4e-6 deg (~0.4 m) at this latitude
    assert all(abs(g.x - i.x) <= 50 and abs(g.y - i.y) <= 50 for g, i in zip(got, ints, strict=True)), \
        [(g.x, i.x, g.y, i.y) for g, i in zip(got, ints, strict=True)]
    assert c.recv("MISSION_CURRENT", 10.0, cond=lambda m: m.total == 4) is not None
    # FENCE and RALLY: empty lists, and refused items (a circle of radius 0; a circle in a rally list);
    # the mission is untouched by them
    for mt, code in ((FENCE, A.MAV_MISSION_INVALID_PARAM1), (RALLY, A.MAV_MISSION_UNSUPPORTED)):
        ack = c.upload(sysid, [], mission_type=mt)
        assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED and ack.mission_type == mt
        ack = c.upload(sysid, [item(c, sysid, 0, A.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mission_type=mt)],
                       mission_type=mt)
        assert ack is not None and ack.type == code and ack.mission_type == mt
        assert c.download(sysid, mission_type=mt) == []
        c.send(c.mav.mission_clear_all_encode(sysid, 1, mt))
        ack = c.recv("MISSION_ACK", 3.0)
        assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED and ack.mission_type == mt
    assert same_items(c.download(sysid), [g for g in got])
    # MISSION_CLEAR_ALL: the list is empty, MISSION_CURRENT says no mission
    c.send(c.mav.mission_clear_all_encode(sysid, 1, MISSION))
    ack = c.recv("MISSION_ACK", 5.0)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED
    assert c.download(sysid) == []
    cur = c.recv("MISSION_CURRENT", 3.0, cond=lambda m: m.mission_state == A.MISSION_STATE_NO_MISSION)
    assert cur is not None and cur.total == 0xFFFF, cur  # the spec's "no mission"
    # an upload of count 0 clears too
    assert c.upload(sysid, ints).type == A.MAV_MISSION_ACCEPTED
    assert len(c.download(sysid)) == 4
    ack = c.upload(sysid, [])
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED
    assert c.download(sysid) == []
    # MISSION_CLEAR_ALL of MAV_MISSION_TYPE_ALL clears the mission as well
    assert c.upload(sysid, ints).type == A.MAV_MISSION_ACCEPTED
    c.send(c.mav.mission_clear_all_encode(sysid, 1, A.MAV_MISSION_TYPE_ALL))
    ack = c.recv("MISSION_ACK", 5.0)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED and ack.mission_type == A.MAV_MISSION_TYPE_ALL
    assert c.download(sysid) == []


def test_set_current_by_message_and_by_command(sitl):
    """MISSION_SET_CURRENT and MAV_CMD_DO_SET_MISSION_CURRENT: MISSION_CURRENT is emitted with the new
    item whether or not it changed; an item out of range (or no mission) is FAILED (the spec's result
    for this command) with a STATUSTEXT saying why."""
    c, ps = sitl(82)
    sysid = 83
    items = square(c, sysid)
    # nothing to set before a mission exists
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert ack is not None and ack.result == A.MAV_RESULT_FAILED
    assert c.text("no mission") is not None
    assert c.upload(sysid, items).type == A.MAV_MISSION_ACCEPTED
    # no MISSION_CURRENT stream for now: every one below is the answer to a set-current
    mc = A.MAVLINK_MSG_ID_MISSION_CURRENT
    assert c.command(sysid, A.MAV_CMD_SET_MESSAGE_INTERVAL, mc, -1).result == A.MAV_RESULT_ACCEPTED
    c.send(c.mav.mission_set_current_encode(sysid, 1, 2))
    cur = c.recv("MISSION_CURRENT", 3.0, cond=lambda m: m.seq == 2)
    assert cur is not None and cur.total == 4
    assert [g.current for g in c.download(sysid)] == [0, 0, 1, 0]  # the download marks the current item
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    assert c.recv("MISSION_CURRENT", 3.0, cond=lambda m: m.seq == 1) is not None
    # the same item again, and -1 (the current item: a reset): accepted, MISSION_CURRENT all the same
    for again in (1, -1):
        c.backlog.clear()
        ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, again)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
        cur = c.recv("MISSION_CURRENT", 2.0)
        assert cur is not None and cur.seq == 1, again
    c.backlog.clear()
    c.send(c.mav.mission_set_current_encode(sysid, 1, 1))
    cur = c.recv("MISSION_CURRENT", 2.0)  # though unchanged
    assert cur is not None and cur.seq == 1
    # out of range: refused, with the reason; the current item stays
    c.backlog.clear()
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, 9)
    assert ack is not None and ack.result == A.MAV_RESULT_FAILED
    assert c.text("outside") is not None
    assert c.recv("MISSION_CURRENT", 3.0).seq == 1
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, -2)
    assert ack is not None and ack.result == A.MAV_RESULT_FAILED
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, math.nan)
    assert ack is not None and ack.result == A.MAV_RESULT_DENIED
    c.backlog.clear()
    c.send(c.mav.mission_set_current_encode(sysid, 1, 9))
    assert c.text("outside") is not None
    cur = c.recv("MISSION_CURRENT", 3.0)
    assert cur is not None and cur.seq == 1
    # addressed to another system: ignored (the stream back on says what is current)
    assert c.command(sysid, A.MAV_CMD_SET_MESSAGE_INTERVAL, mc, 0).result == A.MAV_RESULT_ACCEPTED
    c.send(c.mav.mission_set_current_encode(99, 1, 3))
    ack = c.command(99, A.MAV_CMD_DO_SET_MISSION_CURRENT, 3, timeout=1.0)
    assert ack is None
    c.backlog.clear()
    got = SimClock(c).collect("MISSION_CURRENT", 2.5)  # streamed at 1 Hz of simulated time
    assert len(got) >= 2 and all(m.seq == 1 for m in got), [m.seq for m in got]
    assert c.command(sysid, A.MAV_CMD_DO_SET_MISSION_CURRENT, 3).result == A.MAV_RESULT_ACCEPTED
    assert [g.current for g in c.download(sysid)] == [0, 0, 0, 1]


def test_refused_items_leave_the_mission_unchanged(sitl):
    c, ps = sitl(83)
    sysid = 84
    good = square(c, sysid)
    # at once after start-up (the parameters may not have reached the bridge): still checked
    ack = c.upload(sysid, [good[0], wp(c, sysid, 1, 2000.0, 0.0, 2.0)])
    assert ack is not None and ack.type == A.MAV_MISSION_INVALID_PARAM5_X, ack
    assert c.upload(sysid, good).type == A.MAV_MISSION_ACCEPTED
    lat, lon = good[1].x, good[1].y
    WPT, TKO, SPD = A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_DO_CHANGE_SPEED
    inf, nan = math.inf, math.nan
    cases = [  # (the second item, the expected MAV_MISSION_RESULT)
        (item(c, sysid, 1, A.MAV_CMD_DO_DIGICAM_CONTROL), A.MAV_MISSION_UNSUPPORTED),
        (item(c, sysid, 1, WPT, x=lat, y=lon, z=2.0, frame=A.MAV_FRAME_BODY_FRD), A.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(c, sysid, 1, WPT, x=lat, y=lon, z=2.0, frame=A.MAV_FRAME_MISSION), A.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(c, sysid, 1, WPT, p=(inf, 0, 0, 0), x=lat, y=lon, z=2.0), A.MAV_MISSION_INVALID_PARAM1),
        (item(c, sysid, 1, WPT, p=(-5.0, 0, 0, 0), x=lat, y=lon, z=2.0), A.MAV_MISSION_INVALID_PARAM1),
        (item(c, sysid, 1, WPT, p=(0, -1.0, 0, 0), x=lat, y=lon, z=2.0), A.MAV_MISSION_INVALID_PARAM2),
        (item(c, sysid, 1, WPT, p=(0, 0, 0, -inf), x=lat, y=lon, z=2.0), A.MAV_MISSION_INVALID_PARAM4),
        (item(c, sysid, 1, WPT, x=95 * 10**7, y=lon, z=2.0), A.MAV_MISSION_INVALID_PARAM5_X),
        (item(c, sysid, 1, WPT, x=lat, y=-181 * 10**7, z=2.0), A.MAV_MISSION_INVALID_PARAM6_Y),
        (item(c, sysid, 1, WPT, x=lat, y=lon, z=inf), A.MAV_MISSION_INVALID_PARAM7),
        (item(c, sysid, 1, TKO, z=nan), A.MAV_MISSION_INVALID_PARAM7),
        (item(c, sysid, 1, SPD, p=(1, -3.0, -1, 0), frame=A.MAV_FRAME_MISSION), A.MAV_MISSION_INVALID_PARAM2),
        (wp(c, sysid, 1, 2000.0, 0.0, 2.0), A.MAV_MISSION_INVALID_PARAM5_X),  # beyond SP_POS_MAX (1000 m)
        (c.mav.mission_item_encode(sysid, 1, 1, A.MAV_FRAME_GLOBAL_RELATIVE_ALT, WPT, 0, 1, 0, 0, 0, 0, nan, 8.5, 2.0),
         A.MAV_MISSION_INVALID_PARAM5_X),  # legacy MISSION_ITEM, NaN latitude
    ]
    for second, code in cases:
        ack = c.upload(sysid, [good[0], second, good[2]])
        assert ack is not None and ack.type == code, (second, ack)
        assert c.text("mission item 1") is not None, (second, c.texts())
    # SP_POS_MAX is the live parameter: lower it and a 100 m waypoint is refused
    c.send(c.mav.param_set_encode(sysid, 1, b"SP_POS_MAX", 50.0, A.MAV_PARAM_TYPE_REAL32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "SP_POS_MAX" and m.param_value == 50.0)
    assert pv is not None
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3:  # the bridge takes the new value from the parameter stream
        ack = c.upload(sysid, [good[0], wp(c, sysid, 1, 100.0, 0.0, 2.0)])
        if ack is not None and ack.type == A.MAV_MISSION_INVALID_PARAM5_X:
            break
    assert ack is not None and ack.type == A.MAV_MISSION_INVALID_PARAM5_X, ack
    assert c.upload(sysid, [good[0], wp(c, sysid, 1, 40.0, 0.0, 2.0)]).type == A.MAV_MISSION_ACCEPTED
    assert c.upload(sysid, good).type == A.MAV_MISSION_ACCEPTED
    # too many items
    c.send(c.mav.mission_count_encode(sysid, 1, 1001, MISSION))
    ack = c.recv("MISSION_ACK", 3.0)
    assert ack is not None and ack.type == A.MAV_MISSION_NO_SPACE
    # the mission in force is the last accepted one, whole
    assert same_items(c.download(sysid), good)
    assert all(p.alive() for p in ps)


def test_abandoned_and_cancelled_uploads(sitl):
    c, ps = sitl(84)
    sysid = 85
    good = square(c, sysid)
    assert c.upload(sysid, good).type == A.MAV_MISSION_ACCEPTED
    # the client answers item 0 and then stops: the vehicle asks again, then cancels
    c.send(c.mav.mission_count_encode(sysid, 1, 3, MISSION))
    r = c.recv("MISSION_REQUEST_INT", 3.0)
    assert r is not None and r.seq == 0 and r.target_system == 245 and r.target_component == 190
    c.send(good[0])
    t0 = time.monotonic()
    asked = 0
    ack = None
    while time.monotonic() - t0 < 8:
        m = c.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            ack = m
            break
        assert m.seq == 1
        asked += 1
    assert ack is not None and ack.type == A.MAV_MISSION_OPERATION_CANCELLED, ack
    assert time.monotonic() - t0 < 8.0  # it did cancel (0.5 s x 5 of wall-clock retries, plus the loop under load)
    assert asked >= 3, asked  # re-requested before giving up
    assert c.text("timed out") is not None
    assert same_items(c.download(sysid), good)  # the mission in force is untouched
    # a later upload works
    two = [good[0], wp(c, sysid, 1, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_LAND)]
    assert c.upload(sysid, two).type == A.MAV_MISSION_ACCEPTED
    assert same_items(c.download(sysid), two)
    # the client cancels its own upload (MISSION_ACK OPERATION_CANCELLED): the vehicle stops asking
    c.send(c.mav.mission_count_encode(sysid, 1, 3, MISSION))
    assert c.recv("MISSION_REQUEST_INT", 3.0, cond=lambda m: m.seq == 0) is not None
    c.send(c.mav.mission_ack_encode(sysid, 1, A.MAV_MISSION_OPERATION_CANCELLED, MISSION))
    # a request resent (0.5 s wall-clock retries) before the bridge read the cancel may still be on its
    # way (a busy machine delays that read); then 1.5 s, three retry periods, without one
    c.recv("NONE", 2.0)
    c.backlog.clear()
    assert c.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 1.5) is None
    assert same_items(c.download(sysid), two)


def test_second_client_sequence_errors_and_wrong_target(sitl):
    c, ps, g = sitl(85, gcs_port=24685)
    sysid = 86
    good = square(c, sysid)
    # the API client starts an upload; a ground station on the GCS link is refused meanwhile
    c.send(c.mav.mission_count_encode(sysid, 1, 4, MISSION))
    r = c.recv("MISSION_REQUEST_INT", 3.0)
    assert r is not None and r.seq == 0
    g.send(g.mav.mission_count_encode(sysid, 1, 2, MISSION))
    ack = g.recv("MISSION_ACK", 3.0)
    assert ack is not None and ack.type == A.MAV_MISSION_DENIED and ack.target_system == 255
    g.send(g.mav.mission_clear_all_encode(sysid, 1, MISSION))
    ack = g.recv("MISSION_ACK", 3.0)
    assert ack is not None and ack.type == A.MAV_MISSION_DENIED
    # out of order (item 2 when 1 is asked for): asked for 1 again; duplicates (item 0 again) ignored
    c.send(good[0])
    r = c.recv("MISSION_REQUEST_INT", 3.0)
    assert r is not None and r.seq == 1
    c.send(good[2])
    r = c.recv("MISSION_REQUEST_INT", 3.0)
    assert r is not None and r.seq == 1
    c.send(good[0])
    c.send(good[0])
    r = c.recv("MISSION_REQUEST_INT", 3.0)
    assert r is not None and r.seq == 1
    for i in (1, 2, 3):  # (resends of earlier requests may be in the backlog: skipped)
        if i > 1:
            r = c.recv("MISSION_REQUEST_INT", 3.0, cond=lambda m, s=i: m.seq == s)
        assert r is not None and r.seq == i, (i, r)
        c.send(good[i])
    ack = c.recv("MISSION_ACK", 5.0)
    assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED, (ack, c.texts())
    assert same_items(c.download(sysid), good)
    # the GCS now sees the same mission, and may upload
    assert same_items(g.download(sysid), good)
    assert g.upload(sysid, good[:2]).type == A.MAV_MISSION_ACCEPTED
    # a request for an item that is not there
    for enc in (c.mav.mission_request_int_encode, c.mav.mission_request_encode):
        c.send(enc(sysid, 1, 7, MISSION))
        ack = c.recv("MISSION_ACK", 3.0)
        assert ack is not None and ack.type == A.MAV_MISSION_INVALID_SEQUENCE
    c.send(c.mav.mission_request_int_encode(sysid, 1, 0, FENCE))
    ack = c.recv("MISSION_ACK", 3.0)
    assert ack is not None and ack.type == A.MAV_MISSION_INVALID_SEQUENCE and ack.mission_type == FENCE
    # addressed to another system (or component): no answer, nothing changes
    c.backlog.clear()
    c.send(c.mav.mission_request_list_encode(99, 1, MISSION))
    c.send(c.mav.mission_count_encode(99, 1, 3, MISSION))
    c.send(c.mav.mission_clear_all_encode(99, 1, MISSION))
    c.send(c.mav.mission_clear_all_encode(sysid, 42, MISSION))
    assert c.recv(("MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_ACK"), 1.5) is None
    assert same_items(c.download(sysid), good[:2])


def wait_for(c: DevClient, mtype: str, cond, timeout: float, what: str):
    m = c.recv(mtype, timeout, cond=cond)
    assert m is not None, f"{what}: not within {timeout} s; texts {c.texts()}"
    return m


def test_fly_speed_pause_resume_and_return(sitl):
    """DO_CHANGE_SPEED limits the legs after it; hold pauses the mission, MISSION_START with
    param1 NaN resumes the current item; NAV_RETURN_TO_LAUNCH ends it at home, landed."""
    from gcs_bridge.px4_modes import custom_mode
    from tricopter_common.messages import FlightMode

    c, ps = sitl(86)
    sysid = 87
    items = [wp(c, sysid, 0, 0.0, 0.0, 2.0, command=A.MAV_CMD_NAV_TAKEOFF),
             item(c, sysid, 1, A.MAV_CMD_DO_CHANGE_SPEED, p=(1, 0.5, -1, 0), frame=A.MAV_FRAME_MISSION),
             wp(c, sysid, 2, 4.0, 0.0, 2.0),
             wp(c, sysid, 3, 0.0, 1.0, 2.0),
             item(c, sysid, 4, A.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=A.MAV_FRAME_MISSION)]
    assert c.upload(sysid, items).type == A.MAV_MISSION_ACCEPTED
    assert c.command(sysid, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    assert c.command(sysid, A.MAV_CMD_MISSION_START, 0, 0).result == A.MAV_RESULT_ACCEPTED
    # on the leg to item 2: at most the commanded 0.5 m/s
    wait_for(c, "MISSION_CURRENT", lambda m: m.seq == 2 and m.mission_state == A.MISSION_STATE_ACTIVE, 60, "item 2")
    c.backlog.clear()
    vmax = 0.0
    for _ in range(2000):
        lp = c.recv("LOCAL_POSITION_NED", 5)
        assert lp is not None
        vmax = max(vmax, math.hypot(lp.vx, lp.vy))
        if lp.y > 1.5:  # east (NED y), over a third of the leg
            break
    assert 0.3 < vmax < 0.6, vmax
    # pause: hold (PX4 AUTO.LOITER) stops short of the waypoint, the mission says PAUSED, suspended
    ack = c.command(sysid, A.MAV_CMD_DO_SET_MODE, A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    hb = wait_for(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(FlightMode.HOLD), 5, "hold")
    # where the vehicle was when it took the hold: its last position sent before that heartbeat (in
    # lockstep a test that reads late sends the pause well after the position it read)
    before = [m for m in c.backlog if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms <= hb.sim_ms]
    y_read = lp.y
    y_hold = before[-1].y if before else y_read
    cur = wait_for(c, "MISSION_CURRENT", lambda m: m.mission_state == A.MISSION_STATE_PAUSED, 5, "paused")
    assert cur.seq == 2 and cur.mission_mode == 2
    c.backlog.clear()
    window: collections.deque = collections.deque()
    for _ in range(2000):  # settled: 1 s (simulated) within 2 cm (the hold brakes, and may come back a little)
        lp = c.recv("LOCAL_POSITION_NED", 5)
        window.append(lp)
        while lp.time_boot_ms - window[0].time_boot_ms > 1000:
            window.popleft()
        ys = [w.y for w in window]
        if lp.time_boot_ms - window[0].time_boot_ms >= 900 and max(ys) - min(ys) < 0.02:
            break
    y_paused = lp.y
    print(f"pause: hold taken at y {y_hold:.2f} m (read {y_read:.2f}), stopped at {y_paused:.2f} m")
    assert 1.5 < y_paused < 3.7 and abs(y_paused - y_hold) < 0.4, (y_hold, y_paused)  # short of it, near the pause
    for _ in range(2000):  # still there 2 s (simulated) later
        a = c.recv("LOCAL_POSITION_NED", 5)
        if a.time_boot_ms - lp.time_boot_ms > 2000:
            break
    assert abs(a.y - y_paused) < 0.05
    assert 2 not in c.reached
    # resume: MISSION_START with param1 NaN goes on with the current item (p1 = 0 would restart)
    c.backlog.clear()
    ack = c.command(sysid, A.MAV_CMD_MISSION_START, math.nan, math.nan)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    cur = wait_for(c, "MISSION_CURRENT", lambda m: m.mission_state == A.MISSION_STATE_ACTIVE, 5, "resumed")
    assert cur.seq == 2 and cur.mission_mode == 1
    wait_for(c, "HEARTBEAT", lambda m: m.custom_mode == custom_mode(FlightMode.RETURN), 180, "return")
    wait_for(c, "HEARTBEAT", lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 180, "disarmed")
    c.backlog.clear()
    lp = c.recv("LOCAL_POSITION_NED", 5)
    assert math.hypot(lp.x, lp.y) < 0.3 and abs(lp.z) < 0.3, lp  # at home, on the ground
    assert c.reached == [0, 1, 2, 3, 4], c.reached
    wait_for(c, "MISSION_CURRENT", lambda m: m.mission_state == A.MISSION_STATE_COMPLETE and m.seq == 4, 15,
             "complete")
