"""MAVSDK's examples' call sequences, made by MAVSDK-Python 4.x against the real processes (the bridge's
API link): offboard from the ground (velocity NED, body velocity with a yaw rate, position with
velocity, position), attitude + thrust from the ground, orbit, the sticks (manual_control) and
follow-me. What the vehicle did is read back on simulated time.

MAVSDK branches on HEARTBEAT.autopilot. The vehicle says MAV_AUTOPILOT_GENERIC, so MAVSDK takes its
generic branch for every call here: ``offboard.start()`` sends DO_SET_MODE (custom mode, PX4 main
mode 6) right after the first setpoint, without a hold first; ``do_orbit`` sends COMMAND_INT
DO_ORBIT; ``start_position_control`` sends DO_SET_MODE (main mode 3); follow-me's ``start`` sends
DO_SET_MODE (main 4, sub 8). The first test pins the autopilot type and the offboard and orbit commands from the tlog.
"""

from __future__ import annotations

import math
import time

import pytest
from mavsdk.plugins.action import OrbitYawBehavior
from mavsdk.plugins.follow_me import Config, FollowMe, TargetLocation
from mavsdk.plugins.manual_control import ManualControl
from mavsdk.plugins.offboard import (
    Attitude,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.plugins.telemetry import FlightMode, LandedState
from pymavlink import mavutil

from tests.test_mavsdk import HOME, Z0, sim_time, sitl, until, wait_sim  # noqa: F401 (sitl: the fixture)
from tricopter_common.params import sitl_vehicle

pytestmark = pytest.mark.slow
# beside the process tests (tests/conftest.py): the GCS links send to ports of their own, not to 14550
GCS_PORT = 24708
# paced at real time: MAVSDK paces its setpoints on the wall clock, so at --speed 2 a client's stall of
# 0.5 s on a busy machine is COM_OF_LOSS_T of simulated time (seen in the suite: offboard lost)
SPEED = "1"
V = sitl_vehicle()
HOVER = V.m_total * 9.81 / (3 * V.b_F * 170.0 ** 2)  # the collective thrust of a level hover (0.39)


def ned(d):
    p = d.telemetry.position_velocity_ned()
    return p.position, p.velocity


def test_offboard_from_the_ground_velocity_body_velocity_position_then_orbit(sitl, tmp_path):
    d, ps = sitl(108, gcs_port=GCS_PORT, speed=SPEED)
    assert until(lambda: d.telemetry.health().is_armable, 30)
    d.action.arm()
    # offboard_velocity_ned.py: one setpoint, then start at once, armed on the ground
    d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    d.offboard.start()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.OFFBOARD, 10)
    wait_sim(d, 1.0)
    assert d.telemetry.landed_state() == LandedState.ON_GROUND and d.telemetry.armed()  # idles on the ground
    d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 90.0))  # up 1 m/s
    wait_sim(d, 4.0)
    p, v = ned(d)
    print(f"climb: after 4 s at 1 m/s up: {-p.down_m:.2f} m up, down {v.down_m_s:.2f} m/s")
    assert -p.down_m > Z0 + 2.5 and v.down_m_s == pytest.approx(-1.0, abs=0.1), (p, v, d.texts[-5:])
    assert d.telemetry.in_air()
    d.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 90.0))  # north 1 m/s, heading east
    wait_sim(d, 3.0)
    p, v = ned(d)
    assert v.north_m_s == pytest.approx(1.0, abs=0.1) and abs(v.down_m_s) < 0.1
    assert d.telemetry.attitude_euler().yaw_deg == pytest.approx(90.0, abs=2.0)
    # offboard_velocity_body.py: forward 1 m/s turning clockwise at 30 deg/s
    d.offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 30.0))
    e0 = d.telemetry.attitude_euler()
    wait_sim(d, 2.0)
    e1 = d.telemetry.attitude_euler()
    # over the vehicle's own time between the two attitudes: 2 s, or more where this test read late
    dt = (e1.timestamp_us - e0.timestamp_us) * 1e-6
    turned = (e1.yaw_deg - e0.yaw_deg) % 360.0
    print(f"body velocity: turned {turned:.1f} deg in {dt:.2f} s (simulated)")
    assert 1.99 < dt < 6.0, dt
    assert 35.0 * dt / 2 < turned < 85.0 * dt / 2, (turned, dt)  # 60 deg in 2 s, less the ramp and the lag
    p, v = ned(d)
    assert math.hypot(v.north_m_s, v.east_m_s) == pytest.approx(1.0, abs=0.15)
    # offboard_position_velocity_ned.py: a position with velocity feed-forward, then a position
    d.offboard.set_position_velocity_ned(PositionNedYaw(0.0, 0.0, -4.0, 90.0), VelocityNedYaw(0.0, 0.0, 0.0, 90.0))

    def at(n, e, dn, tol=0.05):
        q, _ = ned(d)
        return abs(q.north_m - n) < tol and abs(q.east_m - e) < tol and abs(q.down_m - dn) < tol

    assert until(lambda: at(0.0, 0.0, -4.0), 60), ned(d)
    d.offboard.set_position_ned(PositionNedYaw(2.0, 0.0, -4.0, 90.0))
    assert until(lambda: at(2.0, 0.0, -4.0), 60), ned(d)
    d.offboard.stop()  # MAVSDK: HOLD
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 10)

    # do_orbit (MAVSDK's generic branch: COMMAND_INT, the centre's altitude AMSL)
    pos = d.telemetry.position()
    d.action.do_orbit(3.0, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, pos.latitude_deg, pos.longitude_deg,
                      pos.absolute_altitude_m)
    c_n, c_e = 2.0, 0.0
    wait_sim(d, 15.0, wall_s=90.0)
    radii, speeds = [], []
    for _ in range(40):  # 4 s of samples
        p, v = ned(d)
        radii.append(math.hypot(p.north_m - c_n, p.east_m - c_e))
        speeds.append(math.hypot(v.north_m_s, v.east_m_s))
        time.sleep(0.1)
    assert max(abs(r - 3.0) for r in radii) < 0.25, radii
    assert sorted(speeds)[20] == pytest.approx(1.0, abs=0.1)
    d.action.land()
    assert until(lambda: not d.telemetry.armed(), 120), sitl.logs()

    # what MAVSDK put on the wire
    ps[2].stop()
    log = mavutil.mavlink_connection(str(tmp_path / "v.tlog"))
    modes, orbits, hb = [], [], None
    for _ in range(500000):
        m = log.recv_match(type=["COMMAND_LONG", "COMMAND_INT", "HEARTBEAT"])
        if m is None:
            break
        if m.get_type() == "HEARTBEAT":
            hb = m if m.get_srcSystem() == 109 else hb
            continue
        if m.get_srcSystem() != 245:
            continue
        if m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            modes.append((m.param1, m.param2, m.param3))
        if m.command == mavutil.mavlink.MAV_CMD_DO_ORBIT:
            orbits.append(m)
    assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_GENERIC
    # start(): OFFBOARD at once, no HOLD before it (base mode: the custom-mode flag, with the armed flag
    # of MAVSDK's last heartbeat, which may still say disarmed)
    assert int(modes[0][0]) & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and modes[0][1:] == (6.0, 0.0)
    assert orbits and orbits[0].get_type() == "COMMAND_INT" and orbits[0].param1 == pytest.approx(3.0)


