"""The flight manager's transition table, unit-tested on made-up states (no plant, no processes).

The closed-loop flights of the modes are in tests/test_mission.py and the process tests.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.failsafe import Failsafe, FailsafeMonitor, Situation
from autopilot.mission import MissionItem, Vehicle
from autopilot.modes import (
    ACTIONS,
    COMMAND_TRIGGERS,
    FAILSAFE_TRIGGERS,
    GUARD_CHECKS,
    LND_CONTACT_M,
    LND_CONTACT_SLOW,
    MODE_TRIGGERS,
    TRANSITION_OF,
    TRANSITIONS,
    Act,
    FlightManager,
    Guard,
    OutputKind,
    Trigger,
)
from autopilot.modes.land_detector import LIFTOFF_CLEAR_M
from autopilot.params import ParamStore
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import REF
from tricopter_common.messages import Command, FlightMode, LandedState, MissionAction, Result, Severity
from tricopter_common.messages import SetpointMask as SM
from tricopter_common.params import sitl_vehicle

REST = 0.15  # base CM height when landed [m]
GROUND = make_state(x=(0.0, 0.0, REST))
AIR = make_state(x=(1.0, 2.0, 3.0))
ROOT = Path(__file__).resolve().parents[1]
V = sitl_vehicle()
NO_STICKS = "no sticks (MANUAL_CONTROL within COM_RC_LOSS_T)"
NO_SETPOINT = "offboard refused: no setpoint within COM_OF_LOSS_T (send one first)"


def p7(*p: float) -> tuple[float, ...]:
    return tuple(float(v) for v in p) + (math.nan,) * (7 - len(p))


def sticks(throttle: float = 0.0) -> object:
    """A MANUAL record (PX4's normalisation), from link 0, sender 1; the other sticks centred."""
    rec = msg.new(msg.Kind.MANUAL)
    rec["throttle"], rec["sender"] = throttle, 1
    return rec


# --- the table itself (no kernels) -------------------------------------------------------------------
def test_one_row_per_trigger_and_a_check_for_every_guard():
    assert {r.trigger for r in TRANSITIONS} == set(Trigger) and len(TRANSITIONS) == len(Trigger)
    assert set(GUARD_CHECKS) == set(Guard) - {Guard.SOURCE}
    # no member is another's alias (equal values): ACTIONS and GUARD_CHECKS would give both one method
    for vocabulary in (Trigger, Guard, Act):
        aliases = [name for name, m in vocabulary.__members__.items() if m.name != name]
        assert aliases == [], f"{vocabulary.__name__}: {aliases} alias other members"
    assert all(ACTIONS[a].__name__ == "_" + a.name.lower() for a in Act)
    for r in TRANSITIONS:  # a row restricted to some modes says so by checking its source
        assert (Guard.SOURCE in r.guards) == (r.sources != frozenset(FlightMode)), r.trigger
    fired = set(COMMAND_TRIGGERS.values()) | set(MODE_TRIGGERS.values()) | set(FAILSAFE_TRIGGERS.values())
    events = {Trigger.TAKEOFF_DONE, Trigger.HOME_REACHED, Trigger.TOUCHDOWN, Trigger.IDLE_TIMEOUT}
    assert fired | events == set(Trigger)


def test_set_mode_reaches_each_mode_it_names():
    for mode, trigger in MODE_TRIGGERS.items():
        assert TRANSITION_OF[trigger].target == mode
    assert FlightMode.TRAJECTORY not in MODE_TRIGGERS  # entered only at start


def test_the_modes_selectable_disarmed_and_arming_that_keeps_the_mode():
    """PX4's: a mode change is allowed while disarmed. HOLD, OFFBOARD, POSCTL and ALTCTL are taken
    from any mode with no ARMED guard (their input guards ask only when armed); arming keeps the
    mode (no target) and checks it may be armed in."""
    for trigger in (Trigger.HOLD, Trigger.OFFBOARD, Trigger.POSCTL, Trigger.ALTCTL):
        row = TRANSITION_OF[trigger]
        assert row.sources == frozenset(FlightMode) and Guard.ARMED not in row.guards, trigger
    arm = TRANSITION_OF[Trigger.ARM]
    assert arm.target is None and arm.guards[-1] is Guard.MODE_ARMABLE
    assert TRANSITION_OF[Trigger.OFFBOARD].guards == (Guard.OFFBOARD_SIGNAL,)
    for trigger in (Trigger.LAND, Trigger.RETURN, Trigger.REPOSITION, Trigger.ORBIT, Trigger.FOLLOW):
        assert TRANSITION_OF[trigger].guards[0] is Guard.ARMED, trigger


def test_mission_py_does_not_import_modes_py():
    code = "import sys, autopilot.mission; sys.exit('autopilot.modes' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
    tree = ast.parse((ROOT / "autopilot" / "mission.py").read_text())  # nor later, inside a function
    imported = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    imported += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert "autopilot.modes" not in imported


def test_the_runner_uses_only_the_public_interface():
    tree = ast.parse((ROOT / "autopilot" / "mission.py").read_text())
    private = [n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
               and n.value.id == "fm" and n.attr.startswith("_")]
    assert private == []
    fm = FlightManager(ParamStore(None), 1, REST)
    members = [k for k in vars(Vehicle) if not k.startswith("_")]
    assert "go_to" in members and [k for k in members if not hasattr(fm, k)] == []


# --- refusals and transitions (the reference planner's kernels) ---------------------------------------------
@pytest.fixture
def fm(kernels) -> FlightManager:  # noqa: ARG001  (requested for its side effect: the kernels loaded)
    return FlightManager(ParamStore(None), 1, REST)


def armed_in(fm: FlightManager, mode: FlightMode) -> FlightManager:
    """Force-armed in the air, taken off, and put in ``mode``."""
    fm.command(Command.ARM, p7(1), 0.0, AIR)
    assert fm.command(Command.TAKEOFF, p7(2.0), 0.0, AIR) == (Result.ACCEPTED, "")
    fm.mode, fm.landed = mode, LandedState.IN_AIR
    return fm


def test_disarmed_on_the_ground(fm):
    cases = [((Command.TAKEOFF,), Result.TEMPORARILY_REJECTED, "takeoff refused: not armed"),
             ((Command.LAND,), Result.TEMPORARILY_REJECTED, "land refused: not armed"),
             ((Command.RETURN,), Result.TEMPORARILY_REJECTED, "return refused: not armed"),
             ((Command.REPOSITION, 1.0, 0.0, 2.0), Result.TEMPORARILY_REJECTED, "reposition refused: not armed"),
             ((Command.ORBIT, 2.0), Result.TEMPORARILY_REJECTED, "orbit refused: not armed"),
             ((Command.SET_MODE, FlightMode.FOLLOW), Result.TEMPORARILY_REJECTED, "follow refused: not armed"),
             ((Command.MISSION_START,), Result.DENIED, "mission refused: no mission uploaded"),  # before armed
             ((Command.SET_MODE, FlightMode.TRAJECTORY), Result.UNSUPPORTED, "mode TRAJECTORY not supported"),
             ((Command.SET_MODE, FlightMode.IDLE), Result.ACCEPTED, ""),  # there already
             ((Command.SET_MODE, 42), Result.UNSUPPORTED, "unknown mode 42"),
             ((Command.DISARM,), Result.ACCEPTED, "already disarmed"),
             ((Command.PARAM_GET,), Result.UNSUPPORTED, "PARAM_GET is not a flight command")]
    for (c, *p), result, text in cases:
        assert fm.command(c, p7(*p), 0.0, GROUND) == (result, text), c
        assert fm.mode == FlightMode.IDLE and not fm.armed
    # PX4's (changed on purpose): any mode change is allowed while disarmed; HOLD, and OFFBOARD with
    # no setpoint, POSCTL and ALTCTL with no sticks, as their input is asked for only armed
    for mode in (FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.HOLD):
        assert fm.command(Command.SET_MODE, p7(mode), 0.0, GROUND) == (Result.ACCEPTED, ""), mode
        assert fm.mode == mode and not fm.armed
        out = fm.update(0.01, GROUND)
        assert out.kind is OutputKind.HOLD and out.spin_rad_s == 0.0  # disarmed: the rotors stopped
    # and the rows that need the vehicle armed (and airborne) still refuse from there
    assert fm.command(Command.LAND, p7(), 0.0, GROUND) == (Result.TEMPORARILY_REJECTED, "land refused: not armed")
    assert fm.command(Command.SET_MODE, p7(FlightMode.RETURN), 0.0, GROUND) == (Result.TEMPORARILY_REJECTED,
                                                                              "return refused: not armed")
    assert fm.mode == FlightMode.HOLD and not fm.armed


def test_arming_checks(fm):
    tilted = make_state(x=(0.0, 0.0, REST), R_wb=so3.rot_x(math.pi / 2))
    assert fm.command(Command.ARM, p7(0), 0.0, AIR) == (Result.DENIED, "arming refused: not on the ground")
    assert fm.command(Command.ARM, p7(0), 0.0, tilted) == (Result.DENIED,
                                                           "arming refused: tilted 90 deg > ARM_TILT_MAX")
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.armed and fm.events[-1][0] == "armed"
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "already armed")


