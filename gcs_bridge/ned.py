"""Frame conversions at the MAVLink edge: the one place where ENU/FLU meets NED/FRD.

Frames
------
* Inside the project the world frame is the paper's z-up frame, fixed as **ENU** (x East,
  y North, z Up), and the body (base) frame is **FLU** (x forward, y left, z up = thrust at hover).
  Attitudes are matrices ``R`` mapping body to world (``v_world = R @ v_body``).
* MAVLink uses **LOCAL_NED** (x North, y East, z Down) and body **FRD** (x forward, y right,
  z down). ``ATTITUDE_QUATERNION.q1..q4`` and ``SET_ATTITUDE_TARGET.q`` are the (w, x, y, z)
  quaternion of the FRD body in NED, ``v_ned = R(q) @ v_frd``.

Both changes of axes are proper rotations (determinant +1), so nothing is mirrored:

* ``T`` (ENU <-> NED) swaps x and y and negates z: the half turn about (1, 1, 0)/sqrt(2);
  quaternion (0, 1/sqrt2, 1/sqrt2, 0).
* ``B`` (FLU <-> FRD) negates y and z: the half turn about body x; quaternion (0, 1, 0, 0).

Both are involutions, so each pair ``a_to_b`` / ``b_to_a`` below is the same map, and
``R_ned_frd = T @ R_enu_flu @ B``.

Euler angles
------------
:func:`euler_ned_frd` returns the aerospace ZYX angles of ``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)``
with pitch in [-pi/2, pi/2] and roll, yaw in (-pi, pi]: positive roll = right side down, positive
pitch = nose up, yaw 0 = north, positive clockwise seen from above. An upside-down level vehicle
has roll = pi. At pitch = +-pi/2 (this vehicle can hover there) only yaw -+ roll is defined; we
set roll = 0 and put the whole rotation about the vertical in yaw, which is then the heading of
the body's right axis minus 90 deg (the right axis is horizontal there). Roll is always computed
from the matrix *after* yaw is chosen, so ``from_euler_ned_frd(*euler_ned_frd(R))`` reproduces
``R`` to rounding everywhere, including near and at the singularity.

Geodetic
--------
World (0, 0, 0) is on the ground at :class:`~tricopter_common.params.HomePosition`. Local <->
geodetic uses a flat-earth (local tangent plane) map with the WGS-84 radii of curvature at
home: meridian ``M`` and prime vertical ``N``, both taken at the home altitude (AMSL is used as
the ellipsoidal height; the geoid undulation changes the scale by < 2e-5). ``up`` is along the
home vertical. The map is exactly invertible (round trips are exact to rounding) but departs from
true WGS-84 by O(d^2 / R): about 0.1 m at 1 km and 2-4 m at 5 km from home. Not valid near the
poles. (ArduPilot's own local <-> global map is the same kind of flat-earth approximation.)

Offboard setpoint frames
------------------------
How SET_POSITION_TARGET_LOCAL_NED's and SET_POSITION_TARGET_GLOBAL_INT's vectors reach world NED
(:class:`SetpointAxes`, :func:`setpoint_to_ned`; gcs_bridge/setpoints.py holds the table of frames):

* LOCAL_NED (1): positions absolute, velocities and accelerations NED. LOCAL_OFFSET_NED (7): the
  position is an offset from the vehicle, in NED axes; velocities and accelerations NED.
* BODY_NED (8), as PX4's receiver: a velocity is turned by the vehicle's *heading* only
  (:data:`SetpointAxes.HEADING`: x forward-level, y right-level, z down), an acceleration by its
  full attitude (:data:`SetpointAxes.BODY`); a position is refused (PX4 ignores it).
* BODY_OFFSET_NED (9) is, as the dialect says, BODY_FRD (12): the full attitude for the position
  offset (origin at the vehicle), the velocity and the acceleration. PX4 takes neither.
* The heading (:func:`heading_ned`) is :func:`euler_ned_frd`'s yaw, also where it is singular:
  at pitch +-90 deg (this vehicle hovers there) it is the heading of the body's right axis minus
  90 deg, i.e. where the nose pointed before pitching through the vertical with zero roll; upside
  down and level (roll = pi) it is the heading of the nose. So "forward" in BODY_NED is always
  level and never "up" or "down", whatever the attitude.
* The GLOBAL frames: latitude and longitude through the flat-earth map at home (above); the
  altitude AMSL (GLOBAL 0, GLOBAL_INT 5), above home (GLOBAL_RELATIVE_ALT 3, _INT 6) or above the
  terrain (GLOBAL_TERRAIN_ALT 10, _INT 11): the simulated ground is flat at home's altitude, so
  that is the height above home (:class:`AltitudeRef`, :func:`global_setpoint_to_enu`).
  Velocities and accelerations NED.

:func:`position_target_to_local_ned` is the bridge's earlier reading of the four LOCAL_NED-message
frames (BODY_NED positions absolute, both BODY frames in the heading frame), kept for its callers;
the bridge itself uses the rules above. Note ArduPilot Copter treats BODY_NED *positions* as
offsets from the vehicle, contrary to its wiki and the dialect.
"""

