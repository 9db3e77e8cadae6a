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
from tricopter_common.messages import Command
from tricopter_common.params import HomePosition

A = mavlink
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force
Params = tuple[float, float, float, float, float, float, float]  # param1..7 (COMMAND_INT: x, y, z as 5..7)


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


# --- the bridge answers these itself ------------------------------------------------------------
def request_message(ctx: Context, p: Params) -> Outcome:
    if not _finite(p[0]) or int(p[0]) not in streams.BY_ID:
        return Ack(A.MAV_RESULT_DENIED)
    mid = int(p[0])
    if mid == A.MAVLINK_MSG_ID_AVAILABLE_MODES and _finite(p[1]) and not 0 <= int(p[1]) <= len(AVAILABLE):
        return Ack(A.MAV_RESULT_DENIED)
    return Ack(A.MAV_RESULT_ACCEPTED, messages=((mid, p[1]),))


def set_message_interval(ctx: Context, p: Params) -> Outcome:
    s = streams.BY_ID.get(int(p[0])) if _finite(p[0]) else None
    if s is None or s.rate_hz is None:
        return Ack(A.MAV_RESULT_DENIED)
    iv = streams.interval_of(p[1], s)
    if iv is None:
        return Ack(A.MAV_RESULT_DENIED)
    return Ack(A.MAV_RESULT_ACCEPTED, interval=(s.msg_id, iv))


def _send_once(name: str) -> Handler:
    def handler(ctx: Context, p: Params) -> Outcome:
        return Ack(A.MAV_RESULT_ACCEPTED, messages=((streams.BY_NAME[name].msg_id, 0.0),))
    return handler


# --- forwarded to the autopilot -----------------------------------------------------------------
def arm_disarm(ctx: Context, p: Params) -> Outcome:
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


def set_mode(ctx: Context, p: Params) -> Outcome:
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


def set_standard_mode(ctx: Context, p: Params) -> Outcome:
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


def mission_start(ctx: Context, p: Params) -> Outcome:
    """p1 first item, p2 last item; the common "0, 0" (QGroundControl, MAVProxy) is the whole mission."""
    first = float(int(p[0])) if _finite(p[0]) and p[0] >= 0 else math.nan
    last = float(int(p[1])) if _finite(p[1]) and p[1] > 0 and p[1] >= p[0] else math.nan
    return Forward(Command.MISSION_START, (first, last))


def reposition(ctx: Context, p: Params) -> Outcome:
    """p4 yaw [deg, NED] (NaN: keep), p5/p6 latitude/longitude, p7 altitude AMSL (any NaN: keep the position)."""
    lat = p[4] * 1e-7 if ctx.is_int else p[4]
    lon = p[5] * 1e-7 if ctx.is_int else p[5]
    x = ned.global_to_local_enu(lat, lon, p[6], ctx.home) if _finite(lat, lon, p[6]) else [math.nan] * 3
    yaw = float(ned.yaw_ned_to_enu(math.radians(p[3]))) if _finite(p[3]) else math.nan
    return Forward(Command.REPOSITION, (float(x[0]), float(x[1]), float(x[2]), yaw))


def inject_failure(ctx: Context, p: Params) -> Outcome:
    """PX4's failure injection (gcs_bridge/failures.py), for the autopilot to gate and carry out."""
    return Forward(Command.INJECT_FAILURE, failures.inject_params(p[0], p[1], p[2], p[3]))


GIMBAL_NOT_POINTABLE = "gimbal {}: a rotor axis, not pointable"  # STATUSTEXT (<= 50 chars)


def gimbal_manager_refused(ctx: Context, p: Params) -> Outcome:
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
    A.MAV_CMD_NAV_LAND: lambda ctx, p: Forward(Command.LAND),
    A.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda ctx, p: Forward(Command.RETURN),
    A.MAV_CMD_DO_SET_MODE: set_mode,
    A.MAV_CMD_DO_SET_STANDARD_MODE: set_standard_mode,
    A.MAV_CMD_DO_SET_MISSION_CURRENT: set_mission_current,
    A.MAV_CMD_MISSION_START: mission_start,
    A.MAV_CMD_DO_REPOSITION: reposition,
    A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: gimbal_manager_refused,
    A.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: gimbal_manager_refused,
    A.MAV_CMD_INJECT_FAILURE: inject_failure,
}


def handle(ctx: Context, command: int, p: Params) -> Outcome:
    """The outcome of one command; UNSUPPORTED if it is not in the table."""
    handler = TABLE.get(command)
    if handler is None:
        return Ack(A.MAV_RESULT_UNSUPPORTED)
    return handler(ctx, p)