def test_armed_on_the_ground(fm):
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    airborne_only = [(Command.LAND,), (Command.RETURN,), (Command.REPOSITION, 1.0, 0.0, 2.0), (Command.ORBIT, 2.0),
                     (Command.SET_MODE, FlightMode.FOLLOW)]
    for c, *p in airborne_only:
        r, text = fm.command(c, p7(*p), 0.0, GROUND)
        assert r == Result.TEMPORARILY_REJECTED and text.endswith(" refused: on the ground: take off first"), text
    # armed, OFFBOARD needs a setpoint and POSCTL, ALTCTL the sticks (not "take off first" any more: PX4's
    # modes may be entered on the ground, where they idle)
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.0, GROUND) == (Result.TEMPORARILY_REJECTED,
                                                                                NO_SETPOINT)
    assert fm.command(Command.SET_MODE, p7(FlightMode.POSCTL), 0.0, GROUND) == (
        Result.TEMPORARILY_REJECTED, "position mode refused: " + NO_STICKS)
    assert fm.command(Command.SET_MODE, p7(FlightMode.ALTCTL), 0.0, GROUND) == (
        Result.TEMPORARILY_REJECTED, "altitude mode refused: " + NO_STICKS)
    assert fm.mode == FlightMode.IDLE
    assert fm.command(Command.TAKEOFF, p7(150), 0.0, GROUND) == (Result.DENIED, "takeoff refused: height 150 m > 100 m")
    # HOLD is PX4's, taken on the ground too: the rotors idle there, it never lifts off
    assert fm.command(Command.SET_MODE, p7(FlightMode.HOLD), 0.0, GROUND) == (Result.ACCEPTED, "")
    for k in range(1, 4):
        out = fm.update(0.01 * k, GROUND)
        assert out.kind is OutputKind.HOLD and out.spin_rad_s == fm.p["IDLE_SPIN"]  # spin sign +1 here
        assert fm.mode == FlightMode.HOLD and fm.landed == LandedState.ON_GROUND
    for c, *p in airborne_only[1:]:  # (LAND: test_land_from_hold_on_the_ground_is_refused)
        r, text = fm.command(c, p7(*p), 0.03, GROUND)
        assert r == Result.TEMPORARILY_REJECTED and text.endswith(" refused: on the ground: take off first"), text
    assert fm.command(Command.TAKEOFF, p7(), 0.03, GROUND) == (Result.ACCEPTED, "")  # TKO_HEIGHT, from HOLD
    assert fm.mode == FlightMode.TAKEOFF and fm.landed == LandedState.TAKEOFF
    assert fm.events[-1][0] == "takeoff to 2.00 m" and fm.ref.target[0][2] == pytest.approx(REST + 2.0)


