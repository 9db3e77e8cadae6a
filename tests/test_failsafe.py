"""The failsafe table (autopilot/failsafe.py) and its actions in the flight manager, without processes."""

from __future__ import annotations

import math

import pytest

from autopilot.failsafe import (
    BATTERY_ACT,
    GEOFENCE_ACT,
    OBL_RC_ACT,
    RCL_ACT,
    RCL_EXCEPT_BITS,
    RULES,
    Action,
    Decision,
    Failsafe,
    FailsafeMonitor,
    Situation,
    escalates,
)
from autopilot.params import ParameterError, ParamStore
from tricopter_common.messages import FlightMode

FLYING = dict(armed=True, in_air=True)


def situation(mode=FlightMode.HOLD, armed=True, in_air=True, sticks_at_arming=False, **ages) -> Situation:
    return Situation(armed, in_air, mode, {Failsafe[k.upper()]: v for k, v in ages.items()}, sticks_at_arming)


@pytest.fixture
def params():
    return ParamStore(None)


def test_every_rule_names_real_parameters(params):
    for r in RULES:
        assert r.timeout_param in params.values
        assert (r.action_param in params.values) != (r.action is not None)
        if r.action_of is not None:  # PX4's values: each one the parameter accepts has an action
            assert set(r.action_of) == set(params.spec(r.action_param).choices), r.failsafe
        assert isinstance(r.can_fire(situation(), params), bool)  # (situation, params) now
    # every failsafe is an age's rule, the battery's level table, or the geofence's breach table
    assert {r.failsafe for r in RULES} | {Failsafe.BATTERY, Failsafe.GEOFENCE} == set(Failsafe)
    for level, acts in BATTERY_ACT.items():
        assert set(acts) == set(range(int(params.spec("COM_LOW_BAT_ACT").hi) + 1)), level
    assert set(GEOFENCE_ACT) == set(params.spec("GF_ACTION").choices) - {0}  # 0: nothing is checked


@pytest.mark.parametrize("name, timeout_param, mode", [
    ("offboard_loss", "COM_OF_LOSS_T", FlightMode.OFFBOARD),
    ("datalink_loss", "COM_DL_LOSS_T", FlightMode.MISSION),
    ("state_loss", "COM_STATE_TO", FlightMode.HOLD),
    ("estimator", "COM_EKF_TO", FlightMode.OFFBOARD),
    ("sticks_loss", "COM_RC_LOSS_T", FlightMode.POSCTL),
])
def test_fires_once_after_the_timeout_then_rearms_when_fresh(params, name, timeout_param, mode):
    mon = FailsafeMonitor(params)
    f = Failsafe[name.upper()]
    timeout = params[timeout_param]

    def s(age: float) -> Situation:
        return situation(mode, sticks_at_arming=True, **{name: age})
    fired, _ = mon.update(s(timeout * 0.99))
    assert fired == [] and not mon.active
    fired, _ = mon.update(s(timeout * 1.01))
    assert [d.failsafe for d in fired] == [f] and f in mon.active
    fired, _ = mon.update(s(timeout * 5))
    assert fired == [] and f in mon.active  # once, and active while quiet
    fired, cleared = mon.update(s(0.0))
    assert fired == [] and cleared == f and not mon.active
    fired, _ = mon.update(s(timeout * 2))
    assert [d.failsafe for d in fired] == [f]  # re-armed


def test_actions_come_from_the_parameters(params):
    for value, action in ((0, Action.HOLD), (1, Action.LAND), (2, Action.RETURN)):
        params.set("COM_DL_ACT", value)
        fired, _ = FailsafeMonitor(params).update(situation(FlightMode.OFFBOARD, datalink_loss=99.0))
        assert [(d.failsafe, d.action) for d in fired] == [(Failsafe.DATALINK_LOSS, action)]
    # COM_OBL_RC_ACT (PX4's name and values; it replaced COM_OBL_ACT 0 hold, 1 land, 2 return)
    assert params["COM_OBL_RC_ACT"] == 0  # PX4's default: position mode
    for value, action in ((0, Action.POSCTL), (1, Action.ALTCTL), (3, Action.RETURN), (4, Action.LAND),
                          (5, Action.HOLD), (7, Action.DISARM)):
        params.set("COM_OBL_RC_ACT", value)
        fired, _ = FailsafeMonitor(params).update(situation(FlightMode.OFFBOARD, offboard_loss=99.0))
        assert [(d.failsafe, d.action) for d in fired] == [(Failsafe.OFFBOARD_LOSS, action)]
        assert OBL_RC_ACT[value] == action
    for value in (2, 6):  # PX4's stabilized and terminate: none here
        with pytest.raises(ParameterError):
            params.set("COM_OBL_RC_ACT", value)
    assert params["COM_OBL_RC_ACT"] == 7  # a refused value leaves the old one
    fired, _ = FailsafeMonitor(params).update(situation(state_loss=99.0))
    assert fired[0].action == Action.DISARM and "plant state lost" in fired[0].text


