"""Force + attitude on MAVLink (docs/mavlink.md "Force + attitude"): SET_ATTITUDE_TARGET with
thrust_body, the extension pymavlink 2.4.50 cannot encode (sitl/force_setpoint.py frames it), as
the bridge reads it, on the rig of tests/test_bridge_core.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from sitl.force_setpoint import set_attitude_target_force
from tests.test_bridge_core import SYSID, Client, ready, rig, setpoints  # noqa: F401 (fixtures)
from tricopter_common import messages as msg
from tricopter_common import so3

A = mavlink
API = ("127.0.0.1", 40100)
Q_ROLLED = ned.quat_enu_flu_to_ned_frd(np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]))


def test_the_hand_framed_message_is_a_set_attitude_target_with_its_extension():
    mav = A.MAVLink(None, 245, 190)
    frame = set_attitude_target_force(mav, SYSID, Q_ROLLED, (0.1, -0.2, -0.4))
    m = A.MAVLink(None).parse_char(frame)  # pymavlink checks the CRC (its extra does not cover extensions)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and (m.target_system, m.target_component) == (SYSID, 1)
    assert m.type_mask == 0b10_0111 and m.q == pytest.approx(Q_ROLLED)
    assert frame[1] == 51  # the payload: 39 bytes of base fields, 12 of thrust_body


def test_a_force_setpoint_reaches_the_autopilot_in_body_flu(ready):
    c = Client(ready, "api", API)
    c.send_raw(set_attitude_target_force(c.mav, SYSID, Q_ROLLED, (0.1, -0.2, -0.4)))
    sp = setpoints(ready)[-1]
    assert sp["mask"] == msg.SetpointMask.FORCE | msg.SetpointMask.ATTITUDE  # no position: the loop is off
    assert sp["f_b"] == pytest.approx(ned.frd_to_flu((0.1, -0.2, -0.4)), abs=1e-7)  # float32 on the wire
    assert so3.quat_to_rot(sp["q_wb"]) == pytest.approx(so3.quat_to_rot(ned.quat_ned_frd_to_enu_flu(Q_ROLLED)))
    assert c.texts() == []


def test_a_signed_force_setpoint_is_accepted_by_a_signing_bridge():
    from tests.test_bridge_core import Rig

    key = bytes(range(32))
    r = Rig(key=key)
    r.make_ready()
    c = Client(r, "api", API, key=key)
    c.send_raw(set_attitude_target_force(c.mav, SYSID, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -0.4)))
    assert setpoints(r)[-1]["mask"] == msg.SetpointMask.FORCE | msg.SetpointMask.ATTITUDE


@pytest.mark.parametrize(("thrust", "text"), [
    ((0.0, 0.0, -1.5), "force setpoint rejected: thrust_body > 1 or NaN"),
    ((0.0, math.nan, -0.4), "force setpoint rejected: thrust_body > 1 or NaN"),
])
def test_a_bad_thrust_body_is_refused_with_a_reason(ready, thrust, text):
    c = Client(ready, "api", API)
    n = len(setpoints(ready))
    c.send_raw(set_attitude_target_force(c.mav, SYSID, (1.0, 0.0, 0.0, 0.0), thrust))
    assert len(setpoints(ready)) == n and c.texts() == [text]
    assert ready.bridge.counters["setpoint_bad_thrust_body"] == 1


def test_a_force_without_an_attitude_is_refused(ready):
    c = Client(ready, "api", API)
    n = len(setpoints(ready))
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 0b1010_0111, [1.0, 0, 0, 0], 0, 0, 0, 0.5))
    assert len(setpoints(ready)) == n and c.texts() == ["force setpoint rejected: no attitude"]


def test_without_the_extension_a_force_is_refused(ready):
    """A sender whose dialect has no thrust_body but sets the bit (pymavlink 2.4.50's) sends the
    39 bytes of the base fields only; so does an all-zero thrust_body, whose zeros MAVLink 2 trims:
    both are refused rather than read as no force at all (a free fall)."""
    c = Client(ready, "api", API)
    n = len(setpoints(ready))
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 0b0010_0111, [1.0, 0, 0, 0], 0, 0, 0, 0.5))
    ready.wall.t += 1.0  # the same refusal is told at most once a second
    c.send_raw(set_attitude_target_force(c.mav, SYSID, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert len(setpoints(ready)) == n and ready.bridge.counters["setpoint_no_thrust_body"] == 2
    assert c.texts() == ["force setpoint rejected: no thrust_body"] * 2
