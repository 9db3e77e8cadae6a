"""The mode transition table: one row per trigger, its sources, its target, its guards in order.

Every change of mode is a row of :data:`TRANSITIONS`: its :class:`Trigger` (a command, SET_MODE to
a mode, a failsafe or an event of flight), the modes it may be taken from, the mode it ends in
(None: the mode stays, as arming does), its guards (:class:`Guard`) in the order they are checked
(the first that fails answers the command) and its action (:class:`Act`). The flight manager
(autopilot/modes/manager.py) holds the code of each guard and action; this module only the
vocabulary and the rows, so it imports nothing of the manager. docs/sitl.md shows the table
(:func:`transitions_markdown`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from autopilot.failsafe import Action
from tricopter_common.messages import Command, FlightMode, Result

TAKEOFF_MAX_M = 100.0  # the highest takeoff a command may ask for, above home
TAKEOFF_DONE_M = 0.15  # TAKEOFF ends within this of its settled reference
HOME_REACHED_M = 0.3  # RETURN lands within this of home (its settled reference)


class Trigger(enum.Enum):
    """What may change the mode. The value says when it fires, for the docs."""

    ARM = "ARM"
    DISARM = "DISARM"
    TAKEOFF = "TAKEOFF, SET_MODE TAKEOFF"
    LAND = "LAND, SET_MODE LAND; failsafe land"
    RETURN = "RETURN, SET_MODE RETURN; failsafe return; a mission's RETURN item"
    REPOSITION = "REPOSITION"
    HOLD = "SET_MODE HOLD; failsafe hold; a mission changed or an item outside the envelope"
    OFFBOARD = "SET_MODE OFFBOARD"
    POSCTL = "SET_MODE POSCTL; failsafe position mode"
    ALTCTL = "SET_MODE ALTCTL; failsafe altitude mode"
    ORBIT = "ORBIT (MAV_CMD_DO_ORBIT), SET_MODE ORBIT"
    FOLLOW = "SET_MODE FOLLOW"
    MISSION = "MISSION_START, SET_MODE MISSION"
    IDLE = "SET_MODE IDLE"
    TAKEOFF_DONE = f"the takeoff reference settled, the vehicle within {TAKEOFF_DONE_M:g} m of it"
    HOME_REACHED = f"the return reference settled, the vehicle within {HOME_REACHED_M:g} m of it"
    TOUCHDOWN = "at rest on the ground for LND_DET_T in a landing's descent"
    IDLE_TIMEOUT = "armed on the ground, COM_DISARM_PRFLT without a takeoff or COM_DISARM_LAND after a landing"
    FAILSAFE_DISARM = "failsafe disarm (plant state lost; a failsafe's disarm action)"


class Guard(enum.Enum):
    """A condition of a transition, with the result a command gets when it fails (ACCEPTED: there
    is nothing to do). SOURCE is "the mode is one of the row's sources", answered with the row's
    ``not_from``."""

    NOT_YET_ARMED = ("disarmed", Result.ACCEPTED)
    NOT_YET_DISARMED = ("armed", Result.ACCEPTED)
    PRE_ARM = ("unless forced: state finite, on the ground, tilt <= ARM_TILT_MAX", Result.DENIED)
    MODE_ARMABLE = ("unless forced: a mode to arm in (not LAND, RETURN, ORBIT, FOLLOW), with its input: "
                    "OFFBOARD a setpoint within COM_OF_LOSS_T, POSCTL and ALTCTL the sticks, throttle "
                    "not above centre", Result.DENIED)
    DISARM_SAFE = ("unless forced: on the ground", Result.DENIED)
    ARMED = ("armed", Result.TEMPORARILY_REJECTED)
    SOURCE = ("a source mode", Result.TEMPORARILY_REJECTED)
    AIRBORNE_NOW = ("in the air (the land detector)", Result.TEMPORARILY_REJECTED)
    NOT_FLYING = ("not flying (IDLE, or landed state on the ground)", Result.TEMPORARILY_REJECTED)
    TAKEOFF_HEIGHT = (f"height <= {TAKEOFF_MAX_M:g} m", Result.DENIED)
    IN_ENVELOPE = ("target within SP_POS_MAX, SP_ALT_MIN", Result.DENIED)
    TARGET_FEASIBLE = ("the target pose held, and flown to at REF_A_MAX, with FEAS_MARGIN", Result.DENIED)
    CLIMB_FEASIBLE = ("a level hover held, and a climb at REF_A_MAX, with FEAS_MARGIN", Result.DENIED)
    OFFBOARD_SIGNAL = ("armed: a valid setpoint within COM_OF_LOSS_T", Result.TEMPORARILY_REJECTED)
    STICKS = ("armed, unless a failsafe: the sticks within COM_RC_LOSS_T", Result.TEMPORARILY_REJECTED)
    ORBIT_VALID = ("radius within 1 m and MC_ORBIT_RAD_MAX, centre within SP_POS_MAX, SP_ALT_MIN", Result.DENIED)
    MISSION_LOADED = ("a mission uploaded", Result.DENIED)
    MISSION_ITEMS = ("first and last items in the mission", Result.DENIED)
    DISARMED = ("disarmed (else: use land or disarm)", Result.DENIED)

    def __init__(self, doc: str, result: Result) -> None:
        self.doc = doc
        self.result = result


@enum.unique
class Act(enum.Enum):
    """A transition's action; the value is its description in the docs."""

    ARM = "arm; the auto-disarm timer starts"
    DISARM = "disarm"
    TAKEOFF = "climb at the current x, y to TKO_HEIGHT (or the command's height) above home, level"
    LAND = "level, then descend at LND_SPEED; touchdown disarms"
    RETURN = "fly home at (at least) TKO_HEIGHT, level"
    REPOSITION = "fly to the position (NaN: keep) with the yaw (NaN: keep), at the command's ground speed"
    HOLD = "stop at the reference's stopping distance (on the ground: stay there)"
    OFFBOARD = "follow the offboard setpoints (on the ground: lift off when one asks up)"
    POSCTL = "fly the sticks: velocity, climb rate, yaw rate; hold when centred"
    ALTCTL = "fly the sticks: horizontal acceleration, climb rate, yaw rate; hold the height"
    ORBIT = "circle the centre at the radius and speed (the rest: kept, or PX4's defaults)"
    FOLLOW = "follow the target at FLW_TGT_DST, FLW_TGT_HT, FLW_TGT_FA"
    MISSION = "fly the mission from the first item (from the ground: take off first)"
    IDLE = "nothing (disarmed already)"
    TAKEOFF_DONE = "landed state IN_AIR"
    TOUCHDOWN = "landed state ON_GROUND; disarm"
    IDLE_TIMEOUT = "disarm (the auto-disarm)"
    FAILSAFE_DISARM = "disarm (CRITICAL status text)"


