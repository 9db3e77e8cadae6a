"""Offboard setpoints into SETPOINT records (gcs_bridge/setpoints.py, its frames in gcs_bridge/ned.py),
through the bridge core on the rig of tests/test_bridge_core.py: real MAVLink frames in, the
published SETPOINT records and the STATUSTEXTs out. No processes.

Expected values are worked out by hand from where the axes point (a vehicle level with its nose
east has body FRD (a, b, c) = world ENU (a, -b, -c); NED (n, e, d) is ENU (e, n, -d)), not from the
code under test."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink
from scipy.spatial.transform import Rotation

from gcs_bridge import ned, setpoints
from gcs_bridge.link import raw_v2_frame
from tests.test_bridge_core import HOME, SYSID, Client, Rig, ready, rig  # noqa: F401 (fixtures)
from tests.test_bridge_core import setpoints as published
from tricopter_common import so3
from tricopter_common.messages import SetpointMask as M

A = mavlink
API = ("127.0.0.1", 40100)
VEH_ENU = np.array([10.0, 20.0, 5.0])  # the vehicle, level, nose east (q = identity in ENU / FLU)
POS, VEL, ACC = (1.0, 2.0, -3.0), (1.0, 0.5, -0.25), (0.5, -0.5, 0.25)
YAW_NED, YAW_RATE_NED = math.radians(30.0), 0.125


def ned_enu(v):
    n, e, d = v
    return np.array([e, n, -d])


def frd_enu(v):  # level, nose east
    a, b, c = v
    return np.array([a, -b, -c])


# --- SET_POSITION_TARGET_LOCAL_NED: every frame x the masks MAVSDK sends -----------------------
# MAVSDK's type_masks (POSITION_TARGET_TYPEMASK ignore bits) and what each sets
MASKS = {
    "pos": (3576, {"pos"}),  # 0x0DF8: velocity, acceleration, yaw, yaw rate ignored
    "pos+yaw": (2552, {"pos", "yaw"}),  # set_position_ned
    "vel+yaw": (2503, {"vel", "yaw"}),  # set_velocity_ned
    "pos+vel+yaw": (2496, {"pos", "vel", "yaw"}),  # set_position_velocity_ned
    "pos+vel+acc+yaw": (2048, {"pos", "vel", "acc", "yaw"}),  # set_position_velocity_acceleration_ned
    "acc": (3135, {"acc"}),  # set_acceleration_ned
    "vel+yaw rate": (1479, {"vel", "yaw_rate"}),  # set_velocity_body (in BODY_NED)
}
PART_MASK = {"pos": M.POSITION, "vel": M.VELOCITY, "acc": M.ACCELERATION, "yaw": M.YAW, "yaw_rate": M.YAW_RATE}
# frame -> world ENU of (position, velocity, acceleration) as given; None: a position is refused
LOCAL = {
    A.MAV_FRAME_LOCAL_NED: (ned_enu, ned_enu, ned_enu),
    A.MAV_FRAME_LOCAL_OFFSET_NED: (lambda p: VEH_ENU + ned_enu(p), ned_enu, ned_enu),
    A.MAV_FRAME_BODY_NED: (None, frd_enu, frd_enu),
    A.MAV_FRAME_BODY_OFFSET_NED: (lambda p: VEH_ENU + frd_enu(p), frd_enu, frd_enu),
    A.MAV_FRAME_BODY_FRD: (lambda p: VEH_ENU + frd_enu(p), frd_enu, frd_enu),
}


def local_target(c: Client, frame: int, tm: int, pos=POS, vel=VEL, acc=ACC, yaw=YAW_NED, yaw_rate=YAW_RATE_NED):
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, frame, tm, *pos, *vel, *acc, yaw, yaw_rate))


def check_translation(sp, parts: set[str], rules) -> None:
    expect_mask = 0
    for p in parts:
        expect_mask |= PART_MASK[p]
    assert sp["mask"] == expect_mask
    for part, field, given_, rule in (("pos", "x_w", POS, rules[0]), ("vel", "v_w", VEL, rules[1]),
                                      ("acc", "a_w", ACC, rules[2])):
        want = rule(given_) if part in parts else np.zeros(3)
        assert sp[field] == pytest.approx(want, abs=1e-12), field
    assert sp["yaw_rad"] == pytest.approx(math.radians(60.0) if "yaw" in parts else 0.0, abs=1e-7)
    assert sp["yaw_rate_rad_s"] == (-YAW_RATE_NED if "yaw_rate" in parts else 0.0)
    assert list(sp["q_wb"]) == [1.0, 0.0, 0.0, 0.0] and not sp["f_b"].any() and not sp["w_b"].any()


@pytest.mark.parametrize("frame", list(LOCAL), ids=lambda f: str(f))
@pytest.mark.parametrize("mask", list(MASKS))
def test_local_frames_and_masks(ready, frame, mask):
    ready.state(x_enu=VEH_ENU)
    c = Client(ready, "api", API)
    tm, parts = MASKS[mask]
    n = len(published(ready))
    local_target(c, frame, tm)
    rules = LOCAL[frame]
    if "pos" in parts and rules[0] is None:  # PX4 ignores a BODY_NED position: refused, said why
        assert len(published(ready)) == n and c.texts() == ["setpoint rejected: no position in BODY_NED"]
        return
    assert len(published(ready)) == n + 1 and c.texts() == []
    check_translation(published(ready)[-1], parts, rules)


def test_north_in_ned_is_y_in_enu_and_forward_at_heading_east_is_x(ready):
    ready.state(x_enu=VEH_ENU)
    c = Client(ready, "api", API)
    local_target(c, A.MAV_FRAME_LOCAL_NED, 2503, vel=(1.0, 0.0, 0.0))
    assert published(ready)[-1]["v_w"] == pytest.approx([0.0, 1.0, 0.0])
    local_target(c, A.MAV_FRAME_BODY_NED, 1479, vel=(1.0, 0.0, 0.0))  # yaw 90 deg NED: east
    assert published(ready)[-1]["v_w"] == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)


def state_ned_frd(rig: Rig, R_ned_frd) -> None:
    rig.state(x_enu=VEH_ENU, q_wxyz=so3.rot_to_quat(ned.R_ned_frd_to_enu_flu(R_ned_frd)))


def test_body_ned_at_pitch_90_velocity_level_by_the_heading_acceleration_by_the_attitude(ready):
    """Nose straight up, pitched up from north: the heading is north (ned.py's convention), so
    forward velocity is north; forward acceleration is along the nose, up."""
    state_ned_frd(ready, ned.from_euler_ned_frd(0.0, math.pi / 2, 0.0))
    c = Client(ready, "api", API)
    local_target(c, A.MAV_FRAME_BODY_NED, 1479, vel=(1.0, 0.0, 0.0))
    assert published(ready)[-1]["v_w"] == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)
    local_target(c, A.MAV_FRAME_BODY_NED, 3135, acc=(1.0, 0.0, 0.0))
    assert published(ready)[-1]["a_w"] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    # pitched up from east, rolled: at the singularity the yaw is the right axis' heading - 90 deg
    state_ned_frd(ready, ned.from_euler_ned_frd(0.0, math.pi / 2, math.pi / 2))
    local_target(c, A.MAV_FRAME_BODY_NED, 1479, vel=(1.0, 0.0, 0.0))
    assert published(ready)[-1]["v_w"] == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)


def test_body_frames_upside_down(ready):
    """Upside down (roll pi), nose east: BODY_NED forward is east and down is down (the heading
    frame); BODY_FRD down is the belly's way: up."""
    state_ned_frd(ready, ned.from_euler_ned_frd(math.pi, 0.0, math.pi / 2))
    c = Client(ready, "api", API)
    local_target(c, A.MAV_FRAME_BODY_NED, 1479, vel=(1.0, 0.0, 1.0))
    assert published(ready)[-1]["v_w"] == pytest.approx([1.0, 0.0, -1.0], abs=1e-9)
    local_target(c, A.MAV_FRAME_BODY_FRD, 1479, vel=(1.0, 0.0, 1.0))
    assert published(ready)[-1]["v_w"] == pytest.approx([1.0, 0.0, 1.0], abs=1e-9)
    local_target(c, A.MAV_FRAME_BODY_OFFSET_NED, 3576, pos=(0.0, 1.0, 0.0))  # 1 m to the right: north
    assert published(ready)[-1]["x_w"] == pytest.approx(VEH_ENU + [0.0, 1.0, 0.0], abs=1e-9)


def test_per_axis_groups_z_apart_from_x_and_y(ready):
    ready.state(x_enu=VEH_ENU)
    c = Client(ready, "api", API)
    ign = setpoints.PositionTypemask
    base = ign.AX_IGNORE | ign.AY_IGNORE | ign.AZ_IGNORE | ign.YAW_IGNORE | ign.YAW_RATE_IGNORE
    # x, y position with a climb rate; the offset frame keeps z and x, y apart too
    local_target(c, A.MAV_FRAME_LOCAL_OFFSET_NED, base | ign.Z_IGNORE | ign.VX_IGNORE | ign.VY_IGNORE)
    sp = published(ready)[-1]
    assert sp["mask"] == M.POS_XY | M.VEL_Z
    assert sp["x_w"] == pytest.approx([12.0, 21.0, 0.0]) and sp["v_w"] == pytest.approx([0.0, 0.0, 0.25])


# --- SET_POSITION_TARGET_GLOBAL_INT ---------------------------------------------------------------
LAT, LON, ALT = HOME.lat_deg + 1e-4, HOME.lon_deg - 2e-4, 12.5
GLOBAL_ALT_AMSL = {  # frame -> the altitude AMSL its alt field means (the ground is flat at home)
    A.MAV_FRAME_GLOBAL: ALT, A.MAV_FRAME_GLOBAL_INT: ALT,
    A.MAV_FRAME_GLOBAL_RELATIVE_ALT: HOME.alt_m + ALT, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: HOME.alt_m + ALT,
    A.MAV_FRAME_GLOBAL_TERRAIN_ALT: HOME.alt_m + ALT, A.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: HOME.alt_m + ALT,
}


@pytest.mark.parametrize("frame", list(GLOBAL_ALT_AMSL), ids=lambda f: str(f))
@pytest.mark.parametrize("mask", list(MASKS))
def test_global_frames_and_masks(ready, frame, mask):
    c = Client(ready, "api", API)
    tm, parts = MASKS[mask]
    lat_e7, lon_e7 = round(LAT * 1e7), round(LON * 1e7)
    c.send(c.mav.set_position_target_global_int_encode(0, SYSID, 1, frame, tm, lat_e7, lon_e7, ALT, *VEL, *ACC,
                                                       YAW_NED, YAW_RATE_NED))
    assert c.texts() == []
    sp = published(ready)[-1]
    if "pos" in parts:  # exactly what the streams' inverse map gives back; ~11 m north, ~15 m west
        lat, lon, alt = ned.local_enu_to_global(sp["x_w"], HOME)
        assert (lat, lon, alt) == pytest.approx((lat_e7 * 1e-7, lon_e7 * 1e-7, GLOBAL_ALT_AMSL[frame]), abs=1e-9)
        assert sp["x_w"][:2] == pytest.approx([-15.1, 11.1], rel=0.01)
    check_translation(sp, parts, (lambda _p: sp["x_w"], ned_enu, ned_enu))


def test_global_refusals(ready):
    c = Client(ready, "api", API)
    c.send(c.mav.set_position_target_global_int_encode(0, SYSID, 1, A.MAV_FRAME_GLOBAL_INT, 3576, 910_000_000, 0,
                                                       10.0, 0, 0, 0, 0, 0, 0, 0, 0))
    ready.wall.t += 1.0
    c.send(c.mav.set_position_target_global_int_encode(0, SYSID, 1, A.MAV_FRAME_LOCAL_NED, 3576, 0, 0,
                                                       10.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert c.texts() == ["setpoint rejected: lat/lon out of range", "setpoint rejected: frame 1 unsupported"]


def test_the_tables_are_the_frames_tested_here_and_their_numbers_pymavlinks():
    assert set(setpoints.LOCAL_FRAMES) == set(LOCAL) and set(setpoints.GLOBAL_FRAMES) == set(GLOBAL_ALT_AMSL)
    for name in ("LOCAL_NED", "LOCAL_OFFSET_NED", "BODY_NED", "BODY_OFFSET_NED", "BODY_FRD", "GLOBAL", "GLOBAL_INT",
                 "GLOBAL_RELATIVE_ALT", "GLOBAL_RELATIVE_ALT_INT", "GLOBAL_TERRAIN_ALT", "GLOBAL_TERRAIN_ALT_INT"):
        assert getattr(ned, f"MAV_FRAME_{name}") == getattr(A, f"MAV_FRAME_{name}"), name
    for flag in (*setpoints.PositionTypemask, *setpoints.AttitudeTypemask):
        prefix = "POSITION" if isinstance(flag, setpoints.PositionTypemask) else "ATTITUDE"
        assert getattr(A, f"{prefix}_TARGET_TYPEMASK_{flag.name}", int(flag)) == flag, flag.name


# --- SET_ATTITUDE_TARGET ----------------------------------------------------------------------
Q_ROLL_RIGHT_90 = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]  # FRD in NED, nose north
R_ROLL_RIGHT_90 = so3.rot_z(math.pi / 2) @ so3.rot_x(math.pi / 2)  # FLU in ENU: nose north, left side up
RATES_FRD = (0.5, -0.25, 1.0)
ATT = {  # type_mask -> the record's mask, thrust, body rates (FLU)
    7: (M.ATTITUDE | M.THRUST, 0.5, None),  # MAVSDK set_attitude
    7 | 64: (M.ATTITUDE, None, None),  # thrust ignored: the translation setpoint's loop makes it
    0: (M.ATTITUDE | M.THRUST, 0.5, None),  # with an attitude the rates are not used (PX4)
    128: (M.BODY_RATES | M.THRUST, 0.5, (0.5, 0.25, -1.0)),  # MAVSDK set_attitude_rate
    128 | 4: (M.BODY_RATES | M.THRUST, 0.5, (0.5, 0.25, 0.0)),  # yaw rate ignored: 0
    128 | 64: (M.BODY_RATES, None, (0.5, 0.25, -1.0)),
}


@pytest.mark.parametrize("tm", list(ATT))
def test_attitude_target_masks(ready, tm):
    c = Client(ready, "api", API)
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, tm, Q_ROLL_RIGHT_90, *RATES_FRD, 0.5))
    assert c.texts() == []
    sp = published(ready)[-1]
    mask, thrust, rates = ATT[tm]
    assert sp["mask"] == mask
    if mask & M.ATTITUDE:
        assert so3.quat_to_rot(sp["q_wb"]) == pytest.approx(R_ROLL_RIGHT_90, abs=1e-7)
    else:
        assert list(sp["q_wb"]) == [1.0, 0.0, 0.0, 0.0]
    assert sp["f_b"] == pytest.approx([0.0, 0.0, thrust or 0.0])
    assert sp["w_b"] == pytest.approx(rates or (0.0, 0.0, 0.0))
    assert not sp["x_w"].any() and not sp["v_w"].any() and sp["yaw_rad"] == 0.0