from __future__ import annotations

import enum
import math
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# MAV_FRAME values accepted by SET_POSITION_TARGET_LOCAL_NED (common.xml; tested against pymavlink).
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_FRAME_BODY_FRD = 12
# ... and by SET_POSITION_TARGET_GLOBAL_INT (the _INT ones are the deprecated names of the others there)
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11

# WGS-84 ellipsoid.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

_GIMBAL_EPS = 1e-10  # |cos(pitch)| below which the ZYX angles are treated as gimbal-locked
_S = math.sqrt(0.5)


class _Home(Protocol):
    # read-only: HomePosition is a frozen dataclass
    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def alt_m(self) -> float: ...


def _vec3(v: ArrayLike, name: str = "v") -> Array:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{name}: expected shape (..., 3), got {a.shape}")
    return a


def _mat3(r: ArrayLike, name: str = "R") -> Array:
    a = np.asarray(r, dtype=float)
    if a.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {a.shape}")
    return a


def _scalar_or_array(a: Array) -> Any:
    return float(a) if a.ndim == 0 else a


def wrap_pi(angle: ArrayLike) -> Any:
    """Angle(s) wrapped to (-pi, pi]; a float for scalar input."""
    a = np.asarray(angle, dtype=float)
    return _scalar_or_array(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


# --- vectors -------------------------------------------------------------------------------------


def enu_to_ned(v: ArrayLike) -> Array:
    """World vector(s) (..., 3) ENU -> NED: (e, n, u) -> (n, e, -u). Positions, velocities, accelerations."""
    a = _vec3(v)
    out = np.empty_like(a)
    out[..., 0] = a[..., 1]
    out[..., 1] = a[..., 0]
    out[..., 2] = -a[..., 2]
    return out


def ned_to_enu(v: ArrayLike) -> Array:
    """World vector(s) (..., 3) NED -> ENU: (n, e, d) -> (e, n, -d) (the same involution as enu_to_ned)."""
    return enu_to_ned(v)


def flu_to_frd(v: ArrayLike) -> Array:
    """Body vector(s) (..., 3) FLU -> FRD: (x, y, z) -> (x, -y, -z). Body rates, forces, torques."""
    a = _vec3(v)
    out = np.empty_like(a)
    out[..., 0] = a[..., 0]
    out[..., 1] = -a[..., 1]
    out[..., 2] = -a[..., 2]
    return out


def frd_to_flu(v: ArrayLike) -> Array:
    """Body vector(s) (..., 3) FRD -> FLU (the same involution as flu_to_frd)."""
    return flu_to_frd(v)


# --- attitudes -----------------------------------------------------------------------------------


def R_enu_flu_to_ned_frd(R: ArrayLike) -> Array:
    """Attitude(s) (..., 3, 3) body FLU -> world ENU  ->  body FRD -> world NED: T @ R @ B."""
    a = _mat3(R)
    out = np.empty_like(a)
    out[..., 0, :] = a[..., 1, :]  # T @ R: swap rows 0 and 1, negate row 2
    out[..., 1, :] = a[..., 0, :]
    out[..., 2, :] = -a[..., 2, :]
    out[..., :, 1:] *= -1.0  # @ B: negate columns 1 and 2
    return out


def R_ned_frd_to_enu_flu(R: ArrayLike) -> Array:
    """Attitude(s) (..., 3, 3) body FRD -> world NED  ->  body FLU -> world ENU (same involution)."""
    return R_enu_flu_to_ned_frd(R)


def quat_enu_flu_to_ned_frd(q: ArrayLike) -> Array:
    """Attitude quaternion(s) (..., 4) (w, x, y, z) of FLU in ENU -> of FRD in NED, w >= 0.

    ``q_ned_frd = q_T * q * q_B`` with q_T = (0, 1, 1, 0)/sqrt2 and q_B = (0, 1, 0, 0), expanded.
    The input need not have w >= 0 (q and -q are the same attitude); it is not renormalised.
    """
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"q: expected shape (..., 4), got {a.shape}")
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    out = np.empty_like(a)
    out[..., 0] = -_S * (w + z)
    out[..., 1] = -_S * (x + y)
    out[..., 2] = _S * (y - x)
    out[..., 3] = _S * (z - w)
    return np.where(out[..., :1] < 0.0, -out, out)