@pytest.mark.parametrize("value, action", [(0, Action.HOLD), (1, Action.LAND), (2, Action.RETURN),
                                           (3, Action.DISARM)])
def test_the_estimator_failsafe_takes_com_ekf_act_and_says_the_estimate_is_unaided(params, value, action):
    params.set("COM_EKF_ACT", value)
    fired, _ = FailsafeMonitor(params).update(situation(FlightMode.MISSION, estimator=0.75))
    assert [(d.failsafe, d.action) for d in fired] == [(Failsafe.ESTIMATOR, action)]
    assert fired[0].text == f"estimate unaided (0.75 s): {action.name.lower()}"


def test_the_estimator_failsafe_defaults_to_land_after_half_a_second(params):
    assert params["COM_EKF_TO"] == 0.5 and Action(int(params["COM_EKF_ACT"])) == Action.LAND
    assert not FailsafeMonitor(params).update(situation(estimator=0.49))[0]
    assert FailsafeMonitor(params).update(situation(estimator=0.51))[0][0].action == Action.LAND


def test_an_input_never_heard_cannot_fire(params):
    mon = FailsafeMonitor(params)
    fired, _ = mon.update(situation(FlightMode.OFFBOARD, sticks_at_arming=True, offboard_loss=None,
                                    datalink_loss=None, state_loss=None, estimator=None, sticks_loss=None))
    assert fired == [] and not mon.active


def test_when_each_can_fire(params):
    # offboard loss only in OFFBOARD; data-link loss only armed and in the air; state loss always
    for mode in FlightMode:
        fired, _ = FailsafeMonitor(params).update(situation(mode, offboard_loss=99.0))
        assert bool(fired) == (mode == FlightMode.OFFBOARD)
    for armed, in_air in ((False, False), (True, False), (True, True)):
        fired, _ = FailsafeMonitor(params).update(situation(armed=armed, in_air=in_air, datalink_loss=99.0))
        assert bool(fired) == (armed and in_air)
        fired, _ = FailsafeMonitor(params).update(situation(armed=armed, in_air=in_air, estimator=99.0))
        assert bool(fired) == (armed and in_air)
        fired, _ = FailsafeMonitor(params).update(situation(armed=armed, in_air=in_air, state_loss=99.0))
        assert len(fired) == 1
        fired, _ = FailsafeMonitor(params).update(situation(FlightMode.POSCTL, armed, in_air, True, sticks_loss=99.0))
        assert bool(fired) == (armed and in_air)


def test_the_sticks_loss_fires_as_px4s_rc_loss(params):
    """NAV_RCL_ACT (PX4's values, default 2 return) after COM_RC_LOSS_T, in the air, only if sticks
    were present at arming, and not in a mode COM_RCL_EXCEPT excepts (1 mission, 2 auto, 4 offboard)."""
    assert params["NAV_RCL_ACT"] == 2 and params["COM_RC_LOSS_T"] == 0.5

    def fired(mode=FlightMode.POSCTL, at_arming=True, age=0.51) -> list[tuple[Failsafe, Action]]:
        got, _ = FailsafeMonitor(params).update(situation(mode, sticks_at_arming=at_arming, sticks_loss=age))
        return [(d.failsafe, d.action) for d in got]
    assert fired() == [(Failsafe.STICKS_LOSS, Action.RETURN)]
    assert fired(age=0.49) == [] and fired(at_arming=False) == []
    for value, action in RCL_ACT.items():
        params.set("NAV_RCL_ACT", value)
        assert fired(FlightMode.ALTCTL) == [(Failsafe.STICKS_LOSS, action)]
    for bit in (1, 2, 4):
        params.set("COM_RCL_EXCEPT", bit)
        for mode in FlightMode:
            excepted = bool(RCL_EXCEPT_BITS.get(mode, 0) & bit)
            assert (fired(mode) == []) == excepted, (bit, mode)
    params.set("COM_RCL_EXCEPT", 0)
    assert fired(FlightMode.OFFBOARD) != [] and fired(FlightMode.MISSION) != []


