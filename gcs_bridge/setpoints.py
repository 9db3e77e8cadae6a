"""Offboard setpoints in: each SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and
SET_ATTITUDE_TARGET becomes one SETPOINT record by itself (tricopter_common.messages.SetpointMask),
as PX4's receiver reads it (src/modules/mavlink/mavlink_receiver.cpp), or is refused with a reason.
The autopilot pairs a fresh translation setpoint with a fresh attitude setpoint; the bridge does not.

Pure: a received message (pymavlink's, or anything with its fields) and the vehicle's state in, a
record (a dict of SETPOINT fields) or a :class:`Refused` out. It never raises for what a message
holds: every refusal is a value, which core.py tells the sender (STATUSTEXT) and counts.

Translation (SET_POSITION_TARGET_*, POSITION_TARGET_TYPEMASK): per group of axes, x and y together
and z apart, a position, a velocity and an acceleration, each where its ignore bits are clear.
PX4's position controller takes x and y only in pairs, so a mask that ignores one of them and not
the other is refused. The yaw and the yaw rate are absolute NED in every frame (as PX4), made ENU:
yaw_enu = pi/2 - yaw_ned, rate_enu = -rate_ned. Refused, as PX4 does: an acceleration with
FORCE_SET (512), a mask with no position, velocity or acceleration ("invalid"), a position in
BODY_NED (ignored there). Also refused: a mask that sets nothing, a non-finite value in a used
field, a vector in the full-attitude BODY axes that is not whole (PX4 drops a partial one: its
ignored axes would be guesses once turned), an unknown frame. A superset of PX4's: a partial
BODY_NED velocity keeps its groups (the heading keeps z apart; PX4 drops it), a GLOBAL position
may set x, y or z alone (PX4: all three or none), and the frames PX4 lacks. The frames are
:data:`LOCAL_FRAMES` and :data:`GLOBAL_FRAMES` (their rules: gcs_bridge/ned.py "Offboard setpoint
frames").

Rotation (SET_ATTITUDE_TARGET, ATTITUDE_TARGET_TYPEMASK), as PX4: an attitude ``q`` (FRD in NED; its
norm within 1e-3 of 1) unless ATTITUDE_IGNORE; else body rates, which need the roll and the pitch
rates alike (PX4 ignores the message otherwise; here it is refused), a yaw rate ignored being 0
(PX4 leaves the yaw rate uncontrolled, which a record cannot say). With an attitude the body rates
are not used (PX4 uses only the yaw rate, as a feed-forward). Thrust: the collective ``thrust`` in
[0, 1] along body up (THRUST, ``f_b = (0, 0, thrust)``) unless THROTTLE_IGNORE; with
THRUST_BODY_SET (32) instead the ``thrust_body`` extension (FORCE, body FRD -> FLU, each in [-1, 1];
docs/mavlink.md "Force + attitude"), which needs an attitude. A thrust or a yaw rate alone is
refused (PX4 ignores it).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_bridge import ned
from gcs_bridge.link import extension_floats
from gcs_bridge.ned import AltitudeRef, SetpointAxes
from tricopter_common import so3
from tricopter_common.layout import STATE
from tricopter_common.messages import SetpointMask as M
from tricopter_common.params import HomePosition

Array = NDArray[np.float64]
Record = dict[str, Any]  # SETPOINT fields, for messages.encode
TEXT_EVERY_S = 1.0  # a refusal's STATUSTEXT at most this often per sender and reason (wall clock)
Q_NORM_TOL = 1e-3
# SET_ATTITUDE_TARGET's thrust_body extension, after its 39 bytes of base fields: in the MAVLink
# spec, not in pymavlink 2.4.50's dialects
THRUST_BODY_OFFSET = 39


class PositionTypemask(enum.IntFlag):
    """MAVLink POSITION_TARGET_TYPEMASK: a set bit ignores that field (FORCE_SET: afx..afz are a force)."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


