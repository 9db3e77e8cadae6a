"""The messages the bridge sends of the vehicle: one registry of message id, default rate and encoder.

Every encoder is a pure function of a :class:`View` (a snapshot of what the bridge knows) and
returns the messages to send (none when the data is not there yet). Streams with a default rate go
out unprompted on simulated time (PX4-like rates; the plant's telemetry is 50 Hz);
SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change a link's rates; REQUEST_MESSAGE sends any
registered message once. Messages are built without a link (pymavlink's ``*_encode`` methods only
construct them); the link frames and signs them.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

# 'development' is the common dialect plus the messages not yet moved into it (AVAILABLE_MODES,
# CURRENT_MODE); on the wire the common messages are identical.
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from gcs_bridge.link import RawMessage
from gcs_bridge.px4_modes import AVAILABLE, STD_NON_STANDARD, custom_mode, standard_mode
from tricopter_common import gimbal, so3
from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.messages import (
    ACTUATOR_FAILSAFE,
    BATTERY_FAILSAFE,
    GEOFENCE_FAILSAFE,
    BatteryWarning,
    EstFlags,
    FlightMode,
    LandedState,
)
from tricopter_common.params import ActuatorLimits, HomePosition

A = mavlink
# Any: pyright sees the generated *_encode signatures but not how many fields an unpacked ndarray gives
E: Any = mavlink.MAVLink(None)  # an encoder only: its *_encode methods build message objects, nothing else
CAPABILITIES = (A.MAV_PROTOCOL_CAPABILITY_MISSION_INT | A.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | A.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | A.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | A.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | A.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | A.MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER)
# PROTOCOL_VERSION (300) is in the MAVLink spec but in no pymavlink 2.4.50 dialect; QGroundControl
# asks for it and falls back to MAVLink 1 without it, so it is framed by hand (link.RawMessage).
PROTOCOL_VERSION_ID = 300
PROTOCOL_VERSION_CRC_EXTRA = 217
MAX_RATE_HZ = 50.0  # the vehicle's telemetry rate: a faster stream would repeat itself
SILENT_AFTER_S = 1.5  # no autopilot status for this long (wall clock; it publishes at >= 2 Hz): gone
STATE_STALE_S = 1.0  # the autopilot's last plant state older than this: CRITICAL (and not ready)
SENSORS = (A.MAV_SYS_STATUS_SENSOR_3D_GYRO | A.MAV_SYS_STATUS_SENSOR_3D_ACCEL | A.MAV_SYS_STATUS_SENSOR_GPS
           | A.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | A.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | A.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | A.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | A.MAV_SYS_STATUS_PREARM_CHECK)
POS_ONLY = 0b0000_1111_1111_1000  # POSITION_TARGET_LOCAL_NED type_mask: position only
RATES_IGNORED = 0b0000_0111  # ATTITUDE_TARGET type_mask: body rates ignored
G0 = 9.80665  # standard gravity [m/s^2]: SCALED_IMU's milli-g
IMU_FIELDS = (A.HIGHRES_IMU_UPDATED_XACC | A.HIGHRES_IMU_UPDATED_YACC | A.HIGHRES_IMU_UPDATED_ZACC
              | A.HIGHRES_IMU_UPDATED_XGYRO | A.HIGHRES_IMU_UPDATED_YGYRO | A.HIGHRES_IMU_UPDATED_ZGYRO)
MAG_FIELDS = A.HIGHRES_IMU_UPDATED_XMAG | A.HIGHRES_IMU_UPDATED_YMAG | A.HIGHRES_IMU_UPDATED_ZMAG
# GPS_RAW_INT of the simulated receiver: a clear sky (HDOP 0.8, VDOP 1.2, 16 satellites)
GPS_HDOP_X100, GPS_VDOP_X100, GPS_SATELLITES = 80, 120, 16
# ESTIMATOR_STATUS flags: attitude once the filter runs; velocity and relative position (vision is
# a local frame: no absolute horizontal position) while it is aided
EST_ATTITUDE = A.ESTIMATOR_ATTITUDE
EST_AIDED = (A.ESTIMATOR_VELOCITY_HORIZ | A.ESTIMATOR_VELOCITY_VERT | A.ESTIMATOR_POS_HORIZ_REL
             | A.ESTIMATOR_POS_VERT_ABS | A.ESTIMATOR_PRED_POS_HORIZ_REL)


@dataclass(frozen=True)
class View:
    """What the encoders may use. Internal frames: world ENU, body FLU, quaternions w, x, y, z."""

    vehicle_id: int
    home: HomePosition
    t_sim_s: float  # the bridge's simulated time
    unix_s: float
    y: NDArray[np.float64] | None = None  # the plant state (x, q, v, w, ...), None before the first
    status: dict | None = None  # the autopilot's last STATUS, None before the first
    autopilot_silent: bool = False
    errors_comm: int = 0
    pos_target_enu: NDArray[np.float64] | None = None  # the last offboard position target
    att_target_R_enu_flu: NDArray[np.float64] | None = None  # the last offboard attitude target
    # flying on sensors: the autopilot's last EST_STATUS (its fields, and t_s: its simulated time),
    # None flying on the truth or when it is stale: the estimator streams then send nothing
    est: dict | None = None
    truth: NDArray[np.float64] | None = None  # the plant's true state (SIM_STATE), None before the first
    u_applied: NDArray[np.float64] | None = None  # the torques the plant applies (9, N m), None before the first
    limits: ActuatorLimits = ActuatorLimits()  # the actuators' full scale (SERVO_OUTPUT_RAW)

    @property
    def t_boot_ms(self) -> int:
        return int(self.t_sim_s * 1000) & 0xFFFFFFFF

    @property
    def mode(self) -> FlightMode:
        return FlightMode(self.status["mode"]) if self.status else FlightMode.IDLE


Encoder = Callable[[View, float], list]


@dataclass(frozen=True)
class Stream:
    """A message the bridge sends: its id, its default rate [Hz] (0: off unless asked; None: on request
    only, no interval), and its encoder (view, REQUEST_MESSAGE param2) -> messages."""

    name: str
    msg_id: int
    rate_hz: float | None
    encode: Encoder

    @property
    def default_interval_s(self) -> float:
        return 1.0 / self.rate_hz if self.rate_hz else math.inf


# --- encoders ----------------------------------------------------------------------------------
def heartbeat(v: View, _arg: float = 0.0) -> list:
    st = v.status
    armed = bool(st and st["armed"])
    base = (A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | A.MAV_MODE_FLAG_GUIDED_ENABLED | A.MAV_MODE_FLAG_STABILIZE_ENABLED
            | (A.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
    if st is None or v.y is None:
        status = A.MAV_STATE_BOOT
    elif st["failsafe"] or st["state_age_s"] > STATE_STALE_S or v.autopilot_silent:
        status = A.MAV_STATE_CRITICAL
    else:
        status = A.MAV_STATE_ACTIVE if armed else A.MAV_STATE_STANDBY
    return [E.heartbeat_encode(A.MAV_TYPE_TRICOPTER, A.MAV_AUTOPILOT_GENERIC, base, custom_mode(v.mode), status)]


def sys_status(v: View, _arg: float = 0.0) -> list:
    st = v.status
    # a failsafe makes every sensor unhealthy, but the actuator one only the motor outputs (the
    # STATUSTEXT names the VA or rotor) and the battery's only the battery
    failsafe = st["failsafe"] & ~(ACTUATOR_FAILSAFE | BATTERY_FAILSAFE | GEOFENCE_FAILSAFE) if st else 0
    health = SENSORS if (st and not failsafe and not v.autopilot_silent) else 0
    if st and st["act_faults"]:
        health &= ~A.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    if st and not st["armed"] and st["state_age_s"] > STATE_STALE_S:  # arming would be refused (stale);
        health &= ~A.MAV_SYS_STATUS_PREARM_CHECK            # always healthy when armed (MAVLink spec)
    # errors_comm: "dropped packets on all links (corrupted on reception)": every message refused
    # (malformed, wrong target, non-finite, unsigned) and every Zenoh drop
    volt_mv, cur_ca, rem = battery_now(st)[:3]
    present = SENSORS | A.MAV_SYS_STATUS_SENSOR_BATTERY if rem >= 0 else SENSORS
    if rem >= 0 and cast(dict, st)["bat_warn"] < BatteryWarning.CRITICAL:  # rem >= 0: battery_now had a STATUS
        health |= A.MAV_SYS_STATUS_SENSOR_BATTERY
    if st and st["fence_on"]:  # PX4: present and enabled with a fence, unhealthy while breached
        present |= A.MAV_SYS_STATUS_GEOFENCE
        health = health | A.MAV_SYS_STATUS_GEOFENCE if not st["fence_breached"] else health & ~A.MAV_SYS_STATUS_GEOFENCE
    return [E.sys_status_encode(present, present, health, 200, min(volt_mv, 0xFFFF), cur_ca, rem, 0,
                                min(v.errors_comm, 0xFFFF), 0, 0, 0, 0)]


def battery_now(st: dict | None) -> tuple[int, int, int, int, int]:
    """The battery in MAVLink's units, from the autopilot's STATUS: (voltage [mV], current [cA],
    remaining [%], consumed [mAh], time remaining [s]), with MAVLink's unknowns (UINT16_MAX, -1, -1,
    -1, 0) without a reading (an ideal pack: no battery model)."""
    if not st or not st["bat_cells"] or not math.isfinite(st["bat_v"]):
        return 0xFFFF, -1, -1, -1, 0
    t = st["bat_time_s"]
    return (int(round(max(st["bat_v"], 0.0) * 1000)), int(round(min(max(st["bat_a"], 0.0) * 100, 32767))),
            int(round(min(max(st["bat_rem"], 0.0), 1.0) * 100)), int(round(max(st["bat_mah"], 0.0))),
            int(round(min(t, 2**31 - 1))) if math.isfinite(t) and t > 0 else 0)


def system_time(v: View, _arg: float = 0.0) -> list:
    return [E.system_time_encode(int(v.unix_s * 1e6), v.t_boot_ms)]


# BatteryWarning -> MAV_BATTERY_CHARGE_STATE
CHARGE_STATE = {BatteryWarning.NONE: A.MAV_BATTERY_CHARGE_STATE_OK, BatteryWarning.LOW: A.MAV_BATTERY_CHARGE_STATE_LOW,
                BatteryWarning.CRITICAL: A.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                BatteryWarning.EMERGENCY: A.MAV_BATTERY_CHARGE_STATE_EMERGENCY}


def battery_status(v: View, _arg: float = 0.0) -> list:
    """BATTERY_STATUS 0, as PX4 sends it: the cells' mean voltage in the first len(cells) slots
    (a pack monitor measures the whole pack), the current, consumed charge, remaining and time
    remaining from the autopilot's reading; temperature not measured (INT16_MAX)."""
    st = v.status
    volt_mv, cur_ca, rem, mah, t_s = battery_now(st)
    if rem < 0:
        return [E.battery_status_encode(0, A.MAV_BATTERY_FUNCTION_ALL, A.MAV_BATTERY_TYPE_LIPO, INT16_MAX,
                                        [0xFFFF] * 10, -1, -1, -1, -1)]
    assert st is not None
    n = min(int(st["bat_cells"]), 10)
    cell = min(int(round(volt_mv / int(st["bat_cells"]))), 0xFFFE)
    return [E.battery_status_encode(0, A.MAV_BATTERY_FUNCTION_ALL, A.MAV_BATTERY_TYPE_LIPO, INT16_MAX,
                                    [cell] * n + [0xFFFF] * (10 - n), cur_ca, mah, -1, rem, t_s,
                                    CHARGE_STATE[BatteryWarning(int(st["bat_warn"]))])]


