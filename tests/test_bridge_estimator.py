"""The bridge's estimator side without sockets or Zenoh: the estimator streams (HIGHRES_IMU,
SCALED_IMU, ODOMETRY, ESTIMATOR_STATUS) from EST_STATUS and the estimate, SIM_STATE from the truth,
and external vision in (VISION_POSITION_ESTIMATE, ODOMETRY -> EXT_VISION), on the rig of
tests/test_bridge_core.py (real links, real MAVLink frames, fake clocks)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ext_vision, ned
from gcs_bridge.ext_vision import EvRefused
from tests.test_bridge_core import API_DEST, HOME, VID, Client, Rig
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import EstFlags, EvSource

A = mavlink
M = mavlink.MAVLink(None)
S = math.sqrt(0.5)
NAN21 = [math.nan] + [0.0] * 20


def est_status(rig: Rig, t_s: float, flags=EstFlags.INITIALISED | EstFlags.AIDED, **fields) -> None:
    rec = {"gyro_b": (0.1, 0.2, 0.3), "accel_b": (1.0, 2.0, 9.80665), "pos_sigma_w": (0.001, 0.002, 0.003),
           "vel_sigma_w": (0.01, 0.02, 0.03), "att_sigma_b": (0.004, 0.005, 0.006), "last_chi2": 4.5,
           "test_ratio": 0.2, "aid_age_s": 0.01, "fused": 10, "rejected": 2, "in_a_row": 0, "resets": 257,
           "flags": int(flags)}
    rec.update(fields)
    rig.bridge.on_zenoh("est_status", msg.encode(msg.Kind.EST_STATUS, rec, seq=0, t_ns=int(round(t_s * 1e9)),
                                                 vehicle=VID))


def estimate(rig: Rig, x_enu, q_wxyz=(1.0, 0.0, 0.0, 0.0), v_enu=(0.0, 0.0, 0.0), w_flu=(0.0, 0.0, 0.0)) -> None:
    y = np.zeros(N_STATE)
    y[STATE.X], y[STATE.Q], y[STATE.V], y[STATE.W] = x_enu, q_wxyz, v_enu, w_flu
    rig.bridge.on_zenoh("estimate", msg.encode(msg.Kind.STATE, {"y": y}, seq=0, t_ns=0, vehicle=VID))


def run(rig: Rig, sim_s: float, **fields) -> None:
    """rig.run, with an EST_STATUS at each step's simulated time, as the autopilot sends them."""
    for _ in range(int(round(sim_s / 0.02))):
        rig.t_sim += 0.02
        rig.wall.t += 0.02
        rig.state()
        est_status(rig, rig.t_sim, **fields)
        rig.bridge.tick()


