"""The offboard contract, the sticks, orbit and follow-me in the closed loop of one process
(autopilot core + plant core at 1 kHz, simulated time): the flows of MAVSDK's examples, made
through the autopilot's own inputs (the MAVLink flows are in tests/test_mavsdk_offboard.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.modes.land_detector import LIFTOFF_CLEAR_M
from tests.test_mission import Loop
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import REF, STATE
from tricopter_common.messages import Command, FlightMode, LandedState, Result
from tricopter_common.messages import SetpointMask as SM

pytestmark = pytest.mark.usefixtures("kernels")
SP_EVERY = 50  # control periods between setpoints: 20 Hz, as MAVSDK's offboard plugin


class Flight(Loop):
    """The loop with an offboard client: the setpoint it streams (None: none) at 20 Hz."""

    def __init__(self) -> None:
        self.sp: np.ndarray | None = None
        self.sticks: dict | None = None
        self.k = 0
        super().__init__()

    def step(self, n: int) -> None:
        for _ in range(n):
            if self.k % SP_EVERY == 0:
                if self.sp is not None:
                    self.ap.fm.setpoint(self.sp, self.sim.t, self.sim.y)
                if self.sticks is not None:
                    rec = msg.new(msg.Kind.MANUAL)
                    for k, v in self.sticks.items():
                        rec[k] = v
                    self.ap.fm.on_sticks(rec, self.sim.t)
            self.k += 1
            super().step(1)

    @property
    def fm(self):
        return self.ap.fm

    @property
    def x(self) -> np.ndarray:
        return self.sim.y[STATE.X]

    @property
    def v(self) -> np.ndarray:
        return self.sim.y[STATE.V]

    def height(self) -> float:
        return float(self.x[2] - self.z0)

    def send(self, rec: np.ndarray | None) -> None:
        """Set the streamed setpoint and send it at once (MAVSDK: set_* sends one, then streams)."""
        self.sp = rec
        if rec is not None:
            assert self.ap.fm.setpoint(rec, self.sim.t, self.sim.y) == ""


def armed_offboard(first: np.ndarray) -> Flight:
    """MAVSDK's examples: arm on the ground, set one setpoint, start offboard at once."""
    f = Flight()
    assert f.cmd(Command.ARM, 0.0) == (Result.ACCEPTED, "")
    f.send(first)
    assert f.cmd(Command.SET_MODE, FlightMode.OFFBOARD) == (Result.ACCEPTED, "")
    return f


def test_position_from_the_ground_idles_at_ground_level_then_lifts_off_and_holds():
    f = armed_offboard(msg.setpoint(SM.POSITION, x_w=(0.0, 0.0, 0.0)))  # NED (0, 0, 0): the ground
    f.step(2000)
    assert f.fm.mode == FlightMode.OFFBOARD and f.fm.armed and f.fm.landed == LandedState.ON_GROUND
    assert f.height() < 0.01  # idling: it did not move
    f.send(msg.setpoint(SM.POSITION | SM.YAW, x_w=(0.0, 0.0, 5.0), yaw_rad=0.0))
    assert f.run_until(lambda: f.fm.landed == LandedState.TAKEOFF, 1.0)
    tilt = []
    while f.sim.t < 30.0 and not (abs(f.x[2] - 5.0) < 0.05 and np.linalg.norm(f.v) < 0.05):
        f.step(20)
        if f.fm.foot_height() < LIFTOFF_CLEAR_M:
            tilt.append(math.degrees(math.acos(min(1.0, so3.quat_to_rot(f.sim.y[STATE.Q])[2, 2]))))
    assert abs(f.x[2] - 5.0) < 0.05 and np.linalg.norm(f.x[:2]) < 0.05
    assert f.fm.landed == LandedState.IN_AIR and max(tilt) < 2.0  # level while lifting off