class AttitudeTypemask(enum.IntFlag):
    """MAVLink ATTITUDE_TARGET_TYPEMASK."""

    BODY_ROLL_RATE_IGNORE = 1
    BODY_PITCH_RATE_IGNORE = 2
    BODY_YAW_RATE_IGNORE = 4
    THRUST_BODY_SET = 32  # thrust_body (the extension) instead of thrust
    THROTTLE_IGNORE = 64
    ATTITUDE_IGNORE = 128


P, T = PositionTypemask, AttitudeTypemask


@dataclass(frozen=True)
class Refused:
    """Why a setpoint message is not taken: ``key`` (stable: counters, rate limit) and the text for
    the sender (a STATUSTEXT, at most 50 characters)."""

    key: str
    text: str


class _Refuse(Exception):
    def __init__(self, key: str, text: str) -> None:
        super().__init__(text)
        self.refused = Refused(key, text)


@dataclass(frozen=True)
class Vehicle:
    """What the body-relative frames need of the vehicle: its position (world NED) and attitude."""

    x_ned: Array
    R_ned_frd: Array

    @classmethod
    def of_state(cls, y: Array | None) -> Vehicle | None:
        """From the plant state layout (world ENU, body FLU); None without a usable state."""
        if y is None or not np.all(np.isfinite(y[STATE.X])) or not np.all(np.isfinite(y[STATE.Q])):
            return None
        q = np.asarray(y[STATE.Q], dtype=float)
        n = float(np.linalg.norm(q))
        if n < 0.5:
            return None
        return cls(ned.enu_to_ned(y[STATE.X]), ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(q / n)))


# --- the tables ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Vector:
    """One vector of SET_POSITION_TARGET_*: its fields, ignore bits, and where it goes in SETPOINT."""

    name: str  # as the refusals say it
    fields: tuple[str, str, str]
    ignore: tuple[PositionTypemask, PositionTypemask, PositionTypemask]
    record: str
    xy: M
    z: M


POSITION = Vector("pos", ("x", "y", "z"), (P.X_IGNORE, P.Y_IGNORE, P.Z_IGNORE), "x_w", M.POS_XY, M.POS_Z)
VELOCITY = Vector("vel", ("vx", "vy", "vz"), (P.VX_IGNORE, P.VY_IGNORE, P.VZ_IGNORE), "v_w", M.VEL_XY, M.VEL_Z)
ACCELERATION = Vector("acc", ("afx", "afy", "afz"), (P.AX_IGNORE, P.AY_IGNORE, P.AZ_IGNORE), "a_w", M.ACC_XY,
                      M.ACC_Z)
VECTORS = (POSITION, VELOCITY, ACCELERATION)


@dataclass(frozen=True)
class Position:
    """How a frame gives a position: in which axes, and from where."""

    axes: SetpointAxes
    from_vehicle: bool  # an offset from the vehicle (else from the origin)


@dataclass(frozen=True)
class LocalFrame:
    """A SET_POSITION_TARGET_LOCAL_NED frame's rules. ``position`` a str: why positions are refused."""

    name: str
    position: Position | str
    velocity: SetpointAxes
    acceleration: SetpointAxes
    px4: bool  # PX4's receiver takes this frame too


NED_, HEADING, BODY = SetpointAxes.NED, SetpointAxes.HEADING, SetpointAxes.BODY
LOCAL_FRAMES: dict[int, LocalFrame] = {
    ned.MAV_FRAME_LOCAL_NED: LocalFrame("LOCAL_NED", Position(NED_, False), NED_, NED_, True),
    ned.MAV_FRAME_LOCAL_OFFSET_NED: LocalFrame("LOCAL_OFFSET_NED", Position(NED_, True), NED_, NED_, False),
    ned.MAV_FRAME_BODY_NED: LocalFrame("BODY_NED", "no position in BODY_NED", HEADING, BODY, True),
    ned.MAV_FRAME_BODY_OFFSET_NED: LocalFrame("BODY_OFFSET_NED", Position(BODY, True), BODY, BODY, False),
    ned.MAV_FRAME_BODY_FRD: LocalFrame("BODY_FRD", Position(BODY, True), BODY, BODY, False),
}