def attitude_frame(c: Client, tm: int, q, thrust: float, thrust_body=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)) -> bytes:
    """SET_ATTITUDE_TARGET with any type_mask and the thrust_body extension (pymavlink 2.4.50 has neither)."""
    payload = struct.pack("<I4f4f3B3f", 0, *q, *rates, thrust, SYSID, 1, tm, *thrust_body)
    return raw_v2_frame(c.mav, 82, 49, payload)


def test_thrust_body_with_an_attitude_is_a_force(ready):
    c = Client(ready, "api", API)
    c.send_raw(attitude_frame(c, 7 | 32, Q_ROLL_RIGHT_90, 0.5, (0.25, -0.5, -0.375)))
    sp = published(ready)[-1]
    assert sp["mask"] == M.ATTITUDE | M.FORCE and sp["f_b"] == pytest.approx([0.25, 0.5, 0.375])


# --- refusals -------------------------------------------------------------------------------
IGN = setpoints.PositionTypemask
POS_ONLY = 3576


def att(tm: int, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust: float = 0.5):
    """How to send a SET_ATTITUDE_TARGET."""
    return lambda c: c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, tm, list(q), *rates, thrust))


REFUSED = {  # name: (how to send it, the STATUSTEXT, the counter)
    "x ignored, y not": (lambda c: local_target(c, 1, POS_ONLY | IGN.X_IGNORE),
                         "setpoint rejected: set x and y alike (pos)", "setpoint_xy_unalike"),
    "vy ignored, vx not": (lambda c: local_target(c, 1, 2503 | IGN.VY_IGNORE),
                           "setpoint rejected: set x and y alike (vel)", "setpoint_xy_unalike"),
    "FORCE_SET with an acceleration": (lambda c: local_target(c, 1, 3135 | IGN.FORCE_SET),
                                       "setpoint rejected: force (FORCE_SET) unsupported", "setpoint_force_set"),
    "BODY_NED position": (lambda c: local_target(c, 8, POS_ONLY), "setpoint rejected: no position in BODY_NED",
                          "setpoint_body_position"),
    "partial BODY_FRD velocity": (lambda c: local_target(c, 12, 2503 | IGN.VZ_IGNORE),
                                  "setpoint rejected: partial vel in BODY_FRD", "setpoint_partial_body"),
    "unsupported frame": (lambda c: local_target(c, A.MAV_FRAME_LOCAL_FRD, POS_ONLY),
                          "setpoint rejected: frame 20 unsupported", "setpoint_unsupported_frame"),
    "NaN position": (lambda c: local_target(c, 1, POS_ONLY, pos=(1.0, math.nan, 0.0)),
                     "setpoint rejected: pos not finite", "setpoint_non_finite"),
    "inf velocity": (lambda c: local_target(c, 1, 2503, vel=(0.0, 0.0, math.inf)),
                     "setpoint rejected: vel not finite", "setpoint_non_finite"),
    "NaN yaw": (lambda c: local_target(c, 1, 2552, yaw=math.nan), "setpoint rejected: yaw not finite",
                "setpoint_non_finite"),
    "nothing set": (lambda c: local_target(c, 1, 0x0FFF), "setpoint rejected: sets nothing", "setpoint_empty"),
    "only a yaw": (lambda c: local_target(c, 1, 0x0FFF & ~IGN.YAW_IGNORE),
                   "setpoint rejected: no position, velocity or accel", "setpoint_no_translation"),
    "bad quaternion": (att(7, q=(0.5, 0, 0, 0)), "attitude setpoint rejected: bad quaternion", "setpoint_quaternion"),
    "NaN quaternion": (att(7, q=(math.nan, 0, 0, 0)), "attitude setpoint rejected: bad quaternion",
                       "setpoint_quaternion"),
    "thrust > 1": (att(7, thrust=1.5), "attitude setpoint rejected: thrust not in [0, 1]", "setpoint_bad_thrust"),
    "roll rate ignored, pitch not": (att(128 | 1, rates=(0.0, 0.5, 0.0)),
                                     "attitude setpoint rejected: set roll, pitch alike", "setpoint_rates_unalike"),
    "NaN rate": (att(128, rates=(math.nan, 0.0, 0.0)), "attitude setpoint rejected: rates not finite",
                 "setpoint_non_finite"),
    "a thrust alone": (att(128 | 7), "attitude setpoint rejected: no attitude or rates", "setpoint_no_rotation"),
    "attitude: nothing set": (att(128 | 64 | 7), "attitude setpoint rejected: sets nothing", "setpoint_empty"),
    "force without an attitude": (att(128 | 32 | 7), "force setpoint rejected: no attitude",
                                  "setpoint_force_no_attitude"),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_refused_with_a_reason_and_counted(ready, case):
    send, text, counter = REFUSED[case]
    c = Client(ready, "api", API)
    n, errors = len(published(ready)), ready.bridge.errors_comm()
    send(c)
    assert len(published(ready)) == n
    assert [(m.severity, m.text) for m in c.got("STATUSTEXT")] == [(A.MAV_SEVERITY_WARNING, text)]
    assert ready.bridge.counters[counter] == 1 and ready.bridge.errors_comm() == errors + 1
    assert ready.bridge.counters["unsupported_msg"] == 0  # refused, not a handler's exception


def test_a_refusal_is_told_at_most_once_a_second_per_sender_and_reason(ready):
    c, other = Client(ready, "api", API), Client(ready, "api", ("127.0.0.1", 40101))
    bad = REFUSED["NaN position"][0]
    bad(c)
    ready.wall.t += 0.5
    bad(c)  # the same, within 1 s: counted, not told again
    assert c.texts() == ["setpoint rejected: pos not finite"] and ready.bridge.counters["setpoint_non_finite"] == 2
    REFUSED["nothing set"][0](c)  # another reason: told
    bad(other)  # another sender: told
    assert c.texts()[-1] == "setpoint rejected: sets nothing" and len(other.texts()) == 1
    ready.wall.t += 0.5  # 1 s after the first
    bad(c)
    assert c.texts().count("setpoint rejected: pos not finite") == 2
    assert ready.bridge.counters["setpoint_non_finite"] == 4


def test_no_vehicle_state_refuses_the_relative_frames_only():
    m = SimpleNamespace(coordinate_frame=A.MAV_FRAME_LOCAL_OFFSET_NED, type_mask=POS_ONLY, x=1.0, y=2.0, z=3.0,
                        vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
    assert setpoints.position_target_local(m, None) == setpoints.Refused(
        "no_state", "setpoint rejected: no vehicle state yet")
    m.coordinate_frame = A.MAV_FRAME_LOCAL_NED
    assert setpoints.position_target_local(m, None)["mask"] == M.POSITION


def test_the_streams_echo_the_last_targets_and_no_pairing(ready):
    c = Client(ready, "api", API)
    local_target(c, 1, POS_ONLY)
    assert ready.bridge.pos_target_enu == pytest.approx(ned_enu(POS))
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 7, Q_ROLL_RIGHT_90, 0, 0, 0, 0.5))
    assert ready.bridge.att_target_R == pytest.approx(R_ROLL_RIGHT_90, abs=1e-7)
    assert ready.bridge.pos_target_enu == pytest.approx(ned_enu(POS))  # each part its own
    local_target(c, 1, 2503)  # a velocity: no position target to echo (the reference's instead)
    assert ready.bridge.pos_target_enu is None


