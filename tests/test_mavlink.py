"""The MAVLink bridge against the real processes, with a pymavlink client on UDP loopback."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_bridge import ned
from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import Client, sitl  # noqa: F401  (the fixture)
from tests.procs import Proc
from tricopter_common.messages import FlightMode


def test_heartbeat_identity_and_autopilot_version(sitl):
    c, ps = sitl(60)
    hb = c.recv("HEARTBEAT", 15)
    assert hb.get_srcSystem() == 61 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_TRICOPTER and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == custom_mode(FlightMode.IDLE) == (4 << 16) | (1 << 24)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    ack = c.command(61, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    av = c.recv("AUTOPILOT_VERSION")
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET):
        assert av.capabilities & bit
    assert av.uid & 0xFFFF == 61
    # PROTOCOL_VERSION (300) is framed by hand: check the frame (CRC extra 217) parses as MAVLink 2
    c.send(c.mav.command_long_encode(61, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0))
    t0 = time.monotonic()
    raw = None
    while time.monotonic() - t0 < 5 and raw is None:
        try:
            data, _ = c.sock.recvfrom(65536)
        except TimeoutError:
            continue
        if data[0] == 0xFD and data[7:10] == bytes([300 & 0xFF, 300 >> 8, 0]):
            raw = data
    assert raw is not None
    n = raw[1]
    crc = mavlink.x25crc(raw[1:10 + n])
    crc.accumulate(bytes([217]))
    assert struct.unpack("<H", raw[10 + n:12 + n])[0] == crc.crc
    assert struct.unpack("<H", (raw[10:10 + n] + bytes(22))[:2])[0] == 200


def test_telemetry_is_streamed_unprompted_and_intervals_are_honoured(sitl):
    c, ps = sitl(61, speed="1")
    for t in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION",
              "GPS_RAW_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "BATTERY_STATUS", "VFR_HUD", "SYSTEM_TIME"):
        assert c.recv(t, 15) is not None, t
    gp = c.recv("GLOBAL_POSITION_INT")
    assert abs(gp.lat - 473977420) < 5 and abs(gp.lon - 85455940) < 5 and abs(gp.relative_alt - 150) < 5
    ext = c.recv("EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    att = c.recv("ATTITUDE")
    assert abs(att.roll) < 1e-3 and abs(att.pitch) < 1e-3
    # the SITL's 3-cell pack (plant/battery.py), charged, at rest: its reading through the autopilot
    bs, ss = c.recv("BATTERY_STATUS", 3), c.recv("SYS_STATUS", 3)
    assert all(4150 <= v <= 4210 for v in bs.voltages[:3]) and list(bs.voltages[3:]) == [65535] * 7, bs
    assert 98 <= bs.battery_remaining <= 100 and bs.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK, bs
    assert 0 <= bs.current_battery < 150 and bs.current_consumed >= 0, bs  # the avionics' 2.5 W: ~0.2 A
    assert 12450 <= ss.voltage_battery <= 12630 and ss.battery_remaining == bs.battery_remaining, ss
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    # 2 Hz ATTITUDE: count over 3 s of simulated time (at speed 1)
    ack = c.command(62, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 500000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.drain()
    a0 = c.recv("ATTITUDE")
    n, t_last = 0, a0.time_boot_ms
    while t_last - a0.time_boot_ms < 3000:
        a = c.recv("ATTITUDE", 3)
        assert a is not None
        n, t_last = n + 1, a.time_boot_ms
    assert 5 <= n <= 7
    ack = c.command(62, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    c.drain()
    assert c.recv("ATTITUDE", 1.5) is None
    assert c.command(62, 31999).result == mavlink.MAV_RESULT_UNSUPPORTED  # unknown command


def test_parameters_list_read_and_refused_set_and_the_gyro_calibration(sitl):
    c, ps = sitl(62, sensors="indoor")
    c.send(c.mav.param_request_list_encode(63, 1))
    got = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:  # the list comes at once; a busy machine may pause the bridge
        m = c.recv("PARAM_VALUE", 5)
        if m is None:
            break
        got[m.param_id] = m
        if len(got) == m.param_count:
            break
    assert got and len(got) == next(iter(got.values())).param_count
    assert got["POS_KX"].param_value == pytest.approx(100.0)
    ia = got["COM_OBL_RC_ACT"]
    assert ia.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", ia.param_value))[0] == 0  # byte-wise encoding
    c.send(c.mav.param_set_encode(63, 1, b"POS_KX", 1e9, mavlink.MAV_PARAM_TYPE_REAL32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "POS_KX")
    assert pv.param_value == pytest.approx(100.0)  # refused: the unchanged value is echoed
    st = c.recv("STATUSTEXT", 5, cond=lambda m: "POS_KX" in m.text)
    assert st is not None and "outside" in st.text
    c.send(c.mav.param_set_encode(63, 1, b"POS_KX", 90.0, mavlink.MAV_PARAM_TYPE_REAL32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "POS_KX" and m.param_value != 100.0)
    assert pv.param_value == pytest.approx(90.0)
    one = struct.unpack("<f", struct.pack("<i", 1))[0]
    c.send(c.mav.param_set_encode(63, 1, b"COM_OBL_RC_ACT", one, mavlink.MAV_PARAM_TYPE_INT32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "COM_OBL_RC_ACT" and m.param_value == one)
    assert pv is not None
    c.send(c.mav.param_request_read_encode(63, 1, b"POS_KV", -1))
    assert c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "POS_KV").param_value == pytest.approx(20.0)

    # the gyro calibration as QGroundControl runs it: ACCEPTED, then PX4's [cal] texts; arming refused
    # meanwhile; the results are parameters. Another calibration: UNSUPPORTED, with the reason.
    nan = math.nan
    assert c.command(63, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1, 0, 0, 0, 0, nan, nan).result == \
        mavlink.MAV_RESULT_ACCEPTED
    assert c.command(63, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    texts = []
    for _ in range(200):  # bounded: 2 s of simulated time, 13 texts
        m = c.recv("STATUSTEXT", 30, cond=lambda m: m.text.startswith("[cal]"))
        assert m is not None, texts
        texts.append(m.text)
        if "done" in m.text or "failed" in m.text:
            break
    assert texts[0] == "[cal] calibration started: 2 gyro" and texts[-1] == "[cal] calibration done: gyro", texts
    assert "[cal] progress <100>" in texts
    c.send(c.mav.param_request_read_encode(63, 1, b"CAL_GYRO0_ID", -1))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "CAL_GYRO0_ID")
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0]
    offs = []
    for axis in (b"CAL_GYRO0_XOFF", b"CAL_GYRO0_YOFF", b"CAL_GYRO0_ZOFF"):
        c.send(c.mav.param_request_read_encode(63, 1, axis, -1))
        offs.append(c.recv("PARAM_VALUE", 5, cond=lambda m, a=axis: m.param_id == a.decode()).param_value)
    assert 0 < max(map(abs, offs)) < 0.05, offs  # the IMU's turn-on bias: 0.5 deg/s (1 sigma) per axis
    ack = c.command(63, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1, 0, 0)  # the accelerometer
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert c.recv("STATUSTEXT", 5, cond=lambda m: "accel" in m.text) is not None


def test_arm_takeoff_offboard_full_pose_and_land(sitl):
    c, ps = sitl(63)
    tgt = 64
    assert c.command(tgt, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 15, cond=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    ack = c.command(tgt, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 2.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 60, cond=lambda m: m.custom_mode == custom_mode(FlightMode.HOLD)) is not None
    assert c.recv("EXTENDED_SYS_STATE", 5, cond=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
    c.drain()
    # offboard refused without a stream, then accepted after 1 s of setpoints
    ack = c.command(tgt, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    q_roll90 = ned.quat_enu_flu_to_ned_frd(np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]))
    t_boot = lambda: c.recv("ATTITUDE", 5).time_boot_ms  # noqa: E731
    t0 = t_boot()
    roll = None
    for _ in range(4000):  # bounded; ~20 Hz of simulated time
        c.send(c.mav.set_position_target_local_ned_encode(0, tgt, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                          1.0, 0.5, -2.15, 0, 0, 0, 0, 0, 0, 0, 0))
        c.send(c.mav.set_attitude_target_encode(0, tgt, 1, 0b0000_0111, list(q_roll90), 0, 0, 0, 0.5))
        a = c.recv("ATTITUDE", 5)
        t = a.time_boot_ms
        while t - t0 < 50:
            a = c.recv("ATTITUDE", 5)
            t = a.time_boot_ms
        t0 = t
        roll = a.roll
        if c.recv("HEARTBEAT", 0.0, cond=lambda m: m.custom_mode == custom_mode(FlightMode.OFFBOARD)) is None:
            c.send(c.mav.command_long_encode(tgt, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
        lp = c.recv("LOCAL_POSITION_NED", 1)
        if lp and abs(lp.x - 1.0) < 0.02 and abs(lp.y - 0.5) < 0.02 and abs(roll - math.pi / 2) < 0.01:
            break
    assert abs(roll - math.pi / 2) < 0.01  # rolled right 90 deg in NED/FRD terms
    assert abs(lp.x - 1.0) < 0.02 and abs(lp.y - 0.5) < 0.02 and abs(lp.z + 2.15) < 0.05
    c.drain()
    pt = c.recv("POSITION_TARGET_LOCAL_NED", 5)
    assert (pt.x, pt.y, pt.z) == pytest.approx((1.0, 0.5, -2.15), abs=1e-6)
    at = c.recv("ATTITUDE_TARGET", 5)
    assert np.allclose(np.abs(np.dot(at.q, q_roll90)), 1.0, atol=1e-6)
    assert c.command(tgt, mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 120, cond=lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None


def test_bad_input_is_dropped_and_the_bridge_keeps_flying(sitl):
    c, ps = sitl(64)
    good = c.mav.command_long_encode(65, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav)
    c.send_raw(b"\x00\x01garbage\xfd\x09")  # garbage
    c.send_raw(good[:8])  # truncated
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    c.send_raw(bytes(bad_crc))
    # wrong target system: ignored, no ACK
    c.send(c.mav.command_long_encode(99, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert c.recv("COMMAND_ACK", 1.5) is None
    # NaN position setpoint: refused with a STATUSTEXT
    c.send(c.mav.set_position_target_local_ned_encode(0, 65, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                      math.nan, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    assert c.recv("STATUSTEXT", 5, cond=lambda m: "not finite" in m.text) is not None
    # a bad arm parameter is DENIED
    assert c.command(65, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7).result == mavlink.MAV_RESULT_DENIED
    # still alive and answering; a truncated frame does not swallow the next datagram
    assert all(p.alive() for p in ps)
    c.send_raw(good[:8])
    assert c.command(65, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 15) is not None
    # counted: garbage, 2 truncated, bad CRC, wrong target, NaN (SYS_STATUS errors_comm)
    st = c.recv("SYS_STATUS", 15, cond=lambda m: m.errors_comm >= 6)
    assert st is not None, c.recv("SYS_STATUS", 2)


def test_tlog_is_readable_by_pymavlink(sitl, tmp_path):
    c, ps = sitl(65, bridge_args=("--tlog", str(tmp_path / "v.tlog")))
    assert c.command(66, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) is not None
    ps[2].stop()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "v.tlog"))
    types = set()
    for _ in range(100000):
        m = log.recv_match()
        if m is None:
            break
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "COMMAND_LONG", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= types


def test_health_mirror_and_a_dead_autopilot_is_critical(tmp_path):
    """--heartbeat-mirror: the container health check passes on the mirrored HEARTBEAT; with the
    autopilot gone the HEARTBEAT says CRITICAL within 3 s and the health check fails."""
    import subprocess
    import sys

    from tests.procs import ROOT

    vid, port = 66, 24666
    ps = [Proc("ap", "autopilot.process", ["--vehicle-id", str(vid)], tmp_path),
          Proc("pl", "plant.process", ["--vehicle-id", str(vid), "--speed", "1"], tmp_path),
          Proc("br", "gcs_bridge.process", ["--vehicle-id", str(vid), "--heartbeat-mirror", f"127.0.0.1:{port}"],
               tmp_path)]
    c = Client(14540 + vid)

    def health(timeout_s: float) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "sitl.healthcheck", "--vehicle-id", str(vid), "--listen",
                               f"127.0.0.1:{port}", "--timeout", str(timeout_s)], capture_output=True, text=True,
                              cwd=ROOT, timeout=30)
    try:
        assert c.recv("HEARTBEAT", 60, cond=lambda m: m.system_status == mavlink.MAV_STATE_STANDBY) is not None
        r = health(10)  # passes at the first healthy heartbeat
        assert r.returncode == 0 and "STANDBY" in r.stdout, r.stdout
        ps[0].stop()
        hb = c.recv("HEARTBEAT", 15, cond=lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL)
        assert hb is not None, "the bridge still reports a healthy vehicle without its autopilot"
        r = health(3)  # fails after the timeout: heartbeats come at least once per wall second
        assert r.returncode == 1 and "CRITICAL" in r.stdout, r.stdout
        ps[2].stop()
        r = health(3)
        assert r.returncode == 1 and "no HEARTBEAT" in r.stdout, r.stdout
    finally:
        c.close()
        for p in ps:
            p.stop()
            assert not p.alive()


def test_streams_go_on_after_a_plant_restart(tmp_path):
    """The bridge's schedules are in simulated time: a restarted plant starts again from 0."""
    from tests.procs import Vehicle

    vid = 67
    v = Vehicle(vid, tmp_path, plant_args=["--speed", "1"])
    br = Proc("br", "gcs_bridge.process", ["--vehicle-id", str(vid)], tmp_path)
    c = Client(14540 + vid)
    try:
        a = c.recv("ATTITUDE", 60, cond=lambda m: m.time_boot_ms > 3000)
        assert a is not None
        v.restart_plant()
        a = c.recv("ATTITUDE", 30, cond=lambda m: m.time_boot_ms < 2000)
        assert a is not None, "no telemetry after the plant restarted"
        c.backlog.clear()  # what came before the restart does not count
        last, n = a.time_boot_ms, 0
        for _ in range(200):  # the 20 Hz stream of the new plant's time, not a trickle
            b = c.recv("ATTITUDE", 10, cond=lambda m, t0=last: t0 < m.time_boot_ms < t0 + 10000)
            if b is None:
                break
            last, n = b.time_boot_ms, n + 1
            if n >= 20:
                break
        assert n >= 20
    finally:
        c.close()
        br.stop()
        v.stop()
        assert not br.alive() and not v.plant.alive() and not v.ap.alive()