@dataclass(frozen=True)
class GlobalFrame:
    """A SET_POSITION_TARGET_GLOBAL_INT frame: what its altitude is from (velocities, accelerations NED)."""

    name: str
    alt: AltitudeRef
    px4: bool


GLOBAL_FRAMES: dict[int, GlobalFrame] = {
    ned.MAV_FRAME_GLOBAL: GlobalFrame("GLOBAL", AltitudeRef.AMSL, False),
    ned.MAV_FRAME_GLOBAL_INT: GlobalFrame("GLOBAL_INT", AltitudeRef.AMSL, True),
    ned.MAV_FRAME_GLOBAL_RELATIVE_ALT: GlobalFrame("GLOBAL_RELATIVE_ALT", AltitudeRef.HOME, False),
    ned.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: GlobalFrame("GLOBAL_RELATIVE_ALT_INT", AltitudeRef.HOME, True),
    ned.MAV_FRAME_GLOBAL_TERRAIN_ALT: GlobalFrame("GLOBAL_TERRAIN_ALT", AltitudeRef.TERRAIN, False),
    ned.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: GlobalFrame("GLOBAL_TERRAIN_ALT_INT", AltitudeRef.TERRAIN, True),
}


# --- translation ---------------------------------------------------------------------------------


def new_record() -> Record:
    """Every SETPOINT field unset: zeros, the identity attitude."""
    z3 = np.zeros(3)
    return {"x_w": z3.copy(), "q_wb": np.array([1.0, 0.0, 0.0, 0.0]), "v_w": z3.copy(), "a_w": z3.copy(),
            "f_b": z3.copy(), "w_b": z3.copy(), "yaw_rad": 0.0, "yaw_rate_rad_s": 0.0, "mask": 0}


Groups = tuple[bool, bool]  # (x and y used, z used)


def _groups(tm: int, v: Vector) -> Groups:
    x, y, z = (not tm & bit for bit in v.ignore)
    if x != y:
        raise _Refuse("xy_unalike", f"setpoint rejected: set x and y alike ({v.name})")
    return x, z


def _check_mask(tm: int, used: dict[Vector, Groups]) -> None:
    """PX4's rules on the whole type_mask."""
    any_vector = any(any(g) for g in used.values())
    if not any_vector:
        if tm & P.YAW_IGNORE and tm & P.YAW_RATE_IGNORE:
            raise _Refuse("empty", "setpoint rejected: sets nothing")
        raise _Refuse("no_translation", "setpoint rejected: no position, velocity or accel")
    if any(used[ACCELERATION]) and tm & P.FORCE_SET:
        raise _Refuse("force_set", "setpoint rejected: force (FORCE_SET) unsupported")


