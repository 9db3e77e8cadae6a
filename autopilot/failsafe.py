"""The failsafes: what the vehicle does when an input it depends on goes quiet. One table, pure.

| failsafe | input | age measured on | timeout | action | can fire |
|---|---|---|---|---|---|
| STATE_LOSS | plant states | wall clock (no state: no time) | COM_STATE_TO | disarm | always |
| OFFBOARD_LOSS | offboard setpoints | simulated time | COM_OF_LOSS_T | COM_OBL_RC_ACT | in OFFBOARD |
| DATALINK_LOSS | GCS heartbeats (bridge link status) | simulated time | COM_DL_LOSS_T | COM_DL_ACT | in the air |
| ESTIMATOR | aiding samples fused (on sensors) | simulated time | COM_EKF_TO | COM_EKF_ACT | in the air |
| ACTUATOR | commanded motion followed (fault_detect.py) | simulated time | FD_TIME | COM_ACT_FAIL_ACT | in the air |
| STICKS_LOSS | MANUAL_CONTROL | simulated time | COM_RC_LOSS_T | NAV_RCL_ACT | in the air, sticks at arming (*) |

(*) and not in a mode that COM_RCL_EXCEPT excepts.

The battery's failsafe is a level, not an age: BATTERY_ACT maps each warning level the battery
reaches (autopilot/battery.py, which raises each level once in flight) and COM_LOW_BAT_ACT to an
action, as PX4's Failsafe::fromBatteryWarningActParam does:

| level | COM_LOW_BAT_ACT 0 | 1 | 2 | 3 |
|---|---|---|---|---|
| LOW | warn | warn | warn | warn |
| CRITICAL | warn | return | land | return |
| EMERGENCY | warn | return | land | land |

The geofence's failsafe is a breach (autopilot/geofence.py FenceMonitor, on the estimate, at the
stopping point with GF_PREDICT): GEOFENCE_ACT maps GF_ACTION to an action, once per breach, in the
air; it stays active until the vehicle is back inside or disarms.

| GF_ACTION | 0 none | 1 warning | 2 hold | 3 return | 4 terminate | 5 land |
|---|---|---|---|---|---|---|
| action | nothing checked | warn | hold | return | refused (parameter) | land |

The actuator failsafe's input is how long a jammed VA's or a lost rotor's mismatch has lasted;
the detector latches it until the vehicle disarms, so it never clears in the air.

An input that was never heard (no GCS yet) cannot fire. A failsafe fires once, when its input's
age passes the timeout while it can fire; it stays *active* (STATUS ``failsafe`` bits, heartbeat
CRITICAL) while the input is quiet and it still applies, and re-arms when the input is fresh
again. Actions only escalate, as in PX4: a vehicle already landing is not sent home.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from autopilot.params import ParamStore
from tricopter_common.messages import ACTUATOR_FAILSAFE, BATTERY_FAILSAFE, GEOFENCE_FAILSAFE, BatteryWarning, FlightMode


class Action(enum.IntEnum):
    """What a failsafe does. HOLD to DISARM are the values of COM_DL_ACT (HOLD, LAND, RETURN),
    COM_EKF_ACT and COM_ACT_FAIL_ACT; COM_OBL_RC_ACT and NAV_RCL_ACT take PX4's values
    (:data:`OBL_RC_ACT`, :data:`RCL_ACT`)."""

    HOLD = 0
    LAND = 1
    RETURN = 2
    DISARM = 3
    POSCTL = 4  # PX4's "position mode" fallback: with no sticks, a hold
    ALTCTL = 5
    WARN = 6  # a status text only


# PX4's COM_OBL_RC_ACT (0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7
# Disarm): this vehicle has no stabilized mode and does not terminate (autopilot/params.py refuses 2 and 6)
OBL_RC_ACT: dict[int, Action] = {0: Action.POSCTL, 1: Action.ALTCTL, 3: Action.RETURN, 4: Action.LAND,
                                 5: Action.HOLD, 7: Action.DISARM}
# PX4's NAV_RCL_ACT (1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm): no terminate here
RCL_ACT: dict[int, Action] = {1: Action.HOLD, 2: Action.RETURN, 3: Action.LAND, 6: Action.DISARM}
# COM_RCL_EXCEPT's bits (PX4's): the modes where a loss of the sticks is ignored
RCL_EXCEPT_MISSION, RCL_EXCEPT_AUTO, RCL_EXCEPT_OFFBOARD = 1, 2, 4
RCL_EXCEPT_BITS: dict[FlightMode, int] = {
    FlightMode.MISSION: RCL_EXCEPT_MISSION, FlightMode.HOLD: RCL_EXCEPT_AUTO, FlightMode.TAKEOFF: RCL_EXCEPT_AUTO,
    FlightMode.LAND: RCL_EXCEPT_AUTO, FlightMode.RETURN: RCL_EXCEPT_AUTO, FlightMode.FOLLOW: RCL_EXCEPT_AUTO,
    FlightMode.ORBIT: RCL_EXCEPT_AUTO, FlightMode.OFFBOARD: RCL_EXCEPT_OFFBOARD,
}


class Failsafe(enum.IntFlag):
    """The failsafes, as bits of STATUS ``failsafe``."""

    STATE_LOSS = 1
    OFFBOARD_LOSS = 2
    DATALINK_LOSS = 4
    ESTIMATOR = 8  # the estimate unaided: no aiding sample fused (vision rejected, or gone)
    ACTUATOR = ACTUATOR_FAILSAFE  # 16: a VA jammed or a rotor lost (autopilot/fault_detect.py)
    STICKS_LOSS = 32  # the sticks lost in the air (MANUAL_CONTROL quiet for COM_RC_LOSS_T)
    BATTERY = BATTERY_FAILSAFE  # 64: the battery critical or emergency, and its action taken (until disarmed)
    GEOFENCE = GEOFENCE_FAILSAFE  # 128: the geofence breached in flight, its action taken (until back inside)


# How far each action goes; the action of a failsafe is taken only if it goes further than what
# the vehicle is already doing (a failsafe RETURN does not interrupt a landing).
RANK = {Action.WARN: 0, Action.POSCTL: 1, Action.ALTCTL: 1, Action.HOLD: 1, Action.RETURN: 2, Action.LAND: 3,
        Action.DISARM: 4}
MODE_RANK = {FlightMode.HOLD: 1, FlightMode.RETURN: 2, FlightMode.LAND: 3}


@dataclass(frozen=True)
class Situation:
    """What the rules look at: the vehicle's phase and each input's age [s] (None: never heard)."""

    armed: bool
    in_air: bool
    mode: FlightMode
    ages: Mapping[Failsafe, float | None]
    sticks_at_arming: bool = False  # the sticks were present when the vehicle armed (PX4's RC-loss condition)


def _sticks_loss_applies(s: Situation, p: ParamStore) -> bool:
    """PX4: not raised when no sticks were present at arming, nor in a mode COM_RCL_EXCEPT excepts."""
    return (s.armed and s.in_air and s.sticks_at_arming
            and not int(p["COM_RCL_EXCEPT"]) & RCL_EXCEPT_BITS.get(s.mode, 0))


@dataclass(frozen=True)
class Rule:
    failsafe: Failsafe
    what: str  # how the status text names the loss
    timeout_param: str
    action_param: str | None  # the parameter choosing the action; None: `action`
    action: Action | None
    wall_clock: bool  # the age is wall time (else simulated time)
    can_fire: Callable[[Situation, ParamStore], bool]
    action_of: Mapping[int, Action] | None = None  # the parameter's value -> the action (None: Action(value))


RULES: tuple[Rule, ...] = (
    Rule(Failsafe.STATE_LOSS, "plant state lost", "COM_STATE_TO", None, Action.DISARM, True, lambda _s, _p: True),
    Rule(Failsafe.OFFBOARD_LOSS, "offboard lost", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", None, False,
         lambda s, _p: s.armed and s.mode == FlightMode.OFFBOARD, OBL_RC_ACT),
    Rule(Failsafe.DATALINK_LOSS, "GCS link lost", "COM_DL_LOSS_T", "COM_DL_ACT", None, False,
         lambda s, _p: s.armed and s.in_air),
    # the estimator's input is the age of its last fused aiding sample (autopilot/node.py): a run of
    # rejections (the estimate has diverged from vision, or vision jumped) or vision gone; it clears
    # when a sample is fused again, or the estimator resets to vision (RESET_AFTER rejections in a row)
    Rule(Failsafe.ESTIMATOR, "estimate unaided", "COM_EKF_TO", "COM_EKF_ACT", None, False,
         lambda s, _p: s.armed and s.in_air),
    Rule(Failsafe.ACTUATOR, "actuator failure", "FD_TIME", "COM_ACT_FAIL_ACT", None, False,
         lambda s, _p: s.armed and s.in_air),
    Rule(Failsafe.STICKS_LOSS, "manual control lost", "COM_RC_LOSS_T", "NAV_RCL_ACT", None, False,
         _sticks_loss_applies, RCL_ACT),
)


_TIMEOUT = {r.failsafe: r.timeout_param for r in RULES}


@dataclass(frozen=True)
class Decision:
    """A failsafe that has just fired."""

    failsafe: Failsafe
    action: Action
    age_s: float
    text: str


class FailsafeMonitor:
    """Evaluates :data:`RULES` against a :class:`Situation`; knows which failsafes are active."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.active = Failsafe(0)

    def quiet(self, ages: Mapping[Failsafe, float | None]) -> bool:
        """True when nothing is active and every age in ``ages`` is within its timeout: then
        :meth:`update` would neither fire nor clear anything. The 1 kHz path asks this first (the
        full evaluation, with its enum flags and its Situation, costs ~15 us per vehicle)."""
        if self.active:
            return False
        p = self.params
        for f, age in ages.items():  # noqa: SIM110  (per vehicle at 1 kHz: all() over a generator costs twice this)
            if age is not None and age > p[_TIMEOUT[f]]:
                return False
        return True

    def update(self, s: Situation, wall_clock: bool | None = None) -> tuple[list[Decision], Failsafe]:
        """The rules whose input is in ``s.ages`` (only the wall-clock or the simulated-time ones if
        ``wall_clock`` says so): the decisions that fire now, and the failsafes that cleared."""
        fired: list[Decision] = []
        cleared = Failsafe(0)
        for r in RULES:
            if r.failsafe not in s.ages or (wall_clock is not None and r.wall_clock != wall_clock):
                continue
            age = s.ages[r.failsafe]
            lost = age is not None and age > self.params[r.timeout_param] and r.can_fire(s, self.params)
            if lost and not self.active & r.failsafe:
                self.active |= r.failsafe
                act = action_of(r, self.params)
                assert age is not None  # lost implies an age
                fired.append(Decision(r.failsafe, act, age, f"{r.what} ({age:.2f} s): {act.name.lower()}"))
            elif not lost and self.active & r.failsafe:
                self.active &= ~r.failsafe
                cleared |= r.failsafe
        return fired, cleared


