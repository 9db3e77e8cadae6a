"""The VAs as three gimbal devices (gimbal protocol v2, docs/mavlink.md "The VAs as gimbals"): the
rotor axis as the pointing direction (gcs_bridge/ned.gimbal_pointing), the streams and the manager's
answers, on the rig of tests/test_bridge_core.py (real links and frames, fake clocks)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink
from pymavlink.quaternion import QuaternionBase

from gcs_bridge import ned
from tests.test_bridge_core import API_DEST, GCS_DEST, SYSID, VID, Client, Rig
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import N_STATE, STATE, va_q

A = mavlink
D = math.degrees
UP = (0.0, 0.0, 1.0)
ROLL_RIGHT_90 = so3.quat_to_rot((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))  # FLU: +90 about x, right side down
UPSIDE_DOWN = np.diag([1.0, -1.0, -1.0])


def tilt(axis_deg_about_y: float) -> tuple[float, float, float]:
    """A rotor axis tilted from the body's up towards its nose (+) or tail (-)."""
    a = math.radians(axis_deg_about_y)
    return (math.sin(a), 0.0, math.cos(a))


# --- the mapping --------------------------------------------------------------------------------
@pytest.mark.parametrize(("R_wb", "axis_b", "pitch_deg", "yaw_deg"), [
    (np.eye(3), UP, 90.0, 0.0),  # a level hover: every rotor straight up
    (ROLL_RIGHT_90, UP, 0.0, 90.0),  # rolled 90 deg to the right: the thrust points to the right, level
    (UPSIDE_DOWN, UP, -90.0, 0.0),  # upside down: straight down
    (np.eye(3), tilt(30.0), 60.0, 0.0),  # tilted 30 deg towards the nose
    (np.eye(3), (0.0, 0.5, math.sqrt(0.75)), 60.0, -90.0),  # 30 deg towards the left (FLU +y)
])
def test_the_rotor_axis_is_the_pointing_direction(R_wb, axis_b, pitch_deg, yaw_deg):
    q, pitch, yaw, heading = ned.gimbal_pointing(R_wb, axis_b)
    assert (D(pitch), D(yaw)) == pytest.approx((pitch_deg, yaw_deg), abs=1e-9)
    roll_g, pitch_g, yaw_g = QuaternionBase(list(q)).euler  # as pymavlink (and QGroundControl) decode it
    assert (D(roll_g), D(pitch_g), D(yaw_g)) == pytest.approx((0.0, pitch_deg, yaw_deg), abs=1e-6)
    assert heading == pytest.approx(float(ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(R_wb))[2]))


def _decoded_pitch_deg(q) -> float:
    """The pitch a decoder gets from the message's float32 q, in float32 and in double arithmetic
    (both must stay within asin's domain)."""
    w, x, y, z = (np.float32(v) for v in q)
    s32 = np.float32(2.0) * (w * y - x * z)
    s64 = 2.0 * (float(w) * float(y) - float(x) * float(z))
    assert abs(s32) <= 1.0 and abs(s64) <= 1.0
    return math.degrees(math.asin(float(s32)))


@settings(max_examples=300, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), down=st.booleans(), off=st.floats(0.0, 1e-6))
@example(yaw=2.0, down=False, off=0.0)  # once needed more than eight 1e-6 rad steps (CI)
def test_a_vertical_axis_still_decodes_from_float32(yaw, down, off):
    """Within 1e-6 rad of straight up or down, the float32 q of the message decodes (no NaN from
    asin, as QGroundControl's decoder would give), to within 0.03 deg of the vertical."""
    p = (math.pi / 2 - off) * (-1.0 if down else 1.0)
    assert abs(_decoded_pitch_deg(ned._zy_quat_f32_safe(p, yaw))) > 89.97


def test_every_yaw_of_a_vertical_axis_decodes():
    """A dense sweep of yaws at exactly +-90 deg, where the rounding is worst."""
    for yaw in np.linspace(-math.pi, math.pi, 20001):
        for p in (math.pi / 2, -math.pi / 2):
            assert abs(_decoded_pitch_deg(ned._zy_quat_f32_safe(p, float(yaw)))) > 89.97, yaw