def test_attitude_thrust_from_the_ground_then_sticks_then_follow_me(sitl):
    d, ps = sitl(109, gcs_port=GCS_PORT + 1, speed=SPEED)
    assert until(lambda: d.telemetry.health().is_armable, 30)
    d.action.arm()
    # offboard_attitude.py: thrust 0 first, start, then climb at more than hover
    d.offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.0))
    d.offboard.start()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.OFFBOARD, 10)
    wait_sim(d, 1.0)
    assert d.telemetry.landed_state() == LandedState.ON_GROUND
    d.offboard.set_attitude(Attitude(0.0, 0.0, 90.0, HOVER + 0.08))
    wait_sim(d, 2.0)
    p, v = ned(d)
    assert v.down_m_s < -0.5 and d.telemetry.in_air(), (p, v, d.texts[-5:])
    d.offboard.set_attitude(Attitude(20.0, 0.0, 90.0, HOVER / math.cos(math.radians(20.0))))  # roll right 20 deg
    wait_sim(d, 2.0)
    assert d.telemetry.attitude_euler().roll_deg == pytest.approx(20.0, abs=2.0)
    d.offboard.stop()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 10)
    wait_sim(d, 6.0)
    _, v = ned(d)
    print(f"hold: {math.hypot(v.north_m_s, v.east_m_s, v.down_m_s):.3f} m/s after 6 s")
    assert math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.1  # braked and holding

    # manual_control.py: inputs first, then position control, then the sticks at 10 Hz
    mc = ManualControl(d.system)
    mc.set_manual_control_input(0.0, 0.0, 0.5, 0.0)
    mc.start_position_control()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.POSCTL, 10), d.texts[-5:]
    p0, _ = ned(d)
    t_end = sim_time(d) + 4.0
    deadline = time.monotonic() + 30
    while sim_time(d) < t_end and time.monotonic() < deadline:  # full forward stick; heading east
        mc.set_manual_control_input(1.0, 0.0, 0.5, 0.0)
        time.sleep(0.1)
    _, v = ned(d)
    assert v.east_m_s == pytest.approx(2.0, abs=0.2) and abs(v.north_m_s) < 0.2  # REF_V_MAX, in the heading
    t_end = sim_time(d) + 4.0
    deadline = time.monotonic() + 30
    while sim_time(d) < t_end and time.monotonic() < deadline:  # centred: it stops and holds
        mc.set_manual_control_input(0.0, 0.0, 0.5, 0.0)
        time.sleep(0.1)
    p1, v = ned(d)
    assert math.hypot(v.north_m_s, v.east_m_s) < 0.1 and p1.east_m - p0.east_m > 3.0

    # follow_me_example.py: the config (FLW_TGT_*), start, then the target's locations
    fm = FollowMe(d.system)
    fm.set_config(Config(follow_height_m=8.0, follow_distance_m=4.0, responsiveness=0.1, altitude_mode=0,
                         max_tangential_vel_m_s=5.0, follow_angle_deg=180.0))
    assert d.param.get_param_float("FLW_TGT_DST") == pytest.approx(4.0)
    fm.start()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.FOLLOW_ME, 10), d.texts[-5:]
    lat0, lon0 = HOME[0], HOME[1]
    m_per_deg_lat = 111_200.0
    deadline = time.monotonic() + 60
    t0 = sim_time(d)
    while sim_time(d) - t0 < 20.0 and time.monotonic() < deadline:  # the target walks north at 1 m/s
        n = sim_time(d) - t0
        fm.set_target_location(TargetLocation(lat0 + n / m_per_deg_lat, lon0, HOME[2], 1.0, 0.0, 0.0))
        time.sleep(0.2)
    n = sim_time(d) - t0
    p, v = ned(d)
    assert p.north_m == pytest.approx(n - 4.0, abs=1.0) and abs(p.east_m) < 1.0, (p, n)
    assert -p.down_m == pytest.approx(8.0, abs=0.5)
    fm.stop()
    d.action.land()
    assert until(lambda: not d.telemetry.armed(), 120), sitl.logs()
    assert all(p.alive() for p in ps)