@dataclass(frozen=True)
class Args:
    """What a trigger carries: a command's parameters (messages.Command), a failsafe's text."""

    force: bool = False  # ARM, DISARM
    height_m: float = math.nan  # TAKEOFF (NaN or <= 0: TKO_HEIGHT)
    target: tuple[float, ...] = (math.nan,) * 4  # REPOSITION: x, y, z (world), yaw; NaN: keep
    speed_m_s: float = math.nan  # REPOSITION: the ground speed (NaN or <= 0: the cruise speed)
    first: float = math.nan  # MISSION: the first item (NaN: the current one)
    last: float = math.nan  # MISSION: the last item (NaN: the end)
    orbit: tuple[float, ...] = (math.nan,) * 6  # ORBIT: radius, speed, yaw behaviour, centre x, y, z
    text: str = ""  # a failsafe's status text
    failsafe: bool = False  # taken by a failsafe: the mode's input guards do not apply (PX4's fallbacks)


NO_ARGS = Args()
ANY_MODE = frozenset(FlightMode)
AIRBORNE = ANY_MODE - {FlightMode.IDLE}  # armed in IDLE the vehicle is still on the ground
ON_THE_GROUND = (Result.TEMPORARILY_REJECTED, "on the ground: take off first")  # from IDLE, to an AIRBORNE-only row
# the modes that may be armed in, as PX4's (those with mode_req_prevent_arming may not)
ARMABLE = frozenset({FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.MISSION,
                     FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.TRAJECTORY})
# the modes a vehicle may be in on the ground, armed: the rotors idle until the mode asks up
GROUND_MODES = frozenset({FlightMode.IDLE, FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.POSCTL,
                          FlightMode.ALTCTL})