def test_in_the_air(fm):
    armed_in(fm, FlightMode.HOLD)
    cases = [((Command.TAKEOFF,), Result.TEMPORARILY_REJECTED, "takeoff refused: already flying"),
             ((Command.SET_MODE, FlightMode.IDLE), Result.DENIED, "use land or disarm"),
             # PX4's availability: a setpoint within COM_OF_LOSS_T (there is no stream rule any more)
             ((Command.SET_MODE, FlightMode.OFFBOARD), Result.TEMPORARILY_REJECTED, NO_SETPOINT),
             ((Command.SET_MODE, FlightMode.POSCTL), Result.TEMPORARILY_REJECTED,
              "position mode refused: " + NO_STICKS),
             ((Command.REPOSITION, 5000.0, 0.0, 2.0), Result.DENIED,
              "reposition refused: 5000 m from home > SP_POS_MAX"),
             ((Command.DISARM,), Result.DENIED, "disarm refused: in the air (use force to kill)"),
             ((Command.SET_MODE, FlightMode.HOLD), Result.ACCEPTED, "")]  # there already
    for (c, *p), result, text in cases:
        assert fm.command(c, p7(*p), 0.1, AIR) == (result, text), c
        assert fm.mode == FlightMode.HOLD and fm.armed
    assert fm.command(Command.REPOSITION, p7(4.0, math.nan, 5.0), 0.1, AIR) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.HOLD and fm.ref.target[0].tolist() == pytest.approx([4.0, 2.0, 5.0])
    assert fm.command(Command.RETURN, p7(), 0.2, AIR) == (Result.ACCEPTED, "") and fm.mode == FlightMode.RETURN
    assert fm.command(Command.LAND, p7(), 0.3, AIR) == (Result.ACCEPTED, "") and fm.mode == FlightMode.LAND
    assert fm.landed == LandedState.LANDING and [e for e, _ in fm.events[-3:]] == ["reposition", "returning home",
                                                                                     "landing"]
    assert fm.command(Command.DISARM, p7(1), 0.4, AIR) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.IDLE and not fm.armed and fm.events[-1][0] == "disarmed (forced)"


