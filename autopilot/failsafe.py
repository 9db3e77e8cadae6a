"""The failsafes: what the vehicle does when an input it depends on goes quiet. One table, pure.

| failsafe | input | age measured on | timeout | action | can fire |
|---|---|---|---|---|---|
| STATE_LOSS | plant states | wall clock (no state: no time) | COM_STATE_TO | disarm | always |
| OFFBOARD_LOSS | offboard setpoints | simulated time | COM_OF_LOSS_T | COM_OBL_ACT | in OFFBOARD |
| DATALINK_LOSS | GCS heartbeats (bridge link status) | simulated time | COM_DL_LOSS_T | COM_DL_ACT | in the air |
| ESTIMATOR | aiding samples fused (on sensors) | simulated time | COM_EKF_TO | COM_EKF_ACT | in the air |
| ACTUATOR | commanded motion followed (fault_detect.py) | simulated time | FD_TIME | COM_ACT_FAIL_ACT | in the air |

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
from tricopter_common.messages import ACTUATOR_FAILSAFE, FlightMode


class Action(enum.IntEnum):
    """What a failsafe does; the values of COM_OBL_ACT, COM_DL_ACT (HOLD, LAND, RETURN) and COM_EKF_ACT."""

    HOLD = 0
    LAND = 1
    RETURN = 2
    DISARM = 3


class Failsafe(enum.IntFlag):
    """The failsafes, as bits of STATUS ``failsafe``."""

    STATE_LOSS = 1
    OFFBOARD_LOSS = 2
    DATALINK_LOSS = 4
    ESTIMATOR = 8  # the estimate unaided: no aiding sample fused (vision rejected, or gone)
    ACTUATOR = ACTUATOR_FAILSAFE  # 16: a VA jammed or a rotor lost (autopilot/fault_detect.py)


# How far each action goes; the action of a failsafe is taken only if it goes further than what
# the vehicle is already doing (a failsafe RETURN does not interrupt a landing).
RANK = {Action.HOLD: 1, Action.RETURN: 2, Action.LAND: 3, Action.DISARM: 4}
MODE_RANK = {FlightMode.HOLD: 1, FlightMode.RETURN: 2, FlightMode.LAND: 3}


@dataclass(frozen=True)
class Situation:
    """What the rules look at: the vehicle's phase and each input's age [s] (None: never heard)."""

    armed: bool
    in_air: bool
    mode: FlightMode
    ages: Mapping[Failsafe, float | None]


@dataclass(frozen=True)
class Rule:
    failsafe: Failsafe
    what: str  # how the status text names the loss
    timeout_param: str
    action_param: str | None  # the parameter choosing the action; None: `action`
    action: Action | None
    wall_clock: bool  # the age is wall time (else simulated time)
    can_fire: Callable[[Situation], bool]


RULES: tuple[Rule, ...] = (
    Rule(Failsafe.STATE_LOSS, "plant state lost", "COM_STATE_TO", None, Action.DISARM, True, lambda s: True),
    Rule(Failsafe.OFFBOARD_LOSS, "offboard lost", "COM_OF_LOSS_T", "COM_OBL_ACT", None, False,
         lambda s: s.mode == FlightMode.OFFBOARD),
    Rule(Failsafe.DATALINK_LOSS, "GCS link lost", "COM_DL_LOSS_T", "COM_DL_ACT", None, False,
         lambda s: s.armed and s.in_air),
    # the estimator's input is the age of its last fused aiding sample (autopilot/node.py): a run of
    # rejections (the estimate has diverged from vision, or vision jumped) or vision gone; it clears
    # when a sample is fused again, or the estimator resets to vision (RESET_AFTER rejections in a row)
    Rule(Failsafe.ESTIMATOR, "estimate unaided", "COM_EKF_TO", "COM_EKF_ACT", None, False,
         lambda s: s.armed and s.in_air),
    Rule(Failsafe.ACTUATOR, "actuator failure", "FD_TIME", "COM_ACT_FAIL_ACT", None, False,
         lambda s: s.armed and s.in_air),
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
        for f, age in ages.items():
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
            lost = age is not None and age > self.params[r.timeout_param] and r.can_fire(s)
            if lost and not self.active & r.failsafe:
                self.active |= r.failsafe
                act = r.action if r.action_param is None else Action(int(self.params[r.action_param]))
                fired.append(Decision(r.failsafe, act, age, f"{r.what} ({age:.2f} s): {act.name.lower()}"))
            elif not lost and self.active & r.failsafe:
                self.active &= ~r.failsafe
                cleared |= r.failsafe
        return fired, cleared


def escalates(action: Action, mode: FlightMode, armed: bool) -> bool:
    """Does taking ``action`` go further than what the vehicle is doing in ``mode``?"""
    if not armed:
        return False  # on the ground, disarmed: nothing to do
    return RANK[action] > MODE_RANK.get(mode, 0)