def extended_sys_state(v: View, _arg: float = 0.0) -> list:
    landed = v.status["landed"] if v.status else LandedState.UNDEFINED
    return [E.extended_sys_state_encode(A.MAV_VTOL_STATE_UNDEFINED, landed)]


def mission_current(v: View, _arg: float = 0.0, seq: int | None = None) -> list:
    """MISSION_CURRENT from the vehicle's status; ``seq``: the item just set current (its status may
    not be here yet). total is UINT16_MAX without a mission (0 would mean "not supported")."""
    st = v.status
    count = int(st["mission_count"]) if st else 0
    cur = seq if seq is not None else (max(int(st["mission_seq"]), 0) if st else 0)
    state = int(st["mission_state"]) if st else A.MISSION_STATE_UNKNOWN
    in_mission = 1 if v.mode == FlightMode.MISSION and st else 2
    return [E.mission_current_encode(cur, count if count > 0 else 0xFFFF, state, in_mission)]


def current_mode(v: View, _arg: float = 0.0) -> list:
    cm = custom_mode(v.mode)
    return [E.current_mode_encode(standard_mode(v.mode), cm, cm)]


def available_modes_monitor(_v: View, _arg: float = 0.0) -> list:
    return [E.available_modes_monitor_encode(0)]  # the set of modes never changes