def ask(c: Client, name: str, hz: float = 50.0) -> None:
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(A, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.make_ready()
    return r


# --- the estimator streams ----------------------------------------------------------------------
def test_the_imu_sample_goes_out_in_frd_with_its_fields_updated(rig):
    c = Client(rig, "api", API_DEST)
    for name in ("HIGHRES_IMU", "SCALED_IMU"):
        ask(c, name)
    est_status(rig, 1.234)
    rig.run(0.1)
    h = c.got("HIGHRES_IMU")[-1]
    assert h.time_usec == 1234000  # the sample's simulated time
    assert (h.xacc, h.yacc, h.zacc) == pytest.approx((1.0, -2.0, -9.80665))  # FLU -> FRD: at rest, z down is -g
    assert (h.xgyro, h.ygyro, h.zgyro) == pytest.approx((0.1, -0.2, -0.3))
    assert h.fields_updated == 0b111111  # accelerometer and gyro, nothing else
    s = c.got("SCALED_IMU")[-1]
    assert (s.xacc, s.yacc, s.zacc) == (102, -204, -1000)  # milli-g
    assert (s.xgyro, s.ygyro, s.zgyro) == (100, -200, -300) and s.time_boot_ms == 1234


def test_a_saturated_scaled_imu_is_clipped_to_int16(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "SCALED_IMU")
    est_status(rig, 1.0, accel_b=(400.0, 0.0, 0.0), gyro_b=(0.0, 0.0, 40.0))
    rig.run(0.1)
    s = c.got("SCALED_IMU")[-1]
    assert s.xacc == 32767 and s.zgyro == -32767


def test_odometry_carries_the_estimate_in_local_ned_and_body_frd_with_its_covariance(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "ODOMETRY")
    q_yaw_north = (S, 0.0, 0.0, S)  # nose north: body x = ENU y
    estimate(rig, (1.0, 2.0, 3.0), q_yaw_north, v_enu=(0.0, 1.0, 0.5), w_flu=(0.0, 0.0, 0.2))
    est_status(rig, 2.0)
    rig.run(0.1)
    estimate(rig, (1.0, 2.0, 3.0), q_yaw_north, v_enu=(0.0, 1.0, 0.5), w_flu=(0.0, 0.0, 0.2))
    est_status(rig, 2.5)
    rig.run(0.1)
    o = c.got("ODOMETRY")[-1]
    assert o.frame_id == A.MAV_FRAME_LOCAL_NED and o.child_frame_id == A.MAV_FRAME_BODY_FRD
    assert o.time_usec == 2500000 and o.estimator_type == A.MAV_ESTIMATOR_TYPE_AUTOPILOT
    assert (o.x, o.y, o.z) == pytest.approx((2.0, 1.0, -3.0))
    assert o.q == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)  # level, heading north: the NED identity
    assert (o.vx, o.vy, o.vz) == pytest.approx((1.0, 0.0, -0.5))  # forward 1 m/s, climbing (FRD z down)
    assert o.yawspeed == pytest.approx(-0.2)  # turning left (FLU z up +) is a negative FRD yaw rate
    d = ned.urt_diagonal(o.pose_covariance)
    assert d == pytest.approx(np.square([0.002, 0.001, 0.003, 0.004, 0.005, 0.006]), rel=1e-5)  # ENU -> NED: swap
    dv = ned.urt_diagonal(o.velocity_covariance)
    assert dv[:3] == pytest.approx(np.square([0.02, 0.01, 0.03]), rel=1e-5)  # north, east: forward, right
    assert np.all(np.isnan(dv[3:]))  # the rates' covariance is unknown
    assert o.reset_counter == 257 & 0xFF and o.quality == 100


def test_estimator_status_flags_ratios_and_accuracies(rig):
    c = Client(rig, "gcs", ("127.0.0.1", 40001))
    c.heartbeat()
    run(rig, 2.1)  # its default rate, 0.5 Hz
    e = c.got("ESTIMATOR_STATUS")[-1]
    assert e.flags == (A.ESTIMATOR_ATTITUDE | A.ESTIMATOR_VELOCITY_HORIZ | A.ESTIMATOR_VELOCITY_VERT
                       | A.ESTIMATOR_POS_HORIZ_REL | A.ESTIMATOR_POS_VERT_ABS | A.ESTIMATOR_PRED_POS_HORIZ_REL)
    assert not e.flags & A.ESTIMATOR_POS_HORIZ_ABS  # vision is a local frame
    assert e.pos_horiz_ratio == pytest.approx(0.2) and e.pos_vert_ratio == pytest.approx(0.2)
    assert e.vel_ratio == 0.0 and e.mag_ratio == 0.0
    assert e.pos_horiz_accuracy == pytest.approx(math.hypot(0.001, 0.002))
    assert e.pos_vert_accuracy == pytest.approx(0.003)
    run(rig, 2.1, flags=EstFlags.INITIALISED | EstFlags.REJECTING, aid_age_s=1.0)
    assert c.got("ESTIMATOR_STATUS")[-1].flags == A.ESTIMATOR_ATTITUDE  # unaided: attitude only