def test_mission_start_guards_in_order(fm):
    items = [MissionItem(MissionAction.WAYPOINT, (1.0, 0.0, 2.0)), MissionItem(MissionAction.WAYPOINT, (0.0, 0.0, 2.0))]
    for seq, it in enumerate(items):
        assert fm.mission.store.stage(1, seq, len(items), it) == ""
    assert fm.command(Command.MISSION_SET, p7(1, 2), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.MISSION_START, p7(5), 0.0, GROUND) == (Result.TEMPORARILY_REJECTED,
                                                                     "mission refused: not armed")
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    assert fm.command(Command.MISSION_START, p7(5), 0.0, GROUND) == (Result.DENIED,
                                                                     "mission refused: item 5 outside 0..1")
    assert fm.command(Command.MISSION_START, p7(1, 0), 0.0, GROUND) == (Result.DENIED,
                                                                        "mission refused: last item 0 outside 1..1")
    assert fm.mode == FlightMode.IDLE and fm.mission.current == 0  # a refused start changes nothing
    assert fm.command(Command.SET_MODE, p7(FlightMode.MISSION), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.MISSION and fm.events[-1][0].startswith("mission: item")
    assert fm.command(Command.MISSION_START, p7(), 0.0, GROUND) == (Result.ACCEPTED, "")  # flying it already


def test_idle_timeout_disarms(fm):
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    assert fm.update(9.9, GROUND).kind is OutputKind.HOLD and fm.armed
    fm.update(10.1, GROUND)  # COM_DISARM_PRFLT (PX4's name and 10 s default)
    assert not fm.armed and fm.events[-1][0] == "auto-disarmed: 10 s on the ground without takeoff"


@pytest.mark.parametrize("cmd, p", [(Command.LAND, ()), (Command.RETURN, ()), (Command.REPOSITION, (1.0, 0.0, 2.0)),
                                    (Command.SET_MODE, (FlightMode.HOLD,)), (Command.MISSION_START, (1,))])
def test_a_command_right_after_a_mission_start_on_the_ground_does_not_crash(fm, cmd, p):
    """Between a mission started on the ground and the next update there is no reference yet."""
    items = [MissionItem(MissionAction.WAYPOINT, (1.0, 0.0, 2.0)), MissionItem(MissionAction.WAYPOINT, (0.0, 0.0, 2.0))]
    for seq, it in enumerate(items):
        assert fm.mission.store.stage(1, seq, len(items), it) == ""
    assert fm.command(Command.MISSION_SET, p7(1, 2), 0.0, GROUND) == (Result.ACCEPTED, "")
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    assert fm.command(Command.MISSION_START, p7(), 0.0, GROUND) == (Result.ACCEPTED, "")
    r, text = fm.command(cmd, p7(*p), 0.0, GROUND)
    assert r in (Result.ACCEPTED, Result.DENIED, Result.TEMPORARILY_REJECTED), text
    for k in range(1, 50):  # and it flies on from there
        out = fm.update(0.001 * k, GROUND)
        assert out.kind in (OutputKind.HOLD, OutputKind.FLY)


def test_the_land_detector_measures_the_lowest_foot_on_any_attitude():
    """Level, the lowest foot's height is the base's above its rest height; on any attitude it is
    the lowest of the feet rotated into the world (the base on its edge, on two rotors)."""
    import numpy as np

    from tricopter_common.layout import STATE
    from tricopter_common.params import GroundContact

    c = GroundContact()
    f = FlightManager(ParamStore(None), 1, c.rest_height_m, feet_b=c.feet_b)
    feet = np.array(c.feet_b, dtype=float)
    f._y = make_state(x=(0.0, 0.0, c.rest_height_m + 0.3))
    assert f.foot_height() == pytest.approx(0.3, abs=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = rng.normal(size=4)
        y = make_state(x=(0.0, 0.0, 0.4))
        y[STATE.Q] = q / np.linalg.norm(q)
        f._y = y
        R = so3.quat_to_rot(y[STATE.Q])
        lowest = 0.4 + float((feet @ R.T)[:, 2].min())  # world height of the lowest foot (ground at 0)
        assert f.foot_height() == pytest.approx(lowest, abs=1e-12)


def test_a_return_that_reaches_home_is_landing(fm):
    """RETURN's landing reports LANDING (EXTENDED_SYS_STATE), from the period it starts: it was IN_AIR
    to the touchdown, and the two-rotor landing, which leans only while LANDING, came down on its back."""
    armed_in(fm, FlightMode.HOLD)
    assert fm.command(Command.RETURN, p7(), 0.0, AIR) == (Result.ACCEPTED, "")
    t, y = 0.0, AIR
    for _ in range(6000):  # the vehicle on its reference: it reaches home
        t += 0.01
        y = make_state(x=tuple(float(c) for c in fm.ref.sample(t)[REF.X]))
        fm.update(t, y)
        if fm.mode != FlightMode.RETURN:
            break
    assert fm.mode == FlightMode.LAND and fm.landed == LandedState.LANDING
    fm.update(t + 0.01, y)
    assert fm.landed == LandedState.LANDING


def test_a_landing_given_up_in_the_air_is_in_air_again(fm):
    """LAND, then HOLD half-way down (MAVProxy's `mode` while descending): EXTENDED_SYS_STATE says IN_AIR
    again from the hold's first period, not LANDING for ever."""
    armed_in(fm, FlightMode.HOLD)
    assert fm.command(Command.LAND, p7(), 0.0, AIR) == (Result.ACCEPTED, "")
    fm.update(0.01, AIR)
    assert fm.landed == LandedState.LANDING
    assert fm.command(Command.SET_MODE, p7(float(FlightMode.HOLD)), 0.02, AIR) == (Result.ACCEPTED, "")
    fm.update(0.03, AIR)
    assert fm.mode == FlightMode.HOLD and fm.landed == LandedState.IN_AIR


def test_the_land_detector_idles_the_rotors_at_ground_contact_then_disarms(fm):
    """PX4's ground contact: in the descent, the base within LND_CONTACT_M of its rest height and
    no longer descending at the landing speed: the rotors go to idle, the VAs upright (a 'hold'),
    instead of the position loop pushing on into the ground; LND_DET_T at rest disarms."""
    armed_in(fm, FlightMode.HOLD)
    assert fm.command(Command.LAND, p7(), 0.0, AIR) == (Result.ACCEPTED, "")
    t = 0.0
    for _ in range(2000):  # level first (the reference settles), then the descent starts
        t += 0.01
        assert fm.update(t, AIR).kind is OutputKind.FLY
        if fm._landing_descent:
            break
    assert fm._landing_descent
    near = make_state(x=(1.0, 2.0, REST + 0.6 * LND_CONTACT_M), v=(0.0, 0.0, -0.5))  # still descending at 0.5 m/s
    for _ in range(5):
        t += 0.01
        assert fm.update(t, near).kind is OutputKind.FLY
    stopped = make_state(x=(1.0, 2.0, REST + 0.2 * LND_CONTACT_M), v=(0.0, 0.0, -0.5 * LND_CONTACT_SLOW * 0.5))
    t += 0.01
    out = fm.update(t, stopped)
    assert out.kind is OutputKind.HOLD and out.spin_rad_s == fm.p["IDLE_SPIN"]  # spin sign +1 here
    assert fm.events[-1][0] == "ground contact: rotors to idle" and fm.armed and fm.mode == FlightMode.LAND
    rest = make_state(x=(1.0, 2.0, REST))
    for _ in range(int(fm.p["LND_DET_T"] / 0.01) + 5):  # at rest for LND_DET_T: the touchdown
        t += 0.01
        out = fm.update(t, rest)
        assert out.kind is OutputKind.HOLD
        if not fm.armed:
            break
    assert not fm.armed and fm.mode == FlightMode.IDLE and fm.landed == LandedState.ON_GROUND
    assert fm.events[-1][0] == "landed: disarmed"
    # a new landing starts without contact
    armed_in(fm, FlightMode.HOLD)
    fm.command(Command.LAND, p7(), t, AIR)
    assert fm.update(t + 0.01, AIR).kind is OutputKind.FLY


# --- PX4's mode changes on the ground: offboard, the sticks, auto-disarm, DO_CHANGE_SPEED --------------
def on_ref(fm: FlightManager, t: float):
    """A made-up state on the reference at t (position and velocity; level)."""
    r = fm.ref.sample(t)
    return make_state(x=tuple(float(c) for c in r[REF.X]), v=tuple(float(c) for c in r[REF.V]))


def test_offboard_is_selectable_disarmed_and_armed_in_with_a_setpoint(fm):
    """PX4's: OFFBOARD may be selected disarmed with no setpoint; arming in it (MODE_ARMABLE) asks for
    a valid setpoint within COM_OF_LOSS_T, and keeps the mode."""
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.OFFBOARD and not fm.armed
    refused = (Result.DENIED, "arming refused: no offboard setpoint within COM_OF_LOSS_T")
    assert fm.command(Command.ARM, p7(0), 0.1, GROUND) == refused and not fm.armed
    assert fm.setpoint(msg.setpoint(SM.POSITION, x_w=(0.0, 0.0, REST)), 0.2, GROUND) == ""
    assert fm.command(Command.ARM, p7(0), 0.3, GROUND) == (Result.ACCEPTED, "")
    assert fm.armed and fm.mode == FlightMode.OFFBOARD  # the row's target is None: the mode stays
    assert fm.command(Command.DISARM, p7(0), 0.4, GROUND) == (Result.ACCEPTED, "") and fm.mode == FlightMode.IDLE
    # COM_OF_LOSS_T after the last setpoint offboard is no longer available: no arming in it, but forced
    loss = fm.p["COM_OF_LOSS_T"]
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.5, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.ARM, p7(0), 0.2 + loss + 0.01, GROUND) == refused
    assert fm.command(Command.ARM, p7(1), 0.2 + loss + 0.01, GROUND) == (Result.ACCEPTED, "")
    assert fm.armed and fm.mode == FlightMode.OFFBOARD
    # the modes PX4 does not arm in (mode_req_prevent_arming)
    for mode in (FlightMode.LAND, FlightMode.RETURN, FlightMode.ORBIT, FlightMode.FOLLOW):
        f = FlightManager(ParamStore(None), 1, REST)
        f.mode = mode
        assert f.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.DENIED, f"arming refused: not in {mode.name}")


