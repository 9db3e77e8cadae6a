"""Failure injection end to end (vehicle 127, the real processes on the indoor sensors, a pymavlink
client on UDP): MAV_CMD_INJECT_FAILURE is DENIED while SYS_FAILURE_EN is 0; then a vision dropout, a
jammed gimbal and a lost rotor are each injected in a hover, detected, reported (STATUSTEXT,
SYS_STATUS, the mode) and acted on (COM_EKF_ACT / COM_ACT_FAIL_ACT: land)."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient
from tests.procs import Proc
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition

A = mavlink
VID = 127
TGT = VID + 1
HOME_ALT = HomePosition().alt_m
MOTOR_OUTPUTS = A.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
SENSORS = ["--sensors", "indoor"]  # the launcher's default


def _bits(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


def inject(c: DevClient, unit: int, ftype: int, instance: int) -> int:
    return c.command(TGT, A.MAV_CMD_INJECT_FAILURE, unit, ftype, instance, 0, 0, 0, 0).result


def hover(c: DevClient) -> None:
    ack = c.command(TGT, A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, (ack, c.texts()[-8:])
    ack = c.command(TGT, A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + 2.0)
    assert ack.result == A.MAV_RESULT_ACCEPTED
    assert c.recv("HEARTBEAT", 90, cond=lambda m: m.custom_mode == custom_mode(FlightMode.HOLD)) is not None
    c.drain()


def landed_and_disarmed(c: DevClient, timeout_s: float = 90.0) -> None:
    hb = c.recv("HEARTBEAT", timeout_s, cond=lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, c.texts()[-8:]


@pytest.fixture
def vehicle(tmp_path):
    ps = [Proc("ap", "autopilot.process", ["--vehicle-id", str(VID), *SENSORS], tmp_path),
          Proc("pl", "plant.process", ["--vehicle-id", str(VID), "--speed", "0", *SENSORS], tmp_path),
          Proc("br", "gcs_bridge.process", ["--vehicle-id", str(VID)], tmp_path)]
    c = DevClient(14540 + VID)
    try:
        hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.system_status != A.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        yield c, ps
    finally:
        c.close()
        for p in ps:
            p.stop()
            assert not p.alive()


def test_injected_failures_are_gated_detected_reported_and_acted_on(vehicle):
    c, ps = vehicle
    # the gate: off by default (PX4's SYS_FAILURE_EN)
    assert inject(c, A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 1) == A.MAV_RESULT_DENIED
    assert c.text("SYS_FAILURE_EN", 5) is not None
    c.send(c.mav.param_set_encode(TGT, 1, b"SYS_FAILURE_EN", _bits(1), A.MAV_PARAM_TYPE_INT32))
    assert c.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "SYS_FAILURE_EN" and m.param_value == _bits(1))
    assert inject(c, A.FAILURE_UNIT_SYSTEM_BATTERY, A.FAILURE_TYPE_SLOW, 0) == A.MAV_RESULT_UNSUPPORTED  # only OFF
    assert inject(c, A.FAILURE_UNIT_SENSOR_GPS, A.FAILURE_TYPE_OFF, 0) == A.MAV_RESULT_UNSUPPORTED  # indoors

    # a vision dropout: the estimator loses its aiding, the estimator failsafe lands (COM_EKF_ACT 1)
    hover(c)
    assert inject(c, A.FAILURE_UNIT_SENSOR_VIO, A.FAILURE_TYPE_OFF, 0) == A.MAV_RESULT_ACCEPTED
    assert c.text("failsafe: estimate unaided", 30) is not None, c.texts()[-8:]
    assert c.recv("HEARTBEAT", 10, cond=lambda m: m.custom_mode == custom_mode(FlightMode.LAND)) is not None
    assert inject(c, A.FAILURE_UNIT_SENSOR_VIO, A.FAILURE_TYPE_OK, 0) == A.MAV_RESULT_ACCEPTED  # vision back
    landed_and_disarmed(c)

    # gimbal 1 stuck where it is: seen once the commands move it (a reposition's acceleration), land
    hover(c)
    assert inject(c, A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_STUCK, 1) == A.MAV_RESULT_ACCEPTED
    lat, lon, alt = ned.local_enu_to_global((0.0, 3.0, 2.15), HomePosition())  # 3 m north of home
    ack = c.command(TGT, A.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, float(lat), float(lon), float(alt))
    assert ack.result == A.MAV_RESULT_ACCEPTED
    assert c.text("VA 1 jammed", 30) is not None, c.texts()[-8:]
    assert c.recv("HEARTBEAT", 10, cond=lambda m: m.custom_mode == custom_mode(FlightMode.LAND)) is not None
    # the gimbal freed (FAILURE_TYPE_OK): the landing goes on, to a disarm on the ground
    assert inject(c, A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_OK, 1) == A.MAV_RESULT_ACCEPTED
    landed_and_disarmed(c)

    # rotor 2 loses its thrust: detected, the motor outputs unhealthy, land, disarmed on the ground
    hover(c)
    assert inject(c, A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF, 2) == A.MAV_RESULT_ACCEPTED
    assert c.text("rotor 2 lost", 30) is not None, c.texts()[-8:]
    assert c.text("failsafe: actuator failure", 10) is not None, c.texts()[-8:]
    st = c.recv("SYS_STATUS", 10, cond=lambda m: not m.onboard_control_sensors_health & MOTOR_OUTPUTS)
    assert st is not None and st.onboard_control_sensors_present & MOTOR_OUTPUTS
    assert st.onboard_control_sensors_health & A.MAV_SYS_STATUS_SENSOR_3D_GYRO  # only the motor outputs
    assert c.recv("HEARTBEAT", 10, cond=lambda m: m.custom_mode == custom_mode(FlightMode.LAND)) is not None
    # on two rotors the base flies on its edge, touches down on it and turns onto its feet
    assert c.text("ground contact on the base's edge", 60) is not None, c.texts()[-8:]
    landed_and_disarmed(c)
    att = c.recv("ATTITUDE", 5)
    assert att is not None and max(abs(att.roll), abs(att.pitch)) < math.radians(5.0), att

    # the battery emptied on the ground (FAILURE_UNIT_SYSTEM_BATTERY OFF): reported, and arming refused
    assert inject(c, A.FAILURE_UNIT_SYSTEM_BATTERY, A.FAILURE_TYPE_OFF, 0) == A.MAV_RESULT_ACCEPTED
    st = c.recv("SYS_STATUS", 10, cond=lambda m: 0 <= m.battery_remaining < 5)
    assert st is not None, c.texts()[-8:]
    ack = c.command(TGT, A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result != A.MAV_RESULT_ACCEPTED
    assert c.text("battery low", 5) is not None, c.texts()[-8:]
