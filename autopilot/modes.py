"""Flight modes, arming, landing detection and the offboard contract: a pure state machine.

Inputs: the vehicle state (sim time t [s], y), commands and setpoints. Output per update: what the
controllers should do (hold the VAs on the ground, or fly a reference). No clock, no transport.

Modes (messages.FlightMode): IDLE (on the ground; disarmed: gimbals hold, rotors stopped; armed:
rotors at idle), TAKEOFF, HOLD, OFFBOARD, LAND, RETURN, MISSION (autopilot/mission.py), TRAJECTORY
(a scripted reference, entered only at start: autopilot/process.py). As in PX4: offboard is entered
only after setpoints arrived at >= 2 Hz for 1 s; when they stop, the offboard-loss failsafe
(autopilot/failsafe.py) applies COM_OBL_ACT through :meth:`FlightManager.apply_failsafe`.

Every change of mode is a row of :data:`TRANSITIONS`: its :class:`Trigger` (a command, SET_MODE to
a mode, a failsafe or an event of flight), the modes it may be taken from, the mode it ends in, its
guards (:class:`Guard`) in the order they are checked (the first that fails answers the command)
and its action. docs/sitl.md shows the table (:func:`transitions_markdown`).
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.failsafe import Action, Decision, escalates
from autopilot.feasibility import Feasibility, FeasibilityModel
from autopilot.mission import MissionRunner
from autopilot.params import ParamStore
from autopilot.reference import ReferenceLimits, SmoothReference, stop_distance
from tricopter_common import so3
from tricopter_common.layout import REF, STATE
from tricopter_common.messages import Command, FlightMode, LandedState, Result, SetpointMask, Severity
from tricopter_common.params import VehicleParams

log = logging.getLogger("autopilot.modes")

AUTO_DISARM_IDLE_S = 10.0  # armed on the ground without taking off: disarm (PX4 COM_DISARM_PRFLT)
TAKEOFF_MAX_M = 100.0  # the highest takeoff a command may ask for, above home
TAKEOFF_DONE_M = 0.15  # TAKEOFF ends within this of its settled reference
HOME_REACHED_M = 0.3  # RETURN lands within this of home (its settled reference)
A_MAX_EVERY_S = 1.0  # margins(): the largest accelerations of a changing attitude at most this often (simulated)
FORCE_FRESH_S = 0.5  # a force setpoint this recent (simulated) holds the position loop off (PX4's 2 Hz)
E3 = np.array([0.0, 0.0, 1.0])
# The land detector's ground contact (PX4's "ground contact", then "maybe landed"): in a landing's
# descent, the base within LND_CONTACT_M of its rest height and no longer descending faster than
# LND_CONTACT_SLOW x LND_SPEED. The rotors then go to idle and the VAs upright (the ground hold),
# until LND_DET_T at rest disarms. Flying on, the descent aims below the ground, and within 0.1 s
# of the contact its position error asks for a push down: every VA flipped (docs/faults.md).
LND_CONTACT_M = 0.05
LND_CONTACT_SLOW = 0.3
EDGE_HOLD_TILT_DEG = 30.0


@dataclass
class Output:
    """What the controllers do this period: 'hold' (VAs only, spin) or 'fly' (ref)."""

    kind: str
    spin_rad_s: float = 0.0
    ref: NDArray[np.float64] | None = None


def level_with_yaw(R_wb: NDArray[np.float64]) -> NDArray[np.float64]:
    """The level attitude with the heading of R_wb's body x axis (or y when x is vertical)."""
    bx = R_wb[:, 0]
    if math.hypot(bx[0], bx[1]) < 1e-3:
        by = R_wb[:, 1]
        return so3.rot_z(math.atan2(by[1], by[0]) - math.pi / 2)
    return so3.rot_z(math.atan2(bx[1], bx[0]))


def tilt_deg(R_wb: NDArray[np.float64]) -> float:
    """The angle between the body z axis and the vertical [deg]."""
    return math.degrees(math.acos(max(-1.0, min(1.0, R_wb[2, 2]))))


# --- the transition table's vocabulary ---------------------------------------------------------------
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
    MISSION = "MISSION_START, SET_MODE MISSION"
    IDLE = "SET_MODE IDLE"
    TAKEOFF_DONE = f"the takeoff reference settled, the vehicle within {TAKEOFF_DONE_M:g} m of it"
    HOME_REACHED = f"the return reference settled, the vehicle within {HOME_REACHED_M:g} m of it"
    TOUCHDOWN = "at rest on the ground for LND_DET_T while descending"
    IDLE_TIMEOUT = f"armed in IDLE for {AUTO_DISARM_IDLE_S:g} s without a takeoff"
    FAILSAFE_DISARM = "failsafe disarm (plant state lost)"


class Guard(enum.Enum):
    """A condition of a transition, with the result a command gets when it fails (ACCEPTED: there
    is nothing to do). SOURCE is "the mode is one of the row's sources", answered with the row's
    ``not_from``."""

    NOT_YET_ARMED = ("disarmed", Result.ACCEPTED)
    NOT_YET_DISARMED = ("armed", Result.ACCEPTED)
    PRE_ARM = ("unless forced: state finite, on the ground, tilt <= ARM_TILT_MAX", Result.DENIED)
    DISARM_SAFE = ("unless forced: on the ground", Result.DENIED)
    ARMED = ("armed", Result.TEMPORARILY_REJECTED)
    SOURCE = ("a source mode", Result.TEMPORARILY_REJECTED)
    NOT_FLYING = ("not flying (IDLE, or landed state on the ground)", Result.TEMPORARILY_REJECTED)
    TAKEOFF_HEIGHT = (f"height <= {TAKEOFF_MAX_M:g} m", Result.DENIED)
    IN_ENVELOPE = ("target within SP_POS_MAX, SP_ALT_MIN", Result.DENIED)
    TARGET_FEASIBLE = ("the target pose held, and flown to at REF_A_MAX, with FEAS_MARGIN", Result.DENIED)
    CLIMB_FEASIBLE = ("a level hover held, and a climb at REF_A_MAX, with FEAS_MARGIN", Result.DENIED)
    SETPOINT_STREAM = ("setpoints at >= 2 Hz for 1 s", Result.TEMPORARILY_REJECTED)
    MISSION_LOADED = ("a mission uploaded", Result.DENIED)
    MISSION_ITEMS = ("first and last items in the mission", Result.DENIED)

    def __init__(self, doc: str, result: Result) -> None:
        self.doc = doc
        self.result = result


