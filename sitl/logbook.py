"""One vehicle's flight log as PX4 topics in a ULog file (sitl/ulog.py; docs/sitl.md "Flight logs").

Pure: the logger process (sitl/logger.py) feeds it the vehicle's Zenoh messages, decoded, with
their simulated times; it writes PX4-shaped topics (NED and FRD, as PX4's: gcs_bridge/ned.py):

| topic | from | rate |
|---|---|---|
| vehicle_local_position, vehicle_attitude | the estimate flying on sensors, else the truth | 50 Hz |
| vehicle_local_position_groundtruth, vehicle_attitude_groundtruth | the plant's truth | 50 Hz |
| actuator_outputs | the torques the plant applies (docs/mavlink.md "Actuators and rotors") | 50 Hz |
| sensor_combined | the estimator's IMU sample (flying on sensors) | 50 Hz |
| vehicle_status | the autopilot's mode, arming, failsafe | 10 Hz |
| vehicle_local_position_setpoint, vehicle_attitude_setpoint | its reference | 10 Hz |

Timestamps are the vehicle's simulated time [us]. Status texts are logged strings; parameters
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
                       ("bool", "failsafe"), ("uint8_t", "vehicle_type")],
    "vehicle_local_position_setpoint": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
                                        ("float", "vx"), ("float", "vy"), ("float", "vz"), ("float", "yaw")],
    "vehicle_attitude_setpoint": [("uint64_t", "timestamp"), ("float[4]", "q_d"), ("float[3]", "thrust_body")],
}
MSG_ID = {name: i for i, name in enumerate(FORMATS)}
VEHICLE_TYPE_ROTARY_WING = 1


class VehicleLog:
    """A ULog of one vehicle: :meth:`start` (info, parameters), then the ``on_*`` messages."""

    def __init__(self, fh: BinaryIO, home, start_us: int = 0) -> None:
        self.w = ULogWriter(fh, start_us)
        self.home = home
        self.on_estimate_seen = False  # flying on sensors: the estimate is vehicle_local_position
        self.last_text = ""
        self.params: dict[str, float] = {}

    def start(self, info: dict[str, str | int], params: Iterable[tuple[str, float, bool]]) -> None:
        for name, fields in FORMATS.items():
            self.w.format(name, fields)
        for k, v in info.items():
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
                      dt_us: int) -> None:
        """The estimator's IMU sample (body FLU), in FRD as PX4's sensor_combined."""
        self.w.data(MSG_ID["sensor_combined"], t_ns // 1000, *map(float, ned.flu_to_frd(gyro_b)), dt_us, 0,
                    *map(float, ned.flu_to_frd(accel_b)), dt_us)

    def on_status(self, t_ns: int, st: dict) -> None:
        t_us = t_ns // 1000
        mode = FlightMode(int(st["mode"]))
        self.w.data(MSG_ID["vehicle_status"], t_us, ARMING_ARMED if st["armed"] else ARMING_STANDBY,
                    NAV_STATE[mode], bool(st["failsafe"]), VEHICLE_TYPE_ROTARY_WING)
        x_ref, q_ref = np.asarray(st["x_ref"], float), np.asarray(st["q_ref"], float)
        if np.all(np.isfinite(x_ref)) and np.all(np.isfinite(q_ref)):
            x = ned.enu_to_ned(x_ref)
            yaw = float(ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(q_ref)))[2])
            nan = math.nan
            self.w.data(MSG_ID["vehicle_local_position_setpoint"], t_us, *map(float, x), nan, nan, nan, yaw)
            self.w.data(MSG_ID["vehicle_attitude_setpoint"], t_us, *map(float, ned.quat_enu_flu_to_ned_frd(q_ref)),
                        nan, nan, nan)
        text = st.get("text", "")
        if text and text != self.last_text:
            self.last_text = text
            self.w.log(int(st.get("severity", 6)), t_us, text)

    def on_param(self, name: str, value: float, is_int: bool) -> None:
        """A value the autopilot reports: a change if it differs from the last one logged."""
        if self.params.get(name) != value:
            self.params[name] = value
            self.w.param(name, value, is_int)
