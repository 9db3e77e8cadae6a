"""MAVLink standard modes (AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR,
MAV_CMD_DO_SET_STANDARD_MODE; https://mavlink.io/en/services/standard_modes.html) and PING,
against the real processes, with a pymavlink client in the development dialect.
Vehicle ids 95-99.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient, SimClock, sitl  # noqa: F401  (the fixture)
from tricopter_common.messages import FlightMode

A = mavlink
STD = {"NON_STANDARD": 0, "POSITION_HOLD": 1, "ORBIT": 2, "CRUISE": 3, "ALTITUDE_HOLD": 4, "SAFE_RECOVERY": 5,
       "MISSION": 6, "LAND": 7, "TAKEOFF": 8}
assert all(getattr(A, f"MAV_STANDARD_MODE_{k}") == v for k, v in STD.items())  # the spec's numbers
# what the vehicle has: (standard mode, the flight mode whose custom_mode it carries); PX4's
# multicopter mapping (HOLD, AUTO.LOITER, is not POSITION_HOLD: POSCTL is)
EXPECTED = {(STD["POSITION_HOLD"], FlightMode.POSCTL), (STD["ALTITUDE_HOLD"], FlightMode.ALTCTL),
            (STD["NON_STANDARD"], FlightMode.HOLD), (STD["TAKEOFF"], FlightMode.TAKEOFF),
            (STD["LAND"], FlightMode.LAND), (STD["SAFE_RECOVERY"], FlightMode.RETURN),
            (STD["MISSION"], FlightMode.MISSION), (STD["ORBIT"], FlightMode.ORBIT),
            (STD["NON_STANDARD"], FlightMode.FOLLOW), (STD["NON_STANDARD"], FlightMode.OFFBOARD),
            (STD["NON_STANDARD"], FlightMode.IDLE)}


def request_modes(c: DevClient, target: int, index: float):
    return c.command(target, A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AVAILABLE_MODES, index)


def collect(c: DevClient, mtype: str, quiet_s: float = 1.0, limit: int = 50) -> list:
    """Every mtype message until none has come for quiet_s."""
    out = []
    for _ in range(limit):
        m = c.recv(mtype, quiet_s)
        if m is None:
            break
        out.append(m)
    return out


def test_available_modes_current_mode_monitor_and_ping(sitl):
    c, ps = sitl(95)
    sysid = 96
    # all modes (p2 = 0): each once, number_modes consistent, mode_index 1..N
    ack = request_modes(c, sysid, 0)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    modes = collect(c, "AVAILABLE_MODES")
    n = len(modes)
    assert n == len(EXPECTED)
    assert {m.number_modes for m in modes} == {n}
    assert sorted(m.mode_index for m in modes) == list(range(1, n + 1))
    assert {(m.standard_mode, m.custom_mode) for m in modes} == {(s, custom_mode(f)) for s, f in EXPECTED}
    assert all(m.get_srcSystem() == sysid for m in modes)
    for m in modes:
        if m.standard_mode:  # the spec: the name is omitted for standard modes, given for the others
            assert m.mode_name == ""
        else:
            assert m.mode_name
    ready = next(m for m in modes if m.custom_mode == custom_mode(FlightMode.IDLE))
    assert ready.properties & A.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    assert all(not m.properties & A.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE for m in modes if m is not ready)
    by_index = {m.mode_index: m for m in modes}
    # one mode (p2 = k): just that one
    for k in range(1, n + 1):
        ack = request_modes(c, sysid, k)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
        one = collect(c, "AVAILABLE_MODES", quiet_s=0.5)
        assert len(one) == 1, (k, one)
        m = one[0]
        assert (m.mode_index, m.number_modes, m.standard_mode, m.custom_mode, m.properties, m.mode_name) == \
            (k, n, by_index[k].standard_mode, by_index[k].custom_mode, by_index[k].properties, by_index[k].mode_name)
    # out of range: DENIED, nothing sent
    for bad in (n + 1, 255, -1):
        ack = request_modes(c, sysid, bad)
        assert ack is not None and ack.result == A.MAV_RESULT_DENIED, bad
    assert c.recv("AVAILABLE_MODES", 1.0) is None
    # CURRENT_MODE: on request, and streamed; the same custom_mode as the HEARTBEAT
    c.backlog.clear()
    assert c.command(sysid, A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_CURRENT_MODE).result == A.MAV_RESULT_ACCEPTED
    cm = c.recv("CURRENT_MODE", 5.0)  # the answer: at once (bounded for a busy machine)
    hb = c.recv("HEARTBEAT", 15)
    assert cm is not None and hb is not None
    assert cm.standard_mode == 0 and cm.custom_mode == hb.custom_mode == custom_mode(FlightMode.IDLE)
    assert cm.intended_custom_mode == cm.custom_mode
    clock = SimClock(c)
    c.backlog = [m for m in c.backlog if m.get_type() not in ("CURRENT_MODE", "AVAILABLE_MODES_MONITOR")]
    streamed = clock.collect("CURRENT_MODE", 3.2)  # 1 Hz of simulated time
    assert len(streamed) in (3, 4), len(streamed)
    # AVAILABLE_MODES_MONITOR is streamed (0.2 Hz of simulated time), its seq fixed (the modes never change)
    mon = clock.collect("AVAILABLE_MODES_MONITOR", 10.5)
    assert len(mon) >= 2 and len({m.seq for m in mon}) == 1, [m.seq for m in mon]
    # PING with target 0/0: answered to the sender, same seq and time_usec
    c.backlog.clear()
    c.send(c.mav.ping_encode(123456789, 42, 0, 0))
    pong = c.recv("PING", 2)
    assert pong is not None and (pong.seq, pong.time_usec) == (42, 123456789)
    assert (pong.target_system, pong.target_component) == (245, 190) and pong.get_srcSystem() == sysid
    # a PING for someone else, or an answer to one (addressed to us): not answered
    c.send(c.mav.ping_encode(1, 43, 99, 0))
    c.send(c.mav.ping_encode(2, 44, sysid, 1))
    assert c.recv("PING", 1.5) is None
    c.send(c.mav.ping_encode(3, 45, 0, 0))  # still answering
    assert c.recv("PING", 2, cond=lambda m: m.seq == 45) is not None


def set_standard(c: DevClient, target: int, mode: float, use_int: bool = False):
    if use_int:
        c.send(c.mav.command_int_encode(target, 1, 0, A.MAV_CMD_DO_SET_STANDARD_MODE, 0, 0, mode, 0, 0, 0, 0, 0, 0))
        return c.recv("COMMAND_ACK", 5, cond=lambda m: m.command == A.MAV_CMD_DO_SET_STANDARD_MODE)
    return c.command(target, A.MAV_CMD_DO_SET_STANDARD_MODE, mode)


def wait_current_mode(c: DevClient, std: int, flight_mode: FlightMode, timeout: float):
    """The CURRENT_MODE of std, with the HEARTBEAT's custom_mode."""
    cm = c.recv("CURRENT_MODE", timeout, cond=lambda m: m.standard_mode == std and
                m.custom_mode == custom_mode(flight_mode))
    assert cm is not None, (std, flight_mode, [m.text for m in c.backlog if m.get_type() == "STATUSTEXT"])
    assert cm.intended_custom_mode == cm.custom_mode
    hb = c.recv("HEARTBEAT", 10, cond=lambda m: m.custom_mode == cm.custom_mode)
    assert hb is not None
    return cm