@dataclass(frozen=True)
class Args:
    """What a trigger carries: a command's parameters (messages.Command), a failsafe's text."""

    force: bool = False  # ARM, DISARM
    height_m: float = math.nan  # TAKEOFF (NaN or <= 0: TKO_HEIGHT)
    target: tuple[float, ...] = (math.nan,) * 4  # REPOSITION: x, y, z (world), yaw; NaN: keep
    first: float = math.nan  # MISSION: the first item (NaN: the current one)
    last: float = math.nan  # MISSION: the last item (NaN: the end)
    text: str = ""  # FAILSAFE_DISARM: the status text


NO_ARGS = Args()
ANY_MODE = frozenset(FlightMode)
AIRBORNE = ANY_MODE - {FlightMode.IDLE}  # armed in IDLE the vehicle is still on the ground
ON_THE_GROUND = (Result.TEMPORARILY_REJECTED, "on the ground: take off first")  # from IDLE, to an AIRBORNE-only row


@dataclass(frozen=True)
class Transition:
    """One row of the mode table: on ``trigger``, from a mode in ``sources``, if every guard holds
    (checked in order), run ``action`` and end in ``target``. The action's docstring is the docs'
    description of what it does."""

    trigger: Trigger
    sources: frozenset[FlightMode]
    target: FlightMode
    guards: tuple[Guard, ...]
    action: Callable[[FlightManager, Args], None]
    refused: str = ""  # how a refusal's text begins ("land refused: ")
    # the answer from a mode not in sources (the events are fired only from their sources)
    not_from: tuple[Result, str] = (Result.TEMPORARILY_REJECTED, "not from this mode")