def available_modes(_v: View, index: float = 0.0) -> list:
    """AVAILABLE_MODES: all of them (index 0) or the one at index 1..N."""
    i_req = int(index) if math.isfinite(index) else 0
    n = len(AVAILABLE)
    return [E.available_modes_encode(n, i, a.standard, custom_mode(a.mode), a.properties,
                                     a.name.encode() if a.standard == STD_NON_STANDARD else b"")  # GCSs name the rest
            for i, a in enumerate(AVAILABLE, start=1) if i_req in (0, i)]


def home_position(v: View, _arg: float = 0.0) -> list:
    h = v.home
    return [E.home_position_encode(int(h.lat_deg * 1e7), int(h.lon_deg * 1e7), int(h.alt_m * 1000), 0.0, 0.0, 0.0,
                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)]


def autopilot_version(v: View, _arg: float = 0.0) -> list:
    uid = (0x5443 << 48) | (0x5349 << 32) | (v.vehicle_id + 1)  # unique per vehicle (MAVSDK tells them apart)
    return [E.autopilot_version_encode(CAPABILITIES, (0 << 24) | (1 << 16) | (0 << 8) | 255, 0, 0, 0,
                                       [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)]


def protocol_version(_v: View, _arg: float = 0.0) -> list:
    payload = struct.pack("<HHH8s8s", 200, 100, 200, b"\0" * 8, b"\0" * 8)  # version, min, max, hashes
    return [RawMessage("PROTOCOL_VERSION", PROTOCOL_VERSION_ID, PROTOCOL_VERSION_CRC_EXTRA, payload)]


def _pose(v: View):
    """(x ENU, v ENU, R NED/FRD, w FRD) of the plant state."""
    y = v.y
    assert y is not None  # the callers return early without a plant state
    return (y[STATE.X], y[STATE.V], ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(y[STATE.Q])),
            ned.flu_to_frd(y[STATE.W]))


def attitude(v: View, _arg: float = 0.0) -> list:
    if v.y is None:
        return []
    _, _, R_ned, w_frd = _pose(v)
    r, p, yw = ned.euler_ned_frd(R_ned)
    return [E.attitude_encode(v.t_boot_ms, r, p, yw, *w_frd)]


def attitude_quaternion(v: View, _arg: float = 0.0) -> list:
    if v.y is None:
        return []
    q = ned.quat_enu_flu_to_ned_frd(v.y[STATE.Q])
    return [E.attitude_quaternion_encode(v.t_boot_ms, *q, *ned.flu_to_frd(v.y[STATE.W]))]


def local_position_ned(v: View, _arg: float = 0.0) -> list:
    if v.y is None:
        return []
    return [E.local_position_ned_encode(v.t_boot_ms, *ned.enu_to_ned(v.y[STATE.X]), *ned.enu_to_ned(v.y[STATE.V]))]