def test_standard_modes_in_flight(sitl):
    c, ps = sitl(96)
    sysid = 97
    # no CURRENT_MODE stream: every one below is the one sent on the mode change
    ack = c.command(sysid, A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_CURRENT_MODE, -1)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    # modes the vehicle does not have: FAILED (the spec: "not supported"), with a STATUSTEXT
    for bad in (STD["CRUISE"], STD["NON_STANDARD"], 200, math.nan):
        ack = set_standard(c, sysid, bad)
        assert ack is not None and ack.result == A.MAV_RESULT_FAILED, bad
        assert c.text("not available") is not None, bad
    # a mode it has, but not now (on the ground): TEMPORARILY_REJECTED, and why
    ack = set_standard(c, sysid, STD["LAND"])
    assert ack is not None and ack.result == A.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.text("land refused") is not None
    # take off: CURRENT_MODE TAKEOFF at once, then HOLD (no standard mode), each with the HEARTBEAT's custom_mode
    assert c.command(sysid, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    c.backlog.clear()
    assert c.command(sysid, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5).result == \
        A.MAV_RESULT_ACCEPTED
    wait_current_mode(c, STD["TAKEOFF"], FlightMode.TAKEOFF, 2)
    wait_current_mode(c, STD["NON_STANDARD"], FlightMode.HOLD, 60)
    # in flight: TAKEOFF again is refused; MISSION without a mission is DENIED, with why
    ack = set_standard(c, sysid, STD["TAKEOFF"])
    assert ack is not None and ack.result == A.MAV_RESULT_TEMPORARILY_REJECTED
    ack = set_standard(c, sysid, STD["MISSION"])
    assert ack is not None and ack.result == A.MAV_RESULT_DENIED
    assert c.text("no mission") is not None
    # SAFE_RECOVERY is return; CURRENT_MODE comes at once
    c.backlog.clear()
    ack = set_standard(c, sysid, STD["SAFE_RECOVERY"])
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    wait_current_mode(c, STD["SAFE_RECOVERY"], FlightMode.RETURN, 2)
    assert c.recv("EXTENDED_SYS_STATE", 5).landed_state == A.MAV_LANDED_STATE_IN_AIR
    # LAND (by COMMAND_INT) stops it: lands and disarms; then the vehicle is "Ready" again (no standard mode)
    c.backlog.clear()
    ack = set_standard(c, sysid, STD["LAND"], use_int=True)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    wait_current_mode(c, STD["LAND"], FlightMode.LAND, 2)
    hb = c.recv("HEARTBEAT", 60, cond=lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    wait_current_mode(c, STD["NON_STANDARD"], FlightMode.IDLE, 10)