# --- property: whatever comes, one SETPOINT or one counted refusal -------------------------------
f32 = st.one_of(st.floats(width=32), st.sampled_from([0.0, 1.0, -1.0, 0.5, math.nan, math.inf, -math.inf,
                                                      3.4e38, -3.4e38, 1e-45]))
unit_q = st.integers(0, 2**31 - 1).map(lambda s: [float(v) for v in np.roll(Rotation.random(random_state=s)
                                                                            .as_quat(), 1)])
FIELDS = {  # each SETPOINT field's mask bits: outside them the field is 0 (q_wb the identity)
    "x_w": ((M.POS_XY, M.POS_XY, M.POS_Z)), "v_w": (M.VEL_XY, M.VEL_XY, M.VEL_Z),
    "a_w": (M.ACC_XY, M.ACC_XY, M.ACC_Z), "f_b": (M.FORCE, M.FORCE, M.FORCE | M.THRUST),
    "w_b": (M.BODY_RATES,) * 3,
}


# half of them shaped like a client's (a frame and a mask that are taken, small values), so both
# outcomes are common; the rest anything a field can hold
frames = {"local": st.one_of(st.sampled_from(list(LOCAL)), st.integers(0, 25)),
          "global": st.one_of(st.sampled_from(list(GLOBAL_ALT_AMSL)), st.integers(0, 25))}
