"""The actuators and rotors on MAVLink (docs/mavlink.md "Actuators and rotors"): the 9 torques in
ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW, each rotor's rpm in ESC_STATUS, the ESCs in ESC_INFO
(both framed by hand: no pymavlink dialect has them), on the rig of tests/test_bridge_core.py."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import streams
from tests.test_bridge_core import API_DEST, GCS_DEST, VID, Client, Rig
from tricopter_common import gimbal, so3
from tricopter_common import messages as msg
from tricopter_common.layout import N_STATE, STATE, va_q, va_w
from tricopter_common.params import ActuatorLimits

A = mavlink
U = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.15, -0.5, 0.6, 0.2])  # N m; VA 2's y beyond the 0.5 limit


def va_state(theta_1: float, theta_2: float, th1_dot: float, th2_dot: float, spin: float, omega_b) -> tuple:
    """(Q_i, omega_m) of a VA at these joint angles and rates (spin phase 0: Q_i = G_i)."""
    q, w = gimbal.va_from_joints(theta_1, theta_2, th1_dot, th2_dot, spin, np.asarray(omega_b, dtype=float))
    return q, w


def vehicle_state(spins=(600.0, -650.0, 700.0), omega_b=(0.0, 0.0, 0.0)) -> np.ndarray:
    y = np.zeros(N_STATE)
    y[STATE.X], y[STATE.Q], y[STATE.W] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), omega_b
    for i, spin in enumerate(spins):
        y[va_q(i)], y[va_w(i)] = va_state(0.1 * i, -0.2, 0.0, 0.0, spin, omega_b)
    return y


def feed(rig: Rig, sim_s: float, y: np.ndarray, u=U) -> None:
    for _ in range(int(round(sim_s / 0.02))):
        rig.t_sim += 0.02
        rig.wall.t += 0.02
        rig.bridge.on_zenoh("telemetry", msg.encode(msg.Kind.STATE, {"y": y, "u_applied": u}, seq=0,
                                                     t_ns=int(round(rig.t_sim * 1e9)), vehicle=VID))
        rig.bridge.tick()


def x25_crc_extra(name: str, fields: list[tuple[str, str, int]]) -> int:
    """A message's CRC extra from its definition, as MAVLink's generator computes it (the fields in
    wire order: by type size, then as declared)."""
    crc = mavlink.x25crc()
    crc.accumulate((name + " ").encode())
    for ftype, fname, n in fields:
        crc.accumulate((ftype + " ").encode())
        crc.accumulate((fname + " ").encode())
        if n:
            crc.accumulate([n])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


ESC_INFO_FIELDS = [("uint64_t", "time_usec", 0), ("uint32_t", "error_count", 4), ("uint16_t", "counter", 0),
                   ("uint16_t", "failure_flags", 4), ("int16_t", "temperature", 4), ("uint8_t", "index", 0),
                   ("uint8_t", "count", 0), ("uint8_t", "connection_type", 0), ("uint8_t", "info", 0)]
ESC_STATUS_FIELDS = [("uint64_t", "time_usec", 0), ("int32_t", "rpm", 4), ("float", "voltage", 4),
                     ("float", "current", 4), ("uint8_t", "index", 0)]


def test_the_hand_framed_messages_crc_extras_follow_from_the_spec():
    assert x25_crc_extra("ESC_INFO", ESC_INFO_FIELDS) == streams.ESC_INFO_CRC_EXTRA
    assert x25_crc_extra("ESC_STATUS", ESC_STATUS_FIELDS) == streams.ESC_STATUS_CRC_EXTRA


def raw_payloads(c: Client, msg_id: int, crc_extra: int, size: int) -> list[bytes]:
    """The payloads of a hand-framed message, after checking each frame's CRC; zero-padded back to
    ``size`` (MAVLink 2 drops trailing zeros)."""
    out = []
    for m in c.got(f"UNKNOWN_{msg_id}"):
        frame = bytes(m.data)
        n = frame[1]
        crc = mavlink.x25crc(frame[1:10 + n])
        crc.accumulate(bytes([crc_extra]))
        assert struct.unpack("<H", frame[10 + n:12 + n])[0] == crc.crc
        out.append(frame[10:10 + n].ljust(size, b"\0"))
    return out


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.make_ready()
    r.clear()  # what went out at t = 0, of the state without torques
    return r


@settings(max_examples=200, deadline=None)
@given(theta_1=st.floats(-3.0, 3.0), theta_2=st.floats(-1.4, 1.4), th1_dot=st.floats(-20.0, 20.0),
       th2_dot=st.floats(-20.0, 20.0), spin=st.floats(-1500.0, 1500.0),
       omega_b=st.tuples(*[st.floats(-10.0, 10.0)] * 3))
def test_the_rpm_is_the_spin_relative_to_the_gimbal(theta_1, theta_2, th1_dot, th2_dot, spin, omega_b):
    """Whatever the gimbal's angles and rates and the base's rotation: the motor's own rate."""
    y = np.zeros(N_STATE)
    y[STATE.Q], y[STATE.W] = (1.0, 0.0, 0.0, 0.0), omega_b
    for i in range(3):
        y[va_q(i)], y[va_w(i)] = va_state(theta_1, theta_2, th1_dot, th2_dot, spin * (1 - 0.1 * i), omega_b)
    expected = [spin * (1 - 0.1 * i) * 60 / (2 * math.pi) for i in range(3)]
    assert np.abs(np.array(streams.rotor_rpm(y)) - expected).max() <= 0.5 + 1e-6  # rounded to whole rpm


def test_no_va_attitude_no_rpm():
    assert streams.rotor_rpm(np.zeros(N_STATE)) == [0, 0, 0]


