"""One vehicle's flight log as PX4 topics in a ULog file (sitl/ulog.py; docs/sitl.md "Flight logs").

Pure: the logger process (sitl/logger.py) feeds it the vehicle's Zenoh messages, decoded, with
their simulated times; it writes PX4-shaped topics (NED and FRD, as PX4's: gcs_bridge/ned.py):

| topic | from | rate |
|---|---|---|
| vehicle_local_position, vehicle_attitude, vehicle_angular_velocity | the estimate on sensors, else the truth | 50 Hz |
| vehicle_global_position | the same, in latitude, longitude and altitude | 50 Hz |
| vehicle_{local_position,attitude,angular_velocity}_groundtruth | the plant's truth | 50 Hz |
| actuator_outputs | the torques the plant applies (docs/mavlink.md "Actuators and rotors") | 50 Hz |
| sensor_combined | the estimator's IMU sample (flying on sensors) | 50 Hz |
| vehicle_status | the autopilot's mode, arming, failsafe | 10 Hz |
| vehicle_local_position_setpoint, vehicle_attitude_setpoint, vehicle_rates_setpoint | its reference | 10 Hz |
| manual_control_setpoint | the sticks (MANUAL_CONTROL), as they come | up to 50 Hz |
| vehicle_gps_position, vehicle_air_data | outdoors: the receiver's fix, the barometer (the estimator's) | 50 Hz |
| battery_status | the autopilot's battery reading (with a battery model) | 10 Hz |

Timestamps are the vehicle's simulated time [us]. The names and fields are PX4's, what Flight
Review's plots read (PX4/flight_review configured_plots.py); the info ``ver_data_format`` 2 says
vehicle_gps_position has ``latitude_deg``/``longitude_deg``/``altitude_msl_m``. Status texts are
logged strings; parameters
are the defaults in the definitions and every value the autopilot reports as a change.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from gcs_bridge import ned
from sitl.ulog import ULogWriter
from tricopter_common import so3
from tricopter_common.layout import STATE
from tricopter_common.messages import FlightMode

# PX4's vehicle_status nav_state values for each mode
NAV_STATE = {FlightMode.IDLE: 4, FlightMode.TAKEOFF: 17, FlightMode.HOLD: 4, FlightMode.OFFBOARD: 14,
             FlightMode.LAND: 18, FlightMode.RETURN: 5, FlightMode.MISSION: 3, FlightMode.TRAJECTORY: 14}
ARMING_STANDBY, ARMING_ARMED = 1, 2

POSITION = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float", "x"), ("float", "y"),
            ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"), ("float", "heading"),
            ("bool", "xy_valid"), ("bool", "z_valid"), ("bool", "v_xy_valid"), ("bool", "v_z_valid"),
            ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt")]
ATTITUDE = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[4]", "q")]
ANGULAR_VELOCITY = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[3]", "xyz")]
FORMATS: dict[str, list[tuple[str, str]]] = {
    "vehicle_local_position": POSITION,
    "vehicle_local_position_groundtruth": POSITION,
    "vehicle_attitude": ATTITUDE,
    "vehicle_attitude_groundtruth": ATTITUDE,
    "actuator_outputs": [("uint64_t", "timestamp"), ("uint32_t", "noutputs"), ("float[16]", "output")],
    "sensor_combined": [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("uint32_t", "gyro_integral_dt"),
                        ("int32_t", "accelerometer_timestamp_relative"), ("float[3]", "accelerometer_m_s2"),
                        ("uint32_t", "accelerometer_integral_dt")],
    "vehicle_status": [("uint64_t", "timestamp"), ("uint8_t", "arming_state"), ("uint8_t", "nav_state"),
                       ("bool", "failsafe"), ("bool", "failsafe_and_user_took_over"), ("uint8_t", "vehicle_type"),
                       ("bool", "is_vtol")],
    "vehicle_local_position_setpoint": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
                                        ("float", "vx"), ("float", "vy"), ("float", "vz"), ("float", "yaw")],
    "vehicle_attitude_setpoint": [("uint64_t", "timestamp"), ("float[4]", "q_d"), ("float[3]", "thrust_body")],
    "vehicle_angular_velocity": ANGULAR_VELOCITY,
    "vehicle_angular_velocity_groundtruth": ANGULAR_VELOCITY,
    "vehicle_rates_setpoint": [("uint64_t", "timestamp"), ("float", "roll"), ("float", "pitch"), ("float", "yaw"),
                               ("float[3]", "thrust_body")],
    "vehicle_global_position": [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("double", "lat"),
                                ("double", "lon"), ("float", "alt"), ("float", "eph"), ("float", "epv")],
    "manual_control_setpoint": [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("bool", "valid"),
                                ("uint8_t", "data_source"), ("float", "roll"), ("float", "pitch"), ("float", "yaw"),
                                ("float", "throttle"), ("float", "flaps"), ("float", "aux1"), ("float", "aux2"),
                                ("float", "aux3"), ("float", "aux4"), ("float", "aux5"), ("float", "aux6"),
                                ("bool", "sticks_moving"), ("uint16_t", "buttons")],
    "vehicle_gps_position": [("uint64_t", "timestamp"), ("uint64_t", "time_utc_usec"), ("double", "latitude_deg"),
                             ("double", "longitude_deg"), ("double", "altitude_msl_m"), ("float", "s_variance_m_s"),
                             ("float", "eph"), ("float", "epv"), ("float", "hdop"), ("float", "vdop"),
                             ("int32_t", "noise_per_ms"), ("int32_t", "jamming_indicator"), ("float", "vel_m_s"),
                             ("float", "vel_n_m_s"), ("float", "vel_e_m_s"), ("float", "vel_d_m_s"),
                             ("bool", "vel_ned_valid"), ("uint8_t", "fix_type"), ("uint8_t", "satellites_used")],
    "vehicle_air_data": [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float", "baro_alt_meter")],
    "battery_status": [("uint64_t", "timestamp"), ("float", "voltage_v"), ("float", "current_a"),
                       ("float", "discharged_mah"), ("float", "remaining"), ("float", "time_remaining_s"),
                       ("float", "temperature"), ("uint8_t", "cell_count"), ("uint8_t", "warning"),
                       ("bool", "connected"), ("uint8_t", "id")],
}
MSG_ID = {name: i for i, name in enumerate(FORMATS)}
VEHICLE_TYPE_ROTARY_WING = 1
MANUAL_SOURCE_MAVLINK = 2  # PX4's manual_control_setpoint data_source: SOURCE_MAVLINK_0
GPS_FIX_3D, GPS_FIX_RTK_FIXED = 3, 6
GPS_SATELLITES = 12  # a nominal count: the receiver model has no constellation
GPS_EPOCH_S = 1.7e9  # time_utc_usec of simulated time 0 (the receiver model has no UTC): a fixed epoch


class VehicleLog:
    """A ULog of one vehicle: :meth:`start` (info, parameters), then the ``on_*`` messages."""

    def __init__(self, fh: BinaryIO, home, start_us: int = 0) -> None:
        self.w = ULogWriter(fh, start_us)
        self.home = home
        self.on_estimate_seen = False  # flying on sensors: the estimate is vehicle_local_position
        self.last_text = ""
        self.last_fix_t = math.nan
        self.params: dict[str, float] = {}

    def start(self, info: dict[str, str | int], params: Iterable[tuple[str, float, bool]]) -> None:
        for name, fields in FORMATS.items():
            self.w.format(name, fields)
        for k, v in {"ver_data_format": 2, **info}.items():
            self.w.info(k, v)
        for name, value, is_int in params:
            self.w.param(name, value, is_int)
            self.params[name] = value
        self.w.begin_data()
        for name, i in MSG_ID.items():
            self.w.subscribe(i, name)

    def _pose(self, topic: str, t_us: int, y: NDArray[np.float64]) -> None:
        x, v = ned.enu_to_ned(y[STATE.X]), ned.enu_to_ned(y[STATE.V])
        q = ned.quat_enu_flu_to_ned_frd(y[STATE.Q])
        heading = float(ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(y[STATE.Q])))[2])
        h = self.home
        self.w.data(MSG_ID[f"vehicle_local_position{topic}"], t_us, t_us, *map(float, x), *map(float, v), heading,
                    True, True, True, True, h.lat_deg, h.lon_deg, h.alt_m)
        self.w.data(MSG_ID[f"vehicle_attitude{topic}"], t_us, t_us, *map(float, q))
        self.w.data(MSG_ID[f"vehicle_angular_velocity{topic}"], t_us, t_us, *map(float, ned.flu_to_frd(y[STATE.W])))
        if not topic:  # the estimate (or the truth flying on it), in the world's coordinates
            lat, lon, alt = ned.local_enu_to_global(y[STATE.X], h)
            self.w.data(MSG_ID["vehicle_global_position"], t_us, t_us, float(lat), float(lon), float(alt),
                        math.nan, math.nan)

    def on_state(self, t_ns: int, y: NDArray[np.float64], u_applied: NDArray[np.float64]) -> None:
        """The plant's telemetry: the truth, and the torques it applies."""
        t_us = t_ns // 1000
        self._pose("_groundtruth", t_us, y)
        if not self.on_estimate_seen:
            self._pose("", t_us, y)
        out = [float(v) for v in u_applied] + [0.0] * (16 - len(u_applied))
        self.w.data(MSG_ID["actuator_outputs"], t_us, len(u_applied), *out)

    def on_estimate(self, t_ns: int, y: NDArray[np.float64]) -> None:
        self.on_estimate_seen = True
        self._pose("", t_ns // 1000, y)

    def on_est_status(self, t_ns: int, gyro_b: NDArray[np.float64], accel_b: NDArray[np.float64],
                      dt_us: int, outdoor: dict | None = None) -> None:
        """The estimator's IMU sample (body FLU), in FRD as PX4's sensor_combined; outdoors (``outdoor``:
        EST_STATUS's gnss_* and baro_h_m fields, ``gnss``/``baro`` when there are readings) the last
        fix as vehicle_gps_position, when it is a new one, and the barometer as vehicle_air_data."""
        t_us = t_ns // 1000
        self.w.data(MSG_ID["sensor_combined"], t_us, *map(float, ned.flu_to_frd(gyro_b)), dt_us, 0,
                    *map(float, ned.flu_to_frd(accel_b)), dt_us)
        if not outdoor:
            return
        if outdoor.get("gnss") and outdoor["gnss_t_s"] != self.last_fix_t:
            self.last_fix_t = outdoor["gnss_t_s"]
            lat, lon, alt = ned.local_enu_to_global(np.asarray(outdoor["gnss_pos_w"], float), self.home)
            vn, ve, vd = map(float, ned.enu_to_ned(np.asarray(outdoor["gnss_vel_w"], float)))
            eph, epv = float(outdoor["gnss_h_sigma_m"]), float(outdoor["gnss_v_sigma_m"])
            fix = GPS_FIX_RTK_FIXED if eph < 0.1 else GPS_FIX_3D
            self.w.data(MSG_ID["vehicle_gps_position"], int(round(outdoor["gnss_t_s"] * 1e6)),
                        int((GPS_EPOCH_S + outdoor["gnss_t_s"]) * 1e6), float(lat), float(lon), float(alt), 0.1,
                        eph, epv, 0.8, 1.2, 0, 0, math.hypot(vn, ve), vn, ve, vd, True, fix, GPS_SATELLITES)
        if outdoor.get("baro"):
            self.w.data(MSG_ID["vehicle_air_data"], t_us, t_us, float(self.home.alt_m + outdoor["baro_h_m"]))

    def on_manual(self, t_ns: int, sticks: dict) -> None:
        """The sticks (the bridge's MANUAL: roll, pitch, yaw and throttle in [-1, 1], as PX4 normalises
        MANUAL_CONTROL), as PX4's manual_control_setpoint."""
        t_us = t_ns // 1000
        aux = [float(a) for a in sticks["aux"][:6]]
        self.w.data(MSG_ID["manual_control_setpoint"], t_us, t_us, True, MANUAL_SOURCE_MAVLINK, float(sticks["roll"]),
                    float(sticks["pitch"]), float(sticks["yaw"]), float(sticks["throttle"]), 0.0, *aux,
                    False, int(sticks["buttons"]) & 0xFFFF)

    def on_status(self, t_ns: int, st: dict) -> None:
        t_us = t_ns // 1000
        mode = FlightMode(int(st["mode"]))
        self.w.data(MSG_ID["vehicle_status"], t_us, ARMING_ARMED if st["armed"] else ARMING_STANDBY,
                    NAV_STATE[mode], bool(st["failsafe"]), False, VEHICLE_TYPE_ROTARY_WING, False)
        if st.get("bat_cells"):  # a battery reading (the plant's pack model), as PX4's battery_status
            self.w.data(MSG_ID["battery_status"], t_us, float(st["bat_v"]), float(st["bat_a"]), float(st["bat_mah"]),
                        float(st["bat_rem"]), float(st["bat_time_s"]), math.nan, int(st["bat_cells"]),
                        int(st["bat_warn"]), True, 0)
        x_ref, q_ref = np.asarray(st["x_ref"], float), np.asarray(st["q_ref"], float)
        if np.all(np.isfinite(x_ref)) and np.all(np.isfinite(q_ref)):
            x = ned.enu_to_ned(x_ref)
            yaw = float(ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(q_ref)))[2])
            nan = math.nan
            v = ned.enu_to_ned(np.asarray(st.get("v_ref", (nan, nan, nan)), float))
            self.w.data(MSG_ID["vehicle_local_position_setpoint"], t_us, *map(float, x), *map(float, v), yaw)
            self.w.data(MSG_ID["vehicle_attitude_setpoint"], t_us, *map(float, ned.quat_enu_flu_to_ned_frd(q_ref)),
                        nan, nan, nan)
            w = ned.flu_to_frd(np.asarray(st.get("w_ref", (nan, nan, nan)), float))
            self.w.data(MSG_ID["vehicle_rates_setpoint"], t_us, *map(float, w), nan, nan, nan)
        text = st.get("text", "")
        if text and text != self.last_text:
            self.last_text = text
            self.w.log(int(st.get("severity", 6)), t_us, text)

    def on_param(self, name: str, value: float, is_int: bool) -> None:
        """A value the autopilot reports: a change if it differs from the last one logged."""
        if self.params.get(name) != value:
            self.params[name] = value
            self.w.param(name, value, is_int)
