"""gcs_bridge.ned: ENU/FLU <-> NED/FRD, Euler angles, heading, geodetic and body-frame offsets.

Known physical cases first (each one derived from where the body axes point in the world), then
hypothesis round trips and consistency with independent references (scipy, pymavlink, ECEF).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gcs_bridge import ned
from tricopter_common import so3
from tricopter_common.params import HomePosition

SETTINGS = settings(max_examples=50, deadline=None)
finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)
seeds = st.integers(0, 2**31 - 1)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
D = math.radians

# Level FLU body heading north in ENU: x -> north (0,1,0), y (left) -> west (-1,0,0), z -> up.
R_NORTH = so3.rot_z(D(90.0))
HOME = HomePosition()


def random_rot(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


def euler_deg(R_enu_flu: np.ndarray) -> np.ndarray:
    return np.degrees(ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(R_enu_flu)))


# --- known physical cases: vectors ---------------------------------------------------------------


def test_climbing_is_negative_down_velocity():
    np.testing.assert_array_equal(ned.enu_to_ned([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])


def test_moving_north_is_positive_ned_x():
    np.testing.assert_array_equal(ned.enu_to_ned([0.0, 2.0, 0.0]), [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(ned.enu_to_ned([3.0, 0.0, 0.0]), [0.0, 3.0, 0.0])  # east
    np.testing.assert_array_equal(ned.ned_to_enu([2.0, 3.0, -1.0]), [3.0, 2.0, 1.0])


def test_ccw_yaw_rate_seen_from_above_is_negative_yawspeed():
    r = 0.5
    w_frd = ned.flu_to_frd([0.0, 0.0, r])  # level vehicle turning counter-clockwise
    assert w_frd[2] < 0.0
    # ... and the reported yaw really decreases under that motion.
    R0 = R_NORTH @ so3.rot_z(D(20.0))
    R1 = R0 @ so3.expm_so3([0.0, 0.0, r * 0.01])
    yaw0 = ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(R0))[2]
    yaw1 = ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(R1))[2]
    assert yaw1 - yaw0 == pytest.approx(w_frd[2] * 0.01, rel=1e-9)


def test_body_rates_for_rolling_right_and_pitching_up_are_positive_in_frd():
    # Rolling right = rotation about +x_FLU (left side goes up); pitching up = about -y_FLU.
    np.testing.assert_array_equal(ned.flu_to_frd([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(ned.flu_to_frd([0.0, -1.0, 0.0]), [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(ned.frd_to_flu([0.0, 1.0, -2.0]), [0.0, -1.0, 2.0])


def test_hover_thrust_points_down_in_frd_and_up_in_the_world():
    np.testing.assert_array_equal(ned.flu_to_frd([0.0, 0.0, 9.8]), [0.0, 0.0, -9.8])


# --- known physical cases: attitudes -------------------------------------------------------------


def test_level_heading_north_is_identity_in_ned():
    np.testing.assert_allclose(ned.R_enu_flu_to_ned_frd(R_NORTH), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(euler_deg(R_NORTH), [0.0, 0.0, 0.0], atol=1e-12)
    assert ned.heading_cdeg(ned.R_enu_flu_to_ned_frd(R_NORTH)) == 0


@pytest.mark.parametrize(
    ("R_enu_flu", "yaw_deg", "hdg"),
    [
        (np.eye(3), 90.0, 9000),  # body x along ENU +x: heading east
        (so3.rot_z(D(180.0)), -90.0, 27000),  # west
        (so3.rot_z(D(-90.0)), 180.0, 18000),  # south: yaw in (-pi, pi] -> +pi
        (so3.rot_z(D(45.0)), 45.0, 4500),  # north-east
    ],
)
def test_headings(R_enu_flu, yaw_deg, hdg):
    R = ned.R_enu_flu_to_ned_frd(R_enu_flu)
    roll, pitch, yaw = ned.euler_ned_frd(R)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert math.degrees(yaw) == pytest.approx(yaw_deg, abs=1e-12)
    assert ned.heading_cdeg(R) == hdg


def test_rolled_right_30_deg_is_positive_roll():
    R = R_NORTH @ so3.rot_x(D(30.0))
    right_axis_world = R @ np.array([0.0, -1.0, 0.0])
    assert right_axis_world[2] < 0.0  # the right side really went down
    np.testing.assert_allclose(euler_deg(R), [30.0, 0.0, 0.0], atol=1e-12)


def test_pitched_nose_up_10_deg_is_positive_pitch():
    R = R_NORTH @ so3.rot_y(D(-10.0))
    assert (R @ np.array([1.0, 0.0, 0.0]))[2] > 0.0  # the nose really went up
    np.testing.assert_allclose(euler_deg(R), [0.0, 10.0, 0.0], atol=1e-12)


def test_combined_attitude_heading_east_rolled_and_pitched():
    # Heading east, nose up 20, then right wing down 15 (ZYX order: yaw, pitch, roll).
    R = np.eye(3) @ so3.rot_y(D(-20.0)) @ so3.rot_x(D(15.0))
    np.testing.assert_allclose(euler_deg(R), [15.0, 20.0, 90.0], atol=1e-12)


def test_upside_down_level_is_roll_pi_pitch_zero():
    R = R_NORTH @ so3.rot_x(math.pi)
    Rn = ned.R_enu_flu_to_ned_frd(R)
    np.testing.assert_allclose(Rn[:, 2], [0.0, 0.0, -1.0], atol=1e-15)  # FRD "down" points up
    roll, pitch, yaw = ned.euler_ned_frd(Rn)
    assert abs(roll) == pytest.approx(math.pi, abs=1e-12)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(0.0, abs=1e-12)
    assert ned.heading_cdeg(Rn) == 0  # still nose north
    np.testing.assert_allclose(ned.from_euler_ned_frd(roll, pitch, yaw), Rn, atol=1e-15)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -135.0, 180.0])
def test_pitch_90_is_finite_and_reconstructs(sign, heading_deg):
    # Nose straight up (sign +1) or down (-1) after facing heading_deg, with some roll on top.
    R_yaw_enu = so3.rot_z(D(90.0 - heading_deg))
    for roll_flu in (0.0, 0.4):
        R = R_yaw_enu @ so3.rot_y(-sign * math.pi / 2) @ so3.rot_x(roll_flu)
        Rn = ned.R_enu_flu_to_ned_frd(R)
        e = ned.euler_ned_frd(Rn)
        assert all(math.isfinite(a) for a in e)
        assert e[1] == pytest.approx(sign * math.pi / 2, abs=1e-7)
        assert e[0] == pytest.approx(0.0, abs=1e-12)  # gimbal lock: roll absorbed into yaw
        np.testing.assert_allclose(ned.from_euler_ned_frd(*e), Rn, atol=1e-12)
        hdg = ned.heading_cdeg(Rn)
        assert 0 <= hdg < 36000
        if roll_flu == 0.0:  # nose went through vertical from heading_deg: heading kept
            assert hdg == round(heading_deg * 100) % 36000


def test_pitch_90_from_euler_puts_yaw_minus_roll_in_yaw():
    R = ned.from_euler_ned_frd(0.4, math.pi / 2, 1.0)
    roll, pitch, yaw = ned.euler_ned_frd(R)
    assert (roll, pitch, yaw) == pytest.approx((0.0, math.pi / 2, 0.6), abs=1e-12)
    R = ned.from_euler_ned_frd(0.4, -math.pi / 2, 1.0)
    assert ned.euler_ned_frd(R) == pytest.approx((0.0, -math.pi / 2, 1.4), abs=1e-12)


def test_quaternion_known_cases():
    # Level heading north in ENU/FLU: identity in NED/FRD.
    q_north = so3.rot_to_quat(R_NORTH)
    np.testing.assert_allclose(ned.quat_enu_flu_to_ned_frd(q_north), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    # ENU/FLU identity (heading east): a +90 deg yaw about NED down.
    s = math.sqrt(0.5)
    np.testing.assert_allclose(ned.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0]), [s, 0.0, 0.0, s], atol=1e-15)
    np.testing.assert_allclose(ned.quat_ned_frd_to_enu_flu([s, 0.0, 0.0, s]), [1.0, 0.0, 0.0, 0.0], atol=1e-15)


def test_euler_matches_pymavlink_quaternion():
    pq = pytest.importorskip("pymavlink.quaternion")
    for seed in range(20):
        q = so3.rot_to_quat(random_rot(seed))
        q_ned = ned.quat_enu_flu_to_ned_frd(q)
        ours = ned.euler_ned_frd(so3.quat_to_rot(q_ned))
        np.testing.assert_allclose(ours, pq.Quaternion(q_ned).euler, atol=1e-9)


# --- properties ----------------------------------------------------------------------------------


@SETTINGS
@given(vec)
def test_vector_round_trips_preserve_norm(v):
    np.testing.assert_array_equal(ned.ned_to_enu(ned.enu_to_ned(v)), v)
    np.testing.assert_array_equal(ned.frd_to_flu(ned.flu_to_frd(v)), v)
    assert np.linalg.norm(ned.enu_to_ned(v)) == pytest.approx(np.linalg.norm(v))


@SETTINGS
@given(seeds, vec)
def test_attitude_conversion_is_consistent_with_vector_conversions(seed, v_flu):
    R = random_rot(seed)
    Rn = ned.R_enu_flu_to_ned_frd(R)
    np.testing.assert_allclose(Rn @ ned.flu_to_frd(v_flu), ned.enu_to_ned(R @ v_flu), atol=1e-12)
    assert np.linalg.det(Rn) == pytest.approx(1.0)
    assert so3.orthonormality_error(Rn) < 1e-14
    np.testing.assert_array_equal(ned.R_ned_frd_to_enu_flu(Rn), R)


@SETTINGS
@given(seeds)
def test_quaternion_conversion_matches_matrix_and_handles_sign(seed):
    R = random_rot(seed)
    q = so3.rot_to_quat(R)
    qn = ned.quat_enu_flu_to_ned_frd(q)
    assert qn[0] >= 0.0
    assert np.linalg.norm(qn) == pytest.approx(1.0)
    np.testing.assert_allclose(so3.quat_to_rot(qn), ned.R_enu_flu_to_ned_frd(R), atol=1e-12)
    # -q is the same attitude: same answer.
    np.testing.assert_allclose(ned.quat_enu_flu_to_ned_frd(-q), qn, atol=1e-15)
    back = ned.quat_ned_frd_to_enu_flu(qn)
    np.testing.assert_allclose(back * np.sign(back @ q), q, atol=1e-12)


@SETTINGS
@given(seeds)
def test_euler_round_trip_and_scipy_agreement(seed):
    Rn = random_rot(seed)
    roll, pitch, yaw = ned.euler_ned_frd(Rn)
    assert -math.pi < roll <= math.pi and -math.pi < yaw <= math.pi
    assert -math.pi / 2 <= pitch <= math.pi / 2
    np.testing.assert_allclose(ned.from_euler_ned_frd(roll, pitch, yaw), Rn, atol=1e-12)
    if abs(pitch) < 1.5:  # scipy warns and picks its own split at gimbal lock
        ypr = Rotation.from_matrix(Rn).as_euler("ZYX")  # intrinsic Z-Y'-X'' = Rz Ry Rx
        np.testing.assert_allclose([yaw, pitch, roll], ypr, atol=1e-9)


@SETTINGS
@given(angle, st.floats(-math.pi / 2, math.pi / 2), angle)
def test_from_euler_then_euler_recovers_angles(roll, pitch, yaw):
    R = ned.from_euler_ned_frd(roll, pitch, yaw)
    assert so3.orthonormality_error(R) < 1e-14
    e = ned.euler_ned_frd(R)
    np.testing.assert_allclose(ned.from_euler_ned_frd(*e), R, atol=1e-12)
    if abs(pitch) < D(89.0):
        assert e[1] == pytest.approx(pitch, abs=1e-12)
        for got, want in ((e[0], roll), (e[2], yaw)):
            assert ned.wrap_pi(got - want) == pytest.approx(0.0, abs=1e-9)
        assert ned.heading_cdeg(R) == round(math.degrees(yaw) * 100) % 36000


@SETTINGS
@given(st.sampled_from([1.0, -1.0]), st.floats(0.0, 1e-6), angle, angle)
def test_near_gimbal_lock_reconstructs(sign, eps, roll, yaw):
    pitch = sign * (math.pi / 2 - eps)
    R = ned.from_euler_ned_frd(roll, pitch, yaw)
    e = ned.euler_ned_frd(R)
    assert all(math.isfinite(a) for a in e)
    np.testing.assert_allclose(ned.from_euler_ned_frd(*e), R, atol=1e-9)


def test_vectorised_calls_match_scalar_calls():
    Rs = np.stack([random_rot(s) for s in range(8)])
    Rn = ned.R_enu_flu_to_ned_frd(Rs)
    for i in range(8):
        np.testing.assert_array_equal(Rn[i], ned.R_enu_flu_to_ned_frd(Rs[i]))
    roll, pitch, yaw = ned.euler_ned_frd(Rn)
    hdg = ned.heading_cdeg(Rn)
    assert roll.shape == (8,) and hdg.shape == (8,)
    for i in range(8):
        assert (roll[i], pitch[i], yaw[i]) == pytest.approx(ned.euler_ned_frd(Rn[i]), abs=1e-15)
        assert hdg[i] == ned.heading_cdeg(Rn[i])
    np.testing.assert_allclose(ned.from_euler_ned_frd(roll, pitch, yaw), Rn, atol=1e-12)
    qs = so3.rot_to_quat(Rs)
    np.testing.assert_allclose(so3.quat_to_rot(ned.quat_enu_flu_to_ned_frd(qs)), Rn, atol=1e-12)
    vs = np.arange(24.0).reshape(8, 3)
    np.testing.assert_array_equal(ned.enu_to_ned(vs)[3], ned.enu_to_ned(vs[3]))
    assert isinstance(ned.heading_cdeg(Rn[0]), int)
    assert isinstance(ned.euler_ned_frd(Rn[0])[0], float)


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        ned.enu_to_ned([1.0, 2.0])
    with pytest.raises(ValueError):
        ned.R_enu_flu_to_ned_frd(np.eye(4))
    with pytest.raises(ValueError):
        ned.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0])


def test_yaw_enu_ned_angle_conversion():
    assert ned.yaw_ned_to_enu(0.0) == pytest.approx(math.pi / 2)  # north
    assert ned.yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)  # east
    assert ned.yaw_enu_to_ned(math.pi) == pytest.approx(-math.pi / 2)  # west
    assert ned.yaw_enu_to_ned(-math.pi / 2) == pytest.approx(math.pi)  # south, in (-pi, pi]
    assert ned.wrap_pi(-math.pi) == pytest.approx(math.pi)


# --- geodetic ------------------------------------------------------------------------------------


def _ecef(lat_deg, lon_deg, h):
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = ned.WGS84_A / math.sqrt(1.0 - ned.WGS84_E2 * math.sin(lat) ** 2)
    return np.array([(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1.0 - ned.WGS84_E2) + h) * math.sin(lat)])


def _exact_enu(lat_deg, lon_deg, h, home):
    """Exact WGS-84 ENU of a geodetic point about home (independent reference)."""
    d = _ecef(lat_deg, lon_deg, h) - _ecef(home.lat_deg, home.lon_deg, home.alt_m)
    la, lo = math.radians(home.lat_deg), math.radians(home.lon_deg)
    rot = np.array([[-math.sin(lo), math.cos(lo), 0.0],
                    [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
                    [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]])
    return rot @ d


def test_origin_is_home():
    assert ned.local_enu_to_global([0.0, 0.0, 0.0], HOME) == (HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
    np.testing.assert_array_equal(ned.global_to_local_enu(HOME.lat_deg, HOME.lon_deg, HOME.alt_m, HOME), 0.0)


def test_111_km_north_is_about_one_degree_of_latitude():
    lat, lon, alt = ned.local_enu_to_global([0.0, 111_100.0, 0.0], HOME)
    assert lat - HOME.lat_deg == pytest.approx(1.0, rel=5e-3)
    assert lon == pytest.approx(HOME.lon_deg, abs=1e-12) and alt == HOME.alt_m


def test_east_and_up():
    # One degree of longitude is ~111.32 km * cos(lat).
    lat, lon, alt = ned.local_enu_to_global([111_320.0 * math.cos(math.radians(HOME.lat_deg)), 0.0, 10.0], HOME)
    assert lon - HOME.lon_deg == pytest.approx(1.0, rel=5e-3)
    assert lat == pytest.approx(HOME.lat_deg, abs=1e-12)
    assert alt == pytest.approx(HOME.alt_m + 10.0)


@pytest.mark.parametrize(("radius", "tol"), [(1000.0, 0.2), (5000.0, 5.0)])
def test_flat_earth_error_against_exact_wgs84(radius, tol):
    for bearing in np.radians([0.0, 45.0, 90.0, 200.0, 300.0]):
        p = np.array([radius * math.sin(bearing), radius * math.cos(bearing), 30.0])
        exact = _exact_enu(*ned.local_enu_to_global(p, HOME), HOME)
        assert np.linalg.norm(exact - p) < tol


@SETTINGS
@given(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-100.0, 2000.0),
       st.sampled_from([HOME, HomePosition(0.0, 0.0, 0.0), HomePosition(-33.9, 151.2, 50.0),
                        HomePosition(64.8, 179.99, 10.0), HomePosition(-70.0, -179.99, 2500.0)]))
def test_global_round_trip_within_1_mm(e, n, u, home):
    lat, lon, alt = ned.local_enu_to_global([e, n, u], home)
    assert -180.0 <= lon < 180.0
    np.testing.assert_allclose(ned.global_to_local_enu(lat, lon, alt, home), [e, n, u], rtol=0, atol=1e-3)


def test_global_vectorised():
    p = np.array([[100.0, -200.0, 5.0], [-3000.0, 4000.0, 50.0]])
    lat, lon, alt = ned.local_enu_to_global(p, HOME)
    assert lat.shape == (2,)
    np.testing.assert_allclose(ned.global_to_local_enu(lat, lon, alt, HOME), p, atol=1e-6)


def test_pole_home_is_refused():
    with pytest.raises(ValueError):
        ned.local_enu_to_global([0.0, 0.0, 0.0], HomePosition(90.0, 0.0, 0.0))


# --- MAV_FRAME_BODY_NED / BODY_OFFSET_NED --------------------------------------------------------


def test_frame_constants_match_pymavlink():
    from pymavlink.dialects.v20 import common

    assert ned.MAV_FRAME_LOCAL_NED == common.MAV_FRAME_LOCAL_NED
    assert ned.MAV_FRAME_LOCAL_OFFSET_NED == common.MAV_FRAME_LOCAL_OFFSET_NED
    assert ned.MAV_FRAME_BODY_NED == common.MAV_FRAME_BODY_NED
    assert ned.MAV_FRAME_BODY_OFFSET_NED == common.MAV_FRAME_BODY_OFFSET_NED


def test_heading_frame_known_cases():
    # Facing east: forward is east. Facing north: right is east. Down stays down.
    np.testing.assert_allclose(ned.body_ned_offset_to_local_ned([1.0, 0.0, 0.0], math.pi / 2), [0.0, 1.0, 0.0],
                               atol=1e-15)
    np.testing.assert_allclose(ned.body_ned_offset_to_local_ned([0.0, 1.0, 2.0], 0.0), [0.0, 1.0, 2.0])
    np.testing.assert_allclose(ned.body_ned_offset_to_local_ned([1.0, 1.0, 0.0], math.pi), [-1.0, -1.0, 0.0],
                               atol=1e-15)
    out = ned.body_ned_offset_to_local_ned([1.0, 0.0, 0.0], np.array([0.0, math.pi / 2]))
    np.testing.assert_allclose(out, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-15)


@SETTINGS
@given(seeds, vec)
def test_heading_frame_equals_body_frd_for_a_level_vehicle(seed, v):
    yaw = float(np.random.default_rng(seed).uniform(-math.pi, math.pi))
    R = ned.from_euler_ned_frd(0.0, 0.0, yaw)
    np.testing.assert_allclose(ned.body_ned_offset_to_local_ned(v, yaw), ned.body_frd_to_local_ned(v, R), atol=1e-12)


def test_position_target_frames():
    here = np.array([10.0, 20.0, -5.0])
    yaw = math.pi / 2  # facing east
    f = ned.position_target_to_local_ned
    pos, vel, acc = f(ned.MAV_FRAME_LOCAL_NED, [1.0, 2.0, 3.0], [0.5, 0.0, 0.0], None, here, yaw)
    np.testing.assert_array_equal(pos, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(vel, [0.5, 0.0, 0.0])
    assert acc is None
    pos, _, _ = f(ned.MAV_FRAME_LOCAL_OFFSET_NED, [1.0, 2.0, 3.0], None, None, here, yaw)
    np.testing.assert_array_equal(pos, [11.0, 22.0, -2.0])
    pos, vel, acc = f(ned.MAV_FRAME_BODY_NED, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], here, yaw)
    np.testing.assert_array_equal(pos, [1.0, 2.0, 3.0])  # dialect: positions as LOCAL_NED
    np.testing.assert_allclose(vel, [0.0, 1.0, 0.0], atol=1e-15)  # forward = east
    np.testing.assert_allclose(acc, [-1.0, 0.0, 0.0], atol=1e-15)  # right of east-facing = south
    pos, vel, _ = f(ned.MAV_FRAME_BODY_OFFSET_NED, [10.0, 0.0, -1.0], [0.0, 0.0, 1.0], None, here, yaw)
    np.testing.assert_allclose(pos, [10.0, 30.0, -6.0], atol=1e-12)  # 10 m forward (east), 1 m up
    np.testing.assert_allclose(vel, [0.0, 0.0, 1.0], atol=1e-15)
    with pytest.raises(ValueError):
        f(12, [0.0, 0.0, 0.0], None, None, here, yaw)


def test_body_frame_velocity_stays_level_when_pitched_90():
    # Nose straight up, heading north: "forward" in the BODY frames is still north, not up.
    Rn = ned.from_euler_ned_frd(0.0, math.pi / 2, 0.0)
    yaw = ned.euler_ned_frd(Rn)[2]
    _, vel, _ = ned.position_target_to_local_ned(ned.MAV_FRAME_BODY_NED, None, [1.0, 0.0, 0.0], None,
                                                 np.zeros(3), yaw)
    np.testing.assert_allclose(vel, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ned.body_frd_to_local_ned([1.0, 0.0, 0.0], Rn), [0.0, 0.0, -1.0], atol=1e-12)