@pytest.mark.usefixtures("kernels")
@pytest.mark.parametrize("mask, below, above", [
    # PX4's takeoff triggers (FlightTask::_checkTakeoff): a position 0.2 m above the CM, a climb faster
    # than 0.3 m/s, an upward acceleration of more than 0.3 m/s^2, a force beating the weight
    (SM.POSITION, {"x_w": (0.0, 0.0, REST + 0.15)}, {"x_w": (0.0, 0.0, REST + 0.25)}),
    (SM.VELOCITY, {"v_w": (0.0, 0.0, 0.25)}, {"v_w": (0.0, 0.0, 0.35)}),
    (SM.ACCELERATION, {"a_w": (0.0, 0.0, 0.25)}, {"a_w": (0.0, 0.0, 0.35)}),
    (SM.FORCE | SM.ATTITUDE, {"f_b": (0.0, 0.0, 0.95)}, {"f_b": (0.0, 0.0, 1.05)}),  # x the weight's fraction
], ids=["position", "velocity", "acceleration", "force"])
def test_offboard_on_the_ground_idles_until_a_setpoint_asks_up_then_lifts_off_level(mask, below, above):
    fm = FlightManager(ParamStore(None), -1, REST, model=V)
    if mask & SM.FORCE:  # the weight as a fraction of full thrust (3 b_F MOT_W_MAX^2)
        w = V.m_total * V.g / (3 * V.b_F * fm.p["MOT_W_MAX"] ** 2)
        below, above = ({"f_b": tuple(c * w for c in d["f_b"])} for d in (below, above))
    low, high = msg.setpoint(mask, **below), msg.setpoint(mask, **above)
    tilted = make_state(x=(0.0, 0.0, REST), R_wb=so3.rot_z(0.7) @ so3.rot_x(0.1))  # on the ground, on a slope
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.0, tilted) == (Result.ACCEPTED, "")
    assert fm.setpoint(low, 0.0, tilted) == ""
    assert fm.command(Command.ARM, p7(0), 0.0, tilted) == (Result.ACCEPTED, "")
    t = 0.0
    for _ in range(30):  # armed in OFFBOARD on the ground: the rotors idle (spin sign -1 here)
        t += 0.01
        assert fm.setpoint(low, t, tilted) == ""
        out = fm.update(t, tilted)
        assert out.kind is OutputKind.HOLD and out.spin_rad_s == -fm.p["IDLE_SPIN"]
        assert fm.landed == LandedState.ON_GROUND and fm.mode == FlightMode.OFFBOARD
    t += 0.01
    assert fm.setpoint(high, t, tilted) == ""
    assert fm.landed == LandedState.ON_GROUND  # only kept: flown from the next update on
    t += 0.01
    out = fm.update(t, tilted)
    assert out.kind is OutputKind.FLY and fm.landed == LandedState.TAKEOFF and fm.events[-1][0] == "lift-off"
    # level until the lowest foot is LIFTOFF_CLEAR_M up, keeping the heading (whatever the setpoint's attitude)
    level = so3.rot_to_quat(so3.rot_z(0.7))
    assert fm.ref.target[1] == pytest.approx(so3.rot_z(0.7), abs=1e-9)
    for h, landed in ((LIFTOFF_CLEAR_M - 0.1, LandedState.TAKEOFF), (LIFTOFF_CLEAR_M + 0.1, LandedState.IN_AIR)):
        t += 0.01
        assert fm.setpoint(high, t, tilted) == ""
        y = make_state(x=(0.0, 0.0, REST + h), R_wb=so3.rot_z(0.7))
        out = fm.update(t, y)
        assert out.kind is OutputKind.FLY and fm.landed == landed, h
    assert fm.armed and fm.mode == FlightMode.OFFBOARD and abs(abs(float(level @ out.ref[REF.Q])) - 1) < 0.05


