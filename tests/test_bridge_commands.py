"""The MAV_CMD table (gcs_bridge.commands) and the stream registry (gcs_bridge.streams), pure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import commands, ned, px4_modes, streams
from gcs_bridge.commands import Ack, Context, Forward
from gcs_bridge.px4_modes import AVAILABLE, custom_mode, from_px4, from_standard, standard_mode
from tricopter_common import messages as msg
from tricopter_common.layout import va_q
from tricopter_common.messages import Command, FlightMode
from tricopter_common.params import HomePosition

A = mavlink
HOME = HomePosition()
CTX = Context(HOME, mission_seq=2)
NAN = math.nan


def run(cmd: int, *p: float, ctx: Context = CTX):
    return commands.handle(ctx, cmd, tuple(list(p) + [0.0] * (7 - len(p))))


# every supported MAV_CMD: what it gives for good parameters
SUPPORTED = {
    A.MAV_CMD_REQUEST_MESSAGE: ((A.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                                Ack(A.MAV_RESULT_ACCEPTED, messages=((A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0.0),))),
    A.MAV_CMD_SET_MESSAGE_INTERVAL: ((A.MAVLINK_MSG_ID_ATTITUDE, 500_000),
                                     Ack(A.MAV_RESULT_ACCEPTED, interval=(A.MAVLINK_MSG_ID_ATTITUDE, 0.5))),
    A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ((1,), Ack(A.MAV_RESULT_ACCEPTED,
                                                         messages=((A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0.0),))),
    A.MAV_CMD_REQUEST_PROTOCOL_VERSION: ((1,), Ack(A.MAV_RESULT_ACCEPTED,
                                                   messages=((streams.PROTOCOL_VERSION_ID, 0.0),))),
    A.MAV_CMD_GET_HOME_POSITION: ((), Ack(A.MAV_RESULT_ACCEPTED, messages=((A.MAVLINK_MSG_ID_HOME_POSITION, 0.0),))),
    A.MAV_CMD_COMPONENT_ARM_DISARM: ((1, 21196), Forward(Command.ARM, (1.0,))),
    A.MAV_CMD_NAV_TAKEOFF: ((0, 0, 0, NAN, NAN, NAN, HOME.alt_m + 2.0), Forward(Command.TAKEOFF, (2.0,))),
    A.MAV_CMD_NAV_LAND: ((), Forward(Command.LAND)),
    A.MAV_CMD_NAV_RETURN_TO_LAUNCH: ((), Forward(Command.RETURN)),
    A.MAV_CMD_DO_SET_MODE: ((129, 6), Forward(Command.SET_MODE, (float(FlightMode.OFFBOARD),))),
    A.MAV_CMD_DO_SET_STANDARD_MODE: ((7,), Forward(Command.SET_MODE, (float(FlightMode.LAND),))),
    A.MAV_CMD_DO_SET_MISSION_CURRENT: ((1,), Forward(Command.MISSION_CURRENT, (1.0,), failed_if_denied=True,
                                                     mission_current=1)),
    A.MAV_CMD_MISSION_START: ((0, 3), Forward(Command.MISSION_START, (0.0, 3.0))),
    A.MAV_CMD_DO_CHANGE_SPEED: ((A.SPEED_TYPE_GROUNDSPEED, 4.5, -1), Forward(Command.CHANGE_SPEED, (1.0, 4.5))),
    # the VAs are gimbals nobody outside points (docs/mavlink.md "The VAs as gimbals")
    A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: ((10, 20, NAN, NAN, 0, 0, 2),
                                           Ack(A.MAV_RESULT_DENIED, "gimbal 2: a rotor axis, not pointable")),
    A.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: ((-1, -1, -1, -1, 0, 0, 0),
                                            Ack(A.MAV_RESULT_DENIED, "gimbal 1-3: a rotor axis, not pointable")),
    # motor 2 off: rotor 1 (0-based) at thrust fraction 0, for the autopilot to gate (gcs_bridge/failures.py)
    A.MAV_CMD_INJECT_FAILURE: ((A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 2),
                               Forward(Command.INJECT_FAILURE, (1.0, 1.0, 0.0, 1.0))),
    # the gyro (tests/test_calibration.py has the others)
    A.MAV_CMD_PREFLIGHT_CALIBRATION: ((1, 0, 0, 0, 0, 0, 0), Forward(Command.CALIBRATE, (1.0,))),
}


@pytest.mark.parametrize("cmd", sorted(SUPPORTED))  # DO_REPOSITION, DO_ORBIT: below, with their frames
def test_every_supported_command(cmd):
    p, expected = SUPPORTED[cmd]
    assert run(cmd, *p) == expected


def test_the_table_is_what_the_docs_list():
    assert set(commands.TABLE) == set(SUPPORTED) | {A.MAV_CMD_DO_REPOSITION, A.MAV_CMD_DO_ORBIT}


def test_unsupported_command():
    assert run(31999) == Ack(A.MAV_RESULT_UNSUPPORTED)
    assert run(A.MAV_CMD_DO_FLIGHTTERMINATION, 1) == Ack(A.MAV_RESULT_UNSUPPORTED)


@pytest.mark.parametrize("cmd, p", [
    (A.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
    (A.MAV_CMD_REQUEST_MESSAGE, (99999,)),  # no such message here
    (A.MAV_CMD_REQUEST_MESSAGE, (A.MAVLINK_MSG_ID_AVAILABLE_MODES, len(AVAILABLE) + 1)),
    (A.MAV_CMD_REQUEST_MESSAGE, (A.MAVLINK_MSG_ID_AVAILABLE_MODES, -1)),
    (A.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1e6)),
    (A.MAV_CMD_SET_MESSAGE_INTERVAL, (A.MAVLINK_MSG_ID_ATTITUDE, NAN)),
    (A.MAV_CMD_SET_MESSAGE_INTERVAL, (A.MAVLINK_MSG_ID_ATTITUDE, -5)),
    (A.MAV_CMD_SET_MESSAGE_INTERVAL, (A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 1e6)),  # on request only
    (A.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,)),
    (A.MAV_CMD_COMPONENT_ARM_DISARM, (7,)),
    (A.MAV_CMD_DO_SET_MODE, (1, NAN, 0)),
    (A.MAV_CMD_DO_SET_MODE, (math.inf, 4, 3)),
    (A.MAV_CMD_DO_SET_MISSION_CURRENT, (NAN,)),
])
def test_non_finite_or_bad_parameters_are_denied(cmd, p):
    assert run(cmd, *p).result == A.MAV_RESULT_DENIED


def test_modes_refused_with_a_reason():
    out = run(A.MAV_CMD_DO_SET_MODE, 1, 1, 0)  # MANUAL: not here
    assert out.result == A.MAV_RESULT_DENIED and out.text == "mode 1.0 not supported"
    # the whole custom_mode in p2 (MAVProxy's `mode N`)
    assert run(A.MAV_CMD_DO_SET_MODE, 1, (6 << 24) | (4 << 16)) == Forward(Command.SET_MODE, (float(FlightMode.LAND),))
    assert run(A.MAV_CMD_DO_SET_MODE, 1, 3) == Forward(Command.SET_MODE, (float(FlightMode.POSCTL),))
    out = run(A.MAV_CMD_DO_SET_MODE, 1, 3, 2)  # POSCTL.SLOW: PX4 has it, this vehicle not
    assert out.result == A.MAV_RESULT_DENIED and out.text == "mode 3.2 not supported"
    for std in (3, 0, 200, NAN):  # standard modes it does not have (CRUISE, ...): FAILED (the spec)
        out = run(A.MAV_CMD_DO_SET_STANDARD_MODE, std)
        assert out.result == A.MAV_RESULT_FAILED and "not available" in out.text


def test_arm_disarm_force_and_takeoff_heights():
    assert run(A.MAV_CMD_COMPONENT_ARM_DISARM, 0) == Forward(Command.DISARM, (0.0,))
    assert run(A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == Forward(Command.DISARM, (1.0,))
    assert run(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2.5) == Forward(Command.TAKEOFF, (2.5,))  # relative
    h = run(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).params[0]
    assert math.isnan(h)  # TKO_HEIGHT
    assert math.isnan(run(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -3.0).params[0])


def test_mission_current_and_start():
    assert run(A.MAV_CMD_DO_SET_MISSION_CURRENT, -1).mission_current == 2  # the current item (a reset)
    out = run(A.MAV_CMD_DO_SET_MISSION_CURRENT, -1, ctx=Context(HOME, mission_seq=-1))
    assert out.result == A.MAV_RESULT_FAILED and "no mission" in out.text
    assert run(A.MAV_CMD_DO_SET_MISSION_CURRENT, -2).result == A.MAV_RESULT_FAILED
    first, last = run(A.MAV_CMD_MISSION_START, NAN, NAN).params
    assert math.isnan(first) and math.isnan(last)  # resume the current item
    first, last = run(A.MAV_CMD_MISSION_START, 0, 0).params
    assert first == 0.0 and math.isnan(last)  # QGroundControl / MAVProxy: the whole mission


def test_reposition_converts_frames_in_ned_py():
    lat, lon, _ = ned.local_enu_to_global((3.0, 4.0, 0.0), HOME)
    for ctx, x, y in ((CTX, lat, lon), (Context(HOME, is_int=True), lat * 1e7, lon * 1e7)):
        out = run(A.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0.0, x, y, HOME.alt_m + 2.0, ctx=ctx)
        assert out.command == Command.REPOSITION
        assert out.params[:3] == pytest.approx((3.0, 4.0, 2.0), abs=1e-2 if ctx.is_int else 1e-6)
        assert out.params[3] == pytest.approx(math.pi / 2)  # yaw 0 (north, NED) is +90 deg about up (ENU)
    assert run(A.MAV_CMD_DO_REPOSITION, -1, 0, 0, 90.0, NAN, NAN, NAN).params[3] == pytest.approx(0.0)  # east
    out = run(A.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, NAN)
    assert len(out.params) == 5 and all(math.isnan(v) for v in out.params)  # keep position and heading; speed


def test_reposition_passes_the_ground_speed_on():
    """p1: the ground speed, forwarded as p4 (PX4's navigator: <= 0 or NaN is the default: NaN)."""
    lat, lon, _ = ned.local_enu_to_global((3.0, 4.0, 0.0), HOME)
    for speed, fwd in ((2.5, 2.5), (-1.0, NAN), (0.0, NAN), (NAN, NAN), (math.inf, NAN)):
        for ctx, x, y in ((CTX, lat, lon), (Context(HOME, is_int=True), round(lat * 1e7), round(lon * 1e7))):
            out = run(A.MAV_CMD_DO_REPOSITION, speed, 0, 0, NAN, x, y, HOME.alt_m + 2.0, ctx=ctx)
            assert out.command == Command.REPOSITION and len(out.params) == 5
            assert out.params[4] == fwd or (math.isnan(fwd) and math.isnan(out.params[4])), (speed, ctx)
    # COMMAND_INT: INT32_MAX for x and y keeps the position (PX4); out of range or a NaN sent as an int: DENIED
    INT = Context(HOME, is_int=True)
    out = run(A.MAV_CMD_DO_REPOSITION, 3.0, 0, 0, NAN, commands.INT32_MAX, commands.INT32_MAX, 500.0, ctx=INT)
    assert all(math.isnan(v) for v in out.params[:4]) and out.params[4] == 3.0
    for x, y, ctx in ((91e7, 0, INT), (0, -181e7, INT), (commands.NAN_AS_INT, commands.NAN_AS_INT, INT),
                      (95.0, 8.0, CTX)):
        assert run(A.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, x, y, 500.0, ctx=ctx).result == A.MAV_RESULT_DENIED


def same(a: tuple[float, ...], b: tuple[float, ...], abs_tol: float = 1e-6) -> bool:
    """Equal, NaN where NaN."""
    return len(a) == len(b) and all((math.isnan(x) and math.isnan(y)) or math.isclose(x, y, abs_tol=abs_tol)
                                    for x, y in zip(a, b, strict=True))


def test_do_orbit_forwards_radius_speed_yaw_and_the_centre_in_world_enu():
    """MAV_CMD_DO_ORBIT as PX4's FlightTaskOrbit reads it; COMMAND_LONG (degrees) and COMMAND_INT
    (degE7, the frame ignored: MAVSDK sends GLOBAL_RELATIVE_ALT with an AMSL z)."""
    lat, lon, _ = ned.local_enu_to_global((30.0, -40.0, 0.0), HOME)
    yaw = float(A.ORBIT_YAW_BEHAVIOUR_HOLD_FRONT_TANGENT_TO_CIRCLE)
    for ctx, x, y, tol in ((CTX, lat, lon, 1e-6), (Context(HOME, is_int=True), round(lat * 1e7), round(lon * 1e7),
                                                    2e-2)):
        out = run(A.MAV_CMD_DO_ORBIT, -8.0, 3.0, yaw, NAN, x, y, HOME.alt_m + 12.0, ctx=ctx)
        assert out.command == Command.ORBIT
        assert same(out.params, (-8.0, 3.0, yaw, NAN, 30.0, -40.0, 12.0), tol), out.params
    # NaN (or a radius of 0): keep; no centre: here; an altitude alone: this centre, that height
    out = run(A.MAV_CMD_DO_ORBIT, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    assert same(out.params, (NAN,) * 7)
    assert math.isnan(run(A.MAV_CMD_DO_ORBIT, 0.0, 2.0, 0, NAN, NAN, NAN, NAN).params[0])
    out = run(A.MAV_CMD_DO_ORBIT, 5.0, 2.0, 0, NAN, NAN, NAN, HOME.alt_m + 7.0)
    assert same(out.params, (5.0, 2.0, 0.0, NAN, NAN, NAN, 7.0))
    out = run(A.MAV_CMD_DO_ORBIT, 5.0, NAN, NAN, NAN, commands.INT32_MAX, commands.INT32_MAX, NAN,
              ctx=Context(HOME, is_int=True))
    assert same(out.params, (5.0, NAN, NAN, NAN, NAN, NAN, NAN))
    # every ORBIT_YAW_BEHAVIOUR (UNCHANGED too) is taken; anything else is DENIED, with why
    for behaviour in range(A.ORBIT_YAW_BEHAVIOUR_UNCHANGED + 1):
        assert run(A.MAV_CMD_DO_ORBIT, 5.0, 1.0, behaviour).params[2] == behaviour
    for bad in (6, -1, 1.5, math.inf):
        out = run(A.MAV_CMD_DO_ORBIT, 5.0, 1.0, bad)
        assert out.result == A.MAV_RESULT_DENIED and "yaw behaviour" in out.text, bad
    out = run(A.MAV_CMD_DO_ORBIT, 5.0, 1.0, 0, NAN, 91e7, 0, NAN, ctx=Context(HOME, is_int=True))
    assert out.result == A.MAV_RESULT_DENIED and "out of range" in out.text


def test_do_change_speed():
    """p2 > 0 sets the cruise speed; anything else (-1, -2, 0, NaN) the default, as PX4 (-1)."""
    for speed_type in (A.SPEED_TYPE_AIRSPEED, A.SPEED_TYPE_GROUNDSPEED, A.SPEED_TYPE_CLIMB_SPEED,
                       A.SPEED_TYPE_DESCENT_SPEED):
        assert run(A.MAV_CMD_DO_CHANGE_SPEED, speed_type, 3.0) == Forward(Command.CHANGE_SPEED,
                                                                          (float(speed_type), 3.0))
    for speed in (-1.0, -2.0, 0.0, NAN, math.inf):
        assert run(A.MAV_CMD_DO_CHANGE_SPEED, 1, speed, -1) == Forward(Command.CHANGE_SPEED, (1.0, -1.0)), speed
    for bad in (4, -1, NAN, 0.5):
        out = run(A.MAV_CMD_DO_CHANGE_SPEED, bad, 3.0)
        assert out.result == A.MAV_RESULT_DENIED and "speed type" in out.text, bad


# --- flight mode numbers ----------------------------------------------------------------------
NEW_MODES = {FlightMode.POSCTL: (3, 0), FlightMode.ALTCTL: (2, 0), FlightMode.ORBIT: (3, 1),
             FlightMode.FOLLOW: (4, 8)}


@pytest.mark.parametrize("mode", sorted(NEW_MODES))
def test_new_mode_numbers_round_trip(mode):
    main, sub = NEW_MODES[mode]
    assert custom_mode(mode) == (main << 16) | (sub << 24)
    # DO_SET_MODE: p2 main and p3 sub (MAVSDK), or the whole custom_mode in p2 (MAVProxy)
    expect = FlightMode.POSCTL if mode == FlightMode.ORBIT else mode  # PX4: POSCTL.ORBIT selects POSCTL
    for p in ((1, main, sub), (1, custom_mode(mode))):
        assert run(A.MAV_CMD_DO_SET_MODE, *p) == Forward(Command.SET_MODE, (float(expect),)), p
    assert from_px4(main, sub) == expect


def test_standard_modes_are_px4_s():
    """PX4's multicopter mapping (src/lib/modes/standard_modes.hpp)."""
    expect = {FlightMode.POSCTL: A.MAV_STANDARD_MODE_POSITION_HOLD,
              FlightMode.ALTCTL: A.MAV_STANDARD_MODE_ALTITUDE_HOLD, FlightMode.ORBIT: A.MAV_STANDARD_MODE_ORBIT,
              FlightMode.RETURN: A.MAV_STANDARD_MODE_SAFE_RECOVERY, FlightMode.MISSION: A.MAV_STANDARD_MODE_MISSION,
              FlightMode.LAND: A.MAV_STANDARD_MODE_LAND, FlightMode.TAKEOFF: A.MAV_STANDARD_MODE_TAKEOFF,
              FlightMode.HOLD: 0, FlightMode.FOLLOW: 0, FlightMode.OFFBOARD: 0, FlightMode.IDLE: 0}
    assert {a.mode: a.standard for a in AVAILABLE} == expect
    for mode, std in expect.items():
        assert standard_mode(mode) == std
        if std:
            assert from_standard(std) == mode
            assert run(A.MAV_CMD_DO_SET_STANDARD_MODE, std) == Forward(Command.SET_MODE, (float(mode),))
    assert from_standard(A.MAV_STANDARD_MODE_CRUISE) is None and from_standard(0) is None
    # the non-standard ones are named (PX4's names); IDLE is not user-selectable
    assert {a.name for a in AVAILABLE if not a.standard} == {"Hold", "Follow Target", "Offboard", "Ready"}
    assert [a.mode for a in AVAILABLE if a.properties & px4_modes.PROP_NOT_USER_SELECTABLE] == [FlightMode.IDLE]


# --- the stream registry ---------------------------------------------------------------------
def test_registry_rates_and_ids():
    rates = {s.name: s.rate_hz for s in streams.STREAMED}
    assert rates == {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "BATTERY_STATUS": 1.0, "SYSTEM_TIME": 1.0,
                     "MISSION_CURRENT": 1.0, "CURRENT_MODE": 1.0, "AVAILABLE_MODES_MONITOR": 0.2,
                     "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 20.0,
                     "LOCAL_POSITION_NED": 20.0, "GLOBAL_POSITION_INT": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0,
                     "ATTITUDE_TARGET": 10.0, "GPS_RAW_INT": 5.0, "VFR_HUD": 4.0, "HOME_POSITION": 0.5,
                     # PX4's GCS-link (normal mode) rates: ESTIMATOR_STATUS only; the rest on request
                     "ESTIMATOR_STATUS": 0.5, "HIGHRES_IMU": 0.0, "SCALED_IMU": 0.0, "ODOMETRY": 0.0,
                     "SIM_STATE": 0.0,
                     # the VAs as gimbals (PX4's GCS link: 1 and 0.5 Hz)
                     "GIMBAL_DEVICE_ATTITUDE_STATUS": 5.0, "GIMBAL_MANAGER_STATUS": 0.5,
                     # the actuators: PX4's ESC_* and SERVO_OUTPUT_RAW rates; ACTUATOR_OUTPUT_STATUS as the gimbals
                     "ACTUATOR_OUTPUT_STATUS": 5.0, "SERVO_OUTPUT_RAW": 1.0, "ESC_INFO": 1.0, "ESC_STATUS": 1.0,
                     "NAMED_VALUE_FLOAT": 1.0,  # the feasibility
                     "ORBIT_EXECUTION_STATUS": 2.0,  # PX4's; sent in ORBIT only
                     "FENCE_STATUS": 1.0}  # with a fence only
    assert streams.REGISTRY[0].name == "HEARTBEAT"
    for s in streams.REGISTRY:
        hand_framed = {streams.PROTOCOL_VERSION_ID: "PROTOCOL_VERSION", streams.ESC_INFO_ID: "ESC_INFO",
                       streams.ESC_STATUS_ID: "ESC_STATUS"}  # in no pymavlink dialect
        if s.msg_id in hand_framed:
            assert hand_framed[s.msg_id] == s.name and not hasattr(A, f"MAVLINK_MSG_ID_{s.name}")
        else:
            assert s.msg_id == getattr(A, f"MAVLINK_MSG_ID_{s.name}")
    assert len(streams.BY_ID) == len(streams.REGISTRY)


def test_every_encoder_makes_its_message_and_none_without_data():
    y = np.zeros(34)
    y[3] = 1.0
    for i in range(3):
        y[va_q(i)] = (1.0, 0.0, 0.0, 0.0)
    est = {"t_s": 12.34, "gyro_b": np.zeros(3), "accel_b": np.array([0.0, 0.0, 9.81]), "pos_sigma_w": np.ones(3),
           "vel_sigma_w": np.ones(3), "att_sigma_b": np.ones(3), "test_ratio": 0.1, "resets": 0, "flags": 3}
    rec = msg.new(msg.Kind.STATUS)
    rec["margin"], rec["a_max_w"] = 0.6, (18.0, 41.0, 25.5, 26.0, 25.6, 26.0)
    rec["mode"], rec["orbit_c_w"], rec["orbit_r_m"], rec["orbit_v_m_s"] = FlightMode.ORBIT, (3.0, 4.0, 5.0), -6.0, 2.0
    rec["fence_on"] = 1
    status = {n: (rec[n].copy() if rec[n].shape else rec[n].item()) for n in rec.dtype.names}
    status["text"] = ""
    full = streams.View(0, HOME, 12.345, 1.7e9, y, status, pos_target_enu=np.array([1.0, 2.0, 3.0]),
                        att_target_R_enu_flu=np.eye(3), est=est, truth=y, u_applied=np.zeros(9))
    empty = streams.View(0, HOME, 0.0, 1.7e9)
    for s in streams.REGISTRY:
        out = s.encode(full, 0.0)
        assert out, s.name
        assert all(m.get_type() == s.name for m in out)
        assert all(m.pack(mavlink.MAVLink(None)) for m in out)
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED",
                 "HIGHRES_IMU", "SCALED_IMU", "ODOMETRY", "ESTIMATOR_STATUS", "SIM_STATE",
                 "GIMBAL_DEVICE_ATTITUDE_STATUS", "ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW", "ESC_INFO",
                 "ESC_STATUS", "NAMED_VALUE_FLOAT", "ORBIT_EXECUTION_STATUS"):
        assert streams.BY_NAME[name].encode(empty, 0.0) == []
    orbit = streams.orbit_execution_status(full)[0]
    lat, lon, alt = ned.local_enu_to_global((3.0, 4.0, 5.0), HOME)
    assert (orbit.radius, orbit.frame, orbit.x, orbit.y) == (-6.0, A.MAV_FRAME_GLOBAL, round(lat * 1e7),
                                                             round(lon * 1e7))
    assert orbit.z == pytest.approx(alt) and orbit.time_usec == 12_345_000  # AMSL; simulated time
    for mode, c in ((FlightMode.HOLD, (3.0, 4.0, 5.0)), (FlightMode.ORBIT, (np.nan, 4.0, 5.0))):
        st = dict(status, mode=int(mode), orbit_c_w=np.array(c))
        assert streams.orbit_execution_status(streams.View(0, HOME, 1.0, 1.7e9, y, st)) == []
    assert streams.attitude(full)[0].time_boot_ms == 12345  # simulated time
    pt = streams.position_target_local_ned(full)[0]
    assert (pt.x, pt.y, pt.z) == (2.0, 1.0, -3.0)  # ENU -> NED
    assert streams.attitude_target(full)[0].q == pytest.approx(ned.quat_enu_flu_to_ned_frd([1.0, 0, 0, 0]))


def test_set_message_interval_mapping():
    att = streams.BY_NAME["ATTITUDE"]
    assert streams.interval_of(-1, att) == math.inf
    assert streams.interval_of(0, att) == pytest.approx(0.05)  # the default 20 Hz
    assert streams.interval_of(1e6, att) == pytest.approx(1.0)
    assert streams.interval_of(1000, att) == pytest.approx(1 / streams.MAX_RATE_HZ)  # at most 50 Hz
    assert streams.interval_of(-2, att) is None and streams.interval_of(NAN, att) is None


def test_schedule_is_not_made_up_for_after_a_gap():
    s = streams.Schedule()
    due = [t for t in np.arange(0.0, 1.0001, 0.01) if s.due(1, 0.1, float(t))]
    assert len(due) == 11
    assert s.due(1, 0.1, 5.0) and not s.due(1, 0.1, 5.05)  # one after the gap, then on the grid again
    assert not s.due(2, math.inf, 0.0)


def test_a_stream_held_up_less_than_half_a_second_keeps_its_rate():
    """A busy core holds the bridge up for 250 ms now and then: a 10 Hz stream still sends 20
    messages in 2 s of simulated time, catching up one per call."""
    s = streams.Schedule()
    calls = [float(t) for t in np.arange(0.0, 2.0 - 1e-9, 0.02)]
    calls = [t for t in calls if not (0.50 < t < 0.75 or 1.20 < t < 1.45)]  # two gaps of 250 ms
    assert sum(s.due(1, 0.1, t) for t in calls) == 20
