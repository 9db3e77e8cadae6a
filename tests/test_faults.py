"""Faults: the plant's fault models, the bridge's MAV_CMD_INJECT_FAILURE table, the autopilot's gate,
and the detection of a jammed VA and a lost rotor with the action it takes, in the one-process
loop of the whole autopilot core (sitl/managed_loop.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as A

from autopilot.allocation import VA_FREE, VA_JAMMED
from autopilot.controller import MEM_VA_MODE
from autopilot.failsafe import Failsafe
from autopilot.fault_detect import ActuatorFault
from autopilot.params import ParamStore
from gcs_bridge.failures import UNMAPPED, inject_params
from plant.faults import VehicleFaults
from sitl.managed_loop import ManagedLoop
from tricopter_common import gimbal, so3
from tricopter_common.faults import Fault, FaultKind, Sensor
from tricopter_common.layout import READING, STATE, va_q, va_w
from tricopter_common.messages import Command, FlightMode, LandedState, Result
from tricopter_common.params import ParameterError, paper_model_errors, sitl_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py


# --- the schema ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(kind=FaultKind.ROTOR_THRUST, instance=3, value=0.0),
                                dict(kind=FaultKind.ROTOR_THRUST, instance=0, value=1.5),
                                dict(kind=FaultKind.ROTOR_THRUST, instance=0, value=math.nan),
                                dict(kind=FaultKind.GIMBAL_RATE_LIMIT, instance=0, value=0.0),
                                dict(kind=FaultKind.ACTUATOR_STUCK, instance=9, value=0.0),
                                dict(kind=FaultKind.VA_JAM, instance=0, value=math.inf),
                                dict(kind=FaultKind.SENSOR_DROPOUT, instance=7),
                                dict(kind=99), dict(kind=FaultKind.VA_JAM, instance=True),
                                dict(kind=FaultKind.VA_JAM, t_ns=-1)])
def test_a_bad_fault_is_refused(kw):
    with pytest.raises(ParameterError):
        Fault(**kw)


# --- the bridge's table --------------------------------------------------------------------------
@pytest.mark.parametrize("mav,ours", [
    ((A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 3, 0), (FaultKind.ROTOR_THRUST, 2, 0.0, 1)),
    ((A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_WRONG, 1, 0.4), (FaultKind.ROTOR_THRUST, 0, 0.4, 1)),
    ((A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_STUCK, 2, 0), (FaultKind.VA_JAM, 1, math.nan, 1)),
    ((A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_SLOW, 1, 0), (FaultKind.GIMBAL_RATE_LIMIT, 0, 1.0, 1)),
    ((A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_SLOW, 1, 2.5), (FaultKind.GIMBAL_RATE_LIMIT, 0, 2.5, 1)),
    ((A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_OFF, 3, 0), (FaultKind.ACTUATOR_STUCK, 6, 0.0, 2)),
    ((A.FAILURE_UNIT_SENSOR_VIO, A.FAILURE_TYPE_OFF, 0, 0), (FaultKind.SENSOR_DROPOUT, Sensor.VISION, math.nan, 1)),
    ((A.FAILURE_UNIT_SENSOR_GPS, A.FAILURE_TYPE_OFF, 1, 0), (FaultKind.SENSOR_DROPOUT, Sensor.GNSS, math.nan, 1)),
    ((A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OK, 1, 0), (FaultKind.CLEAR, 0, math.nan, 1)),
    ((A.FAILURE_UNIT_SYSTEM_BATTERY, A.FAILURE_TYPE_OFF, 0, 0), (FaultKind.BATTERY_EMPTY, 0, math.nan, 1)),
])
def test_the_injectable_failures_map_onto_the_plant_s_faults(mav, ours):
    got = inject_params(*map(float, mav))
    np.testing.assert_equal(got, tuple(map(float, ours)))


@pytest.mark.parametrize("mav", [
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 0, 0),  # all motors: not one fault
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 4, 0),
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_GARBAGE, 1, 0),
    (A.FAILURE_UNIT_SENSOR_GYRO, A.FAILURE_TYPE_OFF, 0, 0),  # one IMU: nothing to fail over to
    (A.FAILURE_UNIT_SENSOR_VIO, A.FAILURE_TYPE_SLOW, 0, 0),
    (A.FAILURE_UNIT_SYSTEM_BATTERY, A.FAILURE_TYPE_SLOW, 0, 0),
    (A.FAILURE_UNIT_SYSTEM_BATTERY, A.FAILURE_TYPE_OFF, 2, 0),
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, math.nan, 0),
    (1e9, 0, 0, 0),
])
def test_other_failures_are_unmapped(mav):
    assert inject_params(*map(float, mav))[0] == UNMAPPED


# --- the gate ------------------------------------------------------------------------------------
def _loop(**params) -> ManagedLoop:
    store = ParamStore(None)
    for k, v in params.items():
        store.set(k, v)
    L = ManagedLoop(params=store)
    L.ap.sensors = frozenset({int(Sensor.VISION)})
    L.step(10)
    return L


def test_injection_is_denied_unless_sys_failure_en_and_refused_when_unsupported():
    L = _loop()
    motor_off = (float(FaultKind.ROTOR_THRUST), 0.0, 0.0, 1.0)
    r, text = L.cmd(Command.INJECT_FAILURE, *motor_off)
    assert r == Result.DENIED and "SYS_FAILURE_EN" in text and not L.ap.injected
    r, _ = L.cmd(Command.INJECT_FAILURE, UNMAPPED, 0.0, math.nan, 1.0)
    assert r == Result.DENIED  # the gate first, as PX4
    L.ap.params.set("SYS_FAILURE_EN", 1)
    assert L.cmd(Command.INJECT_FAILURE, UNMAPPED, 0.0, math.nan, 1.0)[0] == Result.UNSUPPORTED
    r, text = L.cmd(Command.INJECT_FAILURE, float(FaultKind.SENSOR_DROPOUT), float(Sensor.GNSS), math.nan, 1.0)
    assert r == Result.UNSUPPORTED and "no gnss" in text  # indoors
    assert L.cmd(Command.INJECT_FAILURE, float(FaultKind.ROTOR_THRUST), 0.0, 2.0, 1.0)[0] == Result.UNSUPPORTED
    r, text = L.cmd(Command.INJECT_FAILURE, *motor_off)
    assert r == Result.ACCEPTED and "rotor 1 thrust x0.00" in text
    assert [f for req in L.ap.injected for f in req.faults] == [Fault(FaultKind.ROTOR_THRUST, 0, 0.0)]
    assert len(text) <= 50  # a STATUSTEXT


# --- the plant's fault models --------------------------------------------------------------------
def test_a_jammed_va_holds_its_gimbal_frame_whatever_the_command():
    L = _loop()
    L.inject(Fault(FaultKind.VA_JAM, 1, math.radians(15.0), value2=math.radians(-10.0)))
    want = gimbal.gimbal_frame(math.radians(15.0), math.radians(-10.0))
    L.sim.fleet.U[:] = 0.0
    for k in range(1500):  # 1.5 s with the gimbal's motors pushing at half their limit
        u = np.zeros(9)
        u[3:5] = 0.25 * np.sign(math.sin(k / 50.0))
        u[5] = -0.02
        L.sim.step(u)
    Qi = so3.quat_to_rot(L.y[va_q(1)])
    th1, th2, _ = gimbal.joint_angles(Qi)
    assert abs(math.degrees(th1) - 15.0) < 8.0 and abs(math.degrees(th2) + 10.0) < 8.0  # 0.25 N m on the brake
    assert so3.quat_to_rot(L.y[va_q(1)])[:, 2] @ want[:, 2] > math.cos(math.radians(8.0))
    assert L.sim.u_applied[5] == -0.02  # the spin motor still drives


def test_stuck_torques_rate_limits_and_dropouts():
    f = VehicleFaults(sitl_vehicle())
    y = np.zeros(34)
    for i in range(3):
        y[va_q(i)] = (1.0, 0.0, 0.0, 0.0)
    y[STATE.Q] = (1.0, 0.0, 0.0, 0.0)
    f.apply(Fault(FaultKind.ACTUATOR_STUCK, 4, math.nan), y, np.arange(9.0))
    f.apply(Fault(FaultKind.ACTUATOR_STUCK, 7, 0.125), y, np.arange(9.0))
    out = np.empty(9)
    f.torques(y, -np.ones(9), out)
    assert out[4] == 4.0 and out[7] == 0.125 and out[0] == -1.0
    f.apply(Fault(FaultKind.SENSOR_DROPOUT, int(Sensor.VISION)), y, out)
    r = np.ones(READING.SIZE)
    f.readings(r)
    assert r[READING.VIS_NEW] == 0.0 and r[READING.GNSS_NEW] == 1.0
    f.apply(Fault(FaultKind.ROTOR_THRUST, 2, 0.3), y, out)
    assert list(f.rotor_k) == [1.0, 1.0, 0.3]
    f.apply(Fault(FaultKind.GIMBAL_RATE_LIMIT, 0, 1.0), y, out)
    y[10:13] = (0.0, 0.0, 0.0)
    y[va_w(0)] = (3.0, 0.0, 0.0)  # 3 rad/s transverse, relative to a base at rest
    f.torques(y, np.zeros(9), out)
    w_g = so3.rot_z(gimbal.joint_angles(np.eye(3))[2]) @ y[va_w(0)]  # in the gimbal frame's axes
    assert np.dot(out[0:2], w_g[:2]) < 0.0 and abs(out[0] * w_g[1] - out[1] * w_g[0]) < 1e-12  # braked, against it
    assert np.linalg.norm(out[0:2]) == pytest.approx(f._c_rate * (3.0 - 1.0))  # the excess over 1 rad/s
    f.apply(Fault(FaultKind.CLEAR), y, out)
    assert not f.any and list(f.rotor_k) == [1.0] * 3 and not f.dropped


# --- detection and action, in the loop of the whole core -------------------------------------------
def _hovering(**params) -> ManagedLoop:
    L = _loop(**params)
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED and L.cmd(Command.TAKEOFF, 2.0)[0] == Result.ACCEPTED
    assert L.run_until(lambda: L.ap.fm.landed == LandedState.IN_AIR and L.ap.fm.mode == FlightMode.HOLD, 20.0)
    L.run_until(lambda: False, 1.0)
    assert not L.ap.fd.latched
    return L


def _detected(L: ManagedLoop, t_max_s: float = 2.0) -> float:
    t0 = L.t
    assert L.run_until(lambda: L.ap.failsafes.active & Failsafe.ACTUATOR, t_max_s, every=1), L.ap.fm.events[-5:]
    return L.t - t0


@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.7])
def test_a_lost_rotor_is_detected_within_half_a_second_and_the_vehicle_lands(fraction):
    L = _hovering()
    L.inject(Fault(FaultKind.ROTOR_THRUST, 1, fraction))
    dt = _detected(L)
    assert dt < 0.5
    assert L.ap.fd.latched == ActuatorFault.ROTOR2_LOSS
    texts = [t for t, _ in L.ap.fm.events]
    assert any(t.startswith("rotor 2 lost") for t in texts) and "failsafe: actuator failure" in " ".join(texts)
    assert L.ap.fm.mode == FlightMode.LAND
    assert abs(L.ap.fd.loss[1] - (1.0 - fraction)) < 0.1  # the estimate is the loss
    assert L.run_until(lambda: not L.ap.fm.armed, 30.0)  # landed and disarmed
    assert L.y[STATE.X][2] - L.z0 < 0.05


@pytest.mark.parametrize("rotor", [0, 2])
def test_on_two_rotors_the_vehicle_flies_on_its_edge_and_lands_on_its_feet(rotor):
    """A rotor lost: the two left cannot hold the base level (their map has rank 5), so it turns
    onto its edge, where they can, descends, touches down on the edge and turns onto its feet
    about it (docs/faults.md "Two rotors"). Flown level, it swung by 180 deg and landed inverted."""
    from autopilot.allocation import VA_LOST

    L = _hovering()
    L.inject(Fault(FaultKind.ROTOR_THRUST, rotor, 0.0))
    assert _detected(L) < 0.5
    L.step(1)
    assert L.ap.ctl.mem[MEM_VA_MODE + rotor] == VA_LOST
    tilts, touch_speed = [], None
    for _ in range(2000):  # 10 ms each, at most 20 s of simulated time
        L.step(10)
        assert np.all(np.isfinite(L.y))
        tilts.append(math.degrees(math.acos(min(1.0, so3.quat_to_rot(L.y[STATE.Q])[2, 2]))))
        if touch_speed is None and L.ap.fm.foot_height() < 0.05:
            touch_speed = float(np.linalg.norm(L.y[STATE.V]))
        if not L.ap.fm.armed:
            break
    texts = [t for t, _ in L.ap.fm.events]
    assert not L.ap.fm.armed and L.ap.fm.landed == LandedState.ON_GROUND, texts[-5:]
    assert "two rotors: flying edge-on, attitudes not flown" in texts
    assert "ground contact on the base's edge: turning onto the feet" in texts
    assert touch_speed is not None and touch_speed < 1.0  # a controlled touchdown (0.49 m/s seen)
    assert 75.0 < float(np.median(tilts)) < 105.0  # it flew edge-on
    assert max(tilts) < 120.0  # and never went over onto its back
    assert tilts[-1] < 2.0 and L.y[STATE.X][2] - L.z0 < 0.05  # on its feet


def test_a_va_jammed_off_its_pointing_is_detected_within_half_a_second_and_the_vehicle_lands():
    """56 deg off its hover pointing: the allocation flies on the actuators left (VA 1 only along
    its axis), so the vehicle descends level and lands upright; on (8) as it is, it came down
    tilted 71 deg and tipped at the touchdown (docs/faults.md "Reallocation")."""
    L = _hovering()
    L.inject(Fault(FaultKind.VA_JAM, 0, math.radians(20.0), value2=math.radians(10.0)))
    assert _detected(L) < 0.5
    assert L.ap.fd.latched == ActuatorFault.VA1_JAM
    assert any(t.startswith("VA 1 jammed") for t, _ in L.ap.fm.events)
    L.step(1)
    assert list(L.ap.ctl.mem[MEM_VA_MODE:MEM_VA_MODE + 3]) == [VA_JAMMED, VA_FREE, VA_FREE]
    tilt_deg = 0.0
    for _ in range(3000):  # 10 ms each, at most 30 s of simulated time
        L.step(10)
        tilt_deg = max(tilt_deg, math.degrees(math.acos(min(1.0, so3.quat_to_rot(L.y[STATE.Q])[2, 2]))))
        if not L.ap.fm.armed:
            break
    assert not L.ap.fm.armed and L.ap.fm.landed == LandedState.ON_GROUND
    assert tilt_deg < 25.0  # the jam's transient (16 deg seen), then level down to the ground
    assert math.degrees(math.acos(min(1.0, so3.quat_to_rot(L.y[STATE.Q])[2, 2]))) < 2.0  # upright there
    assert list(L.ap.ctl.mem[MEM_VA_MODE:MEM_VA_MODE + 3]) == [VA_FREE] * 3  # disarmed: the latch cleared


def test_a_va_jammed_where_it_is_is_detected_once_the_commands_move_it():
    L = _hovering(COM_ACT_FAIL_ACT=0)  # hold, and watch
    L.inject(Fault(FaultKind.VA_JAM, 2))
    L.run_until(lambda: False, 1.0)
    assert not L.ap.fd.latched  # nothing asks it to move: nothing to see
    assert L.cmd(Command.REPOSITION, 3.0, 0.0, math.nan, math.nan)[0] == Result.ACCEPTED
    _detected(L, 3.0)
    assert L.ap.fd.latched == ActuatorFault.VA3_JAM and L.ap.fm.mode == FlightMode.HOLD


def test_healthy_flights_detect_nothing():
    """A takeoff, moves, a yaw, a landing and its touchdown: no mismatch lasts FD_TIME."""
    L = _hovering()
    for target in ((3.0, 0.0, 2.5, math.nan), (3.0, 3.0, 1.5, math.pi / 2), (0.0, 0.0, 3.0, 0.0)):
        assert L.cmd(Command.REPOSITION, *target)[0] == Result.ACCEPTED
        L.run_until(lambda: False, 6.0)
    assert L.cmd(Command.LAND)[0] == Result.ACCEPTED
    assert L.run_until(lambda: not L.ap.fm.armed, 30.0)
    assert not (L.ap.failsafes.active & Failsafe.ACTUATOR)
    assert not any("jammed" in t or "lost" in t for t, _ in L.ap.fm.events), L.ap.fm.events


def test_the_loss_estimate_of_healthy_rotors_with_section_v_model_errors():
    """With the paper's errors (b_F, b_T 3.3 % high) the hover reads a loss of 1 - 1/1.033^2 = 6 %."""
    store = ParamStore(None)
    L = ManagedLoop(model=sitl_vehicle().with_errors(paper_model_errors()), params=store)
    L.step(10)
    L.cmd(Command.ARM)
    L.cmd(Command.TAKEOFF, 2.0)
    assert L.run_until(lambda: L.ap.fm.landed == LandedState.IN_AIR and L.ap.fm.mode == FlightMode.HOLD, 20.0)
    L.run_until(lambda: False, 2.0)
    assert np.all(np.abs(L.ap.fd.loss - (1.0 - 1.0 / 1.033 ** 2)) < 0.02), L.ap.fd.loss
    assert not L.ap.fd.latched