pos_masks = st.one_of(st.sampled_from([tm for tm, _ in MASKS.values()]), st.integers(0, 65535))
att_masks = st.one_of(st.sampled_from(list(ATT) + [7 | 32, 39]), st.integers(0, 255))
values = st.one_of(st.floats(-100.0, 100.0, width=32), f32)


@st.composite
def messages(draw):
    kind = draw(st.sampled_from(["local", "global", "attitude"]))
    v = [draw(values) for _ in range(11)]
    frame = draw(frames.get(kind, st.just(0)))
    if kind == "local":
        tm = draw(pos_masks)
        return kind, lambda c: local_target(c, frame, tm, v[0:3], v[3:6], v[6:9], v[9], v[10])
    if kind == "global":
        near = st.integers(-20_000, 20_000)  # ~2 km around home, or anything
        lat = draw(st.one_of(near.map(lambda d: round(HOME.lat_deg * 1e7) + d), st.integers(-2**31, 2**31 - 1)))
        lon = draw(st.one_of(near.map(lambda d: round(HOME.lon_deg * 1e7) + d), st.integers(-2**31, 2**31 - 1)))
        tm = draw(pos_masks)
        return kind, lambda c: c.send(c.mav.set_position_target_global_int_encode(0, SYSID, 1, frame, tm, lat, lon,
                                                                                  *v[2:11]))
    q = draw(st.one_of(unit_q, st.lists(f32, min_size=4, max_size=4)))
    tm, tb = draw(att_masks), [draw(values) for _ in range(3)]
    thrust = draw(st.one_of(st.floats(0.0, 1.0, width=32), f32))
    return kind, lambda c: c.send_raw(attitude_frame(c, tm, q, thrust, tb, v[1:4]))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages(), st.integers(0, 2**31 - 1))