def global_position_int(v: View, _arg: float = 0.0) -> list:
    if v.y is None:
        return []
    x_enu, v_enu, R_ned, _ = _pose(v)
    lat, lon, alt = ned.local_enu_to_global(x_enu, v.home)
    v_ned = ned.enu_to_ned(v_enu)
    return [E.global_position_int_encode(v.t_boot_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                         int(x_enu[2] * 1000), int(v_ned[0] * 100), int(v_ned[1] * 100),
                                         int(v_ned[2] * 100), ned.heading_cdeg(R_ned))]


def gps_raw_int(v: View, _arg: float = 0.0) -> list:
    """The GNSS receiver's last fix, as PX4 sends its receiver's: outdoors the simulated one (its
    epoch, its accuracy; RTK fixed for an RTK receiver); on other sensors no receiver (fix type
    NO_GPS, the stream kept for the GCS's indicator); on the truth an ideal receiver at the truth."""
    est = v.est
    if est is not None:
        if not est["flags"] & EstFlags.GNSS:
            return [E.gps_raw_int_encode(_t_usec(est), A.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535, 65535, 65535,
                                         0)]
        lat, lon, alt = ned.local_enu_to_global(est["gnss_pos_w"], v.home)
        v_ned = ned.enu_to_ned(est["gnss_vel_w"])
        fix = A.GPS_FIX_TYPE_RTK_FIXED if est["flags"] & EstFlags.RTK else A.GPS_FIX_TYPE_3D_FIX
        h_mm, v_mm = (min(int(s * 1000), 2 ** 32 - 1) for s in (est["gnss_h_sigma_m"], est["gnss_v_sigma_m"]))
        cog = int(math.degrees(math.atan2(v_ned[1], v_ned[0])) % 360.0 * 100) if np.hypot(*v_ned[:2]) > 0.2 else 65535
        return [E.gps_raw_int_encode(int(est["gnss_t_s"] * 1e6), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                     GPS_HDOP_X100, GPS_VDOP_X100, int(np.hypot(v_ned[0], v_ned[1]) * 100), cog,
                                     GPS_SATELLITES, h_acc=h_mm, v_acc=v_mm)]
    if v.y is None:
        return []
    lat, lon, alt = ned.local_enu_to_global(v.y[STATE.X], v.home)
    v_ned = ned.enu_to_ned(v.y[STATE.V])
    return [E.gps_raw_int_encode(int(v.t_sim_s * 1e6), A.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7),
                                 int(alt * 1000), 80, 120, int(np.hypot(v_ned[0], v_ned[1]) * 100), 65535, 16)]