STICK_MODES = frozenset({FlightMode.POSCTL, FlightMode.ALTCTL})


@dataclass(frozen=True)
class Transition:
    """One row of the mode table: on ``trigger``, from a mode in ``sources``, if every guard holds
    (checked in order), run ``action`` and end in ``target`` (None: the mode stays)."""

    trigger: Trigger
    sources: frozenset[FlightMode]
    target: FlightMode | None
    guards: tuple[Guard, ...]
    action: Act
    refused: str = ""  # how a refusal's text begins ("land refused: ")
    # the answer from a mode not in sources (the events are fired only from their sources)
    not_from: tuple[Result, str] = (Result.TEMPORARILY_REJECTED, "not from this mode")


# (short names, so that each row reads on one line)
_M = FlightMode
_G = Guard
_T = Trigger

TRANSITIONS: tuple[Transition, ...] = (
    # commands (and SET_MODE; the failsafes' actions): refused ones are answered with the first failed guard
    Transition(_T.ARM, ANY_MODE, None, (_G.NOT_YET_ARMED, _G.PRE_ARM, _G.MODE_ARMABLE), Act.ARM, "arming refused: "),
    Transition(_T.DISARM, ANY_MODE, _M.IDLE, (_G.NOT_YET_DISARMED, _G.DISARM_SAFE), Act.DISARM, "disarm refused: "),
    Transition(_T.TAKEOFF, ANY_MODE, _M.TAKEOFF, (_G.ARMED, _G.NOT_FLYING, _G.TAKEOFF_HEIGHT, _G.CLIMB_FEASIBLE),
               Act.TAKEOFF, "takeoff refused: "),
    Transition(_T.LAND, AIRBORNE, _M.LAND, (_G.ARMED, _G.SOURCE, _G.AIRBORNE_NOW), Act.LAND, "land refused: ",
               ON_THE_GROUND),
    Transition(_T.RETURN, AIRBORNE, _M.RETURN, (_G.ARMED, _G.SOURCE, _G.AIRBORNE_NOW), Act.RETURN, "return refused: ",
               ON_THE_GROUND),
    Transition(_T.REPOSITION, AIRBORNE, _M.HOLD, (_G.ARMED, _G.SOURCE, _G.AIRBORNE_NOW, _G.IN_ENVELOPE,
                                                  _G.TARGET_FEASIBLE), Act.REPOSITION, "reposition refused: ",
               ON_THE_GROUND),
    # selectable disarmed (PX4 always allows a mode change while disarmed); on the ground they idle
    Transition(_T.HOLD, ANY_MODE, _M.HOLD, (), Act.HOLD, "hold refused: "),
    Transition(_T.OFFBOARD, ANY_MODE, _M.OFFBOARD, (_G.OFFBOARD_SIGNAL,), Act.OFFBOARD, "offboard refused: "),
    Transition(_T.POSCTL, ANY_MODE, _M.POSCTL, (_G.STICKS,), Act.POSCTL, "position mode refused: "),
    Transition(_T.ALTCTL, ANY_MODE, _M.ALTCTL, (_G.STICKS,), Act.ALTCTL, "altitude mode refused: "),
    Transition(_T.ORBIT, AIRBORNE, _M.ORBIT, (_G.ARMED, _G.SOURCE, _G.AIRBORNE_NOW, _G.ORBIT_VALID), Act.ORBIT,
               "orbit refused: ", ON_THE_GROUND),
    Transition(_T.FOLLOW, AIRBORNE, _M.FOLLOW, (_G.ARMED, _G.SOURCE, _G.AIRBORNE_NOW), Act.FOLLOW,
               "follow refused: ", ON_THE_GROUND),
    Transition(_T.MISSION, ANY_MODE, _M.MISSION, (_G.MISSION_LOADED, _G.ARMED, _G.MISSION_ITEMS, _G.CLIMB_FEASIBLE),
               Act.MISSION, "mission refused: "),
    # SET_MODE IDLE: disarmed, from any mode (a mode selected disarmed); armed it is refused
    Transition(_T.IDLE, ANY_MODE, _M.IDLE, (_G.DISARMED,), Act.IDLE, ""),
    # events of flight
    Transition(_T.TAKEOFF_DONE, frozenset({_M.TAKEOFF}), _M.HOLD, (_G.SOURCE,), Act.TAKEOFF_DONE),
    Transition(_T.HOME_REACHED, frozenset({_M.RETURN}), _M.LAND, (_G.SOURCE,), Act.LAND),
    Transition(_T.TOUCHDOWN, frozenset({_M.LAND, _M.MISSION}), _M.IDLE, (_G.SOURCE,), Act.TOUCHDOWN),
    Transition(_T.IDLE_TIMEOUT, GROUND_MODES, _M.IDLE, (_G.SOURCE,), Act.IDLE_TIMEOUT),
    Transition(_T.FAILSAFE_DISARM, ANY_MODE, _M.IDLE, (), Act.FAILSAFE_DISARM),
)
TRANSITION_OF: dict[Trigger, Transition] = {row.trigger: row for row in TRANSITIONS}
assert len(TRANSITION_OF) == len(TRANSITIONS) == len(Trigger), "one row per trigger"