def test_the_spin_phase_does_not_change_the_rpm():
    """The state's Q_i includes the rotor's phase: any phase, the same rpm."""
    y = vehicle_state(omega_b=(0.3, -0.2, 0.5))
    for i in range(3):
        R_bi = so3.quat_to_rot(y[va_q(i)])
        Rz = so3.rot_z(1.234 * (i + 1))
        y[va_q(i)] = so3.rot_to_quat(R_bi @ Rz)
        y[va_w(i)] = Rz.T @ y[va_w(i)]
    assert streams.rotor_rpm(y) == [round(s * 60 / (2 * math.pi)) for s in (600.0, -650.0, 700.0)]


def test_the_torques_at_5_hz_and_as_pwm_at_1_hz(rig):
    c = Client(rig, "gcs", GCS_DEST)
    feed(rig, 2.0, vehicle_state())
    aos = c.got("ACTUATOR_OUTPUT_STATUS")
    assert len(aos) == 10  # 5 Hz over 2 s
    assert aos[-1].active == 0x1FF and aos[-1].actuator[:9] == pytest.approx(U, abs=1e-7)
    assert aos[-1].actuator[9:] == [0.0] * 23
    assert aos[-1].time_usec == pytest.approx(rig.t_sim * 1e6, abs=20_000)  # simulated time
    raw = c.got("SERVO_OUTPUT_RAW")
    assert len(raw) == 2  # 1 Hz
    pwm = [getattr(raw[-1], f"servo{k}_raw") for k in range(1, 17)]
    # 1500 + 500 u / limit: gimbal torques over 0.5 N m, spin torques over 0.15 N m; clamped
    assert pwm == [1600, 1300, 1667, 1800, 1500, 1000, 1000, 2000, 2000] + [0] * 7
    assert raw[-1].port == 0


def test_the_pwm_scale_follows_the_limits():
    assert streams.servo_output_pwm(U, ActuatorLimits(gimbal_torque_max_nm=1.0, spin_torque_max_nm=0.5)) == \
        [1550, 1400, 1550, 1650, 1500, 1350, 1250, 1800, 1700]


def test_each_rotors_rpm_in_esc_status_and_the_escs_in_esc_info(rig):
    c = Client(rig, "gcs", GCS_DEST)
    feed(rig, 2.0, vehicle_state(omega_b=(0.4, 0.1, -0.3)))
    st_ = raw_payloads(c, streams.ESC_STATUS_ID, streams.ESC_STATUS_CRC_EXTRA, 57)
    assert len(st_) == 2  # 1 Hz
    t_us, *rest = struct.unpack("<Q4i4f4fB", st_[-1])
    rpm, volt, cur, index = rest[0:4], rest[4:8], rest[8:12], rest[12]
    assert list(rpm) == [round(s * 60 / (2 * math.pi)) for s in (600.0, -650.0, 700.0)] + [0]
    assert index == 0 and all(math.isnan(v) for v in volt + cur)  # no electrical model: unknown
    assert t_us == pytest.approx(rig.t_sim * 1e6, abs=1_000_000)
    info = raw_payloads(c, streams.ESC_INFO_ID, streams.ESC_INFO_CRC_EXTRA, 46)
    assert len(info) == 2
    f = struct.unpack("<Q4IH4H4h4B", info[-1])
    errors, flags, temps, (index, count, ctype, online) = f[1:5], f[6:10], f[10:14], f[14:18]
    assert (index, count, ctype, online) == (0, 3, streams.ESC_CONNECTION_TYPE_DSHOT, 0b111)
    assert errors == (0,) * 4 and flags == (0,) * 4 and temps[:3] == (32767,) * 3


def test_no_state_no_actuator_messages():
    v = streams.View(VID, Rig().bridge.cfg.home, 1.0, 1.7e9)  # before the plant's first state
    for enc in (streams.actuator_output_status, streams.servo_output_raw, streams.esc_status, streams.esc_info):
        assert enc(v) == [], enc.__name__


def test_set_message_interval_speeds_the_esc_status_up(rig):
    c = Client(rig, "api", API_DEST)
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, streams.ESC_STATUS_ID, 100_000)  # 10 Hz
    assert c.acks(A.MAV_CMD_SET_MESSAGE_INTERVAL)[-1].result == A.MAV_RESULT_ACCEPTED
    feed(rig, 1.0, vehicle_state())
    assert len(raw_payloads(c, streams.ESC_STATUS_ID, streams.ESC_STATUS_CRC_EXTRA, 57)) == 10


# --- the feasibility margin (docs/feasibility.md) -------------------------------------------------
def test_the_margin_and_the_largest_accelerations_as_named_values_at_1_hz(rig):
    c = Client(rig, "gcs", GCS_DEST)
    rig.status(mode=2, armed=1, landed=2, margin=0.6, a_max_w=(18.0, 41.0, 25.5, 26.0, 25.6, 26.1))
    feed(rig, 2.0, vehicle_state())
    got = c.got("NAMED_VALUE_FLOAT")
    assert len(got) == 2 * 7  # 1 Hz over 2 s, seven values each
    last = {m.name: m.value for m in got[-7:]}
    assert last == pytest.approx({"FEAS_MARG": 0.6, "AMAX_UP": 18.0, "AMAX_DOWN": 41.0, "AMAX_E": 25.5,
                                  "AMAX_W": 26.0, "AMAX_N": 25.6, "AMAX_S": 26.1})
    assert got[-1].time_boot_ms == pytest.approx(rig.t_sim * 1000, abs=20)


def test_no_reference_no_margin(rig):
    c = Client(rig, "gcs", GCS_DEST)
    feed(rig, 2.0, vehicle_state())  # the rig's status: margin NaN (on the ground)
    assert c.got("NAMED_VALUE_FLOAT") == []