def test_what_the_allocation_flies_on_after_each_detected_fault():
    from autopilot.allocation import VA_LOST
    from autopilot.fault_detect import LOST_FROM, allocation_faults

    nan = math.nan
    cases = [
        (ActuatorFault(0), (nan, nan, nan), [VA_FREE] * 3, [0.0] * 3),
        (ActuatorFault.VA1_JAM | ActuatorFault.ROTOR2_LOSS, (nan, 0.5, nan), [VA_JAMMED, VA_FREE, VA_FREE],
         [0, 0.5, 0]),
        (ActuatorFault.ROTOR3_LOSS, (0.0, 0.0, LOST_FROM), [VA_FREE, VA_FREE, VA_LOST], [0.0] * 3),
        (ActuatorFault.ROTOR1_LOSS, (1.7, 0.0, 0.0), [VA_LOST, VA_FREE, VA_FREE], [0.0] * 3),  # estimates past 1
        (ActuatorFault.ROTOR1_LOSS, (nan, 0.0, 0.0), [VA_LOST, VA_FREE, VA_FREE], [0.0] * 3),  # none: all lost
        (ActuatorFault.VA2_JAM | ActuatorFault.ROTOR2_LOSS, (0.0, 0.95, 0.0), [VA_FREE, VA_LOST, VA_FREE], [0.0] * 3),
    ]
    for latched, loss, modes, share in cases:
        m, s_ = allocation_faults(latched, np.array(loss))
        assert list(m) == modes and list(s_) == pytest.approx(share), latched