def test_offboard_availability_is_the_last_valid_setpoint_younger_than_com_of_loss_t(fm):
    """PX4's offboardCheck: one valid setpoint younger than COM_OF_LOSS_T is enough (no stream, no
    rate); that is longer than a setpoint stays fresh (flown, SP_FRESH_S)."""
    armed_in(fm, FlightMode.HOLD)
    fm.p.set("COM_OF_LOSS_T", 3.0)
    assert fm.setpoint_age(0.1) is None
    assert fm.setpoint(msg.setpoint(SM.POSITION, x_w=(1.0, 2.0, 3.5)), 0.1, AIR) == ""
    assert fm.setpoint_age(3.1) == pytest.approx(3.0)
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 3.15, AIR) == (Result.TEMPORARILY_REJECTED,
                                                                              NO_SETPOINT)
    assert fm.mode == FlightMode.HOLD
    assert fm.setpoint(msg.setpoint(SM.POSITION, x_w=(1.0, 2.0, 3.5)), 3.2, AIR) == ""
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 6.15, AIR) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.OFFBOARD
    # 2.95 s old: available, but stale (older than SP_FRESH_S): the vehicle brakes and holds, not flown to it
    out = fm.update(6.16, AIR)
    assert out.kind is OutputKind.FLY and fm.ref.target[0] != pytest.approx((1.0, 2.0, 3.5), abs=0.1)


def test_a_refused_setpoint_does_not_make_offboard_available(fm):
    """A refusal is counted every time; its status text is told at most once per simulated second
    per reason; it neither counts as the last setpoint nor changes the reference."""
    armed_in(fm, FlightMode.HOLD)
    target = fm.ref.target[0].copy()
    far = msg.setpoint(SM.POSITION, x_w=(5000.0, 0.0, 3.0))
    nan = msg.setpoint(SM.POSITION, x_w=(math.nan, 0.0, 3.0))
    far_why, nan_why = "outside the envelope: 5000 m from home > SP_POS_MAX", "non-finite setpoint"
    for k in range(5):
        assert fm.setpoint(far, 0.1 + 0.1 * k, AIR) == far_why
    assert fm.setpoint(nan, 0.6, AIR) == nan_why  # another reason: told at once
    assert fm.setpoint(far, 1.05, AIR) == far_why  # 0.95 s after the first told: counted only
    assert fm.setpoint(far, 1.1, AIR) == far_why  # a second on: told again
    told = [e for e in fm.events if e[0].startswith("setpoint rejected: ")]
    assert told == [("setpoint rejected: " + far_why, Severity.WARNING), ("setpoint rejected: " + nan_why,
                                                                         Severity.WARNING),
                    ("setpoint rejected: " + far_why, Severity.WARNING)]
    assert fm.rejected_setpoints == 8 and fm.setpoint_age(1.1) is None
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 1.1, AIR) == (Result.TEMPORARILY_REJECTED,
                                                                             NO_SETPOINT)
    fm.update(1.2, AIR)
    assert fm.mode == FlightMode.HOLD and fm.ref.target[0] == pytest.approx(target)