COMMAND_TRIGGERS: dict[Command, Trigger] = {
    Command.ARM: _T.ARM, Command.DISARM: _T.DISARM, Command.TAKEOFF: _T.TAKEOFF, Command.LAND: _T.LAND,
    Command.RETURN: _T.RETURN, Command.REPOSITION: _T.REPOSITION, Command.MISSION_START: _T.MISSION,
    Command.ORBIT: _T.ORBIT,
}
MODE_TRIGGERS: dict[FlightMode, Trigger] = {  # SET_MODE; TRAJECTORY is not one (UNSUPPORTED)
    _M.IDLE: _T.IDLE, _M.TAKEOFF: _T.TAKEOFF, _M.HOLD: _T.HOLD, _M.OFFBOARD: _T.OFFBOARD, _M.LAND: _T.LAND,
    _M.RETURN: _T.RETURN, _M.MISSION: _T.MISSION, _M.POSCTL: _T.POSCTL, _M.ALTCTL: _T.ALTCTL, _M.ORBIT: _T.ORBIT,
    _M.FOLLOW: _T.FOLLOW,
}
FAILSAFE_TRIGGERS: dict[Action, Trigger] = {
    Action.HOLD: _T.HOLD, Action.LAND: _T.LAND, Action.RETURN: _T.RETURN, Action.DISARM: _T.FAILSAFE_DISARM,
    Action.POSCTL: _T.POSCTL, Action.ALTCTL: _T.ALTCTL,
}


def command_args(c: Command, params: tuple[float, ...]) -> Args:
    """What a flight command's parameters (messages.Command) mean to its trigger."""
    if c in (Command.ARM, Command.DISARM):
        return Args(force=params[0] == 1.0)
    if c == Command.TAKEOFF:
        return Args(height_m=params[0])
    if c == Command.REPOSITION:
        return Args(target=tuple(params[:4]), speed_m_s=params[4] if len(params) > 4 else math.nan)
    if c == Command.MISSION_START:
        return Args(first=params[0], last=params[1])
    if c == Command.ORBIT:
        return Args(orbit=(params[0], params[1], params[2], params[4], params[5], params[6]))
    return NO_ARGS


def _modes(ms: frozenset[FlightMode]) -> str:
    if ms == ANY_MODE:
        return "any"
    if ms == AIRBORNE:
        return "any but IDLE"
    return ", ".join(m.name for m in FlightMode if m in ms) or "none"


def _checks(row: Transition) -> str:
    parts = []
    for g in row.guards:
        if g is Guard.SOURCE:  # the row's own answer, whose text is fixed
            parts.append(f"{g.doc} ({row.not_from[0].name}: {row.refused}{row.not_from[1]})")
        else:
            parts.append(f"{g.doc} ({'else nothing to do' if g.result == Result.ACCEPTED else g.result.name})")
    return "; ".join(parts) or "-"


def transitions_markdown() -> str:
    """:data:`TRANSITIONS` as the markdown table of docs/sitl.md."""
    rows = ["| trigger | fired by | from | to | checks, in order (else the result) | then |",
            "|---|---|---|---|---|---|"]
    rows += [f"| {r.trigger.name} | {r.trigger.value} | {_modes(r.sources)} | "
             f"{r.target.name if r.target is not None else '(stays)'} | {_checks(r)} | {r.action.value} |"
             for r in TRANSITIONS]
    return "\n".join(rows)
