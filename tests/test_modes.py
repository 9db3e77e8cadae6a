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

from autopilot.mission import MissionItem, Vehicle
from autopilot.modes import (
    COMMAND_TRIGGERS,
    FAILSAFE_TRIGGERS,
    GUARD_CHECKS,
    LND_CONTACT_M,
    LND_CONTACT_SLOW,
    MODE_TRIGGERS,
    TRANSITION_OF,
    TRANSITIONS,
    FlightManager,
    Guard,
    Trigger,
)
from autopilot.params import ParamStore
from plant.state import make_state
from tricopter_common import so3
from tricopter_common.messages import Command, FlightMode, LandedState, MissionAction, Result

REST = 0.15  # base CM height when landed [m]
GROUND = make_state(x=(0.0, 0.0, REST))
AIR = make_state(x=(1.0, 2.0, 3.0))
ROOT = Path(__file__).resolve().parents[1]


def p7(*p: float) -> tuple[float, ...]:
    return tuple(float(v) for v in p) + (math.nan,) * (7 - len(p))


# --- the table itself (no kernels) -------------------------------------------------------------------
def test_one_row_per_trigger_and_a_check_for_every_guard():
    assert {r.trigger for r in TRANSITIONS} == set(Trigger) and len(TRANSITIONS) == len(Trigger)
    assert set(GUARD_CHECKS) == set(Guard) - {Guard.SOURCE}
    for r in TRANSITIONS:  # a row restricted to some modes says so by checking its source
        assert (Guard.SOURCE in r.guards) == (r.sources != frozenset(FlightMode)), r.trigger
    fired = set(COMMAND_TRIGGERS.values()) | set(MODE_TRIGGERS.values()) | set(FAILSAFE_TRIGGERS.values())
    events = {Trigger.TAKEOFF_DONE, Trigger.HOME_REACHED, Trigger.TOUCHDOWN, Trigger.IDLE_TIMEOUT}
    assert fired | events == set(Trigger)


def test_set_mode_reaches_each_mode_it_names():
    for mode, trigger in MODE_TRIGGERS.items():
        assert TRANSITION_OF[trigger].target == mode
    assert FlightMode.TRAJECTORY not in MODE_TRIGGERS  # entered only at start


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
def fm(kernels) -> FlightManager:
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
             ((Command.SET_MODE, FlightMode.HOLD), Result.TEMPORARILY_REJECTED, "hold refused: not armed"),
             ((Command.SET_MODE, FlightMode.OFFBOARD), Result.TEMPORARILY_REJECTED, "offboard refused: not armed"),
             ((Command.MISSION_START,), Result.DENIED, "mission refused: no mission uploaded"),  # before armed
             ((Command.SET_MODE, FlightMode.TRAJECTORY), Result.UNSUPPORTED, "mode TRAJECTORY not supported"),
             ((Command.SET_MODE, FlightMode.IDLE), Result.ACCEPTED, ""),  # there already
             ((Command.SET_MODE, 42), Result.UNSUPPORTED, "unknown mode 42"),
             ((Command.DISARM,), Result.ACCEPTED, "already disarmed"),
             ((Command.PARAM_GET,), Result.UNSUPPORTED, "PARAM_GET is not a flight command")]
    for (c, *p), result, text in cases:
        assert fm.command(c, p7(*p), 0.0, GROUND) == (result, text), c
        assert fm.mode == FlightMode.IDLE and not fm.armed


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
    for c, *p in [(Command.LAND,), (Command.RETURN,), (Command.REPOSITION, 1.0, 0.0, 2.0),
                  (Command.SET_MODE, FlightMode.HOLD), (Command.SET_MODE, FlightMode.OFFBOARD)]:
        r, text = fm.command(c, p7(*p), 0.0, GROUND)
        assert r == Result.TEMPORARILY_REJECTED and text.endswith(" refused: on the ground: take off first"), text
    assert fm.command(Command.TAKEOFF, p7(150), 0.0, GROUND) == (Result.DENIED, "takeoff refused: height 150 m > 100 m")
    assert fm.command(Command.TAKEOFF, p7(), 0.0, GROUND) == (Result.ACCEPTED, "")  # TKO_HEIGHT
    assert fm.mode == FlightMode.TAKEOFF and fm.landed == LandedState.TAKEOFF
    assert fm.events[-1][0] == "takeoff to 2.00 m" and fm.ref.target[0][2] == pytest.approx(REST + 2.0)


def test_in_the_air(fm):
    armed_in(fm, FlightMode.HOLD)
    cases = [((Command.TAKEOFF,), Result.TEMPORARILY_REJECTED, "takeoff refused: already flying"),
             ((Command.SET_MODE, FlightMode.IDLE), Result.DENIED, "use land or disarm"),
             ((Command.SET_MODE, FlightMode.OFFBOARD), Result.TEMPORARILY_REJECTED,
              "offboard refused: no setpoint stream (>= 2 Hz for 1 s)"),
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
    assert fm.update(9.9, GROUND).kind == "hold" and fm.armed
    fm.update(10.1, GROUND)
    assert not fm.armed and fm.events[-1][0] == "auto-disarmed: idle 10 s without takeoff"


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
        assert out.kind in ("hold", "fly")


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
    from tricopter_common.layout import REF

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


def test_the_land_detector_idles_the_rotors_at_ground_contact_then_disarms(fm):
    """PX4's ground contact: in the descent, the base within LND_CONTACT_M of its rest height and
    no longer descending at the landing speed: the rotors go to idle, the VAs upright (a 'hold'),
    instead of the position loop pushing on into the ground; LND_DET_T at rest disarms."""
    armed_in(fm, FlightMode.HOLD)
    assert fm.command(Command.LAND, p7(), 0.0, AIR) == (Result.ACCEPTED, "")
    t = 0.0
    for _ in range(2000):  # level first (the reference settles), then the descent starts
        t += 0.01
        assert fm.update(t, AIR).kind == "fly"
        if fm._landing_descent:
            break
    assert fm._landing_descent
    near = make_state(x=(1.0, 2.0, REST + 0.6 * LND_CONTACT_M), v=(0.0, 0.0, -0.5))  # still descending at 0.5 m/s
    for _ in range(5):
        t += 0.01
        assert fm.update(t, near).kind == "fly"
    stopped = make_state(x=(1.0, 2.0, REST + 0.2 * LND_CONTACT_M), v=(0.0, 0.0, -0.5 * LND_CONTACT_SLOW * 0.5))
    t += 0.01
    out = fm.update(t, stopped)
    assert out.kind == "hold" and out.spin_rad_s == fm.p["IDLE_SPIN"]  # spin sign +1 here
    assert fm.events[-1][0] == "ground contact: rotors to idle" and fm.armed and fm.mode == FlightMode.LAND
    rest = make_state(x=(1.0, 2.0, REST))
    for _ in range(int(fm.p["LND_DET_T"] / 0.01) + 5):  # at rest for LND_DET_T: the touchdown
        t += 0.01
        out = fm.update(t, rest)
        assert out.kind == "hold"
        if not fm.armed:
            break
    assert not fm.armed and fm.mode == FlightMode.IDLE and fm.landed == LandedState.ON_GROUND
    assert fm.events[-1][0] == "landed: disarmed"
    # a new landing starts without contact
    armed_in(fm, FlightMode.HOLD)
    fm.command(Command.LAND, p7(), t, AIR)
    assert fm.update(t + 0.01, AIR).kind == "fly"