def test_on_the_truth_the_estimator_streams_send_nothing_and_sim_state_the_truth(rig):
    c = Client(rig, "api", API_DEST)
    names = ("HIGHRES_IMU", "SCALED_IMU", "ODOMETRY", "ESTIMATOR_STATUS", "SIM_STATE")
    for name in names:
        ask(c, name, 10.0)
        c.command(A.MAV_CMD_REQUEST_MESSAGE, getattr(A, f"MAVLINK_MSG_ID_{name}"))
    rig.run(1.0)  # telemetry only: no EST_STATUS ever
    assert all(not c.got(n) for n in names[:4])
    assert len(c.got("SIM_STATE")) >= 10


def test_estimator_streams_stop_when_the_status_stops(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "HIGHRES_IMU")
    est_status(rig, 1.0)
    rig.run(0.2)
    n = len(c.got("HIGHRES_IMU"))
    assert n > 0
    rig.run(1.0)  # no more EST_STATUS (the autopilot went to the truth, or stopped)
    assert 0 < len(c.got("HIGHRES_IMU")) - n < 50 * 0.6  # stale after 0.5 s of wall clock


def test_sim_state_is_the_truth_not_the_estimate(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "SIM_STATE")
    q_roll_right = (math.cos(0.25), math.sin(0.25), 0.0, 0.0)  # +0.5 rad about FLU x: the left side up
    rig.state(x_enu=(10.0, 20.0, 2.0), q_wxyz=q_roll_right)
    estimate(rig, (0.0, 0.0, 1.0))
    est_status(rig, 1.0)
    rig.bridge.tick()
    s = c.got("SIM_STATE")[-1]
    assert s.roll == pytest.approx(0.5) and s.pitch == pytest.approx(0.0, abs=1e-9)
    lat, lon, alt = ned.local_enu_to_global((10.0, 20.0, 2.0), HOME)
    assert (s.lat, s.lon, s.alt) == pytest.approx((lat, lon, alt))
    assert s.lat_int == round(lat * 1e7) and s.lon_int == round(lon * 1e7)
    assert math.isnan(s.xacc)  # not in the plant's state
    lp = c.got("LOCAL_POSITION_NED")
    assert not lp or (lp[-1].x, lp[-1].y) == pytest.approx((0.0, 0.0))  # the state streams: the estimate


# --- external vision in ---------------------------------------------------------------------------
def vpe(usec=0, x=1.0, y=2.0, z=-3.0, roll=0.0, pitch=0.0, yaw=0.0, cov=NAN21):
    return M.vision_position_estimate_encode(usec, x, y, z, roll, pitch, yaw, cov, 0)


def odom(usec=0, x=1.0, y=2.0, z=-3.0, q=(1.0, 0.0, 0.0, 0.0), cov=NAN21, frame=A.MAV_FRAME_LOCAL_NED,
         est_type=A.MAV_ESTIMATOR_TYPE_MOCAP, quality=100):
    nan3 = (math.nan,) * 3
    return M.odometry_encode(usec, frame, A.MAV_FRAME_BODY_FRD, x, y, z, list(q), *nan3, *nan3, list(cov),
                             NAN21, 0, est_type, quality)


