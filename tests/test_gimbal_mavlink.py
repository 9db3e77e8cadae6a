"""The VAs as three gimbal devices and their actuators, end to end: the real processes on the
indoor sensors (the default), a pymavlink client on UDP, and the plant's truth over Zenoh. In a
level hover, a hover rolled 90 deg and an upside-down one, each GIMBAL_DEVICE_ATTITUDE_STATUS
points along its VA's rotor axis in the plant; in the level hover the actuator and ESC messages
come at their rates, and the rotors' rpm hold the vehicle's weight (vehicle 125)."""

from __future__ import annotations

import math
import statistics
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink
from pymavlink.quaternion import QuaternionBase

from gcs_bridge import ned, streams
from gcs_bridge.px4_modes import custom_mode
from sitl.client import VehicleClient
from sitl.force_setpoint import set_attitude_target_force
from tests.mavlink_client import DevClient, SimClock
from tests.procs import Proc
from tricopter_common import so3
from tricopter_common.layout import STATE, va_q
from tricopter_common.messages import FlightMode
from tricopter_common.params import sitl_vehicle

A = mavlink
VID = 125
TGT = VID + 1
SENSORS = ["--sensors", "indoor"]


def gimbal_axes_ned(c: DevClient, timeout: float = 5.0, each=None) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """The pointing direction (NED) of each gimbal device, from its next status: Rz(delta_yaw)
    R(q) e_x, the message's own frames; and each status's time_boot_ms (simulated). each(): called
    before every read (a stream the vehicle must keep getting meanwhile)."""
    out: dict[int, np.ndarray] = {}
    t_ms: dict[int, int] = {}
    for _ in range(30):  # bounded: three devices at 5 Hz
        if each is not None:
            each()
        m = c.recv("GIMBAL_DEVICE_ATTITUDE_STATUS", timeout)
        assert m is not None, "no GIMBAL_DEVICE_ATTITUDE_STATUS"
        R = ned.from_euler_ned_frd(0.0, 0.0, m.delta_yaw) @ ned.from_euler_ned_frd(*QuaternionBase(list(m.q)).euler)
        out[m.gimbal_device_id] = R @ (1.0, 0.0, 0.0)
        t_ms[m.gimbal_device_id] = m.time_boot_ms
        if len(out) == 3:
            return out, t_ms
    raise AssertionError(f"devices seen: {sorted(out)}")


def plant_axes_ned(vc: VehicleClient, t_ms: dict[int, int] | None = None) -> dict[int, np.ndarray]:
    """Each VA's rotor axis in the plant's true state, NED: the latest, or (t_ms) the one nearest
    to each device's status time. A paced plant's VAs move between a status and a later read of
    the truth (0.68 deg in a rolled hover on a busy machine)."""
    out = {}
    for i in range(3):
        if t_ms is None:
            y = vc.y
        else:
            t_ns, y = vc.state_at(t_ms[i + 1] * 1_000_000)
            assert abs(t_ns - t_ms[i + 1] * 1_000_000) <= 20_000_000, (t_ns, t_ms)  # a 50 Hz state within 20 ms
        R_wb = so3.quat_to_rot(y[STATE.Q])
        out[i + 1] = ned.enu_to_ned(R_wb @ so3.quat_to_rot(y[va_q(i)])[:, 2])
    return out