def vfr_hud(v: View, _arg: float = 0.0) -> list:
    if v.y is None:
        return []
    x_enu, v_enu, R_ned, _ = _pose(v)
    _, _, alt = ned.local_enu_to_global(x_enu, v.home)
    v_ned = ned.enu_to_ned(v_enu)
    speed = float(np.hypot(v_ned[0], v_ned[1]))
    return [E.vfr_hud_encode(speed, speed, ned.heading_cdeg(R_ned) // 100, 0, float(alt), float(-v_ned[2]))]


def position_target_local_ned(v: View, _arg: float = 0.0) -> list:
    st = v.status
    if v.pos_target_enu is not None:
        tgt = v.pos_target_enu
    elif st is not None and np.all(np.isfinite(st["x_ref"])):
        tgt = st["x_ref"]
    else:
        return []
    return [E.position_target_local_ned_encode(v.t_boot_ms, A.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                               *ned.enu_to_ned(np.asarray(tgt)), 0, 0, 0, 0, 0, 0, 0, 0)]


def attitude_target(v: View, _arg: float = 0.0) -> list:
    st = v.status
    if v.att_target_R_enu_flu is not None:
        q = ned.quat_enu_flu_to_ned_frd(so3.rot_to_quat(v.att_target_R_enu_flu))
    elif st is not None and np.all(np.isfinite(st["q_ref"])):
        q = ned.quat_enu_flu_to_ned_frd(st["q_ref"])
    else:
        return []
    return [E.attitude_target_encode(v.t_boot_ms, RATES_IGNORED, list(q), 0, 0, 0, 0.0)]


# --- the estimator (flying on sensors) and the truth --------------------------------------------------
def _t_usec(est: dict) -> int:
    return int(round(est["t_s"] * 1e6))


def highres_imu(v: View, _arg: float = 0.0) -> list:
    """The IMU sample of the estimate's period, body FRD; outdoors also the magnetometer's last
    sample (gauss, FRD) and the barometer's height (pressure_alt, m above the home's ground)."""
    est = v.est
    if est is None:
        return []
    a, w = ned.flu_to_frd(est["accel_b"]), ned.flu_to_frd(est["gyro_b"])
    fields, m, h = IMU_FIELDS, (0.0, 0.0, 0.0), 0.0
    if est["flags"] & EstFlags.MAG:
        m = ned.flu_to_frd(est["mag_b_gauss"])
        fields |= MAG_FIELDS
    if est["flags"] & EstFlags.BARO:
        h = float(est["baro_h_m"])
        fields |= A.HIGHRES_IMU_UPDATED_PRESSURE_ALT
    return [E.highres_imu_encode(_t_usec(est), *a, *w, *m, 0.0, 0.0, h, 0.0, fields, 0)]


def _int16(x: float) -> int:
    return int(max(-32767, min(32767, round(x))))


def scaled_imu(v: View, _arg: float = 0.0) -> list:
    """The same sample in milli-g and mrad/s (int16, saturated), body FRD; no magnetometer, and
    temperature 0 ("not provided")."""
    est = v.est
    if est is None:
        return []
    a = ned.flu_to_frd(est["accel_b"]) / G0 * 1000.0
    w = ned.flu_to_frd(est["gyro_b"]) * 1000.0
    return [E.scaled_imu_encode(int(est["t_s"] * 1000) & 0xFFFFFFFF, *map(_int16, a), *map(_int16, w), 0, 0, 0, 0)]


def odometry(v: View, _arg: float = 0.0) -> list:
    """The estimate as PX4 sends it: pose in LOCAL_NED, velocity and rates in BODY_FRD, the pose and
    velocity covariances from the filter's sigmas (rates: unknown, NaN), the resets as reset_counter."""
    est, y = v.est, v.y
    if est is None or y is None:
        return []
    R = so3.quat_to_rot(y[STATE.Q])
    pose = np.zeros((6, 6))
    pose[:3, :3] = np.diag(ned.variances_enu_to_ned(np.square(est["pos_sigma_w"])))
    pose[3:, 3:] = np.diag(ned.variances_flu_to_frd(np.square(est["att_sigma_b"])))
    vel = np.zeros((6, 6))
    vel[:3, :3] = ned.cov_enu_to_body_frd(np.square(est["vel_sigma_w"]), R)
    vel[3, 3] = vel[4, 4] = vel[5, 5] = math.nan
    aided = bool(est["flags"] & EstFlags.AIDED)
    return [E.odometry_encode(_t_usec(est), A.MAV_FRAME_LOCAL_NED, A.MAV_FRAME_BODY_FRD, *ned.enu_to_ned(y[STATE.X]),
                              list(ned.quat_enu_flu_to_ned_frd(y[STATE.Q])), *ned.enu_to_body_frd(y[STATE.V], R),
                              *ned.flu_to_frd(y[STATE.W]), ned.urt_from_matrix(pose), ned.urt_from_matrix(vel),
                              est["resets"] & 0xFF, A.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if aided else 0)]


def estimator_status(v: View, _arg: float = 0.0) -> list:
    """ESTIMATOR_STATUS: the solution flags, the aiding's test ratio (its chi-square over the gate,
    > 1: rejected; position and height share the one 6-dof innovation), 0 for what is not fused
    (velocity, magnetometer, height above ground, airspeed), the position's 1-sigma accuracy."""
    est = v.est
    if est is None:
        return []
    flags = EST_ATTITUDE | (EST_AIDED if est["flags"] & EstFlags.AIDED else 0)
    sx, sy, sz = est["pos_sigma_w"]
    r = float(est["test_ratio"])
    return [E.estimator_status_encode(_t_usec(est), flags, 0.0, r, r, 0.0, 0.0, 0.0, float(math.hypot(sx, sy)),
                                      float(sz))]


def sim_state(v: View, _arg: float = 0.0) -> list:
    """The plant's truth (for tools that compare it with the estimate): attitude, body rates (FRD),
    position from the home, NED velocity; the acceleration is not in the plant's state: NaN."""
    y = v.truth
    if y is None:
        return []
    R_ned = ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(y[STATE.Q]))
    q = ned.quat_enu_flu_to_ned_frd(y[STATE.Q])
    roll, pitch, yaw = ned.euler_ned_frd(R_ned)
    lat, lon, alt = ned.local_enu_to_global(y[STATE.X], v.home)
    v_ned = ned.enu_to_ned(y[STATE.V])
    return [E.sim_state_encode(*q, roll, pitch, yaw, math.nan, math.nan, math.nan, *ned.flu_to_frd(y[STATE.W]),
                               lat, lon, alt, 0.0, 0.0, *v_ned, int(round(lat * 1e7)), int(round(lon * 1e7)))]


# --- the VAs as gimbal devices 1-3, the autopilot component their manager (docs/mavlink.md) ------
GIMBAL_FLAGS = A.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME  # roll, pitch: the horizon; yaw: the heading
GIMBAL_CAP_FLAGS = 0  # no axis a client may command: the vectoring controller points them
AUTOPILOT_COMPID = 1


def _devices(arg: float) -> range:
    """The gimbal devices a request is for: param2 1..3 one of them, anything else all three."""
    i = int(arg) if math.isfinite(arg) else 0
    return range(i, i + 1) if 1 <= i <= N_VA else range(1, N_VA + 1)


def gimbal_device_attitude_status(v: View, arg: float = 0.0) -> list:
    """Each VA's rotor axis as its gimbal's pointing direction (ned.gimbal_pointing), the vehicle's
    heading as delta_yaw. The angular velocity is NaN: the VA's includes the propeller's spin,
    which a gimbal does not have, and no ground station reads it."""
    if v.y is None:
        return []
    R_wb = so3.quat_to_rot(v.y[STATE.Q])
    out, nan = [], math.nan
    for dev in _devices(arg):
        q_bi = v.y[va_q(dev - 1)]
        n = float(np.linalg.norm(q_bi))
        if not 0.5 < n < 2.0:  # no VA attitude in this state (NaN, or none yet)
            continue
        axis_b = so3.quat_to_rot(q_bi / n)[:, 2]  # R_bi e3 (Q_i's or the gimbal frame's): the rotor axis
        q, _, _, heading = ned.gimbal_pointing(R_wb, axis_b)
        out.append(E.gimbal_device_attitude_status_encode(0, 0, v.t_boot_ms, GIMBAL_FLAGS, q, nan, nan, nan, 0,
                                                          delta_yaw=heading, delta_yaw_velocity=nan,
                                                          gimbal_device_id=dev))
    return out


def gimbal_manager_information(v: View, arg: float = 0.0) -> list:
    """One per device (REQUEST_MESSAGE param2: its id, 0 all): no capability, since the VAs are
    not pointed from outside; the whole sphere is reachable."""
    return [E.gimbal_manager_information_encode(v.t_boot_ms, GIMBAL_CAP_FLAGS, dev, 0.0, 0.0, -math.pi / 2,
                                                math.pi / 2, -math.pi, math.pi) for dev in _devices(arg)]


def gimbal_manager_status(v: View, arg: float = 0.0) -> list:
    """One per device: the autopilot itself in primary control (QGroundControl then says another
    component has control, and sends it no setpoints)."""
    sysid = v.vehicle_id + 1
    return [E.gimbal_manager_status_encode(v.t_boot_ms, GIMBAL_FLAGS, dev, sysid, AUTOPILOT_COMPID, 0, 0)
            for dev in _devices(arg)]


# --- actuators and rotors (docs/mavlink.md "Actuators and rotors") -------------------------------
# ESC_INFO and ESC_STATUS are in the MAVLink spec (common.xml) but in no pymavlink 2.4.50 dialect:
# framed by hand, as PROTOCOL_VERSION is (id, CRC extra; their payloads below)
ESC_INFO_ID, ESC_INFO_CRC_EXTRA = 290, 251
ESC_STATUS_ID, ESC_STATUS_CRC_EXTRA = 291, 10
ESC_CONNECTION_TYPE_DSHOT = 5
INT16_MAX = 32767  # ESC_INFO's temperature: not measured
N_ACTUATORS = 3 * N_VA  # per VA: the torques about its gimbal frame's x, y (the gimbal) and z (the spin)
ACTUATORS_ACTIVE = (1 << N_ACTUATORS) - 1
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
PWM_MID_US, PWM_HALF_US = 1500, 500  # SERVO_OUTPUT_RAW: 1000 us is -full scale, 2000 us +full scale


def _t_sim_usec(v: View) -> int:
    return int(v.t_sim_s * 1e6)


def actuator_output_status(v: View, _arg: float = 0.0) -> list:
    """The 9 actuator torques [N m] the plant applies, VA by VA: actuator[3 i + k] is VA i's torque
    about its gimbal frame's axis k (x, y: the gimbal's two torques; z: the motor's spin torque)."""
    u = v.u_applied
    if u is None:
        return []
    return [E.actuator_output_status_encode(_t_sim_usec(v), ACTUATORS_ACTIVE,
                                            [float(x) for x in u] + [0.0] * (32 - N_ACTUATORS))]


def servo_output_pwm(u: NDArray[np.float64], limits: ActuatorLimits) -> list[int]:
    """The 9 torques as PWM widths for tools that read SERVO_OUTPUT_RAW: 1500 us is 0, 1000 and
    2000 us the limits (gimbal_torque_max_nm for x, y; spin_torque_max_nm for z), clamped."""
    full = np.tile([limits.gimbal_torque_max_nm, limits.gimbal_torque_max_nm, limits.spin_torque_max_nm], N_VA)
    return [int(round(PWM_MID_US + PWM_HALF_US * x)) for x in np.clip(np.asarray(u, dtype=float) / full, -1.0, 1.0)]


def servo_output_raw(v: View, _arg: float = 0.0) -> list:
    """servo1..9 as :func:`servo_output_pwm`, servo10..16 unused (0)."""
    if v.u_applied is None:
        return []
    pwm = servo_output_pwm(v.u_applied, v.limits) + [0] * (16 - N_ACTUATORS)
    return [E.servo_output_raw_encode(_t_sim_usec(v) & 0xFFFFFFFF, 0, *pwm)]


def rotor_rpm(y: NDArray[np.float64]) -> list[int]:
    """Each rotor's spin rate relative to its gimbal (what its ESC measures; gimbal.joint_rates), in
    rpm, signed as the spin about the rotor axis; 0 at the gimbal lock, where it is undefined."""
    out = []
    for i in range(N_VA):
        q = y[va_q(i)]
        n = float(np.linalg.norm(q))
        if not 0.5 < n < 2.0:
            out.append(0)
            continue
        R_bi = so3.quat_to_rot(q / n)
        th1, th2, _ = gimbal.joint_angles(R_bi)
        if abs(math.cos(th2)) < 1e-6:
            out.append(0)
            continue
        spin = gimbal.joint_rates(R_bi, y[va_w(i)], y[STATE.W])[2]
        out.append(int(round(spin * RAD_S_TO_RPM)) if math.isfinite(spin) else 0)
    return out


def esc_status(v: View, _arg: float = 0.0) -> list:
    """ESC 0-2: each rotor's rpm (:func:`rotor_rpm`, from the plant's state: a simulated ESC reports
    the truth); voltage and current are not simulated (NaN)."""
    if v.truth is None:
        return []
    rpm = rotor_rpm(v.truth) + [0] * (4 - N_VA)
    nan4 = [math.nan] * 4
    payload = struct.pack("<Q4i4f4fB", _t_sim_usec(v), *rpm, *nan4, *nan4, 0)
    return [RawMessage("ESC_STATUS", ESC_STATUS_ID, ESC_STATUS_CRC_EXTRA, payload)]


def esc_info(v: View, _arg: float = 0.0) -> list:
    """The three ESCs: online, no failure, no error, temperature not measured. ``counter``: the
    commands each has received, one per 1 kHz control period of simulated time."""
    if v.truth is None:
        return []
    payload = struct.pack("<Q4IH4H4h4B", _t_sim_usec(v), 0, 0, 0, 0, v.t_boot_ms & 0xFFFF, 0, 0, 0, 0,
                          *([INT16_MAX] * N_VA + [0] * (4 - N_VA)), 0, N_VA, ESC_CONNECTION_TYPE_DSHOT,
                          (1 << N_VA) - 1)
    return [RawMessage("ESC_INFO", ESC_INFO_ID, ESC_INFO_CRC_EXTRA, payload)]


# --- feasibility (docs/feasibility.md) ----------------------------------------------------------
# STATUS's a_max_w directions (world ENU: up, down, +x east, -x west, +y north, -y south) by name
A_MAX_NAMES = ("AMAX_UP", "AMAX_DOWN", "AMAX_E", "AMAX_W", "AMAX_N", "AMAX_S")
MARGIN_NAME = "FEAS_MARG"


def named_value_float(v: View, _arg: float = 0.0) -> list:
    """The autopilot's feasibility at its reference: FEAS_MARG (1 - the largest rotor thrust over
    the spin limit's; < 0 infeasible) and the largest acceleration each way [m/s^2]; nothing
    without a reference (on the ground, disarmed)."""
    st = v.status
    if st is None or not math.isfinite(st.get("margin", math.nan)):
        return []
    vals = [(MARGIN_NAME, st["margin"])] + list(zip(A_MAX_NAMES, st["a_max_w"], strict=True))
    return [E.named_value_float_encode(v.t_boot_ms, name.encode(), float(x)) for name, x in vals
            if math.isfinite(x)]


# --- the geofence --------------------------------------------------------------------------------------
def fence_status(v: View, _arg: float = 0.0) -> list:
    """FENCE_STATUS while a fence is defined and checked (GF_ACTION not 0): breached now, the breaches
    so far, the last one's FENCE_BREACH and when it began (ms since boot, simulated). Mitigation:
    NONE (GF_ACTION's hold, return or land, not a velocity limit)."""
    st = v.status
    if st is None or not st["fence_on"]:
        return []
    return [E.fence_status_encode(int(st["fence_breached"]), int(st["fence_count"]), int(st["fence_type"]),
                                  int(st["fence_t_ms"]), A.FENCE_MITIGATE_NONE)]


# --- orbit (MAV_CMD_DO_ORBIT) ----------------------------------------------------------------------
def orbit_execution_status(v: View, _arg: float = 0.0) -> list:
    """In ORBIT, what PX4's FlightTaskOrbit reports (its ORBIT_EXECUTION_STATUS stream): the radius
    (> 0 clockwise, as MAV_CMD_DO_ORBIT), the centre in MAV_FRAME_GLOBAL (latitude and longitude degE7,
    altitude AMSL [m]); nothing in another mode, or before the autopilot says where the centre is."""
    st = v.status
    if st is None or v.mode != FlightMode.ORBIT:
        return []
    c, r = np.asarray(st["orbit_c_w"], dtype=float), float(st["orbit_r_m"])
    if not (np.all(np.isfinite(c)) and math.isfinite(r)):
        return []
    lat, lon, alt = ned.local_enu_to_global(c, v.home)
    return [E.orbit_execution_status_encode(_t_sim_usec(v), r, A.MAV_FRAME_GLOBAL, int(round(lat * 1e7)),
                                            int(round(lon * 1e7)), float(alt))]


def _stream(name: str, rate_hz: float | None, encode: Encoder, msg_id: int | None = None) -> Stream:
    return Stream(name, getattr(A, f"MAVLINK_MSG_ID_{name}") if msg_id is None else msg_id, rate_hz, encode)


# The registry. HEARTBEAT first: at start, and after a plant restart, it goes out before the rest.
REGISTRY: tuple[Stream, ...] = (
    _stream("HEARTBEAT", 1.0, heartbeat),
    _stream("SYS_STATUS", 1.0, sys_status),
    _stream("EXTENDED_SYS_STATE", 2.0, extended_sys_state),
    _stream("ATTITUDE", 20.0, attitude),
    _stream("ATTITUDE_QUATERNION", 20.0, attitude_quaternion),
    _stream("LOCAL_POSITION_NED", 20.0, local_position_ned),
    _stream("GLOBAL_POSITION_INT", 10.0, global_position_int),
    _stream("HOME_POSITION", 0.5, home_position),
    _stream("GPS_RAW_INT", 5.0, gps_raw_int),
    _stream("BATTERY_STATUS", 1.0, battery_status),
    _stream("VFR_HUD", 4.0, vfr_hud),
    _stream("POSITION_TARGET_LOCAL_NED", 10.0, position_target_local_ned),
    _stream("ATTITUDE_TARGET", 10.0, attitude_target),
    _stream("SYSTEM_TIME", 1.0, system_time),
    # PX4's rates on its GCS link (normal mode): ESTIMATOR_STATUS 0.5 Hz, the rest on request (its
    # onboard mode has HIGHRES_IMU 50, ODOMETRY 30, ESTIMATOR_STATUS 1: SET_MESSAGE_INTERVAL).
    # HIGHRES_IMU before SIM_STATE: at one rate both go out in the same pass, with the same view.
    _stream("HIGHRES_IMU", 0.0, highres_imu),
    _stream("SCALED_IMU", 0.0, scaled_imu),
    _stream("ODOMETRY", 0.0, odometry),
    _stream("ESTIMATOR_STATUS", 0.5, estimator_status),
    _stream("SIM_STATE", 0.0, sim_state),
    # the VAs as gimbals: device attitude 5 Hz (PX4's GCS link: 1 Hz), manager status 0.5 Hz (PX4's);
    # information on request, as QGroundControl asks for it
    _stream("GIMBAL_DEVICE_ATTITUDE_STATUS", 5.0, gimbal_device_attitude_status),
    _stream("GIMBAL_MANAGER_STATUS", 0.5, gimbal_manager_status),
    _stream("GIMBAL_MANAGER_INFORMATION", None, gimbal_manager_information),
    # the actuators: PX4's rates on its GCS link (ESC_* 1 Hz, SERVO_OUTPUT_RAW 1 Hz); it sends
    # ACTUATOR_OUTPUT_STATUS on request only, this vehicle at 5 Hz as its gimbals
    _stream("ACTUATOR_OUTPUT_STATUS", 5.0, actuator_output_status),
    _stream("SERVO_OUTPUT_RAW", 1.0, servo_output_raw),
    _stream("ESC_INFO", 1.0, esc_info, msg_id=ESC_INFO_ID),
    _stream("ESC_STATUS", 1.0, esc_status, msg_id=ESC_STATUS_ID),
    _stream("NAMED_VALUE_FLOAT", 1.0, named_value_float),  # PX4's rate
    _stream("ORBIT_EXECUTION_STATUS", 2.0, orbit_execution_status),  # PX4's GCS-link rate, in ORBIT only
    _stream("MISSION_CURRENT", 1.0, mission_current),
    _stream("FENCE_STATUS", 1.0, fence_status),  # with a fence (ArduPilot's 1 Hz on its GCS link)
    _stream("CURRENT_MODE", 1.0, current_mode),
    _stream("AVAILABLE_MODES_MONITOR", 0.2, available_modes_monitor),
    _stream("AUTOPILOT_VERSION", None, autopilot_version),
    _stream("AVAILABLE_MODES", None, available_modes),
    _stream("PROTOCOL_VERSION", None, protocol_version, msg_id=PROTOCOL_VERSION_ID),
)
BY_ID: dict[int, Stream] = {s.msg_id: s for s in REGISTRY}
BY_NAME: dict[str, Stream] = {s.name: s for s in REGISTRY}
STREAMED: tuple[Stream, ...] = tuple(s for s in REGISTRY if s.rate_hz is not None)

# REQUEST_DATA_STREAM groups (legacy) -> streams
DATA_STREAMS: dict[int, tuple[str, ...]] = {
    A.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "BATTERY_STATUS"),
    A.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    A.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    A.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    A.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),  # as ArduPilot (no RC here)
    A.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME",),
}
DATA_STREAMS[A.MAV_DATA_STREAM_ALL] = tuple(n for names in DATA_STREAMS.values() for n in names)
assert all(n in BY_NAME and BY_NAME[n].rate_hz for names in DATA_STREAMS.values() for n in names)