def test_a_setpoint_at_the_ground_keeps_the_vehicle_idle_and_it_auto_disarms():
    f = armed_offboard(msg.setpoint(SM.POSITION, x_w=(0.0, 0.0, 0.0)))
    t_armed = f.sim.t
    assert f.run_until(lambda: not f.fm.armed, 12.0)
    assert f.sim.t - t_armed == pytest.approx(f.fm.p["COM_DISARM_PRFLT"], abs=0.15)
    assert f.height() < 0.01 and "without takeoff" in f.fm.text


def test_velocity_ned_climb_then_fly_north_then_brake_and_hold_when_the_stream_stops():
    f = armed_offboard(msg.setpoint(SM.VELOCITY, v_w=(0.0, 0.0, 0.0)))
    f.step(500)
    assert f.fm.landed == LandedState.ON_GROUND
    f.send(msg.setpoint(SM.VELOCITY, v_w=(0.0, 0.0, 1.0)))  # up 1 m/s
    f.step(4000)
    assert f.v[2] == pytest.approx(1.0, abs=0.05) and f.height() > 2.5
    f.send(msg.setpoint(SM.VELOCITY, v_w=(0.0, 1.0, 0.0)))  # north 1 m/s, level
    f.step(3000)
    assert f.v[:2] == pytest.approx((0.0, 1.0), abs=0.05) and abs(f.v[2]) < 0.05
    v_max = max(np.linalg.norm(f.v), 0.0)
    f.sp = None  # the client stops: fresh for 0.5 s, then brake at REF_A_MAX and hold
    y0 = f.x[1]
    f.step(400)
    assert f.v[1] == pytest.approx(1.0, abs=0.05)  # still fresh
    f.step(1600)
    assert np.linalg.norm(f.v) < 0.05  # braked
    braked = f.x[1] - y0
    assert braked < 0.5 + v_max ** 2 / (2 * f.fm.p["REF_A_MAX"]) + 0.3
    x_hold = f.x.copy()
    f.step(500)  # COM_OF_LOSS_T (1 s) after the last: the loss failsafe, position mode -> hold (no sticks)
    assert f.fm.mode == FlightMode.HOLD and "offboard lost" in " ".join(e[0] for e in f.fm.events[-5:])
    f.step(2000)
    assert np.linalg.norm(f.x - x_hold) < 0.1


def test_velocity_with_a_yaw_rate_turns_about_world_up_while_climbing():
    f = armed_offboard(msg.setpoint(SM.VELOCITY, v_w=(0.0, 0.0, 0.0)))
    f.send(msg.setpoint(SM.VELOCITY | SM.YAW_RATE, v_w=(0.0, 0.0, 0.5), yaw_rate_rad_s=0.5))
    f.step(3000)
    R = so3.quat_to_rot(f.sim.y[STATE.Q])
    w_world = R @ f.sim.y[STATE.W]
    assert w_world[2] == pytest.approx(0.5, abs=0.05) and abs(w_world[0]) < 0.05 and abs(w_world[1]) < 0.05
    assert R[2, 2] > math.cos(math.radians(3))  # level: it turns about up


def test_position_with_velocity_feed_forward():
    f = armed_offboard(msg.setpoint(SM.POSITION | SM.VELOCITY, x_w=(0, 0, 0), v_w=(0, 0, 0)))
    f.send(msg.setpoint(SM.POSITION | SM.VELOCITY, x_w=(0.0, 0.0, 3.0), v_w=(0.0, 0.0, 0.0)))
    assert f.run_until(lambda: abs(f.x[2] - 3.0) < 0.05 and np.linalg.norm(f.v) < 0.05, 20.0)


