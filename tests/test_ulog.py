"""The ULog writer (sitl/ulog.py) and the vehicle's log (sitl/logbook.py), read back with pyulog."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from pyulog import ULog

from gcs_bridge import ned
from sitl.logbook import MSG_ID, NAV_STATE, VehicleLog
from sitl.ulog import ULogError, ULogWriter
from tricopter_common import so3
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition


def read(buf: io.BytesIO) -> ULog:
    buf.seek(0)
    return ULog(buf)


def test_a_minimal_log_reads_back():
    buf = io.BytesIO()
    w = ULogWriter(buf, 1_000)
    w.format("thing", [("uint64_t", "timestamp"), ("float[3]", "v"), ("int32_t", "n")])
    w.info("sys_name", "tricopter-sitl")
    w.info("ver_hw_subtype", 7)
    w.param("POS_KX", 100.0)
    w.param("COM_OBL_ACT", 2, integer=True)
    w.begin_data()
    w.subscribe(3, "thing")
    w.data(3, 2_000, 1.0, 2.0, 3.0, -4)
    w.data(3, 3_000, 1.5, 2.5, 3.5, 5)
    w.log(4, 2_500, "offboard lost")
    w.param("POS_KX", 90.0)
    u = read(buf)
    (d,) = u.data_list
    assert d.name == "thing" and list(d.data["timestamp"]) == [2_000, 3_000]
    assert list(d.data["v[1]"]) == [2.0, 2.5] and list(d.data["n"]) == [-4, 5]
    assert u.msg_info_dict["sys_name"] == "tricopter-sitl" and u.msg_info_dict["ver_hw_subtype"] == 7
    assert u.initial_parameters == {"POS_KX": 100.0, "COM_OBL_ACT": 2}
    assert [(n, v) for _, n, v in u.changed_parameters] == [("POS_KX", 90.0)]
    assert [(m.timestamp, m.message, m.log_level) for m in u.logged_messages] == [(2_500, "offboard lost", ord("4"))]
    assert u.start_timestamp == 1_000


def test_the_writer_refuses_what_the_format_forbids():
    w = ULogWriter(io.BytesIO(), 0)
    with pytest.raises(ULogError, match="first field is uint64_t timestamp"):
        w.format("x", [("float", "a")])
    with pytest.raises(ULogError, match="unknown ULog type"):
        w.format("x", [("uint64_t", "timestamp"), ("float16", "a")])
    w.format("x", [("uint64_t", "timestamp"), ("float", "a")])
    with pytest.raises(ULogError, match="begin_data first"):
        w.subscribe(0, "x")
    w.begin_data()
    with pytest.raises(ULogError, match="no format"):
        w.subscribe(0, "y")
    with pytest.raises(ULogError, match="definitions section"):
        w.format("z", [("uint64_t", "timestamp")])
    w.subscribe(0, "x")
    with pytest.raises(ULogError, match="no subscription 1"):
        w.data(1, 0, 1.0)
    with pytest.raises(ULogError, match="subscription 0"):
        w.data(0, 0)  # a value missing


def state(x=(1.0, 2.0, 3.0), R=None, v=(0.1, 0.2, 0.3)) -> np.ndarray:
    R = np.eye(3) if R is None else R
    y = np.zeros(N_STATE)
    y[STATE.X], y[STATE.Q], y[STATE.V] = x, so3.rot_to_quat(R), v
    return y


def test_the_vehicle_log_is_px4_shaped_and_ned():
    buf = io.BytesIO()
    home = HomePosition()
    log = VehicleLog(buf, home)
    log.start({"sys_name": "tricopter-sitl", "ver_sw": "0.1.0"}, [("POS_KX", 100.0, False), ("COM_OBL_ACT", 0, True)])
    R = so3.rot_z(math.pi / 2)  # body x north (ENU +y): heading 0
    log.on_state(1_000_000, state(R=R), np.arange(9) * 0.1)
    log.on_state(1_020_000, state(x=(1.0, 2.0, 3.5), R=R), np.arange(9) * 0.1)
    log.on_status(1_030_000, {"mode": int(FlightMode.OFFBOARD), "armed": 1, "failsafe": 0, "severity": 4,
                              "x_ref": np.array([1.0, 2.0, 4.0]), "q_ref": so3.rot_to_quat(R), "text": "offboard"})
    log.on_param("POS_KX", 100.0, False)  # unchanged: not logged again
    log.on_param("POS_KX", 80.0, False)
    u = read(buf)
    topics = {d.name: d for d in u.data_list}
    assert set(topics) >= {"vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_attitude",
                           "actuator_outputs", "vehicle_status", "vehicle_local_position_setpoint",
                           "vehicle_attitude_setpoint"}
    lp = topics["vehicle_local_position"].data
    assert list(lp["timestamp"]) == [1_000, 1_020]  # us of simulated time
    assert (lp["x"][0], lp["y"][0], lp["z"][0]) == pytest.approx((2.0, 1.0, -3.0))  # NED
    assert (lp["vx"][0], lp["vy"][0], lp["vz"][0]) == pytest.approx((0.2, 0.1, -0.3))
    assert lp["heading"][0] == pytest.approx(0.0, abs=1e-6) and lp["ref_lat"][0] == home.lat_deg
    q = [topics["vehicle_attitude"].data[f"q[{i}]"][0] for i in range(4)]
    assert np.abs(np.dot(q, ned.quat_enu_flu_to_ned_frd(so3.rot_to_quat(R)))) == pytest.approx(1.0, abs=1e-6)
    ao = topics["actuator_outputs"].data
    assert ao["noutputs"][0] == 9 and ao["output[8]"][0] == pytest.approx(0.8) and ao["output[9]"][0] == 0.0
    vs = topics["vehicle_status"].data
    assert (vs["arming_state"][0], vs["nav_state"][0]) == (2, NAV_STATE[FlightMode.OFFBOARD]) == (2, 14)
    sp = topics["vehicle_local_position_setpoint"].data
    assert (sp["x"][0], sp["y"][0], sp["z"][0]) == pytest.approx((2.0, 1.0, -4.0)) and math.isnan(sp["vx"][0])
    assert [m.message for m in u.logged_messages] == ["offboard"]
    assert [(n, v) for _, n, v in u.changed_parameters] == [("POS_KX", 80.0)]
    assert u.msg_info_dict["ver_sw"] == "0.1.0"


def test_on_sensors_the_estimate_is_the_local_position_and_the_truth_the_groundtruth():
    buf = io.BytesIO()
    log = VehicleLog(buf, HomePosition())
    log.start({}, [])
    log.on_estimate(1_000_000, state(x=(1.0, 2.0, 3.01)))
    log.on_state(1_000_000, state(x=(1.0, 2.0, 3.0)), np.zeros(9))
    log.on_est_status(1_000_000, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 9.81]), 1000)
    topics = {d.name: d.data for d in read(buf).data_list}
    assert list(topics["vehicle_local_position"]["z"]) == pytest.approx([-3.01])
    assert list(topics["vehicle_local_position_groundtruth"]["z"]) == pytest.approx([-3.0])
    sc = topics["sensor_combined"]
    assert (sc["gyro_rad[0]"][0], sc["gyro_rad[1]"][0], sc["gyro_rad[2]"][0]) == pytest.approx((0.1, -0.2, -0.3))
    assert sc["accelerometer_m_s2[2]"][0] == pytest.approx(-9.81) and sc["gyro_integral_dt"][0] == 1000


def test_every_topic_has_its_id():
    assert sorted(MSG_ID.values()) == list(range(len(MSG_ID)))


# what Flight Review's plots of a PX4 multicopter read (PX4/flight_review configured_plots.py), by topic
FLIGHT_REVIEW = {
    "vehicle_attitude": [f"q[{i}]" for i in range(4)],
    "vehicle_attitude_setpoint": [f"q_d[{i}]" for i in range(4)],
    "vehicle_angular_velocity": [f"xyz[{i}]" for i in range(3)],
    "vehicle_rates_setpoint": ["roll", "pitch", "yaw"],
    "vehicle_local_position": ["x", "y", "z", "vx", "vy", "vz", "xy_valid", "z_valid", "v_xy_valid", "v_z_valid",
                               "ref_lat", "ref_lon"],
    "vehicle_local_position_setpoint": ["x", "y", "z", "vx", "vy", "vz"],
    "vehicle_global_position": ["alt"],
    "vehicle_gps_position": ["latitude_deg", "longitude_deg", "altitude_msl_m", "fix_type", "eph", "epv", "hdop",
                             "vdop", "s_variance_m_s", "satellites_used", "noise_per_ms", "jamming_indicator",
                             "time_utc_usec"],
    "vehicle_air_data": ["baro_alt_meter"],
    "manual_control_setpoint": ["roll", "pitch", "yaw", "throttle", "aux1", "aux2"],
    "vehicle_status": ["nav_state", "failsafe", "failsafe_and_user_took_over", "is_vtol"],
    "actuator_outputs": ["noutputs"] + [f"output[{i}]" for i in range(9)],
    "sensor_combined": [f"accelerometer_m_s2[{i}]" for i in range(3)] + [f"gyro_rad[{i}]" for i in range(3)],
    "battery_status": ["voltage_v", "current_a", "discharged_mah", "remaining", "temperature"],
}


def test_every_topic_flight_review_plots_is_there_with_its_fields_and_px4s_frames():
    """An outdoor flight's log: each topic and field of FLIGHT_REVIEW, read back by pyulog, in PX4's
    frames and units (NED, FRD; latitude and longitude in degrees; the barometer AMSL)."""
    buf = io.BytesIO()
    home = HomePosition()
    log = VehicleLog(buf, home)
    log.start({"sys_name": "tricopter-sitl"}, [])
    y = state(x=(3.0, 4.0, 2.0))
    y[STATE.W] = (0.1, 0.2, 0.3)  # omega_b, body FLU
    log.on_state(1_000_000, y, np.zeros(9))
    log.on_estimate(1_000_000, y)
    log.on_status(1_000_000, {"mode": int(FlightMode.HOLD), "armed": 1, "failsafe": 0, "severity": 6,
                              "x_ref": np.array([3.0, 4.0, 2.0]), "q_ref": so3.rot_to_quat(np.eye(3)),
                              "v_ref": np.array([1.0, 0.0, 0.5]), "w_ref": np.array([0.0, 0.1, 0.2]), "text": "",
                              "bat_v": 12.1, "bat_a": 1.5, "bat_mah": 120.0, "bat_rem": 0.9, "bat_time_s": 2800.0,
                              "bat_warn": 0, "bat_cells": 3})
    log.on_manual(1_000_000, {"roll": 0.5, "pitch": -0.25, "yaw": 0.0, "throttle": 0.0, "aux": np.zeros(6),
                              "buttons": 0})
    outdoor = {"gnss": True, "baro": True, "gnss_pos_w": np.array([3.0, 4.0, 2.0]), "gnss_vel_w": np.zeros(3),
               "gnss_t_s": 0.98, "gnss_h_sigma_m": 1.5, "gnss_v_sigma_m": 3.0, "baro_h_m": 2.1}
    log.on_est_status(1_000_000, np.zeros(3), np.array([0.0, 0.0, 9.81]), 1000, outdoor)
    log.on_est_status(1_001_000, np.zeros(3), np.array([0.0, 0.0, 9.81]), 1000, outdoor)  # the same fix: once
    u = read(buf)
    got = {d.name: d.data for d in u.data_list}
    for topic, fields in FLIGHT_REVIEW.items():
        assert topic in got, topic
        missing = [f for f in fields if f not in got[topic]]
        assert not missing, (topic, missing)
    assert u.msg_info_dict["ver_data_format"] == 2  # Flight Review: the GPS fields are latitude_deg, ...
    av = got["vehicle_angular_velocity"]
    assert (av["xyz[0]"][0], av["xyz[1]"][0], av["xyz[2]"][0]) == pytest.approx((0.1, -0.2, -0.3))  # FRD
    rs = got["vehicle_rates_setpoint"]
    assert (rs["roll"][0], rs["pitch"][0], rs["yaw"][0]) == pytest.approx((0.0, -0.1, -0.2))
    sp = got["vehicle_local_position_setpoint"]
    assert (sp["vx"][0], sp["vy"][0], sp["vz"][0]) == pytest.approx((0.0, 1.0, -0.5))  # NED
    gp, gps = got["vehicle_global_position"], got["vehicle_gps_position"]
    lat, lon, alt = ned.local_enu_to_global(np.array([3.0, 4.0, 2.0]), home)
    assert (gp["lat"][0], gp["lon"][0], gp["alt"][0]) == pytest.approx((lat, lon, alt), abs=1e-6)
    assert len(gps["timestamp"]) == 1 and gps["timestamp"][0] == 980_000
    assert (gps["latitude_deg"][0], gps["altitude_msl_m"][0], gps["eph"][0]) == pytest.approx((lat, alt, 1.5))
    assert gps["fix_type"][0] == 3
    assert got["vehicle_air_data"]["baro_alt_meter"][0] == pytest.approx(home.alt_m + 2.1)
    mc = got["manual_control_setpoint"]
    assert (mc["roll"][0], mc["pitch"][0], mc["throttle"][0]) == pytest.approx((0.5, -0.25, 0.0))
    bs = got["battery_status"]
    assert (bs["voltage_v"][0], bs["current_a"][0], bs["discharged_mah"][0], bs["remaining"][0]) == \
        pytest.approx((12.1, 1.5, 120.0, 0.9))