def test_position_mode_needs_the_sticks_only_armed(fm):
    """PX4's: POSCTL (and ALTCTL) may be selected disarmed with no sticks; arming in it asks for fresh
    sticks, the throttle not above centre; armed, switching to it asks for fresh sticks."""
    assert fm.command(Command.SET_MODE, p7(FlightMode.POSCTL), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.POSCTL and not fm.armed
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.DENIED, "arming refused: " + NO_STICKS)
    assert fm.on_sticks(sticks(throttle=0.5), 0.1) == ""
    assert fm.command(Command.ARM, p7(0), 0.1, GROUND) == (Result.DENIED, "arming refused: throttle above centre")
    assert fm.on_sticks(sticks(), 0.2) == ""
    assert fm.command(Command.ARM, p7(0), 0.2, GROUND) == (Result.ACCEPTED, "") and fm.mode == FlightMode.POSCTL
    out = fm.update(0.21, GROUND)  # centred: it idles on the ground
    assert out.kind is OutputKind.HOLD and out.spin_rad_s == fm.p["IDLE_SPIN"]
    # armed in the air: refused without sticks, accepted with them
    f = armed_in(FlightManager(ParamStore(None), 1, REST), FlightMode.HOLD)
    rc_loss = f.p["COM_RC_LOSS_T"]
    for mode, name in ((FlightMode.POSCTL, "position mode"), (FlightMode.ALTCTL, "altitude mode")):
        assert f.command(Command.SET_MODE, p7(mode), 0.1, AIR) == (Result.TEMPORARILY_REJECTED,
                                                                 f"{name} refused: {NO_STICKS}")
        assert f.mode == FlightMode.HOLD
    assert f.on_sticks(sticks(), 0.2) == ""
    assert f.command(Command.SET_MODE, p7(FlightMode.POSCTL), 0.2 + rc_loss, AIR) == (Result.ACCEPTED, "")
    assert f.mode == FlightMode.POSCTL
    assert f.command(Command.SET_MODE, p7(FlightMode.HOLD), 0.3 + rc_loss, AIR) == (Result.ACCEPTED, "")
    assert f.command(Command.SET_MODE, p7(FlightMode.ALTCTL), 0.3 + rc_loss, AIR) == (
        Result.TEMPORARILY_REJECTED, f"altitude mode refused: {NO_STICKS}")  # stale again


def test_auto_disarm_com_disarm_prflt_without_a_takeoff(fm):
    """PX4's COM_DISARM_PRFLT: armed on the ground in a ground mode (HOLD here), never flown."""
    fm.p.set("COM_DISARM_PRFLT", 3.0)
    assert fm.command(Command.SET_MODE, p7(FlightMode.HOLD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "")
    out = fm.update(2.9, GROUND)
    assert out.kind is OutputKind.HOLD and out.spin_rad_s == fm.p["IDLE_SPIN"] and fm.armed
    out = fm.update(3.1, GROUND)
    assert out.kind is OutputKind.HOLD and out.spin_rad_s == 0.0
    assert not fm.armed and fm.mode == FlightMode.IDLE
    assert fm.events[-1] == ("auto-disarmed: 3 s on the ground without takeoff", Severity.NOTICE)
    # < 0: never
    fm.p.set("COM_DISARM_PRFLT", -1.0)
    assert fm.command(Command.ARM, p7(0), 4.0, GROUND) == (Result.ACCEPTED, "")
    for t in (10.0, 20.0, 30.0):
        assert fm.update(t, GROUND).spin_rad_s == fm.p["IDLE_SPIN"] and fm.armed


@pytest.mark.usefixtures("kernels")
def test_auto_disarm_com_disarm_land_after_a_landing_in_a_ground_mode():
    """PX4's COM_DISARM_LAND: a flight in OFFBOARD that comes down onto the ground: ground contact
    (rotors to idle), landed after LND_DET_T at rest, disarmed COM_DISARM_LAND later (not
    COM_DISARM_PRFLT: it has flown)."""
    fm = FlightManager(ParamStore(None), 1, REST)
    fm.p.set("COM_DISARM_PRFLT", 20.0)
    up, down = msg.setpoint(SM.POSITION, x_w=(0.0, 0.0, REST + 1.0)), msg.setpoint(SM.POSITION, x_w=(0.0, 0.0, REST))
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.setpoint(up, 0.0, GROUND) == ""
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "")
    t, y = 0.01, GROUND
    fm.update(t, y)
    assert fm.landed == LandedState.TAKEOFF
    for _ in range(1000):  # the vehicle on its reference: up, clear of the ground
        t += 0.01
        y = on_ref(fm, t)
        fm.setpoint(up, t, y)
        fm.update(t, y)
        if fm.landed == LandedState.IN_AIR:
            break
    assert fm.landed == LandedState.IN_AIR
    for _ in range(1000):  # then down onto the ground
        t += 0.01
        y = on_ref(fm, t)
        fm.setpoint(down, t, y)
        out = fm.update(t, y)
        if fm.landed == LandedState.LANDING:
            break
    assert fm.landed == LandedState.LANDING and fm.events[-1][0] == "ground contact: rotors to idle"
    assert out.kind is OutputKind.HOLD and out.spin_rad_s == fm.p["IDLE_SPIN"]
    landed_t = None
    for _ in range(500):  # at rest: landed after LND_DET_T, disarmed COM_DISARM_LAND after that
        t += 0.01
        fm.setpoint(down, t, GROUND)
        fm.update(t, GROUND)
        if landed_t is None and fm.landed == LandedState.ON_GROUND:
            landed_t = t
            assert fm.events[-1][0] == "landed" and fm.armed
        if not fm.armed:
            break
    assert landed_t is not None and not fm.armed and fm.mode == FlightMode.IDLE
    assert t - landed_t == pytest.approx(fm.p["COM_DISARM_LAND"], abs=0.02)
    assert fm.events[-1] == ("auto-disarmed: 2 s on the ground after landing", Severity.NOTICE)


