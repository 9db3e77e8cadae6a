"""COMMAND_LONG / COMMAND_INT: the table of the MAV_CMDs the vehicle understands.

Each handler is a pure function of the command's parameters (and a little vehicle context) that
returns either :class:`Forward`, the internal command (tricopter_common.messages.Command) for the
autopilot, whose reply becomes the COMMAND_ACK, or :class:`Ack`, the answer the bridge gives at
once (with what to send before it). A MAV_CMD not in the table is UNSUPPORTED. Every frame change
(MAVLink NED / AMSL to the internal ENU) is done by gcs_bridge.ned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import failures, ned, streams
from gcs_bridge.px4_modes import AVAILABLE, from_px4, from_standard
from tricopter_common.messages import CalKind, Command, OrbitYaw
from tricopter_common.params import HomePosition

A = mavlink
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force
Params = tuple[float, float, float, float, float, float, float]  # param1..7 (COMMAND_INT: x, y, z as 5..7)
INT32_MAX = 2**31 - 1  # COMMAND_INT x and y both INT32_MAX: not given (PX4: NaN)
NAN_AS_INT = 0x7FF80000  # COMMAND_INT x and y both this: a NaN sent as an int by mistake (PX4: DENIED)
ORBIT_YAWS = frozenset(int(y) for y in OrbitYaw)  # MAVLink's ORBIT_YAW_BEHAVIOUR values
SPEED_TYPES = frozenset({A.SPEED_TYPE_AIRSPEED, A.SPEED_TYPE_GROUNDSPEED, A.SPEED_TYPE_CLIMB_SPEED,
                         A.SPEED_TYPE_DESCENT_SPEED})


@dataclass(frozen=True)
class Context:
    """What a handler may know of the vehicle besides the command."""

    home: HomePosition
    mission_seq: int = -1  # the mission's current item (-1: no mission)
    is_int: bool = False  # COMMAND_INT: x, y (params 5, 6) are integers, degE7 in a global frame


@dataclass(frozen=True)
class Ack:
    """Answer at once: send ``messages`` (msg id, REQUEST_MESSAGE param2) to the requester, set
    ``interval`` (msg id, seconds; inf: off) on the requester's link, send ``text`` as a
    STATUSTEXT, then the COMMAND_ACK with ``result`` (a MAV_RESULT)."""

    result: int
    text: str = ""
    messages: tuple[tuple[int, float], ...] = ()
    interval: tuple[int, float] | None = None


@dataclass(frozen=True)
class Forward:
    """Send ``command`` with ``params`` to the autopilot; its reply is the ACK. ``failed_if_denied``:
    DENIED is acked as FAILED (the spec's answer for DO_SET_MISSION_CURRENT out of range);
    ``mission_current``: the item to report in a MISSION_CURRENT once the reply has come."""

    command: Command
    params: tuple[float, ...] = ()
    failed_if_denied: bool = False
    mission_current: int | None = None


Outcome = Ack | Forward
Handler = Callable[[Context, Params], Outcome]


def params_of(m) -> Params:
    """The seven parameters of a COMMAND_LONG or COMMAND_INT (x, y as sent, z)."""
    if m.get_type() == "COMMAND_INT":
        return (float(m.param1), float(m.param2), float(m.param3), float(m.param4), float(m.x), float(m.y),
                float(m.z))
    return (float(m.param1), float(m.param2), float(m.param3), float(m.param4), float(m.param5), float(m.param6),
            float(m.param7))


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def _lat_lon(ctx: Context, p: Params) -> tuple[float, float] | None:
    """The latitude and longitude [deg] of params 5 and 6 (COMMAND_INT: degE7); (NaN, NaN) when not
    given (NaN, or COMMAND_INT's INT32_MAX pair), None when refused (out of range, a NaN sent as an int)."""
    if ctx.is_int:
        if p[4] == p[5] == INT32_MAX:
            return math.nan, math.nan
        if p[4] == p[5] == NAN_AS_INT:
            return None
        lat, lon = p[4] * 1e-7, p[5] * 1e-7
    else:
        lat, lon = p[4], p[5]
    if not _finite(lat, lon):
        return math.nan, math.nan
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return None
    return lat, lon


# --- the bridge answers these itself ------------------------------------------------------------
def request_message(_ctx: Context, p: Params) -> Outcome:
    if not _finite(p[0]) or int(p[0]) not in streams.BY_ID:
        return Ack(A.MAV_RESULT_DENIED)
    mid = int(p[0])
    if mid == A.MAVLINK_MSG_ID_AVAILABLE_MODES and _finite(p[1]) and not 0 <= int(p[1]) <= len(AVAILABLE):
        return Ack(A.MAV_RESULT_DENIED)
    return Ack(A.MAV_RESULT_ACCEPTED, messages=((mid, p[1]),))


def set_message_interval(_ctx: Context, p: Params) -> Outcome:
    """A stream's rate on the requester's link. HEARTBEAT's is refused (FAILED, as PX4's
    ``MavlinkReceiver::set_message_interval``): any client could otherwise silence the vehicle for
    every other one on the link."""
    s = streams.BY_ID.get(int(p[0])) if _finite(p[0]) else None
    if s is not None and s.msg_id == A.MAVLINK_MSG_ID_HEARTBEAT:
        return Ack(A.MAV_RESULT_FAILED, text="HEARTBEAT interval is fixed (1 Hz)")
    if s is None or s.rate_hz is None:
        return Ack(A.MAV_RESULT_DENIED)
    iv = streams.interval_of(p[1], s)
    if iv is None:
        return Ack(A.MAV_RESULT_DENIED)
    return Ack(A.MAV_RESULT_ACCEPTED, interval=(s.msg_id, iv))


def _send_once(name: str) -> Handler:
    def handler(_ctx: Context, _p: Params) -> Outcome:
        return Ack(A.MAV_RESULT_ACCEPTED, messages=((streams.BY_NAME[name].msg_id, 0.0),))
    return handler


# --- forwarded to the autopilot -----------------------------------------------------------------
def arm_disarm(_ctx: Context, p: Params) -> Outcome:
    if p[0] not in (0.0, 1.0):
        return Ack(A.MAV_RESULT_DENIED)
    force = 1.0 if p[1] == FORCE_MAGIC else 0.0
    return Forward(Command.ARM if p[0] == 1.0 else Command.DISARM, (force,))


def takeoff(ctx: Context, p: Params) -> Outcome:
    """param7: AMSL (PX4) when above the home altitude, else a height above home (ArduPilot-style
    senders); not given: the TKO_HEIGHT parameter (NaN)."""
    alt = p[6]
    if _finite(alt) and alt > ctx.home.alt_m:
        h = alt - ctx.home.alt_m
    elif _finite(alt) and alt > 0:
        h = alt
    else:
        h = math.nan
    return Forward(Command.TAKEOFF, (h,))


def set_mode(_ctx: Context, p: Params) -> Outcome:
    if not _finite(*p[:3]):
        return Ack(A.MAV_RESULT_DENIED)
    if p[1] >= 1 << 16:  # a whole custom_mode as in the heartbeat (MAVProxy's `mode <number>`)
        main, sub = (int(p[1]) >> 16) & 0xFF, (int(p[1]) >> 24) & 0xFF
    else:  # PX4 / MAVSDK: p2 the main mode, p3 the sub-mode
        main, sub = int(p[1]), int(p[2])
    mode = from_px4(main, sub)
    if mode is None:
        return Ack(A.MAV_RESULT_DENIED, f"mode {main}.{sub} not supported")
    return Forward(Command.SET_MODE, (float(mode),))


def set_standard_mode(_ctx: Context, p: Params) -> Outcome:
    mode = from_standard(int(p[0])) if _finite(p[0]) else None
    if mode is None:  # "If the specified mode is not supported, the vehicle should ACK with FAILED"
        return Ack(A.MAV_RESULT_FAILED, f"standard mode {p[0]:g} not available")
    return Forward(Command.SET_MODE, (float(mode),))


def set_mission_current(ctx: Context, p: Params) -> Outcome:
    """p1: the item, -1 the current one (a reset); out of range, or no mission: FAILED (the spec).
    MISSION_CURRENT is emitted whether or not the item changed."""
    if not _finite(p[0]):
        return Ack(A.MAV_RESULT_DENIED)
    seq = int(p[0]) if int(p[0]) != -1 else ctx.mission_seq
    if seq < 0:
        return Ack(A.MAV_RESULT_FAILED, "set current refused: no such item" if int(p[0]) != -1
                   else "set current refused: no mission")
    return Forward(Command.MISSION_CURRENT, (float(seq),), failed_if_denied=True, mission_current=seq)


def mission_start(_ctx: Context, p: Params) -> Outcome:
    """p1 first item, p2 last item; the common "0, 0" (QGroundControl, MAVProxy) is the whole mission."""
    first = float(int(p[0])) if _finite(p[0]) and p[0] >= 0 else math.nan
    last = float(int(p[1])) if _finite(p[1]) and p[1] > 0 and p[1] >= p[0] else math.nan
    return Forward(Command.MISSION_START, (first, last))


def reposition(ctx: Context, p: Params) -> Outcome:
    """p1 ground speed [m/s] (NaN or <= 0: the default, as PX4's navigator), p4 yaw [deg, NED] (NaN:
    keep), p5/p6 latitude/longitude, p7 altitude AMSL (any NaN: keep the position). Forwarded as x, y,
    z (world ENU), yaw (about up), speed."""
    ll = _lat_lon(ctx, p)
    if ll is None:
        return Ack(A.MAV_RESULT_DENIED, "reposition: latitude/longitude out of range")
    lat, lon = ll
    x = ned.global_to_local_enu(lat, lon, p[6], ctx.home) if _finite(lat, lon, p[6]) else [math.nan] * 3
    yaw = float(ned.yaw_ned_to_enu(math.radians(p[3]))) if _finite(p[3]) else math.nan
    speed = p[0] if _finite(p[0]) and p[0] > 0 else math.nan
    return Forward(Command.REPOSITION, (float(x[0]), float(x[1]), float(x[2]), yaw, speed))


def orbit(ctx: Context, p: Params) -> Outcome:
    """MAV_CMD_DO_ORBIT as PX4's FlightTaskOrbit reads it: p1 radius [m] (> 0 clockwise seen from
    above, < 0 counter-clockwise; NaN or 0: keep), p2 tangential speed [m/s] (NaN: keep), p3
    ORBIT_YAW_BEHAVIOUR (NaN: keep; another value: DENIED), p4 unused, p5/p6 the centre's latitude and
    longitude (NaN, or COMMAND_INT's INT32_MAX: here), p7 its altitude AMSL (NaN: keep the height), in
    any COMMAND_INT frame (MAVSDK's do_orbit sends GLOBAL_RELATIVE_ALT with an AMSL z, as PX4 reads it).
    Forwarded as radius, speed, yaw behaviour, NaN, and the centre x, y, z (world ENU; NaN: keep / here)."""
    radius = p[0] if _finite(p[0]) and p[0] != 0.0 else math.nan
    speed = p[1] if _finite(p[1]) else math.nan
    if math.isnan(p[2]):
        yaw = math.nan
    elif _finite(p[2]) and p[2] == int(p[2]) and int(p[2]) in ORBIT_YAWS:
        yaw = float(int(p[2]))
    else:
        return Ack(A.MAV_RESULT_DENIED, f"orbit: yaw behaviour {p[2]:g} not supported")
    ll = _lat_lon(ctx, p)
    if ll is None:
        return Ack(A.MAV_RESULT_DENIED, "orbit: latitude/longitude out of range")
    lat, lon = ll
    h = ctx.home
    c = ned.global_to_local_enu(lat if _finite(lat) else h.lat_deg, lon if _finite(lon) else h.lon_deg,
                                p[6] if _finite(p[6]) else h.alt_m, h)
    cx, cy = (float(c[0]), float(c[1])) if _finite(lat, lon) else (math.nan, math.nan)
    cz = float(c[2]) if _finite(p[6]) else math.nan
    return Forward(Command.ORBIT, (radius, speed, yaw, math.nan, cx, cy, cz))


def change_speed(_ctx: Context, p: Params) -> Outcome:
    """p1 SPEED_TYPE (another value: DENIED), p2 speed [m/s]. PX4's navigator sets the cruise speed
    for p2 > 0 and resets it to the default for anything else (the spec's -1 "no change" and -2
    "default" alike), so that is forwarded as -1; p3 (throttle) has no meaning here."""
    if not _finite(p[0]) or p[0] != int(p[0]) or int(p[0]) not in SPEED_TYPES:
        return Ack(A.MAV_RESULT_DENIED, f"change speed: speed type {p[0]:g} not supported")
    speed = p[1] if _finite(p[1]) and p[1] > 0 else -1.0
    return Forward(Command.CHANGE_SPEED, (float(int(p[0])), speed))


def inject_failure(_ctx: Context, p: Params) -> Outcome:
    """PX4's failure injection (gcs_bridge/failures.py), for the autopilot to gate and carry out."""
    return Forward(Command.INJECT_FAILURE, failures.inject_params(p[0], p[1], p[2], p[3]))


# MAV_CMD_PREFLIGHT_CALIBRATION's parameters (1-7) -> what is calibrated there, and why not here
CALIBRATIONS_REFUSED = {
    1: "gyro: param1 = 1 alone",
    2: "magnetometer calibration: not on this vehicle",
    3: "ground pressure calibration: not on this vehicle",
    4: "radio calibration: not on this vehicle (no RC)",
    5: "accel calibration: not here (param5 = 2: level)",
    6: "airspeed / compass-motor calibration: none here",
    7: "ESC calibration: not on this vehicle",
}


def preflight_calibration(_ctx: Context, p: Params) -> Outcome:
    """PX4 commander's MAV_CMD_PREFLIGHT_CALIBRATION: every parameter 0 cancels the one running;
    param1 = 1 (the others 0) calibrates the gyro, param5 = 2 (the others 0) the level horizon
    (autopilot/calibration.py, with PX4's [cal] texts); the other calibrations (param5 = 1, the
    accelerometer, among them) are UNSUPPORTED with the reason."""
    given = [i + 1 for i, v in enumerate(p) if _finite(v) and v != 0.0]  # NaN: not given (MAVSDK's unset)
    if not given:
        return Forward(Command.CALIBRATE, (float(CalKind.CANCEL),))
    if given == [1] and p[0] == 1.0:
        return Forward(Command.CALIBRATE, (float(CalKind.GYRO),))
    if given == [5] and p[4] == 2.0:
        return Forward(Command.CALIBRATE, (float(CalKind.LEVEL),))
    which = next((i for i in given if i != 1), 1)
    return Ack(A.MAV_RESULT_UNSUPPORTED, CALIBRATIONS_REFUSED[which])


GIMBAL_NOT_POINTABLE = "gimbal {}: a rotor axis, not pointable"  # STATUSTEXT (<= 50 chars)


def gimbal_manager_refused(_ctx: Context, p: Params) -> Outcome:
    """DO_GIMBAL_MANAGER_PITCHYAW / _CONFIGURE (param7: the device, 0 all): the VAs are pointed
    by the vectoring controller alone (docs/mavlink.md "The VAs as gimbals")."""
    dev = int(p[6]) if _finite(p[6]) and 1 <= p[6] <= 3 else "1-3"
    return Ack(A.MAV_RESULT_DENIED, GIMBAL_NOT_POINTABLE.format(dev))


TABLE: dict[int, Handler] = {
    A.MAV_CMD_REQUEST_MESSAGE: request_message,
    A.MAV_CMD_SET_MESSAGE_INTERVAL: set_message_interval,
    A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _send_once("AUTOPILOT_VERSION"),
    A.MAV_CMD_REQUEST_PROTOCOL_VERSION: _send_once("PROTOCOL_VERSION"),
    A.MAV_CMD_GET_HOME_POSITION: _send_once("HOME_POSITION"),
    A.MAV_CMD_COMPONENT_ARM_DISARM: arm_disarm,
    A.MAV_CMD_NAV_TAKEOFF: takeoff,
    A.MAV_CMD_NAV_LAND: lambda _ctx, _p: Forward(Command.LAND),
    A.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda _ctx, _p: Forward(Command.RETURN),
    A.MAV_CMD_DO_SET_MODE: set_mode,
    A.MAV_CMD_DO_SET_STANDARD_MODE: set_standard_mode,
    A.MAV_CMD_DO_SET_MISSION_CURRENT: set_mission_current,
    A.MAV_CMD_MISSION_START: mission_start,
    A.MAV_CMD_DO_REPOSITION: reposition,
    A.MAV_CMD_DO_ORBIT: orbit,
    A.MAV_CMD_DO_CHANGE_SPEED: change_speed,
    A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: gimbal_manager_refused,
    A.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: gimbal_manager_refused,
    A.MAV_CMD_INJECT_FAILURE: inject_failure,
    A.MAV_CMD_PREFLIGHT_CALIBRATION: preflight_calibration,
}


def handle(ctx: Context, command: int, p: Params) -> Outcome:
    """The outcome of one command; UNSUPPORTED if it is not in the table."""
    handler = TABLE.get(command)
    if handler is None:
        return Ack(A.MAV_RESULT_UNSUPPORTED)
    return handler(ctx, p)