def test_the_level_hover_quaternion_is_pitch_up():
    q, *_ = ned.gimbal_pointing(np.eye(3), UP)
    assert q == pytest.approx((math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0))


unit = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=200, deadline=None)
@given(q_wb=unit, q_bi=unit)
@example(q_wb=(6.103515625e-05, 0.6875, 0.875, 6.103515625e-05),  # a float32-safe shift (CI)
         q_bi=(6.103515625e-05, 0.75, 0.859375, 1.192092896e-07))
def test_the_gimbal_x_axis_turned_by_the_heading_is_the_axis_in_ned(q_wb, q_bi):
    """Any attitude, any VA: Rz(delta_yaw) R(q) e_x is the rotor axis in NED, unless it is within
    0.5 deg of the vertical, where the yaw is 0 and only the elevation is kept."""
    R_wb = so3.quat_to_rot(np.asarray(q_wb) / np.linalg.norm(q_wb))
    axis_b = so3.quat_to_rot(np.asarray(q_bi) / np.linalg.norm(q_bi))[:, 2]
    q, pitch, _, heading = ned.gimbal_pointing(R_wb, axis_b)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    d_ned = ned.enu_to_ned(R_wb @ axis_b)
    Rz = ned.from_euler_ned_frd(0.0, 0.0, heading)
    x_g = Rz @ ned.from_euler_ned_frd(*QuaternionBase(list(q)).euler) @ (1.0, 0.0, 0.0)
    if math.hypot(d_ned[0], d_ned[1]) > ned.GIMBAL_VERTICAL_EPS:
        assert x_g == pytest.approx(d_ned, abs=1e-9)
    else:
        # q's pitch may sit up to 1e-3 rad nearer the horizon than the axis, so that its float32
        # rounding decodes (_zy_quat_f32_safe); within 0.5 deg of the vertical that moves its z by
        # at most cos(pitch) 1e-3 + 1e-6 / 2, so 1e-6 here, and the returned pitch stays exact.
        elevation = -math.asin(min(1.0, max(-1.0, d_ned[2])))
        assert x_g[2] == pytest.approx(d_ned[2], abs=1e-6) and pitch == pytest.approx(elevation)
        assert abs(QuaternionBase(list(q)).euler[1] - pitch) <= 1e-3 + 1e-12


# --- the bridge ---------------------------------------------------------------------------------
def state(rig: Rig, q_wb=(1.0, 0.0, 0.0, 0.0), q_bi=((1.0, 0.0, 0.0, 0.0),) * 3) -> None:
    y = np.zeros(N_STATE)
    y[STATE.X], y[STATE.Q] = (0.0, 0.0, 1.0), q_wb
    for i, q in enumerate(q_bi):
        y[va_q(i)] = q
    rig.bridge.on_zenoh("telemetry", msg.encode(msg.Kind.STATE, {"y": y}, seq=0,
                                                 t_ns=int(round(rig.t_sim * 1e9)), vehicle=VID))


def run(rig: Rig, sim_s: float, **kw) -> None:
    for _ in range(int(round(sim_s / 0.02))):
        rig.t_sim += 0.02
        rig.wall.t += 0.02
        state(rig, **kw)
        rig.bridge.tick()


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.make_ready()
    return r


def test_three_gimbal_devices_at_5_hz_with_the_vas_directions(rig):
    c = Client(rig, "gcs", GCS_DEST)
    tilt_fwd = (math.cos(math.radians(15.0)), 0.0, math.sin(math.radians(15.0)), 0.0)  # 30 deg about y
    run(rig, 2.0, q_bi=((1.0, 0.0, 0.0, 0.0), tilt_fwd, (0.0, 1.0, 0.0, 0.0)))  # up, 30 deg nose-wards, down
    got = c.got("GIMBAL_DEVICE_ATTITUDE_STATUS")
    by_id = {i: [m for m in got if m.gimbal_device_id == i] for i in (1, 2, 3)}
    assert {i: len(v) for i, v in by_id.items()} == {1: 10, 2: 10, 3: 10}  # 5 Hz over 2 s, each
    pitch = {i: D(QuaternionBase(list(v[-1].q)).euler[1]) for i, v in by_id.items()}
    assert pitch == pytest.approx({1: 90.0, 2: 60.0, 3: -90.0}, abs=0.02)  # (q is float32 on the wire)
    m = by_id[2][-1]
    assert m.flags == A.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME and (m.target_system, m.target_component) == (0, 0)
    assert D(m.delta_yaw) == pytest.approx(90.0)  # body x east (ENU identity): heading 90 deg
    assert math.isnan(m.angular_velocity_x) and math.isnan(m.delta_yaw_velocity) and m.failure_flags == 0
    st_ = c.got("GIMBAL_MANAGER_STATUS")
    assert sorted(s.gimbal_device_id for s in st_) == [1, 1, 2, 2, 3, 3]  # 0.5 Hz: at 0 and 2 s, each
    assert all((s.primary_control_sysid, s.primary_control_compid) == (SYSID, 1) for s in st_)