def test_change_speed_sets_the_auto_modes_cruise_speed(fm):
    """MAV_CMD_DO_CHANGE_SPEED (Command.CHANGE_SPEED, p1 the speed): the auto modes' speed from their
    next target, within REF_V_MAX; <= 0 or NaN: MPC_XY_CRUISE again."""
    fm.p.set("REF_V_MAX", 10.0)
    assert fm.cruise() == fm.p["MPC_XY_CRUISE"] == 5.0
    armed_in(fm, FlightMode.HOLD)
    assert fm.command(Command.CHANGE_SPEED, p7(1, 1.5), 0.1, AIR) == (Result.ACCEPTED, "")
    assert fm.cruise() == 1.5 and fm.events[-1][0] == "speed 1.5 m/s"
    assert fm.command(Command.REPOSITION, p7(4.0, 2.0, 3.0), 0.1, AIR) == (Result.ACCEPTED, "")
    assert fm.ref.limits.v_max_m_s == 1.5  # the reposition flies at it
    assert fm.command(Command.CHANGE_SPEED, p7(1, 50.0), 0.2, AIR) == (Result.ACCEPTED, "") and fm.cruise() == 10.0
    for default in (0.0, -1.0, math.nan):
        assert fm.command(Command.CHANGE_SPEED, p7(1, default), 0.3, AIR) == (Result.ACCEPTED, "")
        assert fm.cruise() == 5.0, default


def test_land_from_hold_on_the_ground_is_refused(fm):
    """LAND needs the vehicle armed and airborne (as RETURN, REPOSITION, ORBIT, FOLLOW do)."""
    assert fm.command(Command.SET_MODE, p7(FlightMode.HOLD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.LAND, p7(), 0.1, GROUND) == (Result.TEMPORARILY_REJECTED,
                                                           "land refused: on the ground: take off first")


def test_a_mode_selected_disarmed_goes_back_to_idle_and_armed_idle_is_refused(fm):
    assert fm.command(Command.SET_MODE, p7(FlightMode.OFFBOARD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.SET_MODE, p7(FlightMode.IDLE), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.mode == FlightMode.IDLE
    assert fm.command(Command.SET_MODE, p7(FlightMode.HOLD), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.ARM, p7(0), 0.0, GROUND) == (Result.ACCEPTED, "")
    assert fm.command(Command.SET_MODE, p7(FlightMode.IDLE), 0.0, GROUND) == (Result.DENIED, "use land or disarm")


def test_the_offboard_loss_failsafe_needs_the_vehicle_armed(fm):
    mon = FailsafeMonitor(fm.p)
    ages = {Failsafe.OFFBOARD_LOSS: 5.0}
    assert mon.update(Situation(False, False, FlightMode.OFFBOARD, ages)) == ([], Failsafe(0))
    fired, _ = mon.update(Situation(True, False, FlightMode.OFFBOARD, ages))
    assert [d.failsafe for d in fired] == [Failsafe.OFFBOARD_LOSS]


def test_sticks_from_a_second_source_are_ignored_as_com_rc_in_mode_3_says(fm):
    rec = msg.new(msg.Kind.MANUAL)
    rec["link"], rec["sender"] = 0, 255
    assert fm.on_sticks(rec, 0.0) == ""
    rec["sender"] = 245
    assert "another source" in fm.on_sticks(rec, 0.1)
    assert fm.sticks.last.source == (0, 255)
    fm.p.set("COM_RC_IN_MODE", 1)  # MAVLink, any sender
    assert fm.on_sticks(rec, 0.2) == "" and fm.sticks.last.source == (0, 245)
    fm.p.set("COM_RC_IN_MODE", 4)  # off
    assert "ignored" in fm.on_sticks(rec, 0.3) and fm.sticks.last.t == 0.2