def test_vision_position_estimate_becomes_a_pose_in_enu_flu():
    p = ext_vision.from_vision_position_estimate(vpe(yaw=math.pi / 2), now_s=5.0)
    assert p.pos_w.tolist() == pytest.approx([2.0, 1.0, 3.0])  # NED (1, 2, -3) -> ENU
    R = so3.quat_to_rot(p.q_wb)
    assert R[:, 0] == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)  # yaw 90 deg (NED): the nose points east
    assert R[:, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    assert p.source == EvSource.VISION_POSITION_ESTIMATE and math.isnan(p.pos_sigma_m)


def test_odometry_becomes_a_pose_in_enu_flu_from_local_ned_or_local_frd():
    for frame in (A.MAV_FRAME_LOCAL_NED, A.MAV_FRAME_LOCAL_FRD):
        p = ext_vision.from_odometry(odom(q=(0.0, 1.0, 0.0, 0.0), frame=frame), now_s=5.0)  # rolled 180 deg
        R = so3.quat_to_rot(p.q_wb)
        assert R[:, 0] == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # nose north
        assert R[:, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)  # upside down
        assert p.pos_w.tolist() == pytest.approx([2.0, 1.0, 3.0]) and p.source == EvSource.ODOMETRY


@pytest.mark.parametrize("usec, now_s, t, stamped", [
    (4_800_000, 5.0, 4.8, True),  # 0.2 s old, on the vehicle's clock
    (5_000_000, 5.0, 5.0, True),
    (4_400_000, 5.0, 5.0, False),  # older than the window: the arrival time
    (5_100_000, 5.0, 5.0, False),  # ahead of the vehicle
    (0, 5.0, 5.0, False),
    (1_700_000_000_000_000, 5.0, 5.0, False),  # a UNIX time
])
def test_the_capture_time_is_the_message_s_when_plausible_on_the_vehicle_s_clock(usec, now_s, t, stamped):
    assert ext_vision.capture_time(usec, now_s) == (pytest.approx(t), stamped)
    p = ext_vision.from_odometry(odom(usec=usec), now_s)
    assert p.t_capture_s == pytest.approx(t) and p.stamped == stamped


def test_the_sigmas_come_from_the_covariance_diagonal_or_are_not_given():
    cov = [0.0] * 21
    for i, v in zip(ned.URT_DIAGONAL, (1e-4, 4e-4, 9e-4, 1e-6, 4e-6, 1e-6), strict=True):
        cov[i] = v
    assert ext_vision.sigmas_from_covariance(cov) == (pytest.approx(0.03), pytest.approx(0.002))  # the largest
    for unknown in (NAN21, [0.0] * 21):
        assert all(math.isnan(s) for s in ext_vision.sigmas_from_covariance(unknown))
    p = ext_vision.from_vision_position_estimate(vpe(cov=cov), 1.0)
    assert (p.pos_sigma_m, p.att_sigma_rad) == (pytest.approx(0.03), pytest.approx(0.002))


@pytest.mark.parametrize("m, reason", [
    (odom(x=math.nan), "non_finite"),
    (odom(x=2e4), "out_of_range"),
    (odom(q=(math.nan, 0.0, 0.0, 0.0)), "non_finite"),
    (odom(q=(0.9, 0.0, 0.0, 0.0)), "bad_quaternion"),
    (odom(frame=A.MAV_FRAME_BODY_FRD), "unsupported_frame"),
    (odom(est_type=A.MAV_ESTIMATOR_TYPE_AUTOPILOT), "not_vision"),  # e.g. our own ODOMETRY, looped back
    (odom(quality=-1), "quality_failed"),
    (odom(cov=[-1.0] + [0.0] * 20), "bad_covariance"),
    (vpe(yaw=math.inf), "non_finite"),
    (vpe(roll=10.0), "out_of_range"),
    (vpe(z=math.nan), "non_finite"),
])
def test_bad_external_poses_are_refused_with_a_reason(m, reason):
    with pytest.raises(EvRefused) as exc:
        ext_vision.DECODERS[m.get_type()](m, 1.0)
    assert exc.value.reason == reason


def test_the_bridge_publishes_external_vision_at_its_capture_time_and_counts_what_it_refuses(rig):
    c = Client(rig, "api", ("127.0.0.1", 40002), sysid=1, compid=197)  # a companion's vision bridge
    rig.run(1.0)
    now = rig.t_sim
    rig.clear()
    c.send(odom(usec=int(round((now - 0.1) * 1e6))))
    cov = [0.0] * 21
    for i, v in zip(ned.URT_DIAGONAL, (1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6), strict=True):
        cov[i] = v
    c.send(vpe(usec=0, cov=cov))
    out = rig.topic("ext_vision", msg.Kind.EXT_VISION)
    assert len(out) == 2
    (h1, r1), (h2, r2) = out
    assert h1.t_ns == pytest.approx((now - 0.1) * 1e9, abs=1e3) and h2.t_ns == pytest.approx(now * 1e9, abs=1e3)
    assert r1["pos_w"].tolist() == pytest.approx([2.0, 1.0, 3.0]) and r1["source"] == EvSource.ODOMETRY
    assert math.isnan(r1["pos_sigma_m"]) and r2["pos_sigma_m"] == pytest.approx(0.01)
    errors = rig.bridge.errors_comm()
    c.send(odom(q=(2.0, 0.0, 0.0, 0.0)))
    c.send(vpe(x=math.nan))
    assert len(rig.topic("ext_vision", msg.Kind.EXT_VISION)) == 2  # nothing more published
    assert rig.bridge.counters["ev_refused"] == 2 and rig.bridge.errors_comm() == errors + 2
    assert rig.bridge.ev_refused == {"bad_quaternion": 1, "non_finite": 1}


def test_external_vision_before_ready_is_dropped_not_held():
    r = Rig()
    c = Client(r, "api", ("127.0.0.1", 40003))
    c.send(odom())
    r.make_ready()
    assert r.topic("ext_vision", msg.Kind.EXT_VISION) == [] and r.bridge.counters["not_ready"] == 1


# --- the outdoor sensors: GPS_RAW_INT from the GNSS model, HIGHRES_IMU's magnetometer and height -----
def test_gps_raw_int_is_the_simulated_receivers_fix_outdoors(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "GPS_RAW_INT")
    flags = EstFlags.INITIALISED | EstFlags.AIDED | EstFlags.GNSS
    run(rig, 0.2, flags=int(flags), gnss_pos_w=(10.0, 20.0, 3.0), gnss_vel_w=(0.0, 1.0, 0.0), gnss_t_s=0.15,
        gnss_h_sigma_m=1.27, gnss_v_sigma_m=1.92)
    g = c.got("GPS_RAW_INT")[-1]
    lat, lon, alt = ned.local_enu_to_global((10.0, 20.0, 3.0), HOME)
    assert (g.lat, g.lon, g.alt) == (int(lat * 1e7), int(lon * 1e7), int(alt * 1000))  # the fix, not the estimate
    assert g.fix_type == A.GPS_FIX_TYPE_3D_FIX and g.time_usec == 150000  # its epoch
    assert (g.h_acc, g.v_acc) == (1270, 1920) and g.vel == 100
    assert g.cog == pytest.approx(0, abs=1)  # north
    run(rig, 0.1, flags=int(flags | EstFlags.RTK), gnss_pos_w=(10.0, 20.0, 3.0), gnss_h_sigma_m=0.009)
    assert c.got("GPS_RAW_INT")[-1].fix_type == A.GPS_FIX_TYPE_RTK_FIXED


def test_gps_raw_int_says_no_receiver_on_the_indoor_sensors(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "GPS_RAW_INT")
    run(rig, 0.2)  # flying on sensors, no GNSS flag: indoors
    g = c.got("GPS_RAW_INT")[-1]
    assert g.fix_type == A.GPS_FIX_TYPE_NO_GPS and g.lat == 0 and g.satellites_visible == 0


def test_highres_imu_carries_the_magnetometer_and_the_barometer_outdoors(rig):
    c = Client(rig, "api", API_DEST)
    ask(c, "HIGHRES_IMU")
    flags = EstFlags.INITIALISED | EstFlags.MAG | EstFlags.BARO
    run(rig, 0.1, flags=int(flags), mag_b_gauss=(0.2, 0.01, -0.43), baro_h_m=5.5)
    h = c.got("HIGHRES_IMU")[-1]
    assert (h.xmag, h.ymag, h.zmag) == pytest.approx((0.2, -0.01, 0.43))  # FLU -> FRD
    assert h.pressure_alt == pytest.approx(5.5)
    assert h.fields_updated == 0b111111 | 0b111000000 | A.HIGHRES_IMU_UPDATED_PRESSURE_ALT
