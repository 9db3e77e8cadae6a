"""The offboard contract's pure parts (autopilot/modes/offboard.py) and a property test of the flight
manager over random SETPOINT records: each is taken or refused with a reason, none raises, and what
is flown stays finite."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.flight_reference import AttitudeKind
from autopilot.modes import FlightManager, OutputKind
from autopilot.modes import offboard as ob
from autopilot.params import ParamStore
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import REF
from tricopter_common.messages import Command, FlightMode, LandedState, Result
from tricopter_common.messages import SetpointMask as SM
from tricopter_common.params import sitl_vehicle

AIR = make_state(x=(1.0, 2.0, 3.0))
GROUND = make_state(x=(0.0, 0.0, 0.15))


def sp(mask, t: float = 0.0, **fields) -> ob.Setpoint:
    return ob.Setpoint.of_record(msg.setpoint(mask, **fields), t)


@pytest.mark.parametrize(("mask", "fields", "why"), [
    (SM(0), {}, "setpoint sets nothing"),
    (SM.YAW, {}, "a yaw without a position, velocity or acceleration"),
    (SM.POSITION | SM.YAW | SM.YAW_RATE, {}, "both a yaw and a yaw rate"),
    (SM.ATTITUDE | SM.BODY_RATES, {}, "both an attitude and body rates"),
    (SM.ATTITUDE, {"q_wb": (1.0, 0.1, 0.0, 0.0)}, "attitude quaternion norm 1.0050 != 1"),
    (SM.FORCE, {}, "force setpoint without an attitude"),
    (SM.FORCE | SM.ATTITUDE, {"f_b": (0.0, 0.0, 1.5)}, "force outside [-1, 1]"),
    (SM.THRUST, {}, "thrust without an attitude or body rates"),
    (SM.THRUST | SM.ATTITUDE, {"f_b": (0.0, 0.0, 1.2)}, "thrust outside [0, 1]"),
    (SM.POSITION, {"x_w": (math.nan, 0.0, 0.0)}, "non-finite setpoint"),
])
def test_what_cannot_be_flown_is_refused_with_its_reason(mask, fields, why):
    assert ob.check(sp(mask, **fields)) == why


def test_the_pairing_table():
    inp = ob.OffboardInput()
    assert inp.pairing(0.0).flown is ob.Flown.BRAKE and not inp.available(0.0, 1.0)
    inp.take(sp(SM.VELOCITY, 0.0))
    assert inp.pairing(0.1).flown is ob.Flown.PATH
    inp.take(sp(SM.POSITION | SM.YAW, 0.2, yaw_rad=1.0))
    p = inp.pairing(0.3)
    assert p.flown is ob.Flown.POSE and p.attitude.kind is AttitudeKind.TARGET
    assert p.attitude.R_wb == pytest.approx(so3.rot_z(1.0))
    roll = so3.rot_to_quat(so3.rot_x(0.5))
    inp.take(sp(SM.ATTITUDE | SM.THRUST, 0.4, q_wb=roll, f_b=(0, 0, 0.5)))  # thrust ignored: a pose at it
    p = inp.pairing(0.5)
    assert p.flown is ob.Flown.POSE and p.attitude.R_wb == pytest.approx(so3.rot_x(0.5))
    inp.take(sp(SM.BODY_RATES, 0.6, w_b=(0.0, 0.0, 0.3)))  # rates beside a position: the path
    assert inp.pairing(0.65).flown is ob.Flown.PATH
    assert inp.pairing(0.2 + ob.SP_FRESH_S + 0.01).translation is None  # the position is stale
    assert inp.pairing(0.6 + ob.SP_FRESH_S + 0.01).flown is ob.Flown.BRAKE
    inp.take(sp(SM.ATTITUDE | SM.THRUST, 2.0, q_wb=roll, f_b=(0, 0, 0.5)))
    assert inp.pairing(2.1).flown is ob.Flown.FORCE  # no translation: the thrust is flown
    assert ob.body_force(inp.pairing(2.1)) == pytest.approx((0.0, 0.0, 0.5))
    inp.take(sp(SM.ATTITUDE, 2.2))
    assert inp.pairing(2.3).flown is ob.Flown.ATTITUDE
    inp.take(sp(SM.FORCE | SM.ATTITUDE, 2.4, f_b=(0.1, 0, 0.4)))
    inp.take(sp(SM.POSITION, 2.5))
    assert inp.pairing(2.6).flown is ob.Flown.FORCE  # the force has precedence
    assert inp.available(2.5 + 0.99, 1.0) and not inp.available(2.5 + 1.01, 1.0)


def test_what_asks_a_vehicle_on_the_ground_up():
    R = np.eye(3)
    up = [ob.OffboardInput() for _ in range(6)]
    up[0].take(sp(SM.POSITION, x_w=(0, 0, 0.15 + 0.25)))
    up[1].take(sp(SM.VELOCITY, v_w=(0, 0, 0.35)))
    up[2].take(sp(SM.ACCELERATION, a_w=(0, 0, 0.5)))
    up[3].take(sp(SM.ATTITUDE | SM.THRUST, f_b=(0, 0, 0.45)))
    up[4].take(sp(SM.POSITION, x_w=(0, 0, 0.15 + 0.15)))  # 0.15 m above: not enough (PX4: 0.2 m)
    up[5].take(sp(SM.ATTITUDE | SM.THRUST, f_b=(0, 0, 0.35)))  # below the weight
    asks = [ob.asks_up(u.pairing(0.0), 0.15, 0.39, R) for u in up]
    assert asks == [True, True, True, True, False, False]


# --- the flight manager over random setpoints ----------------------------------------------------------
floats = st.floats(-1e3, 1e3, allow_nan=False) | st.sampled_from([0.0, 1.0, -1.0, 1e9, -1e9, math.nan, math.inf])
vec3 = st.tuples(floats, floats, floats)
quat = st.one_of(st.just((1.0, 0.0, 0.0, 0.0)), st.tuples(floats, floats, floats, floats),
                 st.builds(lambda a, b: tuple(so3.rot_to_quat(so3.rot_x(a) @ so3.rot_z(b))),
                           st.floats(-3.2, 3.2), st.floats(-3.2, 3.2)))
records = st.builds(lambda mask, x, q, v, a, f, w, yaw, rate: msg.setpoint(
    mask, x_w=x, q_wb=q, v_w=v, a_w=a, f_b=f, w_b=w, yaw_rad=yaw, yaw_rate_rad_s=rate),
    st.integers(0, 8191), vec3, quat, vec3, vec3, vec3, vec3, floats, floats)


@pytest.fixture(scope="module")
def model():
    return sitl_vehicle()


@pytest.mark.usefixtures("kernels")
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recs=st.lists(records, min_size=1, max_size=6), on_ground=st.booleans())
def test_random_setpoints_are_taken_or_refused_and_what_is_flown_stays_finite(model, recs, on_ground):
    fm = FlightManager(ParamStore(None), 1, 0.15, model=model)
    y = GROUND if on_ground else AIR
    fm.command(Command.ARM, (1.0,) + (math.nan,) * 6, 0.0, y)
    if not on_ground:  # a made-up flight: taken off, in the air, holding
        assert fm.command(Command.TAKEOFF, (2.0,) + (math.nan,) * 6, 0.0, y)[0] == Result.ACCEPTED
        fm.landed, fm.mode = LandedState.IN_AIR, FlightMode.HOLD
    t = 0.0
    for rec in recs:
        n = fm.rejected_setpoints
        why = fm.setpoint(rec, t, y)
        assert isinstance(why, str)
        assert (fm.rejected_setpoints == n + 1) == bool(why)
        if fm.mode != FlightMode.OFFBOARD:
            r, text = fm.command(Command.SET_MODE, (float(FlightMode.OFFBOARD),) + (math.nan,) * 6, t, y)
            assert r == Result.ACCEPTED or text  # refused with a reason
        for _ in range(5):
            t += 0.02
            out = fm.update(t, y)
            assert out.kind in (OutputKind.HOLD, OutputKind.FLY)
            if out.kind is OutputKind.FLY:
                assert np.all(np.isfinite(out.ref))
                assert abs(np.linalg.norm(out.ref[REF.Q]) - 1.0) < 1e-6