def _finite(value: float, what: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise _Refuse("non_finite", f"setpoint rejected: {what} not finite")
    return v


def _read(m: Any, v: Vector, g: Groups) -> Array:
    """The vector's used components (finite, or refused); 0 for the others."""
    out = np.zeros(3)
    for i, (name, used) in enumerate(zip(v.fields, (g[0], g[0], g[1]), strict=True)):
        if used:
            out[i] = _finite(getattr(m, name), v.name)
    return out


def _put(rec: Record, v: Vector, value_enu: Array, g: Groups) -> None:
    """Into the record: the used groups of a world ENU vector; the others stay 0."""
    rec[v.record] = np.where([g[0], g[0], g[1]], value_enu, 0.0)
    rec["mask"] |= int(v.xy) * g[0] | int(v.z) * g[1]


def _need(vehicle: Vehicle | None) -> Vehicle:
    if vehicle is None:
        raise _Refuse("no_state", "setpoint rejected: no vehicle state yet")
    return vehicle


def _whole(axes: SetpointAxes, g: Groups, frame: str, v: Vector) -> None:
    """A vector to be turned by the full attitude must be whole: each axis of it reaches every world axis."""
    if axes is BODY and g != (True, True):
        raise _Refuse("partial_body", f"setpoint rejected: partial {v.name} in {frame}")


def _direction(rec: Record, m: Any, v: Vector, g: Groups, axes: SetpointAxes, frame: str,
               vehicle: Vehicle | None) -> None:
    """A velocity or an acceleration, into the record (world ENU)."""
    if not any(g):
        return
    _whole(axes, g, frame, v)
    value = _read(m, v, g)
    R = _need(vehicle).R_ned_frd if axes is not NED_ else np.eye(3)
    _put(rec, v, ned.ned_to_enu(ned.setpoint_to_ned(axes, value, R)), g)


def _yaw(rec: Record, m: Any, tm: int) -> None:
    if not tm & P.YAW_IGNORE:
        rec["yaw_rad"] = float(ned.yaw_ned_to_enu(_finite(m.yaw, "yaw")))
        rec["mask"] |= int(M.YAW)
    if not tm & P.YAW_RATE_IGNORE:
        rec["yaw_rate_rad_s"] = -_finite(m.yaw_rate, "yaw rate")  # about down (NED) -> about up (ENU)
        rec["mask"] |= int(M.YAW_RATE)


def _finished(rec: Record) -> Record:
    """A last guard: every float finite (messages.decode would refuse the record otherwise)."""
    for k, val in rec.items():
        if k != "mask" and not np.all(np.isfinite(val)):
            raise _Refuse("non_finite", "setpoint rejected: out of range")
    return rec


def _refusing(f: Callable[..., Record]) -> Callable[..., Record | Refused]:
    """A converter whose refusals (and nothing else) become values."""
    @functools.wraps(f)
    def wrapped(*args: Any) -> Record | Refused:
        try:
            return f(*args)
        except _Refuse as r:
            return r.refused
    return wrapped


def _frame_of(table: dict, m: Any) -> Any:
    frame = table.get(int(m.coordinate_frame))
    if frame is None:
        raise _Refuse("unsupported_frame", f"setpoint rejected: frame {int(m.coordinate_frame)} unsupported")
    return frame


def _begin(m: Any) -> tuple[int, dict, Record]:
    """Both SET_POSITION_TARGET_* messages: the type_mask, the groups of axes each vector uses (checked),
    and an empty record."""
    tm = int(m.type_mask)
    used = {v: _groups(tm, v) for v in VECTORS}
    _check_mask(tm, used)
    return tm, used, new_record()


@_refusing
def position_target_local(m: Any, vehicle: Vehicle | None) -> Record:
    """SET_POSITION_TARGET_LOCAL_NED -> a translation record, or Refused (module docstring)."""
    frame: LocalFrame = _frame_of(LOCAL_FRAMES, m)
    tm, used, rec = _begin(m)
    g = used[POSITION]
    if any(g):
        if isinstance(frame.position, str):
            raise _Refuse("body_position", f"setpoint rejected: {frame.position}")
        _whole(frame.position.axes, g, frame.name, POSITION)
        value = _read(m, POSITION, g)
        if frame.position.from_vehicle:
            veh = _need(vehicle)
            value = veh.x_ned + ned.setpoint_to_ned(frame.position.axes, value, veh.R_ned_frd)
        _put(rec, POSITION, ned.ned_to_enu(value), g)
    _direction(rec, m, VELOCITY, used[VELOCITY], frame.velocity, frame.name, vehicle)
    _direction(rec, m, ACCELERATION, used[ACCELERATION], frame.acceleration, frame.name, vehicle)
    _yaw(rec, m, tm)
    return _finished(rec)


LAT_MAX_E7, LON_MAX_E7 = 900_000_000, 1_800_000_000


@_refusing
def position_target_global(m: Any, home: HomePosition) -> Record:
    """SET_POSITION_TARGET_GLOBAL_INT -> a translation record, or Refused: lat_int, lon_int [degE7]
    and alt through the flat-earth map at ``home`` (gcs_bridge/ned.py), velocities and accelerations NED."""
    frame: GlobalFrame = _frame_of(GLOBAL_FRAMES, m)
    tm, used, rec = _begin(m)
    g = used[POSITION]
    if any(g):
        lat, lon, alt = home.lat_deg, home.lon_deg, 0.0
        if g[0]:
            lat_e7, lon_e7 = int(m.lat_int), int(m.lon_int)
            if abs(lat_e7) > LAT_MAX_E7 or abs(lon_e7) > LON_MAX_E7:
                raise _Refuse("lat_lon", "setpoint rejected: lat/lon out of range")
            lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
        if g[1]:
            alt = _finite(m.alt, "alt")
        _put(rec, POSITION, ned.global_setpoint_to_enu(lat, lon, alt, frame.alt, home), g)
    _direction(rec, m, VELOCITY, used[VELOCITY], NED_, frame.name, None)
    _direction(rec, m, ACCELERATION, used[ACCELERATION], NED_, frame.name, None)
    _yaw(rec, m, tm)
    return _finished(rec)


# --- rotation ------------------------------------------------------------------------------------


def _attitude(q: Any) -> Array:
    """q (w, x, y, z) of FRD in NED -> of FLU in ENU, or refused unless a unit quaternion."""
    qa = np.array([float(c) for c in q], dtype=float)
    if qa.shape != (4,) or not np.all(np.isfinite(qa)) or abs(float(np.linalg.norm(qa)) - 1.0) > Q_NORM_TOL:
        raise _Refuse("quaternion", "attitude setpoint rejected: bad quaternion")
    return ned.quat_ned_frd_to_enu_flu(qa / np.linalg.norm(qa))


def _force(m: Any) -> Array:
    tb = extension_floats(m, THRUST_BODY_OFFSET, 3)
    if tb is None:
        raise _Refuse("no_thrust_body", "force setpoint rejected: no thrust_body")
    if not all(math.isfinite(v) and abs(v) <= 1.0 for v in tb):
        raise _Refuse("bad_thrust_body", "force setpoint rejected: thrust_body > 1 or NaN")
    return ned.frd_to_flu(np.array(tb, dtype=float))


def _thrust(rec: Record, m: Any, tm: int) -> None:
    """The thrust part: thrust_body (FORCE) or the collective thrust (THRUST), unless ignored."""
    if tm & T.THRUST_BODY_SET:
        rec["f_b"], rec["mask"] = _force(m), rec["mask"] | int(M.FORCE)
    elif not tm & T.THROTTLE_IGNORE:
        thrust = float(m.thrust)
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise _Refuse("bad_thrust", "attitude setpoint rejected: thrust not in [0, 1]")
        rec["f_b"], rec["mask"] = np.array([0.0, 0.0, thrust]), rec["mask"] | int(M.THRUST)


def _body_rates(m: Any, tm: int) -> Array:
    yaw = 0.0 if tm & T.BODY_YAW_RATE_IGNORE else float(m.body_yaw_rate)
    w_frd = np.array([float(m.body_roll_rate), float(m.body_pitch_rate), yaw])
    if not np.all(np.isfinite(w_frd)):
        raise _Refuse("non_finite", "attitude setpoint rejected: rates not finite")
    return ned.frd_to_flu(w_frd)


@_refusing
def attitude_target(m: Any) -> Record:
    """SET_ATTITUDE_TARGET -> a rotation record, or Refused (module docstring)."""
    tm = int(m.type_mask)
    rec = new_record()
    if not tm & T.ATTITUDE_IGNORE:
        rec["q_wb"], rec["mask"] = _attitude(m.q), int(M.ATTITUDE)
        _thrust(rec, m, tm)
        return _finished(rec)
    if tm & T.THRUST_BODY_SET:
        raise _Refuse("force_no_attitude", "force setpoint rejected: no attitude")
    roll, pitch = not tm & T.BODY_ROLL_RATE_IGNORE, not tm & T.BODY_PITCH_RATE_IGNORE
    if roll != pitch:
        raise _Refuse("rates_unalike", "attitude setpoint rejected: set roll, pitch alike")
    if not roll:
        if tm & T.THROTTLE_IGNORE and tm & T.BODY_YAW_RATE_IGNORE:
            raise _Refuse("empty", "attitude setpoint rejected: sets nothing")
        raise _Refuse("no_rotation", "attitude setpoint rejected: no attitude or rates")
    rec["w_b"], rec["mask"] = _body_rates(m, tm), int(M.BODY_RATES)
    _thrust(rec, m, tm)
    return _finished(rec)