def angles_deg(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> list[float]:
    return [math.degrees(math.acos(min(1.0, float(np.dot(a[i], b[i]) / np.linalg.norm(a[i]) / np.linalg.norm(b[i])))))
            for i in (1, 2, 3)]


def send_pose(c: DevClient, q_ned_frd) -> None:
    """The offboard pose the attitude checks hold: (0, 0, 2 m up), attitude q."""
    c.send(c.mav.set_position_target_local_ned_encode(0, TGT, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                      0.0, 0.0, -2.15, 0, 0, 0, 0, 0, 0, 0, 0))
    c.send(c.mav.set_attitude_target_encode(0, TGT, 1, 0b0000_0111, list(q_ned_frd), 0, 0, 0, 0.5))


def hold_attitude(c: DevClient, q_ned_frd, roll_want: float, roll_of) -> None:
    """Offboard at (0, 0, 2 m up), attitude q, until the vehicle's roll (roll_of(ATTITUDE)) is within
    1 deg of roll_want and it is back at the point, slower than 0.1 m/s (LOCAL_POSITION_NED: a vehicle
    still flying back tilts its rotors, whatever the base's attitude), for 1 s of simulated time;
    bounded in messages and wall time."""
    settled_ms = None
    pos = None
    offboard = custom_mode(FlightMode.OFFBOARD)
    mode = None  # the newest HEARTBEAT's (one goes out at each change)
    for _ in range(3000):  # 20 Hz of simulated time: at most 150 s of it
        send_pose(c, q_ned_frd)
        b = c.recv_next("ATTITUDE", 5)  # a fresh one: the loop runs at the stream's 20 Hz, on current data
        assert b is not None
        for m in c.backlog:  # what came with it: the newest heartbeat and position
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                mode = m.custom_mode
            elif m.get_type() == "LOCAL_POSITION_NED":
                pos = m
        c.backlog = [m for m in c.backlog if m.get_type() not in ("HEARTBEAT", "LOCAL_POSITION_NED")]
        if mode != offboard:
            c.send(c.mav.command_long_encode(TGT, 1, A.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
        back = pos is not None and math.hypot(pos.x, pos.y, pos.z + 2.15) < 0.1 \
            and math.hypot(pos.vx, pos.vy, pos.vz) < 0.1
        if abs(roll_of(b) - roll_want) < math.radians(1.0) and back:
            settled_ms = b.time_boot_ms if settled_ms is None else settled_ms
            if b.time_boot_ms - settled_ms >= 1000:
                return
        else:
            settled_ms = None
    raise AssertionError(f"attitude not reached: roll {math.degrees(roll_of(b)):.1f} deg")


def esc_rpm(m) -> list[int]:
    """ESC_STATUS (UNKNOWN_291 to pymavlink): the rotors' rpm."""
    frame = bytes(m.data)
    return list(struct.unpack("<Q4i4f4fB", frame[10:10 + frame[1]].ljust(57, b"\0"))[1:4])


def esc_t_us(m) -> int:
    frame = bytes(m.data)
    return struct.unpack("<Q", frame[10:10 + frame[1]].ljust(8, b"\0")[:8])[0]


def check_actuators_in_a_level_hover(c: DevClient, vc: VehicleClient) -> None:
    """ACTUATOR_OUTPUT_STATUS at 5 Hz, ESC_STATUS at 10 Hz (SET_MESSAGE_INTERVAL), SERVO_OUTPUT_RAW
    and ESC_INFO at 1 Hz, over 2 s of simulated time; the rotors' thrust b_F w^2 along their axes
    (in the plant) holds m g, and each spin torque balances its propeller's drag b_T b_F w^2."""
    assert c.command(TGT, A.MAV_CMD_SET_MESSAGE_INTERVAL, streams.ESC_STATUS_ID, 100_000).result == \
        A.MAV_RESULT_ACCEPTED
    clock = SimClock(c)
    clock.poll(5.0)
    c.drain()
    aos = clock.collect("ACTUATOR_OUTPUT_STATUS", 3.5)
    rest = list(c.backlog)
    axes_up = [v[2] for v in plant_axes_ned(vc).values()]  # NED: -1 straight up
    esc = [m for m in rest if m.get_type() == "UNKNOWN_291"]
    # counted by their own stamps (simulated time) over 2 s in the middle: a busy machine delivers
    # the datagrams late and in bursts, so the receive window holds more or fewer of them
    t_a = aos[0].time_usec + 500_000
    stamps = {"ACTUATOR_OUTPUT_STATUS": [m.time_usec for m in aos], "ESC_STATUS": [esc_t_us(m) for m in esc],
              "SERVO_OUTPUT_RAW": [m.time_usec for m in rest if m.get_type() == "SERVO_OUTPUT_RAW"],
              "ESC_INFO": [esc_t_us(m) for m in rest if m.get_type() == "UNKNOWN_290"]}
    got = {k: sum(t_a <= t < t_a + 2_000_000 for t in v) for k, v in stamps.items()}
    want = {"ACTUATOR_OUTPUT_STATUS": 10, "ESC_STATUS": 20, "SERVO_OUTPUT_RAW": 2, "ESC_INFO": 2}
    assert all(abs(got[k] - n) <= 1 for k, n in want.items()), (got, want)  # over 2 s of simulated time
    # the stamps: simulated time at the stream's interval
    assert statistics.median(np.diff([m.time_usec for m in aos])) == pytest.approx(200_000, abs=2_000)
    assert statistics.median(np.diff([esc_t_us(m) for m in esc])) == pytest.approx(100_000, abs=2_000)
    veh = sitl_vehicle()
    rpm = np.array([esc_rpm(m) for m in esc[-5:]], dtype=float).mean(axis=0)
    w = rpm * 2 * math.pi / 60
    F = veh.b_F * w * w
    weight = veh.m_total * veh.g
    assert float(np.dot(F, -np.array(axes_up))) == pytest.approx(weight, rel=0.03), (rpm, weight)
    assert all(r < 0 for r in rpm)  # the SITL vehicle's rotors spin negative (spin_sign -1)
    u = np.array([m.actuator[:9] for m in aos[-5:]]).mean(axis=0)
    assert np.abs(u[2::3]) == pytest.approx(veh.b_T * F, rel=0.1), (u, veh.b_T * F)


def margin(c: DevClient) -> float:
    m = c.recv("NAMED_VALUE_FLOAT", 10, cond=lambda m: m.name == "FEAS_MARG")  # 1 Hz of simulated time
    assert m is not None, "no FEAS_MARG"
    return m.value


def set_param(c: DevClient, name: str, value: float) -> None:
    c.send(c.mav.param_set_encode(TGT, 1, name.encode(), value, A.MAV_PARAM_TYPE_REAL32))
    pv = c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name)
    assert pv is not None and pv.param_value == pytest.approx(value)


def check_feasibility_in_a_level_hover(c: DevClient) -> None:
    """The margin arrives; it drops as the spin limit (MOT_W_MAX) comes nearer; an acceleration
    beyond what is left is refused with the reason; the vehicle keeps hovering."""
    c.drain()
    assert margin(c) == pytest.approx(0.608, abs=0.02)  # docs/feasibility.md: a level hover at 170 rad/s
    set_param(c, "MOT_W_MAX", 120.0)
    low = margin(c)
    for _ in range(3):  # the margin of the status after the change
        low = margin(c)
    assert low == pytest.approx(1 - 3.861 / (3.409e-4 * 120.0 ** 2), abs=0.02)  # 0.21
    # 20 m/s^2 up (NED: -z), at the position it holds: at 120 rad/s only 3.1 are left
    c.send(c.mav.set_position_target_local_ned_encode(0, TGT, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1100_0011_1000,
                                                      0.0, 0.0, -2.15, 0, 0, 0, 0.0, 0.0, -20.0, 0, 0))
    t = c.text("setpoint rejected: rotor ", 5)
    assert t is not None and t.text.endswith(" N"), t
    # the largest thrust is b_F w^2 at the top speed of the battery's voltage (docs/sensors.md "Battery"):
    # 4.91 N at 120 rad/s on a charged pack, in 1 % steps of the loaded voltage over a charged one's
    ss = c.recv("SYS_STATUS", 5)
    assert ss is not None and ss.voltage_battery != 0xFFFF, ss
    f_max = float(t.text.rsplit("> ", 1)[1].split(" ")[0])
    scale = math.sqrt(f_max / (3.409e-4 * 120.0 ** 2))
    assert abs(scale - min(1.0, ss.voltage_battery / 12600.0)) <= 0.011, (t.text, ss.voltage_battery)
    set_param(c, "MOT_W_MAX", 170.0)
    hb = c.recv("HEARTBEAT", 5)
    assert hb is not None and hb.custom_mode == custom_mode(FlightMode.HOLD)


def check_force_setpoints_and_their_timeouts(c: DevClient, vc: VehicleClient) -> None:
    """Offboard on position setpoints, then force setpoints (sitl/force_setpoint.py) of m (g + 1)
    up next to them: the plant's base accelerates at ~1 m/s^2 up; when the force stops, the
    position setpoints take over; when they stop too, the offboard-loss failsafe holds."""
    veh = sitl_vehicle()
    full = 3 * veh.b_F * 170.0 ** 2
    f_frd = (0.0, 0.0, -veh.m_total * (veh.g + 1.0) / full)

    def pos():
        c.send(c.mav.set_position_target_local_ned_encode(0, TGT, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                          0.0, 0.0, -2.15, 0, 0, 0, 0, 0, 0, 0, 0))

    # every loop below is paced on a fresh ATTITUDE (recv_next): the oldest one received first, after
    # the waits above, would be seconds old, and the loop would send its setpoints in a burst, then none
    for _ in range(400):  # 20 Hz of simulated time (ATTITUDE), into OFFBOARD; bounded
        pos()
        assert c.recv_next("ATTITUDE", 5) is not None
        if c.recv("HEARTBEAT", 0.0, cond=lambda m: m.custom_mode == custom_mode(FlightMode.OFFBOARD)) is not None:
            break
        c.send(c.mav.command_long_encode(TGT, 1, A.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
    else:
        raise AssertionError("no OFFBOARD")
    for _ in range(200):  # the autopilot's own status says OFFBOARD; the setpoints go on meanwhile
        # (a wait without them once lasted over COM_OF_LOSS_T on a busy machine: offboard lost, hold)
        if vc.status is not None and vc.status["mode"] == FlightMode.OFFBOARD:
            break
        pos()
        assert c.recv_next("ATTITUDE", 5) is not None
    else:
        raise AssertionError(("no OFFBOARD status", vc.texts))
    samples = []  # (plant t_ns, v_z) while the force acts
    sent = []  # the plant's time [ns] at each force setpoint sent: this test's own pacing
    for _ in range(400):  # the force for 1.2 s of the plant's time, at ~20 Hz
        pos()
        c.send_raw(set_attitude_target_force(c.mav, TGT, (1.0, 0.0, 0.0, 0.0), f_frd))
        sent.append(vc.t_ns)
        assert c.recv_next("ATTITUDE", 5) is not None
        samples.append((vc.t_ns, float(vc.y[STATE.V][2])))
        if samples[-1][0] - samples[0][0] >= 1.2e9:
            break
    # after the VAs' transient (0.3 s): the mean acceleration; 1 m/s^2 less the air drag, on sensors
    t0 = samples[0][0] + 3e8
    (ta, va), (tb, vb) = next(s_ for s_ in samples if s_[0] >= t0), samples[-1]
    a_z = (vb - va) / ((tb - ta) * 1e-9)
    gap_s = max(np.diff(sent)) * 1e-9 if len(sent) > 1 else math.nan  # over 0.5 s: this test fell behind
    assert a_z == pytest.approx(1.0, abs=0.15), (a_z, f"longest gap between force setpoints sent {gap_s:.2f} s",
                                                 samples[:3], samples[-3:], vc.texts[-8:], c.texts()[-8:])
    assert c.text("force setpoints stopped: to the setpoints", 0.1) is None
    for _ in range(40):  # the position setpoints alone, ~2 s of simulated time
        pos()
        assert c.recv_next("ATTITUDE", 5) is not None
    assert c.text("force setpoints stopped: to the setpoints", 1) is not None
    assert c.text("failsafe: offboard", 15) is not None  # then nothing: COM_OF_LOSS_T, hold
    hb = c.recv("HEARTBEAT", 5, cond=lambda m: m.custom_mode == custom_mode(FlightMode.HOLD))
    assert hb is not None
    for _ in range(600):  # settled again (the gimbal checks compare moving VAs otherwise): <= 30 s simulated
        assert c.recv_next("ATTITUDE", 5) is not None
        if np.linalg.norm(vc.y[STATE.V]) < 0.01 and np.linalg.norm(vc.y[STATE.W]) < 0.01:
            break


@pytest.fixture
def vehicle(tmp_path):
    ps = [Proc("ap", "autopilot.process", ["--vehicle-id", str(VID), *SENSORS], tmp_path),
          # paced, as a GCS streaming setpoints flies (test_mavsdk.py too): the force and offboard
          # timeouts are on simulated time, and in lockstep the plant and the autopilot take both
          # cores, so the bridge forwarding the setpoints fell behind by their timeout (CI, twice)
          Proc("pl", "plant.process", ["--vehicle-id", str(VID), "--speed", "1", *SENSORS], tmp_path),
          Proc("br", "gcs_bridge.process", ["--vehicle-id", str(VID)], tmp_path)]
    c = DevClient(14540 + VID)
    try:
        hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.system_status != A.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        with VehicleClient(VID) as vc:
            yield c, vc, ps
    finally:
        c.close()
        for p in ps:
            p.stop()
            assert not p.alive()


def test_the_three_gimbals_point_along_the_rotor_axes_level_rolled_and_upside_down(vehicle):
    """And, in the level hover after the takeoff, the actuators' messages, the feasibility margin and
    force setpoints with their timeouts."""
    c, vc, ps = vehicle
    c.command(TGT, A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
    info = [c.recv("GIMBAL_MANAGER_INFORMATION", 5) for _ in range(3)]
    assert sorted(m.gimbal_device_id for m in info if m) == [1, 2, 3] and all(m.cap_flags == 0 for m in info)
    assert c.command(TGT, A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 0, math.nan, math.nan, 0, 0, 1).result == \
        A.MAV_RESULT_DENIED
    assert c.command(TGT, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
    ack = c.command(TGT, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 2.0)
    assert ack.result == A.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 60, cond=lambda m: m.custom_mode == custom_mode(FlightMode.HOLD)) is not None
    check_actuators_in_a_level_hover(c, vc)
    check_feasibility_in_a_level_hover(c)
    check_force_setpoints_and_their_timeouts(c, vc)
    s = math.sqrt(0.5)
    cases = [
        ("level", (1.0, 0.0, 0.0, 0.0), 0.0, lambda a: a.roll),
        ("rolled 90 deg", ned.quat_enu_flu_to_ned_frd(np.array([s, s, 0.0, 0.0])), math.pi / 2, lambda a: a.roll),
        # upside down: |roll| near 180 deg (its sign flips at the wrap)
        ("upside down", (0.0, 1.0, 0.0, 0.0), math.pi, lambda a: abs(a.roll)),
    ]
    for name, q, roll, roll_of in cases:
        hold_attitude(c, q, roll, roll_of)
        # what came before is forgotten without a pause in the setpoints (drain() reads for 2 s of wall
        # time: the offboard-loss failsafe then switched to HOLD while the statuses were read)
        c.backlog.clear()
        c.read_available()
        sent, t_ms = gimbal_axes_ned(c, each=lambda q=q: send_pose(c, q))
        truth = plant_axes_ned(vc, t_ms)
        err = angles_deg(sent, truth)
        assert max(err) < 0.5, (name, err, sent, truth)  # the estimate's VA attitudes (encoders): 0.07 deg seen
        # a hover holds its thrust up: every rotor within ~30 deg of straight up, whatever the base does
        assert all(v[2] < -0.8 for v in truth.values()), (name, truth)
    assert c.command(TGT, A.MAV_CMD_NAV_LAND).result == A.MAV_RESULT_ACCEPTED
    assert all(p.alive() for p in ps)