def test_attitude_and_thrust_from_the_ground_climb_roll_and_hold_after_stop():
    """MAVSDK's offboard_attitude: thrust 0 (idle), then 0.7 level, roll 30 at 0.6, -30, level."""
    f = armed_offboard(msg.setpoint(SM.ATTITUDE | SM.THRUST, q_wb=(1, 0, 0, 0), f_b=(0, 0, 0.0)))
    f.step(500)
    assert f.fm.landed == LandedState.ON_GROUND and f.height() < 0.01
    fm_full = f.fm.feasibility_model.force_full_scale_n
    hover = f.fm.feasibility_model.model.m_total * 9.81 / fm_full
    f.send(msg.setpoint(SM.ATTITUDE | SM.THRUST, q_wb=(1, 0, 0, 0), f_b=(0, 0, min(0.95, hover + 0.1))))
    f.step(2000)
    assert f.height() > 0.5 and f.v[2] > 0.3
    roll = so3.rot_to_quat(so3.rot_x(math.radians(30)))
    f.send(msg.setpoint(SM.ATTITUDE | SM.THRUST, q_wb=roll, f_b=(0, 0, hover / math.cos(math.radians(30)))))
    f.step(2000)
    R = so3.quat_to_rot(f.sim.y[STATE.Q])
    assert math.degrees(math.atan2(R[2, 1], R[2, 2])) == pytest.approx(30.0, abs=2.0)
    assert f.v[1] < -0.3 or f.v[0] ** 2 + f.v[1] ** 2 > 0.1  # the tilted thrust pushes sideways
    f.sp = None
    assert f.cmd(Command.SET_MODE, FlightMode.HOLD) == (Result.ACCEPTED, "")  # offboard.stop()
    speed = float(np.linalg.norm(f.v))
    f.step(int(1000 * (speed / f.fm.p["REF_A_MAX"] + 2.0)))  # braking at REF_A_MAX from there, and 2 s
    assert np.linalg.norm(f.v) < 0.05 and f.fm.mode == FlightMode.HOLD
    R = so3.quat_to_rot(f.sim.y[STATE.Q])
    assert math.degrees(math.atan2(R[2, 1], R[2, 2])) == pytest.approx(30.0, abs=2.0)  # holds the attitude


def test_body_rates_with_thrust_in_the_air():
    f = Flight()
    assert f.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    assert f.cmd(Command.TAKEOFF, 3.0)[0] == Result.ACCEPTED
    assert f.run_until(lambda: f.fm.mode == FlightMode.HOLD, 20.0)
    hover = f.fm.feasibility_model.model.m_total * 9.81 / f.fm.feasibility_model.force_full_scale_n
    f.send(msg.setpoint(SM.BODY_RATES | SM.THRUST, w_b=(0.0, 0.0, 0.4), f_b=(0, 0, hover)))
    assert f.cmd(Command.SET_MODE, FlightMode.OFFBOARD) == (Result.ACCEPTED, "")
    f.step(3000)
    assert f.sim.y[STATE.W][2] == pytest.approx(0.4, abs=0.03) and abs(f.v[2]) < 0.3


def test_the_full_pose_contract_pairs_an_attitude_with_a_position_stream():
    """docs/mavlink.md: SET_ATTITUDE_TARGET beside a position stream sets the attitude; its thrust
    (0.5) is ignored while the position is fresh."""
    f = Flight()
    assert f.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    assert f.cmd(Command.TAKEOFF, 3.0)[0] == Result.ACCEPTED
    assert f.run_until(lambda: f.fm.mode == FlightMode.HOLD, 20.0)
    x = f.x.copy()
    f.send(msg.setpoint(SM.POSITION, x_w=x))
    rolled = so3.rot_to_quat(so3.rot_x(math.pi / 2))
    att = msg.setpoint(SM.ATTITUDE | SM.THRUST, q_wb=rolled, f_b=(0, 0, 0.5))
    assert f.cmd(Command.SET_MODE, FlightMode.OFFBOARD) == (Result.ACCEPTED, "")
    for _ in range(120):  # 6 s: both streams at 20 Hz
        assert f.fm.setpoint(att, f.sim.t, f.sim.y) == ""
        f.step(SP_EVERY)
    R = so3.quat_to_rot(f.sim.y[STATE.Q])
    assert math.degrees(math.atan2(R[2, 1], R[2, 2])) == pytest.approx(90.0, abs=1.0)
    assert np.linalg.norm(f.x - x) < 0.05  # the position held: the thrust was not flown