def quat_ned_frd_to_enu_flu(q: ArrayLike) -> Array:
    """Attitude quaternion(s) (..., 4) (w, x, y, z) of FRD in NED -> of FLU in ENU, w >= 0 (same map)."""
    return quat_enu_flu_to_ned_frd(q)


# --- Euler angles and heading -------------------------------------------------------------------


def euler_ned_frd(R_ned_frd: ArrayLike) -> tuple[Any, Any, Any]:
    """(roll, pitch, yaw) [rad], aerospace ZYX, of attitude(s) R_ned_frd (..., 3, 3).

    ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi].
    Yaw is the heading of the body x axis projected on the horizontal. Gimbal lock
    (|cos pitch| < 1e-10): roll := 0 and yaw = heading of the body y axis - pi/2. Never NaN for a
    rotation matrix. Floats for a single matrix, arrays for a stack.
    """
    r = _mat3(R_ned_frd)
    r00, r10, r20 = r[..., 0, 0], r[..., 1, 0], r[..., 2, 0]
    r01, r11 = r[..., 0, 1], r[..., 1, 1]
    r02, r12 = r[..., 0, 2], r[..., 1, 2]
    cp = np.hypot(r00, r10)
    pitch = np.arctan2(-r20, cp)
    yaw = np.where(cp > _GIMBAL_EPS, np.arctan2(r10, r00), np.arctan2(-r01, r11))
    # Rz(yaw)^T R = Ry(pitch) Rx(roll); its middle row is (0, cos roll, -sin roll).
    cy, sy = np.cos(yaw), np.sin(yaw)
    roll = np.arctan2(sy * r02 - cy * r12, cy * r11 - sy * r01)
    roll = np.where(roll <= -np.pi, roll + 2.0 * np.pi, roll)
    yaw = np.where(yaw <= -np.pi, yaw + 2.0 * np.pi, yaw)
    return _scalar_or_array(roll), _scalar_or_array(pitch), _scalar_or_array(yaw)