def test_landing_clears_the_datalink_failsafe_and_a_new_flight_fires_it_again(params):
    mon = FailsafeMonitor(params)
    assert mon.update(situation(datalink_loss=99.0))[0]
    _, cleared = mon.update(situation(FlightMode.IDLE, armed=False, in_air=False, datalink_loss=120.0))
    assert cleared == Failsafe.DATALINK_LOSS
    assert mon.update(situation(datalink_loss=130.0))[0]


def test_wall_and_simulated_rules_are_evaluated_apart(params):
    mon = FailsafeMonitor(params)
    s = situation(FlightMode.OFFBOARD, offboard_loss=99.0, state_loss=99.0)
    fired, _ = mon.update(s, wall_clock=True)
    assert [d.failsafe for d in fired] == [Failsafe.STATE_LOSS]
    fired, _ = mon.update(s, wall_clock=False)
    assert [d.failsafe for d in fired] == [Failsafe.OFFBOARD_LOSS]


def test_actions_only_escalate():
    assert escalates(Action.RETURN, FlightMode.MISSION, True)
    assert escalates(Action.LAND, FlightMode.RETURN, True)
    assert not escalates(Action.RETURN, FlightMode.LAND, True)  # a landing is not sent home
    assert not escalates(Action.HOLD, FlightMode.HOLD, True)
    assert escalates(Action.DISARM, FlightMode.LAND, True)
    assert not escalates(Action.DISARM, FlightMode.IDLE, False)
    # the position and altitude fallbacks rank as a hold: taken from offboard, not over a return or a landing
    for fallback in (Action.POSCTL, Action.ALTCTL):
        assert escalates(fallback, FlightMode.OFFBOARD, True)
        assert not escalates(fallback, FlightMode.RETURN, True) and not escalates(fallback, FlightMode.LAND, True)


@pytest.mark.usefixtures("kernels")
@pytest.mark.parametrize("action, mode", [(Action.HOLD, FlightMode.HOLD), (Action.LAND, FlightMode.LAND),
                                          (Action.RETURN, FlightMode.RETURN)])
def test_the_flight_manager_takes_the_action(params, action, mode):
    from autopilot.modes import FlightManager
    from plant.state import make_state

    fm = FlightManager(params, 1, 0.15)
    y = make_state(x=(3.0, 0.0, 2.0))
    fm.command(1, (1.0,) + (math.nan,) * 6, 0.0, y)  # force-arm in the air
    fm.command(3, (2.0,) + (math.nan,) * 6, 0.0, y)  # take off ...
    fm.mode = FlightMode.MISSION if action != Action.HOLD else FlightMode.OFFBOARD
    fm.apply_failsafe(Decision(Failsafe.DATALINK_LOSS, action, 12.0, "GCS link lost (12.00 s): x"))
    assert fm.mode == mode and fm.armed
    assert any("failsafe: GCS link lost" in e for e, _ in fm.events)


@pytest.mark.usefixtures("kernels")
@pytest.mark.parametrize("action, mode", [(Action.POSCTL, FlightMode.POSCTL), (Action.ALTCTL, FlightMode.ALTCTL)])
def test_the_position_and_altitude_fallbacks_need_the_sticks_else_hold(action, mode):
    """PX4's: an offboard loss's position (or altitude) mode fallback holds when there are no sticks;
    with fresh sticks it is taken (a failsafe's fallback needs no STICKS guard)."""
    from autopilot.modes import FlightManager
    from plant.state import make_state
    from tricopter_common import messages as msg

    y = make_state(x=(3.0, 0.0, 2.0))
    d = Decision(Failsafe.OFFBOARD_LOSS, action, 1.01, f"offboard lost (1.01 s): {action.name.lower()}")
    for with_sticks, expected in ((False, FlightMode.HOLD), (True, mode)):
        fm = FlightManager(ParamStore(None), 1, 0.15)
        fm.command(1, (1.0,) + (math.nan,) * 6, 0.0, y)  # force-arm in the air
        fm.command(3, (2.0,) + (math.nan,) * 6, 0.0, y)  # take off ...
        fm.mode = FlightMode.OFFBOARD
        if with_sticks:
            assert fm.on_sticks(msg.new(msg.Kind.MANUAL), 0.0) == ""
        fm.apply_failsafe(d)
        assert fm.mode == expected and fm.armed, with_sticks
        assert any(e.startswith("failsafe: offboard lost") for e, _ in fm.events)
        fm.update(0.01, y)
        assert fm.mode == expected