# --- sticks -------------------------------------------------------------------------------------
CENTRED = {"pitch": 0.0, "roll": 0.0, "throttle": 0.0, "yaw": 0.0}


def stick_flight() -> Flight:
    f = Flight()
    f.sticks = dict(CENTRED, throttle=-1.0)
    f.step(100)
    assert f.cmd(Command.SET_MODE, FlightMode.POSCTL) == (Result.ACCEPTED, "")
    assert f.cmd(Command.ARM, 0.0) == (Result.ACCEPTED, "")
    f.sticks = dict(CENTRED, throttle=0.8)
    assert f.run_until(lambda: f.height() > 2.0, 10.0)
    f.sticks = dict(CENTRED)
    f.step(2000)
    return f


def test_sticks_take_off_and_hold_with_centred_sticks():
    f = stick_flight()
    assert f.fm.mode == FlightMode.POSCTL and f.fm.landed == LandedState.IN_AIR
    x = f.x.copy()
    f.step(3000)
    assert np.linalg.norm(f.x - x) < 0.03 and np.linalg.norm(f.v) < 0.02


def test_full_forward_stick_flies_at_the_velocity_limit_in_the_heading_frame():
    f = stick_flight()
    f.sticks = dict(CENTRED, pitch=1.0)
    f.step(4000)
    v_lim = min(f.fm.p["MPC_VEL_MANUAL"], f.fm.p["REF_V_MAX"])
    heading = so3.quat_to_rot(f.sim.y[STATE.Q])[:, 0]
    assert np.linalg.norm(f.v[:2]) == pytest.approx(v_lim, abs=0.05)
    assert f.v[:2] / np.linalg.norm(f.v[:2]) == pytest.approx(heading[:2] / np.linalg.norm(heading[:2]), abs=0.02)
    f.sticks = dict(CENTRED, throttle=1.0)
    f.step(3000)
    assert f.v[2] == pytest.approx(min(f.fm.p["MPC_Z_VEL_MAX_UP"], f.fm.p["REF_V_MAX"]), abs=0.05)


def test_the_attitude_switch_tilts_in_place_and_levels_on_release():
    f = stick_flight()
    x = f.x.copy()
    f.sticks = dict(CENTRED, roll=0.5, buttons=1)  # MAN_ATT_SW 1: button 1 held; MAN_ATT_MAX 90: 45 deg
    f.step(4000)
    R = so3.quat_to_rot(f.sim.y[STATE.Q])
    assert math.degrees(math.atan2(R[2, 1], R[2, 2])) == pytest.approx(45.0, abs=1.5)
    assert np.linalg.norm(f.x - x) < 0.05  # the position held while it tilted
    f.sticks = dict(CENTRED)
    f.step(4000)
    assert so3.quat_to_rot(f.sim.y[STATE.Q])[2, 2] > math.cos(math.radians(1.0))


def test_stick_loss_in_the_air_returns_and_no_loss_without_sticks_at_arming():
    f = stick_flight()
    f.sticks = None
    f.step(int(1000 * (f.fm.p["COM_RC_LOSS_T"] + 0.2)))
    # NAV_RCL_ACT 2: return (home is below it: the return lands at once)
    assert f.fm.mode in (FlightMode.RETURN, FlightMode.LAND)
    assert any(e[0].startswith("failsafe: manual control lost") and e[0].endswith("return") for e in f.fm.events)
    # a stick-less flight is not affected: sticks heard only after arming
    g = Flight()
    assert g.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    assert g.cmd(Command.TAKEOFF, 2.0)[0] == Result.ACCEPTED
    g.sticks = dict(CENTRED)
    g.step(1000)
    g.sticks = None
    assert g.run_until(lambda: g.fm.mode == FlightMode.HOLD, 15.0)
    g.step(3000)
    assert g.fm.mode == FlightMode.HOLD and not g.ap.failsafes.active