def test_no_vas_attitude_no_gimbal_message(rig):
    c = Client(rig, "gcs", GCS_DEST)
    rig.run(1.0)  # the rig's states have no VA quaternion (zeros)
    assert c.got("GIMBAL_DEVICE_ATTITUDE_STATUS") == []


def test_the_manager_information_on_request_for_all_or_one(rig):
    c = Client(rig, "api", API_DEST)
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION, 0)  # as QGroundControl asks
    info = c.got("GIMBAL_MANAGER_INFORMATION")
    assert sorted(m.gimbal_device_id for m in info) == [1, 2, 3]
    assert all(m.cap_flags == 0 for m in info)  # nothing a client may point
    assert (info[0].pitch_min, info[0].pitch_max) == pytest.approx((-math.pi / 2, math.pi / 2))
    assert c.acks(A.MAV_CMD_REQUEST_MESSAGE)[-1].result == A.MAV_RESULT_ACCEPTED
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION, 2)
    assert [m.gimbal_device_id for m in c.got("GIMBAL_MANAGER_INFORMATION")[3:]] == [2]


def test_autopilot_version_says_it_is_a_gimbal_manager(rig):
    c = Client(rig, "api", API_DEST)
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    caps = c.got("AUTOPILOT_VERSION")[-1].capabilities
    assert caps & A.MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER


@pytest.mark.parametrize("cmd", [A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, A.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE])
def test_pointing_commands_are_denied_with_a_reason(rig, cmd):
    c = Client(rig, "gcs", GCS_DEST)
    c.command(cmd, 10.0, 20.0, math.nan, math.nan, 0, 0, 3)
    assert c.acks(cmd)[-1].result == A.MAV_RESULT_DENIED
    assert "gimbal 3: a rotor axis, not pointable" in c.texts()
    assert rig.commands() == []  # nothing reached the autopilot


def test_gimbal_setpoints_are_ignored_and_answered_once_every_5_s(rig):
    c = Client(rig, "gcs", GCS_DEST)
    q = (1.0, 0.0, 0.0, 0.0)
    nan = math.nan
    for _ in range(3):  # QGroundControl repeats its setpoint
        c.send(c.mav.gimbal_manager_set_attitude_encode(SYSID, 1, 0, 1, q, nan, nan, nan))
        c.send(c.mav.gimbal_manager_set_pitchyaw_encode(SYSID, 1, 0, 2, 0.1, 0.2, nan, nan))
    assert c.texts().count("gimbal 1: a rotor axis, not pointable") == 1  # once, for the first
    assert not any("gimbal 2" in t for t in c.texts())  # within 5 s: not again
    rig.wall.t += 5.1
    c.send(c.mav.gimbal_manager_set_manual_control_encode(SYSID, 1, 0, 0, nan, nan, 0.5, 0.5))
    assert c.texts()[-1] == "gimbal 1-3: a rotor axis, not pointable"
    assert rig.bridge.counters["gimbal_refused"] == 7 and rig.commands() == []
    assert c.acks() == []  # these messages have no acknowledgement


def test_the_bridge_process_imports_neither_numba_nor_scipy():
    """The bridge converts the gimbals' attitudes with numpy (tricopter_common/gimbal.py, its mount
    constants in gimbal_mount.py): importing numba cost it 0.2 s of a start's CPU, which on one
    core every process of a first start shares."""
    import subprocess
    import sys

    code = "import sys, gcs_bridge.process; print(*(m for m in ('numba', 'scipy') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "", (r.stderr, r.stdout)