# COM_LOW_BAT_ACT's value -> the action at each level (the table in the module's docstring)
BATTERY_ACT: dict[BatteryWarning, dict[int, Action]] = {
    BatteryWarning.LOW: {0: Action.WARN, 1: Action.WARN, 2: Action.WARN, 3: Action.WARN},
    BatteryWarning.CRITICAL: {0: Action.WARN, 1: Action.RETURN, 2: Action.LAND, 3: Action.RETURN},
    BatteryWarning.EMERGENCY: {0: Action.WARN, 1: Action.RETURN, 2: Action.LAND, 3: Action.LAND},
}


def battery_decision(level: BatteryWarning, remaining: float, params: ParamStore) -> Decision:
    """What the battery reaching ``level`` (at ``remaining``, a fraction) makes the vehicle do."""
    act = BATTERY_ACT[level][int(params["COM_LOW_BAT_ACT"])]
    text = f"battery {level.name.lower()}: {100 * remaining:.0f} % left"
    return Decision(Failsafe.BATTERY, act, 0.0, text if act == Action.WARN else f"{text}: {act.name.lower()}")


# GF_ACTION's value (PX4's: 0 none, 1 warning, 2 hold, 3 return, 5 land; 4 terminate is refused) -> the
# action of a breach; 0 checks nothing (autopilot/geofence.py FenceMonitor), so it never gets here
GEOFENCE_ACT: dict[int, Action] = {1: Action.WARN, 2: Action.HOLD, 3: Action.RETURN, 5: Action.LAND}


def geofence_decision(why: str, params: ParamStore) -> Decision:
    """What a geofence breach (``why``: the limits breached) makes the vehicle do (GF_ACTION)."""
    act = GEOFENCE_ACT.get(int(params["GF_ACTION"]), Action.WARN)
    return Decision(Failsafe.GEOFENCE, act, 0.0, why if act == Action.WARN else f"{why}: {act.name.lower()}")


def action_of(r: Rule, params: ParamStore) -> Action:
    """The action a rule takes now (its parameter's value mapped, or its fixed action)."""
    if r.action_param is None:
        assert r.action is not None
        return r.action
    v = int(params[r.action_param])
    return r.action_of[v] if r.action_of is not None else Action(v)


def escalates(action: Action, mode: FlightMode, armed: bool) -> bool:
    """Does taking ``action`` go further than what the vehicle is doing in ``mode``?"""
    if not armed:
        return False  # on the ground, disarmed: nothing to do
    return RANK[action] > MODE_RANK.get(mode, 0)
