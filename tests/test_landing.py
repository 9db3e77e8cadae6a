"""A landing's touchdown in the loop of the whole autopilot core (sitl/managed_loop.py), on the
SITL vehicle with its ground contact: the land detector (autopilot/modes/land_detector.py LND_CONTACT_M) idles
the rotors at the contact, so the VAs stay upright and the vehicle stays where it touched down."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.params import ParamStore
from sitl.managed_loop import ManagedLoop
from tricopter_common import so3
from tricopter_common.faults import Sensor
from tricopter_common.layout import STATE, va_q
from tricopter_common.messages import Command, FlightMode, LandedState, Result

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py


def test_a_touchdown_keeps_the_vas_upright_and_the_vehicle_where_it_touched_down():
    L = ManagedLoop(params=ParamStore(None))
    L.ap.sensors = frozenset({int(Sensor.VISION)})
    L.step(10)
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED and L.cmd(Command.TAKEOFF, 2.0)[0] == Result.ACCEPTED
    assert L.run_until(lambda: L.ap.fm.landed == LandedState.IN_AIR and L.ap.fm.mode == FlightMode.HOLD, 20.0)
    assert L.cmd(Command.LAND)[0] == Result.ACCEPTED
    worst_deg, xy_low, t_low = 0.0, None, None
    for _ in range(3000):  # 10 ms each: at most 30 s of simulated time
        L.step(10)
        y = L.y
        if y[STATE.X][2] - L.z0 < 0.1:  # the last 10 cm and the ground
            xy_low = y[STATE.X][:2].copy() if xy_low is None else xy_low
            t_low = L.t if t_low is None else t_low
            # each VA's rotor axis in the base frame, against the base's e3
            worst_deg = max(worst_deg, *(math.degrees(math.acos(np.clip(so3.quat_to_rot(y[va_q(i)])[2, 2], -1, 1)))
                                         for i in range(3)))
        if not L.ap.fm.armed:
            break
    texts = [t for t, _ in L.ap.fm.events]
    assert not L.ap.fm.armed and texts[-2:] == ["ground contact: rotors to idle", "landed: disarmed"], texts
    # without the detector the descent, aimed 0.5 m below the ground, pushed on: every VA flipped (178 deg)
    assert worst_deg < 10.0
    assert np.linalg.norm(L.y[STATE.X][:2] - xy_low) < 0.01  # no sliding on the ground
    assert L.t - t_low < 1.2 + L.ap.fm.p["LND_DET_T"]  # 10 cm at 0.5 m/s, the contact, LND_DET_T at rest