def from_euler_ned_frd(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> Array:
    """R_ned_frd = Rz(yaw) @ Ry(pitch) @ Rx(roll) (aerospace ZYX); broadcasts, shape (..., 3, 3)."""
    ph, th, ps = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cf, sf = np.cos(ph), np.sin(ph)
    ct, st = np.cos(th), np.sin(th)
    cs, ss = np.cos(ps), np.sin(ps)
    r = np.empty(ph.shape + (3, 3))
    r[..., 0, 0] = cs * ct
    r[..., 0, 1] = cs * st * sf - ss * cf
    r[..., 0, 2] = cs * st * cf + ss * sf
    r[..., 1, 0] = ss * ct
    r[..., 1, 1] = ss * st * sf + cs * cf
    r[..., 1, 2] = ss * st * cf - cs * sf
    r[..., 2, 0] = -st
    r[..., 2, 1] = ct * sf
    r[..., 2, 2] = ct * cf
    return r


def heading_cdeg(R_ned_frd: ArrayLike) -> Any:
    """GLOBAL_POSITION_INT.hdg / VFR_HUD-style heading in cdeg, 0..35999, of attitude(s) R_ned_frd.

    The heading of the body x axis projected on the horizontal (= the ZYX yaw), 0 north, 9000
    east. When x is vertical the gimbal-lock yaw of :func:`euler_ned_frd` is used: the heading of
    the body's belly (+z FRD) when nose-up, of its back (-z FRD, the thrust direction) when
    nose-down -- i.e. the direction the nose pointed before pitching through the vertical with
    zero roll. An int for one matrix, an int array for a stack.
    """
    _, _, yaw = euler_ned_frd(R_ned_frd)
    c = np.mod(np.rint(np.degrees(yaw) * 100.0).astype(np.int64), 36000)
    return int(c) if c.ndim == 0 else c


def yaw_ned_to_enu(yaw_ned: ArrayLike) -> Any:
    """Heading angle NED (0 north, clockwise) -> ENU (0 east, counter-clockwise), in (-pi, pi].

    Yaw *rates* about the world vertical just change sign (NED down vs ENU up).
    """
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_ned, dtype=float))


def yaw_enu_to_ned(yaw_enu: ArrayLike) -> Any:
    """Heading angle ENU (0 east, counter-clockwise) -> NED (0 north, clockwise), in (-pi, pi]."""
    return yaw_ned_to_enu(yaw_enu)


# --- a VA as a gimbal device (gimbal protocol v2) -------------------------------------------------

GIMBAL_VERTICAL_EPS = math.sin(math.radians(0.5))  # horizontal part of a rotor axis below which its yaw is 0


def gimbal_pointing(R_enu_flu: ArrayLike, axis_flu: ArrayLike) -> tuple[tuple[float, float, float, float],
                                                                       float, float, float]:
    """A VA's rotor axis (unit, body FLU) as a MAVLink gimbal device's pointing direction, for
    GIMBAL_DEVICE_ATTITUDE_STATUS with GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME.

    The message's q is the gimbal's attitude (w, x, y, z) whose FRD x axis points along the
    rotor axis: roll and pitch relative to the horizon, yaw from the vehicle's heading (docs/
    mavlink.md "The VAs as gimbals"). Roll is 0, since the rotor is symmetric about its axis.
    pitch is the axis' elevation (+pi/2: straight up, a level hover), yaw its azimuth from the
    heading (clockwise seen from above), 0 when the axis is within 0.5 deg of the vertical, where
    it has none. Returns (q, pitch, yaw, heading), heading being the vehicle's yaw as ATTITUDE
    reports it (delta_yaw)."""
    R_nb = R_enu_flu_to_ned_frd(R_enu_flu)
    d_n = R_nb @ flu_to_frd(_vec3(axis_flu, "axis_flu"))
    heading = float(euler_ned_frd(R_nb)[2])
    c, s = math.cos(heading), math.sin(heading)
    x, y, z = c * d_n[0] + s * d_n[1], -s * d_n[0] + c * d_n[1], float(d_n[2])  # Rz(heading)^T d_n
    h = math.hypot(x, y)
    pitch = math.atan2(-z, h)  # NED z down: up is +pi/2
    yaw = math.atan2(y, x) if h > GIMBAL_VERTICAL_EPS else 0.0
    return _zy_quat_f32_safe(pitch, yaw), pitch, yaw, heading