# --- orbit, follow --------------------------------------------------------------------------------
def in_hold(height: float = 3.0) -> Flight:
    f = Flight()
    assert f.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    assert f.cmd(Command.TAKEOFF, height)[0] == Result.ACCEPTED
    assert f.run_until(lambda: f.fm.mode == FlightMode.HOLD, 20.0)
    return f


def test_orbit_circles_the_centre_at_the_radius_and_speed_facing_the_centre():
    f = in_hold()
    c = f.x + np.array([3.0, 0.0, 0.0])
    assert f.cmd(Command.ORBIT, 3.0, 1.0, 0.0, math.nan, c[0], c[1], c[2]) == (Result.ACCEPTED, "")
    assert f.fm.mode == FlightMode.ORBIT
    f.step(15000)
    r, sp = [], []
    facing = []
    for _ in range(100):  # 10 s more, sampled
        f.step(100)
        d = f.x - c
        r.append(math.hypot(d[0], d[1]))
        sp.append(math.hypot(f.v[0], f.v[1]))
        bx = so3.quat_to_rot(f.sim.y[STATE.Q])[:, 0]
        facing.append(float(-d[:2] @ bx[:2] / np.linalg.norm(d[:2]) / np.linalg.norm(bx[:2])))
    assert max(abs(v - 3.0) for v in r) < 0.15
    assert np.median(sp) == pytest.approx(1.0, abs=0.05)
    assert min(facing) > math.cos(math.radians(10))
    # clockwise seen from above: the angular momentum about up is negative
    d = f.x - c
    assert d[0] * f.v[1] - d[1] * f.v[0] < 0


def test_orbit_refused_with_a_reason_and_from_the_ground():
    f = in_hold()
    r, text = f.cmd(Command.ORBIT, 0.5, 1.0)
    assert r == Result.DENIED and "radius" in text
    g = Flight()
    assert g.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    r, text = g.cmd(Command.ORBIT, 3.0, 1.0)
    assert r == Result.TEMPORARILY_REJECTED and "on the ground" in text


def test_follow_keeps_the_distance_behind_a_moving_target_at_the_height():
    f = in_hold()
    fm = f.fm
    assert f.cmd(Command.SET_MODE, FlightMode.FOLLOW) == (Result.ACCEPTED, "")
    pos = np.array([10.0, 0.0, 0.0])
    vel = np.array([1.0, 0.0, 0.0])
    for _ in range(300):  # 30 s, the target heard at 10 Hz... every 0.1 s of simulated time
        fm.on_target(pos, vel, f.sim.t)
        f.step(100)
        pos = pos + vel * 0.1
    behind = pos - np.array([fm.p["FLW_TGT_DST"], 0.0, 0.0])  # FLW_TGT_FA 180: behind its course
    assert f.x[:2] == pytest.approx(behind[:2], abs=0.4)
    assert f.x[2] - f.fm.home[2] == pytest.approx(fm.p["FLW_TGT_HT"], abs=0.2)
    assert f.v[0] == pytest.approx(1.0, abs=0.1)
    f.step(4000)  # the target quiet for TARGET_TIMEOUT_S: brake and hold
    assert np.linalg.norm(f.v) < 0.05


def test_the_reference_of_a_velocity_flight_is_continuous_across_mode_changes():
    f = armed_offboard(msg.setpoint(SM.VELOCITY, v_w=(0, 0, 0)))
    f.send(msg.setpoint(SM.VELOCITY, v_w=(0.0, 0.0, 1.0)))
    f.step(3000)
    f.send(msg.setpoint(SM.VELOCITY, v_w=(1.0, 0.0, 0.0)))
    f.step(2000)
    r0 = f.fm.ref.sample(f.sim.t).copy()
    assert f.cmd(Command.SET_MODE, FlightMode.HOLD) == (Result.ACCEPTED, "")
    f.step(1)
    r1 = f.fm.ref.sample(f.sim.t)
    assert r1[REF.X] == pytest.approx(r0[REF.X], abs=0.01) and r1[REF.V] == pytest.approx(r0[REF.V], abs=0.02)