def test_any_message_is_one_setpoint_or_one_counted_refusal(message, seed):
    kind, send = message
    r = Rig()
    r.make_ready()
    r.state(x_enu=VEH_ENU, q_wxyz=np.roll(Rotation.random(random_state=seed).as_quat(), 1))
    c = Client(r, "api", API)
    refused_before = sum(v for k, v in r.bridge.counters.items() if k.startswith("setpoint_"))
    send(c)
    sps = published(r)  # messages.decode: every float finite, or it raises
    refused = sum(v for k, v in r.bridge.counters.items() if k.startswith("setpoint_")) - refused_before
    assert r.bridge.counters["unsupported_msg"] == 0  # nothing raised in the handler
    event(f"{kind}: {'refused' if refused else 'published'}")  # --hypothesis-show-statistics: both happen
    if refused:
        assert refused == 1 and sps == [] and len(c.texts()) == 1
        return
    assert len(sps) == 1 and c.texts() == []
    sp = sps[0]
    mask = int(sp["mask"])
    assert mask and not mask & ~int(M.TRANSLATION | M.ROTATION)
    assert not (mask & M.TRANSLATION and mask & M.ROTATION)  # each message one part
    for name, bits in FIELDS.items():
        for i, b in enumerate(bits):
            assert mask & b or sp[name][i] == 0.0, (name, i)
    assert mask & M.ATTITUDE or list(sp["q_wb"]) == [1.0, 0.0, 0.0, 0.0]
    assert mask & M.YAW or sp["yaw_rad"] == 0.0
    assert mask & M.YAW_RATE or sp["yaw_rate_rad_s"] == 0.0
    assert np.isfinite(sp["x_w"]).all() and abs(np.linalg.norm(sp["q_wb"]) - 1.0) < 1e-9