class FlightManager:
    """Modes and transitions of one vehicle. ``rest_height_m``: base CM height when landed;
    ``feet_b``: the points it stands on (I_b, one row each), for the land detector on any attitude
    (None: the base's height alone, as if level).

    Public to the mission runner (autopilot/mission.py ``Vehicle``): ``p``, ``mode``, ``armed``,
    ``landed``, :attr:`rest_z`, :meth:`event`, :meth:`has_reference`, :meth:`reference`,
    :meth:`reached`, :meth:`take_off_to`, :meth:`mark_in_air`, :meth:`go_to`,
    :meth:`start_landing`, :meth:`landing_step`, :meth:`hold`, :meth:`return_home`."""

    def __init__(self, params: ParamStore, spin_sign: int, rest_height_m: float,
                 home_w: tuple[float, float, float] = (0.0, 0.0, 0.0), model: VehicleParams | None = None,
                 feet_b: NDArray[np.float64] | None = None) -> None:
        self.p = params
        # the feet as tuples, and the lowest one's z: foot_height() runs every period in flight,
        # where numpy's call overhead on six feet (12 us) would be most of its cost
        self.feet_b = None if feet_b is None else tuple(
            tuple(float(c) for c in f) for f in np.array(feet_b, dtype=float).reshape(-1, 3))
        self._feet_min_z = 0.0 if feet_b is None else min(f[2] for f in self.feet_b)
        # the autopilot's model, for the feasibility checks (None: none, every target is feasible)
        self.feasibility_model = None if model is None else FeasibilityModel(model, params["MOT_W_MAX"])
        self._feasible_cache: tuple[bytes, str] | None = None  # the last target checked, and its answer
        self._sp_check: tuple[bytes, str] | None = None  # the last offboard target checked, and its answer
        # margins(): (MOT_W_MAX, the attitude, when, the largest accelerations) of the last computation
        self._a_max_cache: tuple[float, NDArray[np.float64], float, NDArray[np.float64]] | None = None
        # offboard force + attitude (docs/mavlink.md "Force + attitude"): the last force setpoint's
        # time, body force [N] and attitude; the last position setpoint's position and time
        self._force: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._pos_sp: tuple[float, NDArray[np.float64]] | None = None
        self.spin_sign = spin_sign
        self.rest_height = rest_height_m
        self.home = np.array(home_w, dtype=float)
        self.mode = FlightMode.IDLE
        self.armed = False
        self.landed = LandedState.ON_GROUND
        self.text = ""
        self.severity = Severity.INFO  # of text
        self.ref: SmoothReference | None = None
        self.trajectory = None  # object with sample(t) for TRAJECTORY
        self._t = 0.0
        self._y: NDArray[np.float64] | None = None
        self._last_sp_t = -math.inf
        self._stream_start = math.inf
        self._landing_descent = False
        self._on_ground_since: float | None = None
        self._contact = False  # the landing's descent has touched the ground (LND_CONTACT_M)
        self._ground_hold = False  # this period: a landing in contact, rotors at idle
        # set by the caller on two rotors: the contact is on the base's edge, and the ground hold
        # waits until the base has turned onto its feet (tilt below EDGE_HOLD_TILT_DEG)
        self.edge_landing = False
        self.contact_t: float | None = None  # when the landing's contact began
        self._armed_idle_since = 0.0
        self._land_xy: NDArray[np.float64] | None = None
        self.rejected_setpoints = 0
        self.events: list[tuple[str, Severity]] = []
        self.n_events = 0
        self.mission = MissionRunner()

    # --- helpers -------------------------------------------------------------------------------
    def _event(self, msg: str, severity: Severity = Severity.INFO) -> None:
        self.text = msg[:63]
        self.severity = severity
        self.events.append((msg, severity))
        self.n_events += 1
        if len(self.events) > 200:  # the recent ones (the process sends each one on as it happens)
            del self.events[:100]
        log.info(msg)

    def event(self, msg: str, severity: Severity = Severity.INFO) -> None:
        """Report something that happened (the status text; logged)."""
        self._event(msg, severity)

    def limits(self, v_max: float | None = None) -> ReferenceLimits:
        """The reference limits of the parameters, with speed limit ``v_max`` (None: REF_V_MAX)."""
        p = self.p
        return ReferenceLimits(v_max_m_s=v_max or p["REF_V_MAX"], a_max_m_s2=p["REF_A_MAX"],
                               j_max_m_s3=p["REF_J_MAX"], w_max_rad_s=p["REF_W_MAX"],
                               wdot_max_rad_s2=p["REF_WDOT_MAX"])

    def _pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        y = self._y
        return y[STATE.X].copy(), so3.quat_to_rot(y[STATE.Q])

    def _ref_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self.ref is None:  # a mission started on the ground has none until its first update
            return self._pose()
        r = self.ref.sample(self._t)
        return r[REF.X].copy(), so3.quat_to_rot(r[REF.Q])

    def _stop_point(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where a hold should stop: ahead of the reference by the planner's own stopping distance,
        so a vehicle switched to hold while moving brakes to a stop instead of overshooting the
        point of the switch and coming back (0.32 m at 1.5 m/s before)."""
        if self.ref is None:  # a mission started on the ground has none until its first update
            return self._pose()
        r = self.ref.sample(self._t)
        x, v, R = r[REF.X].copy(), r[REF.V], so3.quat_to_rot(r[REF.Q])
        speed = float(np.linalg.norm(v))
        if speed > 1e-3:
            x += v / speed * stop_distance(speed, self.limits())
        return x, R

    def _start_ref_from_vehicle(self, v_max: float | None = None) -> None:
        x, R = self._pose()
        self.ref = SmoothReference(self.limits(v_max), self._t, x, R)

    def _retarget(self, x, R, v_max: float | None = None, v_ff=None, a_ff=None) -> None:
        if self.ref is None:
            self._start_ref_from_vehicle(v_max)
        self.ref.limits = self.limits(v_max)
        self.ref.set_target(self._t, x, R, v_ff=v_ff, a_ff=a_ff)

    def on_ground(self) -> bool:
        """Is the vehicle at rest on the ground (at home's height)?"""
        y = self._y
        return (self.foot_height() < 0.05 and float(np.linalg.norm(y[STATE.V])) < 0.2
                and float(np.linalg.norm(y[STATE.W])) < 0.5)

    def foot_height(self) -> float:
        """How far the lowest foot is above the ground at home [m]: the base's height above its rest
        height when level; on any attitude (a base on its edge, on two rotors) from the feet."""
        y = self._y
        h = float(y[STATE.X][2] - self.rest_z)
        if self.feet_b is None:
            return h
        w, x, yq, z = y[STATE.Q].tolist()
        a, b, c = 2.0 * (x * z - w * yq), 2.0 * (yq * z + w * x), 1.0 - 2.0 * (x * x + yq * yq)  # R^T E3
        # the level rest puts the lowest foot (min z) on the ground
        return h + min(a * f[0] + b * f[1] + c * f[2] for f in self.feet_b) - self._feet_min_z

    # --- the interface of the mission runner (autopilot/mission.py Vehicle) -------------------------
    @property
    def rest_z(self) -> float:
        """The base CM's world height when landed at home [m]."""
        return self.home[2] + self.rest_height

    def has_reference(self) -> bool:
        """Is there a flight reference (none before a takeoff and after a disarm)?"""
        return self.ref is not None

    def reference(self) -> NDArray[np.float64]:
        """The reference r now (tricopter_common.layout.REF); from the vehicle's pose if it had none."""
        if self.ref is None:
            self._start_ref_from_vehicle()
        return self.ref.sample(self._t)

    def reached(self, tol_m: float) -> bool:
        """Has the reference settled, with the vehicle within tol_m of it? (No reference: no.)"""
        if self.ref is None:
            return False
        r = self.ref.sample(self._t)
        return bool(self.ref.settled(self._t) and np.linalg.norm(self._y[STATE.X] - r[REF.X]) < tol_m)

    def take_off_to(self, z_w: float, v_max: float | None = None) -> NDArray[np.float64]:
        """Climb (from the vehicle's pose) to world height z_w, level; landed state TAKEOFF. The target."""
        x, R = self._pose()
        self._start_ref_from_vehicle(v_max)
        target = np.array([x[0], x[1], z_w])
        self.ref.set_target(self._t, target, level_with_yaw(R))
        self.landed = LandedState.TAKEOFF
        return target

    def mark_in_air(self) -> None:
        """A takeoff is over: landed state IN_AIR."""
        self.landed = LandedState.IN_AIR

    def go_to(self, x_w: NDArray[np.float64], yaw_rad: float, v_max: float | None) -> str:
        """Fly to x_w, level, heading yaw_rad (NaN: keep); '' or why not (outside the envelope: no move)."""
        why = self._envelope(x_w)
        if why:
            return why
        x, R = self._ref_pose()
        heading = level_with_yaw(R) if not math.isfinite(yaw_rad) else so3.rot_z(yaw_rad)
        why = self.infeasible(heading, move_w=np.asarray(x_w, dtype=float) - x)
        if why:
            return why
        self._retarget(x_w, heading, v_max=v_max)
        return ""

    def start_landing(self) -> None:
        """Level first (keeping heading and position), then descend at LND_SPEED (:meth:`landing_step`)."""
        x, R = self._ref_pose()
        self._land_xy = x[:2].copy()
        self._retarget(x, level_with_yaw(R))
        self.landed = LandedState.LANDING
        self._landing_descent = False
        self._on_ground_since = None
        self._contact = False
        self.contact_t = None
        self._event("landing")

    def landing_step(self, ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance a landing: once level, descend; LND_DET_T at rest on the ground is a touchdown,
        which disarms (Trigger.TOUCHDOWN). ``ref``: the reference now; returns this period's."""
        t = self._t
        if not self._landing_descent and self.ref.settled(t):
            # level: now descend below the ground so touchdown is certain; the reference's speed
            # limit is the landing speed
            x, R = self._ref_pose()
            below = self.rest_z - 0.5
            self._retarget(np.array([x[0], x[1], below]), R, v_max=self.p["LND_SPEED"])
            self._landing_descent = True
            ref = self.ref.sample(t)
        if self._landing_descent and not self._contact and self._ground_contact():
            self._contact = True
            self.contact_t = t
            self._event("ground contact on the base's edge: turning onto the feet" if self.edge_landing
                        else "ground contact: rotors to idle")
        self._ground_hold = self._contact and (not self.edge_landing
                                               or tilt_deg(so3.quat_to_rot(self._y[STATE.Q])) < EDGE_HOLD_TILT_DEG)
        if self._landing_descent and self.on_ground():
            if self._on_ground_since is None:
                self._on_ground_since = t
            elif t - self._on_ground_since >= self.p["LND_DET_T"]:
                self._on_ground_since = None
                self._fire(Trigger.TOUCHDOWN)
        else:
            self._on_ground_since = None
        return ref

    def _ground_contact(self) -> bool:
        """The land detector: the lowest foot near the ground and the descent stopped."""
        y = self._y
        return bool(self.foot_height() < LND_CONTACT_M
                    and y[STATE.V][2] > -LND_CONTACT_SLOW * self.p["LND_SPEED"])

    def hold(self) -> tuple[Result, str]:
        """Switch to HOLD (SET_MODE HOLD)."""
        return self.set_mode(FlightMode.HOLD)

    def return_home(self) -> tuple[Result, str]:
        """Switch to RETURN (the RETURN command)."""
        return self._fire(Trigger.RETURN)

    # --- the transition table's guards and actions (rows: TRANSITIONS) -----------------------------------
    def _fire(self, trigger: Trigger, args: Args = NO_ARGS) -> tuple[Result, str]:
        """Take the transition of ``trigger`` if its guards let it; its result and reason."""
        row = TRANSITION_OF[trigger]
        for g in row.guards:
            if g is Guard.SOURCE:
                result, why = (Result.ACCEPTED, "") if self.mode in row.sources else row.not_from
            else:
                why = GUARD_CHECKS[g](self, args)
                result = g.result
            if why:  # a refusal says what was refused; "nothing to do" (ACCEPTED) just says why
                return result, why if result == Result.ACCEPTED else row.refused + why
        row.action(self, args)
        self.mode = row.target
        return Result.ACCEPTED, ""

    def _check_not_yet_armed(self, a: Args) -> str:
        return "already armed" if self.armed else ""

    def _check_not_yet_disarmed(self, a: Args) -> str:
        return "" if self.armed else "already disarmed"

    def _check_pre_arm(self, a: Args) -> str:
        if a.force:
            return ""
        if not np.all(np.isfinite(self._y)):
            return "state not finite"
        if not self.on_ground():
            return "not on the ground"
        tilt = tilt_deg(so3.quat_to_rot(self._y[STATE.Q]))
        if tilt > self.p["ARM_TILT_MAX"]:
            return f"tilted {tilt:.0f} deg > ARM_TILT_MAX"
        return ""

    def _check_disarm_safe(self, a: Args) -> str:
        if self.landed != LandedState.ON_GROUND and not self.on_ground() and not a.force:
            return "in the air (use force to kill)"
        return ""

    def _check_armed(self, a: Args) -> str:
        return "" if self.armed else "not armed"

    def _check_not_flying(self, a: Args) -> str:
        return "already flying" if self.landed != LandedState.ON_GROUND and self.mode != FlightMode.IDLE else ""

    def _takeoff_height(self, a: Args) -> float:
        h = a.height_m
        return h if (math.isfinite(h) and h > 0) else self.p["TKO_HEIGHT"]

    def _check_takeoff_height(self, a: Args) -> str:
        h = self._takeoff_height(a)
        return f"height {h:g} m > {TAKEOFF_MAX_M:g} m" if h > TAKEOFF_MAX_M else ""

    def _reposition_target(self, a: Args) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x, R = self._ref_pose()
        tgt = np.array([a.target[i] if math.isfinite(a.target[i]) else x[i] for i in range(3)])
        return tgt, R

    def _check_in_envelope(self, a: Args) -> str:
        return self._envelope(self._reposition_target(a)[0])

    def _check_setpoint_stream(self, a: Args) -> str:
        return "" if self.offboard_stream_ok() else "no setpoint stream (>= 2 Hz for 1 s)"

    def _check_mission_loaded(self, a: Args) -> str:
        return "" if self.mission.items else "no mission uploaded"

    def _check_mission_items(self, a: Args) -> str:
        return self.mission.check_start(a.first, a.last)

    def _arm(self, a: Args) -> None:
        """arm; the auto-disarm timer starts"""
        self.armed = True
        self._armed_idle_since = self._t
        self._event("armed" + (" (forced)" if a.force else ""))

    def _do_disarm(self, why: str, severity: Severity = Severity.INFO) -> None:
        self.armed = False
        self.mode = FlightMode.IDLE
        self.ref = None
        self._event(why, severity)

    def _disarm(self, a: Args) -> None:
        """disarm"""
        self._do_disarm("disarmed" + (" (forced)" if a.force else ""))

    def _takeoff(self, a: Args) -> None:
        """climb at the current x, y to TKO_HEIGHT (or the command's height) above home, level"""
        h = self._takeoff_height(a)
        self.take_off_to(self.rest_z + h)
        self._event(f"takeoff to {h:.2f} m")

    def _land(self, a: Args) -> None:
        """level, then descend at LND_SPEED; touchdown disarms"""
        self.start_landing()

    def _return(self, a: Args) -> None:
        """fly home at (at least) TKO_HEIGHT, level"""
        x, R = self._ref_pose()
        z = max(x[2], self.rest_z + self.p["TKO_HEIGHT"])
        self._retarget(np.array([self.home[0], self.home[1], z]), level_with_yaw(R))
        self._event("returning home")

    def _reposition_pose(self, a: Args) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        tgt, R = self._reposition_target(a)
        if math.isfinite(a.target[3]):
            R = so3.rot_z(a.target[3]) @ level_with_yaw(R).T @ R
        return tgt, R

    def _reposition(self, a: Args) -> None:
        """fly to the position (NaN: keep) with the yaw (NaN: keep)"""
        tgt, R = self._reposition_pose(a)
        self._retarget(tgt, R)
        self._event("reposition")

    def _hold(self, a: Args) -> None:
        """stop at the reference's stopping distance"""
        x, R = self._stop_point()
        self._retarget(x, R)
        self._event("hold")

    def _offboard(self, a: Args) -> None:
        """follow the offboard setpoints"""
        self._event("offboard")

    def _mission(self, a: Args) -> None:
        """fly the mission from the first item (from the ground: take off first)"""
        self.mission.start(self, a.first, a.last)

    def _idle(self, a: Args) -> None:
        """never taken: land or disarm instead"""

    def _takeoff_done(self, a: Args) -> None:
        """landed state IN_AIR"""
        self.landed = LandedState.IN_AIR
        self._event("takeoff complete: hold")

    def _touchdown(self, a: Args) -> None:
        """landed state ON_GROUND; disarm"""
        self.landed = LandedState.ON_GROUND
        self._do_disarm("landed: disarmed")

    def _idle_timeout(self, a: Args) -> None:
        """disarm"""
        self._do_disarm(f"auto-disarmed: idle {AUTO_DISARM_IDLE_S:g} s without takeoff", Severity.NOTICE)

    def _failsafe_disarm(self, a: Args) -> None:
        """disarm (CRITICAL status text)"""
        self._do_disarm(a.text, Severity.CRITICAL)

    # --- commands -----------------------------------------------------------------------------
    def command(self, cmd: int, params: tuple[float, ...], t: float, y: NDArray[np.float64]) -> tuple[Result, str]:
        """Apply a command; returns its result and a reason (empty when accepted)."""
        self._t, self._y = t, y
        try:
            c = Command(cmd)
        except ValueError:
            return Result.UNSUPPORTED, f"unknown command {cmd}"
        if c == Command.SET_MODE:
            return self.set_mode(int(params[0]))
        if c == Command.MISSION_SET:
            if not (math.isfinite(params[0]) and math.isfinite(params[1])):
                return Result.DENIED, "mission set: mission id and count needed"
            return self.mission.commit(self, int(params[0]), int(params[1]))
        if c == Command.MISSION_CURRENT:
            if not math.isfinite(params[0]):
                return Result.DENIED, "mission current: no item"
            return self.mission.set_current(self, int(params[0]))
        if c == Command.MISSION_START and self.mode == FlightMode.MISSION and not math.isfinite(params[0]) \
                and not math.isfinite(params[1]):
            return Result.ACCEPTED, ""  # flying the mission already, and no items given: nothing to restart
        trigger = COMMAND_TRIGGERS.get(c)
        if trigger is None:
            return Result.UNSUPPORTED, f"{c.name} is not a flight command"
        return self._fire(trigger, command_args(c, params))

    def set_mode(self, mode: int) -> tuple[Result, str]:
        """SET_MODE: switch to a mode through the table (the current mode: accepted, nothing done)."""
        try:
            m = FlightMode(mode)
        except ValueError:
            return Result.UNSUPPORTED, f"unknown mode {mode}"
        if m == self.mode:
            return Result.ACCEPTED, ""
        trigger = MODE_TRIGGERS.get(m)
        if trigger is None:
            return Result.UNSUPPORTED, f"mode {m.name} not supported"
        return self._fire(trigger)

    # --- setpoints ----------------------------------------------------------------------------
    def offboard_stream_ok(self) -> bool:
        """PX4's rule: setpoints have arrived at >= 2 Hz (no gap over 0.5 s) for at least 1 s."""
        return self._t - self._last_sp_t <= 0.5 and self._t - self._stream_start >= 1.0

    def _envelope(self, x: NDArray[np.float64]) -> str:
        d = float(np.linalg.norm(x - self.home))
        if d > self.p["SP_POS_MAX"]:
            return f"{d:.0f} m from home > SP_POS_MAX"
        if x[2] - self.home[2] < self.p["SP_ALT_MIN"]:
            return f"height {x[2] - self.home[2]:.2f} m < SP_ALT_MIN"
        return ""

    # --- feasibility (autopilot/feasibility.py) ------------------------------------------------------
    def feasibility(self, R_wb: NDArray[np.float64], a_w=(0.0, 0.0, 0.0)) -> Feasibility | None:
        """The thrusts a hold at R_wb, accelerating at a_w, asks for (None: no model)."""
        fm = self.feasibility_model
        if fm is None:
            return None
        fm.w_max = self.p["MOT_W_MAX"]
        return fm.check(R_wb, a_w)

    def infeasible(self, R_wb: NDArray[np.float64], a_w=None, move_w=None) -> str:
        """'' if the pose R_wb (accelerating at a_w; None: at rest) can be held with FEAS_MARGIN, and
        the move ``move_w`` (world; None or zero: none) flown at REF_A_MAX both ways; else why not."""
        fm = self.feasibility_model
        if fm is None:
            return ""
        a = np.zeros(3) if a_w is None else np.asarray(a_w, dtype=float)
        mv = np.zeros(3) if move_w is None else np.asarray(move_w, dtype=float)
        key = b"".join(np.ascontiguousarray(v, dtype=float).tobytes() for v in (R_wb, a, mv)) + \
            np.array([self.p["MOT_W_MAX"], self.p["FEAS_MARGIN"], self.p["REF_A_MAX"]]).tobytes()
        if self._feasible_cache is not None and self._feasible_cache[0] == key:
            return self._feasible_cache[1]
        f = self.feasibility(R_wb, a)
        why = f.reason()
        if not why and f.margin < self.p["FEAS_MARGIN"]:
            why = f"margin {f.margin:.2f} < FEAS_MARGIN"
        n = float(np.linalg.norm(mv))
        if not why and n > 1e-6:
            # one pass (1 solve) first; the refined largest accelerations (10 solves) only near the
            # limit: one pass stays under 1.5x the refined value (tests/test_feasibility.py)
            a_max = fm.max_acceleration_both_ways(R_wb, mv / n)
            if a_max < 1.5 * self.p["REF_A_MAX"]:
                a_max = min(fm.max_acceleration(R_wb, mv / n), fm.max_acceleration(R_wb, -mv / n))
            if a_max < self.p["REF_A_MAX"]:
                why = f"accel {a_max:.1f} m/s^2 < REF_A_MAX"
        self._feasible_cache = (key, why)
        return why

    def margins(self) -> tuple[float, NDArray[np.float64]]:
        """At the reference's attitude and acceleration: the margin and the largest accelerations
        (feasibility.DIRECTIONS_W); NaN without a reference or a model. The largest accelerations
        (4 ms of numpy) are recomputed when MOT_W_MAX changes, and for a new attitude at most once
        a second of simulated time (the bridge reports them at 1 Hz); the margin (0.2 ms) every call."""
        fm = self.feasibility_model
        if fm is None or self.ref is None:
            return math.nan, np.full(6, math.nan)
        r = self.ref.sample(self._t)
        R = so3.quat_to_rot(r[REF.Q])
        fm.w_max = self.p["MOT_W_MAX"]
        c = self._a_max_cache
        if c is None or c[0] != fm.w_max or (not np.array_equal(c[1], R) and self._t - c[2] >= A_MAX_EVERY_S):
            self._a_max_cache = (fm.w_max, R, self._t, fm.max_accelerations(R))
        if self.mode == FlightMode.OFFBOARD and self.force_fresh():
            margin = fm.check_force(R, self._force[1]).margin
        else:
            margin = fm.check(R, r[REF.A]).margin
        return margin, self._a_max_cache[3].copy()

    def _check_target_feasible(self, a: Args) -> str:
        x, _ = self._ref_pose()
        tgt, R = self._reposition_pose(a)
        return self.infeasible(R, move_w=tgt - x)

    def _check_climb_feasible(self, a: Args) -> str:
        """A takeoff's, or a mission's (its items fly level)."""
        _, R = self._ref_pose()
        return self.infeasible(level_with_yaw(R), move_w=(0.0, 0.0, 1.0))

    def setpoint(self, mask: int, x_w, q_wb, v_ff, a_ff, t: float, y: NDArray[np.float64],
                 apply: bool = True, f_b=(0.0, 0.0, 0.0)) -> str:
        """Take an offboard pose setpoint, or (mask FORCE) an attitude and a body force ``f_b`` (a
        fraction of :attr:`FeasibilityModel.force_full_scale_n`); returns '' or the reason it
        was rejected.

        apply=False checks it and counts it for the stream rule, without replanning (used for all
        but the newest of several queued setpoints)."""
        self._t, self._y = t, y
        why = ""
        vals = np.concatenate([np.ravel(x_w), np.ravel(q_wb), np.ravel(v_ff), np.ravel(a_ff), np.ravel(f_b)])
        if not np.all(np.isfinite(vals)):
            why = "non-finite setpoint"
        elif mask & SetpointMask.FORCE:
            why = self._force_refused(mask, q_wb, f_b)
        elif not mask & (SetpointMask.POSITION | SetpointMask.ATTITUDE):
            why = "setpoint has neither position nor attitude"
        elif mask & SetpointMask.POSITION and self._envelope(np.asarray(x_w, float)):
            why = "setpoint outside the envelope: " + self._envelope(np.asarray(x_w, float))
        elif mask & SetpointMask.ATTITUDE and abs(float(np.linalg.norm(q_wb)) - 1.0) > 1e-3:
            why = f"attitude quaternion norm {float(np.linalg.norm(q_wb)):.4f} != 1"
        else:
            why = self._setpoint_infeasible(mask, x_w, q_wb, a_ff)
        if why:
            self.rejected_setpoints += 1
            self._event("setpoint rejected: " + why, Severity.WARNING)
            return why
        if t - self._last_sp_t > 0.5:
            self._stream_start = t
        self._last_sp_t = t
        if mask & SetpointMask.FORCE:
            R = so3.quat_to_rot(so3.quat_normalize(q_wb))
            self._force = (t, np.asarray(f_b, float) * self.feasibility_model.force_full_scale_n, R)
            if apply and self.mode == FlightMode.OFFBOARD and self.ref is not None:
                xt, _ = self.ref.target
                if not self._same_target(xt, R, None, None):  # the attitude only: the position loop is off
                    self._retarget(xt, R)
                    self._last_apply = (np.array(xt, float), R.copy(), None, None)
            return ""
        if mask & SetpointMask.POSITION:
            self._pos_sp = (t, np.asarray(x_w, float).copy())
        if self.force_fresh():  # the force setpoints have precedence; the position waits for their end
            return ""
        if apply and self.mode == FlightMode.OFFBOARD:
            xt, Rt = self.ref.target if self.ref is not None else self._pose()
            x = np.asarray(x_w, float) if mask & SetpointMask.POSITION else xt
            R = so3.quat_to_rot(so3.quat_normalize(q_wb)) if mask & SetpointMask.ATTITUDE else Rt
            vf = np.asarray(v_ff, float) if mask & SetpointMask.VEL_FF else None
            af = np.asarray(a_ff, float) if mask & SetpointMask.ACC_FF else None
            if self._same_target(x, R, vf, af):
                return ""  # a repeated setpoint (MAVSDK streams the same one at 20 Hz): nothing to replan
            try:
                self._retarget(x, R, v_ff=vf, a_ff=af)
                self._last_apply = (np.array(x, float), np.array(R, float),
                                    None if vf is None else vf.copy(), None if af is None else af.copy())
            except ValueError as exc:
                self.rejected_setpoints += 1
                self._event(f"setpoint rejected: {exc}", Severity.WARNING)
                return str(exc)
        return ""

    def force_fresh(self) -> bool:
        """Is there a force setpoint within FORCE_FRESH_S (the position loop is then off)?"""
        return self._force is not None and self._t - self._force[0] <= FORCE_FRESH_S

    def _force_refused(self, mask: int, q_wb, f_b) -> str:
        fm = self.feasibility_model
        if fm is None:
            return "force setpoints need the vehicle model"
        if not mask & SetpointMask.ATTITUDE:
            return "force setpoint without an attitude"
        if abs(float(np.linalg.norm(q_wb)) - 1.0) > 1e-3:
            return f"attitude quaternion norm {float(np.linalg.norm(q_wb)):.4f} != 1"
        if float(np.max(np.abs(f_b))) > 1.0:
            return "force outside [-1, 1]"
        fm.w_max = self.p["MOT_W_MAX"]
        f = fm.check_force(so3.quat_to_rot(so3.quat_normalize(q_wb)), np.asarray(f_b, float) * fm.force_full_scale_n)
        why = f.reason()
        if not why and f.margin < self.p["FEAS_MARGIN"]:
            why = f"margin {f.margin:.2f} < FEAS_MARGIN"
        return why

    def _force_output(self, t: float, y: NDArray[np.float64]) -> Output | None:
        """OFFBOARD with a fresh force setpoint: the reference's attitude, and at the vehicle's own
        position and velocity (no position error) an acceleration that makes (8) ask for the body
        force: m_b a + m g E3 = R_wb f_b. When they stop: the position loop again, to the last
        position setpoint if it is fresh, else where the vehicle is."""
        if self._force is None:
            return None
        t_f, f_b, R_f = self._force
        if t - t_f <= FORCE_FRESH_S:
            ref = self.ref.sample(t).copy()
            mdl = self.feasibility_model.model
            ref[REF.X], ref[REF.V] = y[STATE.X], y[STATE.V]
            ref[REF.A] = (so3.quat_to_rot(y[STATE.Q]) @ f_b - mdl.m_total * mdl.g * E3) / mdl.m_b
            self.landed = LandedState.IN_AIR
            return Output("fly", ref=ref)
        self._force = None
        fresh_pos = self._pos_sp is not None and t - self._pos_sp[0] <= FORCE_FRESH_S
        # from the vehicle's pose and velocity: it brakes within REF_A_MAX, not with the whole
        # position loop's gain on its velocity (which flipped the VAs: 26 m/s^2 asked at 1.3 m/s)
        self._start_ref_from_vehicle()
        self.ref.set_target(t, self._pos_sp[1] if fresh_pos else self._stop_here(y), R_f, v_start=y[STATE.V])
        self._last_apply = None
        self._event("force setpoints stopped: " + ("to the position setpoint" if fresh_pos else "holding here"),
                    Severity.NOTICE)
        return None

    def _stop_here(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where a vehicle moving at y's velocity stops, braking within the reference's limits."""
        v = y[STATE.V]
        speed = float(np.linalg.norm(v))
        x = y[STATE.X].copy()
        return x + v / speed * stop_distance(speed, self.limits()) if speed > 1e-3 else x

    def _setpoint_infeasible(self, mask: int, x_w, q_wb, a_ff) -> str:
        """The pose it asks for (what it leaves out: the current target's), its acceleration, and
        the move to it from the reference."""
        if self.feasibility_model is None:
            return ""
        xr, Rr = self._ref_pose() if self._y is not None else (np.zeros(3), np.eye(3))
        xt, Rt = self.ref.target if self.ref is not None else (xr, Rr)
        x = np.asarray(x_w, float) if mask & SetpointMask.POSITION else xt
        R = so3.quat_to_rot(so3.quat_normalize(q_wb)) if mask & SetpointMask.ATTITUDE else Rt
        af = np.asarray(a_ff, float) if mask & SetpointMask.ACC_FF else None
        # a stream repeats its target (MAVSDK: 20 Hz): checked once per target, not per message
        # (1.5 ms of numpy, on the loop's thread), while the reference it moves from goes on
        parts = (x, R, np.zeros(3) if af is None else af)
        key = b"".join(np.ascontiguousarray(v, dtype=float).tobytes() for v in parts)
        key += np.array([self.p["MOT_W_MAX"], self.p["FEAS_MARGIN"], self.p["REF_A_MAX"]]).tobytes()
        if self._sp_check is not None and self._sp_check[0] == key:
            return self._sp_check[1]
        why = self.infeasible(R, af, x - xr)
        self._sp_check = (key, why)
        return why

    def _same_target(self, x, R, vf, af) -> bool:
        last = getattr(self, "_last_apply", None)
        if last is None or self.ref is None:
            return False
        lx, lR, lv, la = last
        xt, Rt = self.ref.target

        def same(a, b) -> bool:
            return (a is None and b is None) or (a is not None and b is not None
                                                 and np.allclose(a, b, atol=1e-9, rtol=0))

        return (np.allclose(x, lx, atol=1e-9, rtol=0) and np.allclose(R, lR, atol=1e-9, rtol=0) and same(vf, lv)
                and same(af, la) and np.allclose(xt, lx, atol=1e-6, rtol=0))

    # --- periodic -----------------------------------------------------------------------------
    def update(self, t: float, y: NDArray[np.float64]) -> Output:
        """Transitions that depend on time and state; what to do this period."""
        self._t, self._y = t, y
        self._ground_hold = False  # set by landing_step, in LAND and in a mission's landing
        m = self.mode
        if m != FlightMode.MISSION:
            self.mission.pause()
        if m == FlightMode.TRAJECTORY:
            tr = self.trajectory
            return Output("fly", ref=tr.at(t) if hasattr(tr, "at") else tr.sample(t)[0])
        if m == FlightMode.IDLE or not self.armed:
            if self.armed and t - self._armed_idle_since > AUTO_DISARM_IDLE_S:
                self._fire(Trigger.IDLE_TIMEOUT)
            self.landed = LandedState.ON_GROUND
            spin = self.spin_sign * self.p["IDLE_SPIN"] if self.armed else 0.0
            return Output("hold", spin_rad_s=spin)
        if m == FlightMode.MISSION:
            ref = self.mission.update(self, t, y)
            if not self.armed:  # the mission landed
                return Output("hold", spin_rad_s=0.0)
            if self._ground_hold:
                return Output("hold", spin_rad_s=self.spin_sign * self.p["IDLE_SPIN"])
            return Output("fly", ref=ref)
        if m == FlightMode.OFFBOARD:
            out = self._force_output(t, y)
            if out is not None:
                return out
        elif self._force is not None:  # left offboard: force setpoints no longer apply
            self._force = None
        ref = self.ref.sample(t)
        if m == FlightMode.TAKEOFF:
            if self.reached(TAKEOFF_DONE_M):
                self._fire(Trigger.TAKEOFF_DONE)
            elif y[STATE.X][2] - self.home[2] - self.rest_height > 0.1:
                self.landed = LandedState.TAKEOFF
        elif m == FlightMode.RETURN:
            if self.reached(HOME_REACHED_M):
                self._fire(Trigger.HOME_REACHED)
                ref = self.ref.sample(t)
        elif m == FlightMode.LAND:
            ref = self.landing_step(ref)
            if not self.armed:
                return Output("hold", spin_rad_s=0.0)
            if self._ground_hold:
                return Output("hold", spin_rad_s=self.spin_sign * self.p["IDLE_SPIN"])
        # the mode after this period's transitions: a RETURN that reached home is LANDING now
        if self.mode in (FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.RETURN):
            self.landed = LandedState.IN_AIR
        return Output("fly", ref=ref)

    def apply_failsafe(self, d: Decision) -> None:
        """Take a failsafe's action (autopilot/failsafe.py), unless the vehicle already does as much."""
        if not escalates(d.action, self.mode, self.armed):
            doing = f": already {self.mode.name.lower()}" if self.armed else ""
            self._event(f"failsafe: {d.text}{doing}", Severity.CRITICAL)
            return
        if d.action != Action.DISARM:  # a disarm's own status text is the failsafe's
            self._event(f"failsafe: {d.text}", Severity.CRITICAL)
        self._fire(FAILSAFE_TRIGGERS[d.action], Args(text=f"failsafe: {d.text}"))

    def takeoff_pending(self, t: float) -> None:
        """A takeoff was asked for and waits (the flight kernels of a first start): armed on the ground,
        the vehicle does not auto-disarm meanwhile; the idle time counts again from now."""
        if self.armed and self.mode == FlightMode.IDLE:
            self._armed_idle_since = t

    def setpoint_age(self, t: float) -> float | None:
        """Simulated seconds since the last offboard setpoint (None: none yet)."""
        return t - self._last_sp_t if math.isfinite(self._last_sp_t) else None


# --- the table -------------------------------------------------------------------------------------
# (short names, so that each row reads on one line)
_F = FlightManager
_M = FlightMode
_G = Guard
_T = Trigger

TRANSITIONS: tuple[Transition, ...] = (
    # commands (and SET_MODE; the failsafes' actions): refused ones are answered with the first failed guard
    Transition(_T.ARM, ANY_MODE, _M.IDLE, (_G.NOT_YET_ARMED, _G.PRE_ARM), _F._arm, "arming refused: "),
    Transition(_T.DISARM, ANY_MODE, _M.IDLE, (_G.NOT_YET_DISARMED, _G.DISARM_SAFE), _F._disarm, "disarm refused: "),
    Transition(_T.TAKEOFF, ANY_MODE, _M.TAKEOFF, (_G.ARMED, _G.NOT_FLYING, _G.TAKEOFF_HEIGHT, _G.CLIMB_FEASIBLE),
               _F._takeoff, "takeoff refused: "),
    Transition(_T.LAND, AIRBORNE, _M.LAND, (_G.ARMED, _G.SOURCE), _F._land, "land refused: ", ON_THE_GROUND),
    Transition(_T.RETURN, AIRBORNE, _M.RETURN, (_G.ARMED, _G.SOURCE), _F._return, "return refused: ", ON_THE_GROUND),
    Transition(_T.REPOSITION, AIRBORNE, _M.HOLD, (_G.ARMED, _G.SOURCE, _G.IN_ENVELOPE, _G.TARGET_FEASIBLE),
               _F._reposition, "reposition refused: ", ON_THE_GROUND),
    Transition(_T.HOLD, AIRBORNE, _M.HOLD, (_G.ARMED, _G.SOURCE), _F._hold, "hold refused: ", ON_THE_GROUND),
    Transition(_T.OFFBOARD, AIRBORNE, _M.OFFBOARD, (_G.ARMED, _G.SOURCE, _G.SETPOINT_STREAM), _F._offboard,
               "offboard refused: ", ON_THE_GROUND),
    Transition(_T.MISSION, ANY_MODE, _M.MISSION, (_G.MISSION_LOADED, _G.ARMED, _G.MISSION_ITEMS,
                                                  _G.CLIMB_FEASIBLE), _F._mission, "mission refused: "),
    # SET_MODE IDLE in IDLE is accepted (nothing to do); from any other mode it is refused
    Transition(_T.IDLE, frozenset(), _M.IDLE, (_G.SOURCE,), _F._idle, "", (Result.DENIED, "use land or disarm")),
    # events of flight
    Transition(_T.TAKEOFF_DONE, frozenset({_M.TAKEOFF}), _M.HOLD, (_G.SOURCE,), _F._takeoff_done),
    Transition(_T.HOME_REACHED, frozenset({_M.RETURN}), _M.LAND, (_G.SOURCE,), _F._land),
    Transition(_T.TOUCHDOWN, frozenset({_M.LAND, _M.MISSION}), _M.IDLE, (_G.SOURCE,), _F._touchdown),
    Transition(_T.IDLE_TIMEOUT, frozenset({_M.IDLE}), _M.IDLE, (_G.SOURCE,), _F._idle_timeout),
    Transition(_T.FAILSAFE_DISARM, ANY_MODE, _M.IDLE, (), _F._failsafe_disarm),
)
TRANSITION_OF: dict[Trigger, Transition] = {row.trigger: row for row in TRANSITIONS}
assert len(TRANSITION_OF) == len(TRANSITIONS) == len(Trigger), "one row per trigger"

GUARD_CHECKS: dict[Guard, Callable[[FlightManager, Args], str]] = {
    _G.NOT_YET_ARMED: _F._check_not_yet_armed, _G.NOT_YET_DISARMED: _F._check_not_yet_disarmed,
    _G.PRE_ARM: _F._check_pre_arm, _G.DISARM_SAFE: _F._check_disarm_safe, _G.ARMED: _F._check_armed,
    _G.NOT_FLYING: _F._check_not_flying, _G.TAKEOFF_HEIGHT: _F._check_takeoff_height,
    _G.IN_ENVELOPE: _F._check_in_envelope, _G.SETPOINT_STREAM: _F._check_setpoint_stream,
    _G.MISSION_LOADED: _F._check_mission_loaded, _G.MISSION_ITEMS: _F._check_mission_items,
    _G.TARGET_FEASIBLE: _F._check_target_feasible, _G.CLIMB_FEASIBLE: _F._check_climb_feasible,
}  # SOURCE is the row's own: FlightManager._fire
assert set(GUARD_CHECKS) == set(Guard) - {Guard.SOURCE}

COMMAND_TRIGGERS: dict[Command, Trigger] = {
    Command.ARM: _T.ARM, Command.DISARM: _T.DISARM, Command.TAKEOFF: _T.TAKEOFF, Command.LAND: _T.LAND,
    Command.RETURN: _T.RETURN, Command.REPOSITION: _T.REPOSITION, Command.MISSION_START: _T.MISSION,
}
MODE_TRIGGERS: dict[FlightMode, Trigger] = {  # SET_MODE; TRAJECTORY is not one (UNSUPPORTED)
    _M.IDLE: _T.IDLE, _M.TAKEOFF: _T.TAKEOFF, _M.HOLD: _T.HOLD, _M.OFFBOARD: _T.OFFBOARD, _M.LAND: _T.LAND,
    _M.RETURN: _T.RETURN, _M.MISSION: _T.MISSION,
}
FAILSAFE_TRIGGERS: dict[Action, Trigger] = {
    Action.HOLD: _T.HOLD, Action.LAND: _T.LAND, Action.RETURN: _T.RETURN, Action.DISARM: _T.FAILSAFE_DISARM,
}


def command_args(c: Command, params: tuple[float, ...]) -> Args:
    """What a flight command's parameters (messages.Command) mean to its trigger."""
    if c in (Command.ARM, Command.DISARM):
        return Args(force=params[0] == 1.0)
    if c == Command.TAKEOFF:
        return Args(height_m=params[0])
    if c == Command.REPOSITION:
        return Args(target=tuple(params[:4]))
    if c == Command.MISSION_START:
        return Args(first=params[0], last=params[1])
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
    rows += [f"| {r.trigger.name} | {r.trigger.value} | {_modes(r.sources)} | {r.target.name} | {_checks(r)} "
             f"| {r.action.__doc__} |" for r in TRANSITIONS]
    return "\n".join(rows)