def _zy_quat_f32_safe(pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Rz(yaw) Ry(pitch) as a quaternion (aerospace ZYX, roll 0) whose float32 rounding, as the
    message carries it, still decodes: near +-90 deg, 2 (w y - x z) of the rounded q can exceed 1,
    in float32 or in double arithmetic on the float32 values, and a decoder's asin (QGroundControl's,
    pymavlink's) gives NaN. Such a pitch is pulled towards the horizon in growing steps until both
    decode; over every yaw this takes at most 3.9e-4 rad (0.022 deg), and never more than 1e-3."""
    start, off, step = pitch, 0.0, 1e-6
    for _ in range(40):
        q = _zy_quat(pitch, yaw)
        if _decodes_f32(q):
            return q
        off += step
        step *= 1.5
        pitch = start - math.copysign(min(off, 1e-3), start)
    return _zy_quat(start - math.copysign(1e-3, start), yaw)


def _zy_quat(pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return (cy * cp, -sy * sp, cy * sp, sy * cp)


def _decodes_f32(q: tuple[float, float, float, float]) -> bool:
    w, x, y, z = np.asarray(q, dtype=np.float32)
    s32 = np.float32(2.0) * (w * y - x * z)
    s64 = 2.0 * (float(w) * float(y) - float(x) * float(z))
    return bool(abs(s32) <= 1.0 and abs(s64) <= 1.0)


# --- geodetic ------------------------------------------------------------------------------------


def _radii(home: _Home) -> tuple[float, float]:
    """(M + h, (N + h) cos lat): metres per radian of latitude and of longitude at home."""
    lat = math.radians(home.lat_deg)
    s, c = math.sin(lat), math.cos(lat)
    if c < 1e-6:
        raise ValueError(f"home latitude {home.lat_deg} deg: flat-earth map undefined at the poles")
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    h = float(home.alt_m)
    return WGS84_A * (1.0 - WGS84_E2) / (w * w * w) + h, (WGS84_A / w + h) * c


def _wrap_180(deg: Array) -> Array:
    """Degrees to [-180, 180), untouched (bit-exact) when already there."""
    return np.where((deg >= -180.0) & (deg < 180.0), deg, np.mod(deg + 180.0, 360.0) - 180.0)


def local_enu_to_global(x_enu: ArrayLike, home: _Home) -> tuple[Any, Any, Any]:
    """World ENU position(s) (..., 3) [m] -> (lat_deg, lon_deg, alt_amsl_m); lon in [-180, 180).

    Flat-earth map at home (see the module docstring); relative_alt is just ``x_enu[..., 2]``.
    """
    p = _vec3(x_enu, "x_enu")
    m_lat, m_lon = _radii(home)
    lat = home.lat_deg + np.degrees(p[..., 1] / m_lat)
    lon = _wrap_180(home.lon_deg + np.degrees(p[..., 0] / m_lon))
    alt = home.alt_m + p[..., 2]
    return _scalar_or_array(lat), _scalar_or_array(lon), _scalar_or_array(alt)


def global_to_local_enu(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_amsl_m: ArrayLike, home: _Home) -> Array:
    """(lat_deg, lon_deg, alt_amsl_m) -> world ENU position (..., 3) [m]; inverse of local_enu_to_global."""
    m_lat, m_lon = _radii(home)
    lat, lon, alt = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (lat_deg, lon_deg, alt_amsl_m)))
    dlon = _wrap_180(lon - home.lon_deg)
    out = np.empty(lat.shape + (3,))
    out[..., 0] = np.radians(dlon) * m_lon
    out[..., 1] = np.radians(lat - home.lat_deg) * m_lat
    out[..., 2] = alt - home.alt_m
    return out


# --- covariances ----------------------------------------------------------------------------------
# MAVLink's 6x6 covariances (ODOMETRY pose_covariance, velocity_covariance; VISION_POSITION_ESTIMATE
# covariance) travel as the 21 entries of their upper-right triangle, row by row; "unknown" is a NaN
# first entry. The diagonal's places in those 21:
URT_DIAGONAL = (0, 6, 11, 15, 18, 20)


def urt_from_matrix(m6: ArrayLike) -> list[float]:
    """A 6x6 (symmetric) covariance as the 21 floats of its upper-right triangle, row by row."""
    a = np.asarray(m6, dtype=float)
    if a.shape != (6, 6):
        raise ValueError(f"covariance: expected shape (6, 6), got {a.shape}")
    return [float(a[i, j]) for i in range(6) for j in range(i, 6)]


def urt_diagonal(urt: ArrayLike) -> Array:
    """The 6 variances on the diagonal of a 21-float upper-right triangle."""
    a = np.asarray(urt, dtype=float)
    if a.shape != (21,):
        raise ValueError(f"covariance: expected 21 floats (upper-right triangle), got {a.shape}")
    return a[list(URT_DIAGONAL)]


def variances_enu_to_ned(var_enu: ArrayLike) -> Array:
    """Per-axis variances of a world vector, ENU -> NED (the axes swap; signs do not matter)."""
    return np.abs(enu_to_ned(var_enu))


def variances_ned_to_enu(var_ned: ArrayLike) -> Array:
    """Per-axis variances of a world vector, NED -> ENU (the same map)."""
    return variances_enu_to_ned(var_ned)


def variances_flu_to_frd(var_flu: ArrayLike) -> Array:
    """Per-axis variances of a body vector (or small rotation), FLU -> FRD: unchanged, only signs flip."""
    return np.abs(flu_to_frd(var_flu))


def variances_frd_to_flu(var_frd: ArrayLike) -> Array:
    """Per-axis variances of a body vector (or small rotation), FRD -> FLU (the same map)."""
    return variances_flu_to_frd(var_frd)


def cov_enu_to_body_frd(var_enu: ArrayLike, R_enu_flu: ArrayLike) -> Array:
    """The 3x3 covariance in body FRD axes of a world vector with per-axis variances var_enu
    (independent axes in ENU): R_ned_frd^T diag(var_ned) R_ned_frd."""
    R = R_enu_flu_to_ned_frd(R_enu_flu)
    return R.T @ np.diag(variances_enu_to_ned(var_enu)) @ R


def enu_to_body_frd(v_enu: ArrayLike, R_enu_flu: ArrayLike) -> Array:
    """A world ENU vector (a velocity) in the body FRD axes of attitude R_enu_flu."""
    return flu_to_frd(_mat3(R_enu_flu).T @ _vec3(v_enu))


# --- body-relative MAVLink frames ----------------------------------------------------------------


def body_ned_offset_to_local_ned(offset_body_ned: ArrayLike, yaw_ned: ArrayLike) -> Array:
    """Vector(s) (..., 3) in the heading frame -> LOCAL_NED axes: Rz(yaw_ned) @ v.

    The heading frame is NED rotated about the vertical by the vehicle's current yaw only
    (x forward-level, y right-level, z down); it is how we read MAV_FRAME_BODY_NED and
    MAV_FRAME_BODY_OFFSET_NED directions (module docstring). Only rotates: adding the vehicle
    position for offsets is :func:`position_target_to_local_ned`'s job. Broadcasts over yaw.
    """
    v = _vec3(offset_body_ned, "offset_body_ned")
    c, s = np.cos(yaw_ned), np.sin(yaw_ned)
    x, y = v[..., 0], v[..., 1]
    out = np.empty(np.broadcast_shapes(v.shape, np.shape(c) + (3,)))
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    out[..., 2] = v[..., 2]
    return out


def body_frd_to_local_ned(v_frd: ArrayLike, R_ned_frd: ArrayLike) -> Array:
    """Vector(s) in the full-attitude body FRD frame (MAV_FRAME_BODY_FRD, literally) -> NED: R @ v."""
    return np.einsum("...ij,...j->...i", _mat3(R_ned_frd), _vec3(v_frd, "v_frd"))


def position_target_to_local_ned(
    coordinate_frame: int,
    position: ArrayLike | None,
    velocity: ArrayLike | None,
    acceleration: ArrayLike | None,
    vehicle_position_ned: ArrayLike,
    vehicle_yaw_ned: float,
) -> tuple[Array | None, Array | None, Array | None]:
    """SET_POSITION_TARGET_LOCAL_NED (x, y, z), (vx, vy, vz), (afx, afy, afz) -> LOCAL_NED.

    Frame rules in the module docstring. Pass None for a vector the type_mask ignores; it is
    returned as None. ``vehicle_yaw_ned`` is the current yaw (e.g. from :func:`euler_ned_frd`).
    Raises ValueError for a frame the message does not allow. The yaw / yaw_rate fields are not
    touched: they are absolute NED in every frame.
    """
    frame = int(coordinate_frame)
    if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_NED,
                     MAV_FRAME_BODY_OFFSET_NED):
        raise ValueError(f"SET_POSITION_TARGET_LOCAL_NED: unsupported coordinate_frame {frame}")
    body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)

    def direction(v: ArrayLike | None) -> Array | None:
        if v is None:
            return None
        return body_ned_offset_to_local_ned(v, vehicle_yaw_ned) if body else _vec3(v).copy()

    pos = None
    if position is not None:
        if frame == MAV_FRAME_BODY_OFFSET_NED:
            pos = _vec3(vehicle_position_ned) + body_ned_offset_to_local_ned(position, vehicle_yaw_ned)
        elif frame == MAV_FRAME_LOCAL_OFFSET_NED:
            pos = _vec3(vehicle_position_ned) + _vec3(position)
        else:  # LOCAL_NED and BODY_NED: absolute
            pos = _vec3(position).copy()
    return pos, direction(velocity), direction(acceleration)


# --- offboard setpoint frames (module docstring; gcs_bridge/setpoints.py's tables) ----------------


class SetpointAxes(enum.Enum):
    """The axes a SET_POSITION_TARGET_* vector is given in."""

    NED = "ned"  # world NED
    HEADING = "heading"  # NED turned about the vertical by the vehicle's heading (x forward-level, y right-level)
    BODY = "body"  # body FRD: the vehicle's full attitude


class AltitudeRef(enum.Enum):
    """What a GLOBAL frame's altitude is measured from."""

    AMSL = "amsl"
    HOME = "home"  # the *_RELATIVE_ALT frames
    TERRAIN = "terrain"  # the *_TERRAIN_ALT frames: the simulated ground is flat, at home's altitude


def heading_ned(R_ned_frd: ArrayLike) -> float:
    """The vehicle's heading for the BODY_NED frame [rad, NED]: :func:`euler_ned_frd`'s yaw,
    whose singular cases are the module docstring's (pitch +-90 deg: the right axis' heading - 90
    deg; upside down: the nose's)."""
    return float(euler_ned_frd(_mat3(R_ned_frd))[2])


_TO_NED = {
    SetpointAxes.NED: lambda v, _R: v.copy(),
    SetpointAxes.HEADING: lambda v, R: body_ned_offset_to_local_ned(v, heading_ned(R)),
    SetpointAxes.BODY: lambda v, R: body_frd_to_local_ned(v, R),
}


def setpoint_to_ned(axes: SetpointAxes, v: ArrayLike, R_ned_frd: ArrayLike) -> Array:
    """A setpoint vector (3,) given in ``axes`` -> world NED, for a vehicle of attitude R_ned_frd
    (not used for NED). A direction only: adding the vehicle's position to an offset is the caller's."""
    return _TO_NED[axes](_vec3(v, "v"), _mat3(R_ned_frd))


_ALT_BASE = {AltitudeRef.AMSL: lambda _home: 0.0, AltitudeRef.HOME: lambda home: float(home.alt_m),
             AltitudeRef.TERRAIN: lambda home: float(home.alt_m)}


def global_setpoint_to_enu(lat_deg: float, lon_deg: float, alt_m: float, ref: AltitudeRef, home: _Home) -> Array:
    """A GLOBAL-frame position (latitude, longitude [deg], altitude [m] from ``ref``) -> world ENU [m],
    through the flat-earth map at home (:func:`global_to_local_enu`)."""
    return global_to_local_enu(lat_deg, lon_deg, _ALT_BASE[ref](home) + alt_m, home)