def default_intervals() -> dict[int, float]:
    """A link's stream intervals [s] at start: msg id -> 1 / default rate (inf: off)."""
    return {s.msg_id: s.default_interval_s for s in STREAMED}


def interval_of(us: float, stream: Stream) -> float | None:
    """SET_MESSAGE_INTERVAL's param2 [us] as an interval [s]: -1 off, 0 the default, > 0 at most
    MAX_RATE_HZ; None if invalid."""
    if not math.isfinite(us):
        return None
    if us == -1:
        return math.inf
    if us == 0:
        return stream.default_interval_s
    if us > 0:
        return max(us * 1e-6, 1.0 / MAX_RATE_HZ)
    return None


CATCH_UP_S = 0.5  # a stream late by less than this keeps its phase (one message per call until caught up)


class Schedule:
    """A periodic event on simulated time: due at start, then every interval. A late one is made up
    for, one per call, while it is less than max(interval, CATCH_UP_S) late: a bridge that a busy
    core holds up for 250 ms still sends its 10 Hz stream ten times a second of simulated time
    (it lost one each time, seen on one core). After a longer gap it starts afresh."""

    def __init__(self) -> None:
        self.next_due: dict[int, float] = {}

    def due(self, key: int, interval_s: float, now: float) -> bool:
        if not math.isfinite(interval_s):
            return False
        due = self.next_due.get(key, now)
        if now + 1e-9 < due:
            return False
        self.next_due[key] = due + interval_s if now - due < max(interval_s, CATCH_UP_S) else now + interval_s
        return True

    def reset(self, key: int | None = None) -> None:
        if key is None:
            self.next_due.clear()
        else:
            self.next_due.pop(key, None)
