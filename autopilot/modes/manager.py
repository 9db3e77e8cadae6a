"""The flight manager: modes, arming, the land detector's timers, the offboard contract, the sticks,
orbit and follow-me. A pure state machine.

Inputs: the vehicle state (sim time t [s], y), commands, setpoints, sticks, a target. Output per
update (:class:`Output`): what the controllers do, hold the VAs on the ground (:attr:`OutputKind.HOLD`)
or fly a reference (:attr:`OutputKind.FLY`). No clock, no transport.

Every change of mode is a row of autopilot/modes/table.py; each guard and action is a method here
(:data:`GUARD_CHECKS`, :data:`ACTIONS`), and each mode a step (:data:`STEPS`) run every period. A
new mode is a row, its action and its step.

On the ground, armed, the modes of ``GROUND_MODES`` idle the rotors until their input asks the
vehicle up (an offboard setpoint above it or climbing, the throttle stick up; HOLD never does),
then lift off level until the lowest foot is LIFTOFF_CLEAR_M up. Flying in them, a ground contact
with the reference not above the ground is a landing: rotors to idle, landed after LND_DET_T at
rest, disarmed after COM_DISARM_LAND (COM_DISARM_PRFLT if it never flew since arming), as PX4.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot import geofence as gf
from autopilot.failsafe import Action, Decision, escalates
from autopilot.feasibility import Feasibility, FeasibilityModel
from autopilot.flight_reference import AttitudeDemand, AttitudeKind, FlightReference
from autopilot.mission import MissionItem, MissionRunner
from autopilot.modes import land_detector as ld
from autopilot.modes import offboard as ob
from autopilot.modes.follow import Follow, Target
from autopilot.modes.land_detector import LIFTOFF_CLEAR_M, LandDetector, on_feet, tilt_deg
from autopilot.modes.orbit import Orbit, new_orbit, orbit_refusal
from autopilot.modes.sticks import StickInput, Sticks, heading_of
from autopilot.modes.table import (
    ARMABLE,
    COMMAND_TRIGGERS,
    FAILSAFE_TRIGGERS,
    GROUND_MODES,
    HOME_REACHED_M,
    MODE_TRIGGERS,
    NO_ARGS,
    STICK_MODES,
    TAKEOFF_DONE_M,
    TAKEOFF_MAX_M,
    TRANSITION_OF,
    Act,
    Args,
    Guard,
    Trigger,
    command_args,
)
from autopilot.params import ParamStore
from autopilot.reference import ReferenceLimits, stop_distance
from autopilot.velocity_path import Demand, VelocityPath
from tricopter_common import so3
from tricopter_common.layout import REF, STATE
from tricopter_common.messages import (
    TEXT_MAX,
    Command,
    FlightMode,
    LandedState,
    MissionAction,
    OrbitYaw,
    Result,
    Severity,
)
from tricopter_common.messages import SetpointMask as SM
from tricopter_common.params import VehicleParams

log = logging.getLogger("autopilot.modes")

A_MAX_EVERY_S = 1.0  # margins(): the largest accelerations of a changing attitude at most this often (simulated)
FORCE_FRESH_S = ob.SP_FRESH_S  # a force setpoint this recent (simulated) holds the position loop off
REJECT_TEXT_EVERY_S = 1.0  # a refused setpoint's status text: at most this often per reason (simulated)
E3 = np.array([0.0, 0.0, 1.0])


class OutputKind(enum.Enum):
    HOLD = "hold"  # on the ground: the VAs held upright, the rotors at spin_rad_s
    FLY = "fly"  # fly the reference ref


@dataclass
class Output:
    """What the controllers do this period."""

    kind: OutputKind
    spin_rad_s: float = 0.0
    ref: NDArray[np.float64] | None = None


def level_with_yaw(R_wb: NDArray[np.float64]) -> NDArray[np.float64]:
    """The level attitude with the heading of R_wb's body x axis (or y when x is vertical)."""
    return so3.rot_z(heading_of(R_wb))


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
        self.detector = LandDetector(feet_b)
        self.g = 9.81 if model is None else model.g
        # set by the core every period, for the land detector: the last period's desired rotor thrusts
        # (None: it did not fly), and on sensors the last IMU sample (gyro, accelerometer, body; None
        # flying on the truth)
        self.thrust_b: NDArray[np.float64] | None = None  # the desired rotor thrusts F_i,d (I_b, 3 x 3, flat)
        self._weight_n = 9.81 if model is None else model.m_total * model.g
        self.imu_b: NDArray[np.float64] | None = None
        self.height_sigma_m = 0.0  # on sensors: the estimate's height standard deviation (set by the node)
        self._low_thrust_since: float | None = None  # low thrust since (land_detector.low_thrust), ...
        self._low_thrust_z = 0.0  # ... from this height
        # the autopilot's model, for the feasibility checks (None: none, every target is feasible)
        self.feasibility_model = None if model is None else FeasibilityModel(model, params["MOT_W_MAX"])
        self._feasible_cache: tuple[bytes, str] | None = None  # the last target checked, and its answer
        # margins(): (MOT_W_MAX, the attitude, when, the largest accelerations) of the last computation
        self._a_max_cache: tuple[float, NDArray[np.float64], float, NDArray[np.float64]] | None = None
        self.spin_sign = spin_sign
        self.rest_height = rest_height_m
        self.home = np.array(home_w, dtype=float)
        # the geofence in force (autopilot/geofence.py): the GF_* parameters and the uploaded areas; the
        # core watches it (its monitor and GF_ACTION), this refuses arming and targets outside it
        self.fence = gf.Fence.from_params(params, (), self.home)
        self.mode = FlightMode.IDLE
        self.armed = False
        self.landed = LandedState.ON_GROUND
        self.text = ""
        self.severity = Severity.INFO  # of text
        self.ref: FlightReference | None = None
        self.trajectory: Any = None  # object with sample(t) (or at(t)) for TRAJECTORY; duck-typed
        self._t = 0.0
        self._y: NDArray[np.float64] | None = None
        # the inputs
        self.offboard = ob.OffboardInput()
        self.sticks = StickInput(params)
        self.follow = Follow(params)
        self.orbit: Orbit | None = None
        self.cruise_m_s: float | None = None  # MAV_CMD_DO_CHANGE_SPEED's (None: MPC_XY_CRUISE)
        self._applied: tuple | None = None  # the offboard pairing last applied (its key)
        self._force_n: NDArray[np.float64] | None = None  # a flown force pairing's body force [N]
        self._rejected_at: dict[str, float] = {}  # a setpoint refusal's reason -> when it was last told
        # the ground: idling on it in a ground mode, lifting off, when it was touched and landed
        self._on_ground = True
        self._lifting = False
        self._touch_t: float | None = None
        self._landed_t: float | None = None
        self._flown = False  # since arming
        self._armed_t = 0.0
        # the landing (LAND, RETURN's end, a mission's)
        self._landing_descent = False
        self._on_ground_since: float | None = None
        self._contact = False  # the landing's descent has touched the ground (LND_CONTACT_M)
        self._ground_hold = False  # this period: a landing in contact, rotors at idle
        # set by the caller on two rotors: the contact is on the base's edge, and the ground hold
        # waits until the base has turned onto its feet (tilt below EDGE_HOLD_TILT_DEG)
        self.edge_landing = False
        self.contact_t: float | None = None  # when the landing's contact began
        self.rejected_setpoints = 0
        self.events: list[tuple[str, Severity]] = []
        self.n_events = 0
        self.mission = MissionRunner()
        # the battery (autopilot/battery.py), set by the core: the rotors' top speed as a fraction of
        # MOT_W_MAX (1: a charged pack or none), in steps of 1 % (a new value recomputes the feasibility's
        # caches), and why arming is refused ('' if it is not)
        self.w_max_scale = 1.0
        self.battery_refusal: Callable[[float], str] = lambda _t: ""

    # --- helpers -------------------------------------------------------------------------------
    def _event(self, msg: str, severity: Severity = Severity.INFO) -> None:
        self.text = msg[:TEXT_MAX]
        self.severity = severity
        self.events.append((msg, severity))
        self.n_events += 1
        if len(self.events) > 200:  # the recent ones (the process sends each one on as it happens)
            del self.events[:100]
        log.info(msg)

    def event(self, msg: str, severity: Severity = Severity.INFO) -> None:
        """Report something that happened (the status text; logged)."""
        self._event(msg, severity)

    def cruise(self) -> float:
        """The auto modes' speed: DO_CHANGE_SPEED's, else MPC_XY_CRUISE; within REF_V_MAX."""
        v = self.cruise_m_s if self.cruise_m_s is not None else self.p["MPC_XY_CRUISE"]
        return min(v, self.p["REF_V_MAX"])

    def limits(self, v_max: float | None = None) -> ReferenceLimits:
        """The reference limits of the parameters, with speed limit ``v_max`` (None: the cruise speed)."""
        p = self.p
        v = min(v_max, p["REF_V_MAX"]) if v_max else self.cruise()
        return ReferenceLimits(v_max_m_s=v, a_max_m_s2=p["REF_A_MAX"], j_max_m_s3=p["REF_J_MAX"],
                               w_max_rad_s=p["REF_W_MAX"], wdot_max_rad_s2=p["REF_WDOT_MAX"])

    def _pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        y = self._y
        assert y is not None  # set by update/command/setpoint before anything reads it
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
        if self.ref is None:
            return self._pose()
        r = self.ref.sample(self._t)
        x, v, R = r[REF.X].copy(), r[REF.V], so3.quat_to_rot(r[REF.Q])
        speed = float(np.linalg.norm(v))
        if speed > 1e-3:
            x += v / speed * stop_distance(speed, self.limits(self.p["REF_V_MAX"]))
        return x, R

    def _start_ref_from_vehicle(self, v_max: float | None = None, moving: bool = False) -> None:
        """A reference at the vehicle's pose; ``moving``: its position on a velocity path from the
        vehicle's velocity, braking to a stop within the limits (a handover from a flight without
        a reference: a force setpoint's)."""
        x, R = self._pose()
        self.ref = FlightReference(self.limits(v_max), self._t, x, R)
        if moving:
            assert self._y is not None  # set by update/command/setpoint before anything reads it
            self.ref.path = VelocityPath(self._t, x, self._y[STATE.V])
            self.ref.fly(self._t, Demand.stop())

    def _retarget(self, x, R, v_max: float | None = None, v_ff=None, a_ff=None) -> None:
        if self.ref is None:
            self._start_ref_from_vehicle(v_max)
        assert self.ref is not None  # _start_ref_from_vehicle sets it
        self.ref.limits = self.limits(v_max)
        self.ref.set_target(self._t, x, R, v_ff=v_ff, a_ff=a_ff)

    def on_ground(self) -> bool:
        """Is the vehicle at rest on the ground (at home's height)? (The land detector.)"""
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        return self.detector.at_rest(self._y, self.rest_z)

    @property
    def thrust_share(self) -> float:
        """The last period's commanded upward thrust, a share of the weight (NaN: it did not fly): the
        desired rotor thrusts turned to world. Computed when asked (a landing), not every period."""
        F = self.thrust_b
        if F is None:
            return math.nan
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        w, x, y, z = self._y[STATE.Q].tolist()
        r2 = (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))  # R_wb's third row
        return sum(r2[a] * (F[a] + F[3 + a] + F[6 + a]) for a in range(3)) / self._weight_n

    def _touched(self) -> bool:
        """Ground contact (land_detector): near the ground by the estimate with the descent stopped, or
        pressing on it: low thrust for LND_LOW_T_S with the mean descent over it stopped, wherever the
        estimate puts the ground. Call it every period it is asked."""
        spd = self.p["LND_SPEED"]
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        z = float(self._y[STATE.X][2])
        if not ld.low_thrust(self.thrust_share):
            self._low_thrust_since = None
        elif self._low_thrust_since is None:
            self._low_thrust_since, self._low_thrust_z = self._t, z
        since = self._low_thrust_since
        pressed = since is not None and self._t - since >= ld.LND_LOW_T_S \
            and ld.descent_stopped(z - self._low_thrust_z, self._t - since, spd)
        return pressed or self.detector.contact(self._y, self.rest_z, spd)

    def _resting(self) -> bool:
        """At rest, for the landed timer: on idle rotors (after a contact), still by the estimate or at rest
        by the IMU, at any height, since nothing but the ground holds up a vehicle on idle rotors; before
        a contact, the estimate's at-rest near the ground (:meth:`on_ground`)."""
        if self._ground_hold or self._on_ground:
            assert self._y is not None  # set by update/command/setpoint before anything reads it
            return ld.still(self._y) or (self.imu_b is not None and ld.imu_at_rest(self.imu_b, self.g))
        return self.on_ground()

    def foot_height(self) -> float:
        """How far the lowest foot is above the ground at home [m] (the land detector)."""
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        return self.detector.foot_height(self._y, self.rest_z)

    @property
    def in_air(self) -> bool:
        """Airborne, by the land detector's state (landed state not ON_GROUND)."""
        return self.landed not in (LandedState.ON_GROUND, LandedState.UNDEFINED)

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
        assert self.ref is not None  # _start_ref_from_vehicle sets it
        return self.ref.sample(self._t)

    def reached(self, tol_m: float) -> bool:
        """Has the reference settled, with the vehicle within tol_m of it? (No reference: no.)"""
        if self.ref is None:
            return False
        r = self.ref.sample(self._t)
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        return bool(self.ref.settled(self._t) and np.linalg.norm(self._y[STATE.X] - r[REF.X]) < tol_m)

    def take_off_to(self, z_w: float, v_max: float | None = None) -> NDArray[np.float64]:
        """Climb (from the vehicle's pose) to world height z_w, level; landed state TAKEOFF. The target."""
        x, R = self._pose()
        self._start_ref_from_vehicle(v_max)
        assert self.ref is not None  # _start_ref_from_vehicle sets it
        target = np.array([x[0], x[1], z_w])
        self.ref.set_target(self._t, target, level_with_yaw(R))
        self.landed = LandedState.TAKEOFF
        self._on_ground = False
        self._flown = True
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
        self._brake(AttitudeDemand.target(level_with_yaw(self._ref_pose()[1])))
        self.landed = LandedState.LANDING
        self._landing_descent = False
        self._on_ground_since = None
        self._contact = False
        self.contact_t = None
        self._low_thrust_since = None
        self._event("landing")

    def landing_step(self, ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance a landing: once level, descend; LND_DET_T at rest on the ground is a touchdown,
        which disarms (Trigger.TOUCHDOWN). ``ref``: the reference now; returns this period's."""
        t = self._t
        assert self.ref is not None  # a landing flies a reference (start_landing's _brake)
        if not self._landing_descent and self.ref.settled(t):
            # level: now descend below the ground so touchdown is certain; the reference's speed
            # limit is the landing speed
            x, R = self._ref_pose()
            below = self.rest_z - 0.5
            self._retarget(np.array([x[0], x[1], below]), R, v_max=self.p["LND_SPEED"])
            self._landing_descent = True
            ref = self.ref.sample(t)
        if self._landing_descent and not self._contact and self._touched():
            self._contact = True
            self.contact_t = t
            self._event("ground contact on the base's edge: turning onto the feet" if self.edge_landing
                        else "ground contact: rotors to idle")
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        self._ground_hold = self._contact and (not self.edge_landing or on_feet(self._y))
        if self._landing_descent and self._resting():
            if self._on_ground_since is None:
                self._on_ground_since = t
            elif t - self._on_ground_since >= self.p["LND_DET_T"]:
                self._on_ground_since = None
                self._fire(Trigger.TOUCHDOWN)
        else:
            self._on_ground_since = None
        return ref

    def hold(self) -> tuple[Result, str]:
        """Switch to HOLD (SET_MODE HOLD)."""
        return self.set_mode(FlightMode.HOLD)

    def return_home(self) -> tuple[Result, str]:
        """Switch to RETURN (the RETURN command)."""
        return self._fire(Trigger.RETURN)

    # --- the transition table's guards and actions (rows: autopilot/modes/table.py) -------------------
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
        if self._force_n is not None and row.target not in (None, FlightMode.OFFBOARD):
            self._end_force()
        ACTIONS[row.action](self, args)
        if row.target is not None:
            self.mode = row.target
        return Result.ACCEPTED, ""

    def _check_not_yet_armed(self, _a: Args) -> str:
        return "already armed" if self.armed else ""

    def _check_not_yet_disarmed(self, _a: Args) -> str:
        return "" if self.armed else "already disarmed"

    def _check_pre_arm(self, a: Args) -> str:
        if a.force:
            return ""
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        if not np.all(np.isfinite(self._y)):
            return "state not finite"
        # disarmed, the rotors stopped: at rest is on the ground, as near it as the estimate's height is known
        # (outdoors, GNSS and a barometer put it metres off: 1.9 m standard deviation after 3 s)
        if not (self._resting() and self.foot_height() < ld.LND_CONTACT_M + 3.0 * self.height_sigma_m):
            return "not on the ground"
        tilt = tilt_deg(so3.quat_to_rot(self._y[STATE.Q]))
        if tilt > self.p["ARM_TILT_MAX"]:
            return f"tilted {tilt:.0f} deg > ARM_TILT_MAX"
        return self.battery_refusal(self._t) or self._fence_arming_refusal()

    def _fence_arming_refusal(self) -> str:
        """PX4's geofence pre-arm check (GeofenceChecks): outside the fence, with an action, no arming."""
        f = self.fence
        if not f.defined or f.action == gf.GeofenceAction.NONE:
            return ""
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        why = f.target_ok(self._y[STATE.X])
        return f"vehicle outside the geofence ({why})" if why else ""

    # --- the geofence's lists and parameters ------------------------------------------------------------
    def set_fence_params(self) -> str:
        """The GF_* parameters changed: the fence again, with the areas in force; '' or why it stays."""
        try:
            self.fence = gf.Fence.from_params(self.p, self.fence.areas, self.home)
        except gf.FenceError as exc:  # the parameters' own checks refuse what this could raise
            self._event(f"geofence unchanged: {exc}", Severity.WARNING)
            return str(exc)
        return ""

    def fence_set(self, list_id: int, count: int) -> tuple[Result, str]:
        """FENCE_SET: the staged fence items as the geofence's areas (count 0 clears), unless they make
        no fence, or home (or, in the air with an action, the vehicle) is outside them."""
        r, why, items = self.mission.store.take_fence(list_id, count)
        if r != Result.ACCEPTED:
            return r, why
        try:
            fence = gf.Fence.from_params(self.p, gf.areas_from_items(items), self.home)
        except gf.FenceError as exc:
            return Result.DENIED, str(exc)
        here = None
        if self._y is not None and self.in_air and fence.action != gf.GeofenceAction.NONE:
            here = self._y[STATE.X]
        why = fence.upload_refusal(here)
        if why:
            return Result.DENIED, why
        self.mission.store.set_fence(list_id, items)
        self.fence = fence
        n = len(fence.areas)
        self._event(f"geofence of {n} area{'s' if n != 1 else ''}" if n else "geofence areas cleared")
        return Result.ACCEPTED, ""

    def mission_refusal(self, items: list[MissionItem]) -> str:
        """'' if every item's position is inside the geofence, else the first one's reason (PX4's
        MissionFeasibilityChecker::checkGeofence: whatever GF_ACTION). A component an item keeps
        (NaN) is home's: a takeoff's x, y are where the vehicle stands."""
        f = self.fence
        if not f.defined:
            return ""
        for i, it in enumerate(items):
            if it.action not in (MissionAction.WAYPOINT, MissionAction.TAKEOFF, MissionAction.LAND):
                continue
            x = np.where(np.isfinite(it.x_w), it.x_w, self.home if self._y is None else self._y[STATE.X])
            if not math.isfinite(it.x_w[2]):
                x[2] = self.home[2] + self.rest_height  # a height kept: checked on the ground's
            why = f.target_ok(x)
            if why:
                return f"item {i}: {why}"
        return ""

    def _check_mode_armable(self, a: Args) -> str:
        if a.force:
            return ""
        m = self.mode
        if m not in ARMABLE:
            return f"not in {m.name}"
        if m == FlightMode.OFFBOARD and not self.offboard.available(self._t, self.p["COM_OF_LOSS_T"]):
            return "no offboard setpoint within COM_OF_LOSS_T"
        if m in STICK_MODES:
            return self.sticks.arming_refusal(self._t)
        return ""

    def _check_disarm_safe(self, a: Args) -> str:
        if self.in_air and not self.on_ground() and not a.force:
            return "in the air (use force to kill)"
        return ""

    def _check_armed(self, _a: Args) -> str:
        return "" if self.armed else "not armed"

    def _check_airborne_now(self, _a: Args) -> str:
        return "" if self.in_air else "on the ground: take off first"

    def _check_not_flying(self, _a: Args) -> str:
        return "already flying" if self.in_air and self.mode != FlightMode.IDLE else ""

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

    def _check_offboard_signal(self, _a: Args) -> str:
        if not self.armed or self.offboard.available(self._t, self.p["COM_OF_LOSS_T"]):
            return ""
        return "no setpoint within COM_OF_LOSS_T (send one first)"

    def _check_sticks(self, a: Args) -> str:
        if not self.armed or a.failsafe or self.sticks.fresh(self._t):
            return ""
        return "no sticks (MANUAL_CONTROL within COM_RC_LOSS_T)"

    def _orbit_of(self, a: Args) -> Orbit:
        prev = self.orbit if self.mode == FlightMode.ORBIT else None
        x, _ = self._ref_pose()
        return new_orbit(prev, a.orbit, x, int(self.p["MC_ORBIT_YAW_MOD"]))

    def _check_orbit_valid(self, a: Args) -> str:
        yb = a.orbit[2]
        if math.isfinite(yb) and yb not in {float(v) for v in OrbitYaw}:
            return f"yaw behaviour {yb:g} unknown"
        o = self._orbit_of(a)
        why = orbit_refusal(o.radius_m, self.p["MC_ORBIT_RAD_MAX"])
        if why:
            return why
        if not (math.isfinite(o.speed_m_s) and o.speed_m_s <= self.p["REF_V_MAX"] * 10):
            return "speed not finite"
        return self._envelope(o.centre_w)

    def _check_disarmed(self, _a: Args) -> str:
        return "use land or disarm" if self.armed else ""

    def _check_mission_loaded(self, _a: Args) -> str:
        return "" if self.mission.items else "no mission uploaded"

    def _check_mission_items(self, a: Args) -> str:
        return self.mission.check_start(a.first, a.last, self.mission_refusal)

    def _check_target_feasible(self, a: Args) -> str:
        x, _ = self._ref_pose()
        tgt, R = self._reposition_pose(a)
        return self.infeasible(R, move_w=tgt - x)

    def _check_climb_feasible(self, _a: Args) -> str:
        """A takeoff's, or a mission's (its items fly level)."""
        _, R = self._ref_pose()
        return self.infeasible(level_with_yaw(R), move_w=(0.0, 0.0, 1.0))

    # actions (their descriptions: table.Act)
    def _arm(self, a: Args) -> None:
        self.armed = True
        self._armed_t = self._t
        self._flown = False
        self._on_ground = True
        self._landed_t = None
        self.sticks.armed(self._t)
        self._event("armed" + (" (forced)" if a.force else ""))

    def _do_disarm(self, why: str, severity: Severity = Severity.INFO) -> None:
        self.armed = False
        self.mode = FlightMode.IDLE
        self.ref = None
        self._on_ground = True
        self._lifting = False
        self._event(why, severity)

    def _disarm(self, a: Args) -> None:
        self._do_disarm("disarmed" + (" (forced)" if a.force else ""))

    def _takeoff(self, a: Args) -> None:
        h = self._takeoff_height(a)
        self.take_off_to(self.rest_z + h)
        self._event(f"takeoff to {h:.2f} m")

    def _land(self, _a: Args) -> None:
        if self.mode == FlightMode.LAND and self.landed == LandedState.LANDING:
            return  # landing already (in contact, maybe): LAND again changes nothing, as PX4's same mode again
        self.start_landing()

    def return_destination(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], int]:
        """Where RETURN goes from x: the nearest (horizontally) of home and the rally points with
        RTL_TYPE 0, of the rally points alone with 1 (home when there are none), as PX4's RTL picks
        its safe point; (its position, the rally point's index or -1 for home)."""
        rally = self.mission.store.rally
        places = ([] if rally and self.p["RTL_TYPE"] == 1 else [(self.home, -1)]) + \
            [(r, i) for i, r in enumerate(rally)]
        return min(places, key=lambda pi: float(np.hypot(*(pi[0][0:2] - x[0:2]))))

    def _return(self, _a: Args) -> None:
        x, R = self._ref_pose()
        dest, i = self.return_destination(x)
        z = max(x[2], self.rest_z + self.p["TKO_HEIGHT"])
        self._retarget(np.array([dest[0], dest[1], z]), level_with_yaw(R))
        self._event("returning home" if i < 0 else f"returning to rally point {i}")

    def _reposition_pose(self, a: Args) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        tgt, R = self._reposition_target(a)
        if math.isfinite(a.target[3]):
            R = so3.rot_z(a.target[3]) @ level_with_yaw(R).T @ R
        return tgt, R

    def _reposition(self, a: Args) -> None:
        tgt, R = self._reposition_pose(a)
        v = a.speed_m_s if math.isfinite(a.speed_m_s) and a.speed_m_s > 0 else None
        self._retarget(tgt, R, v_max=v)
        self._event("reposition")

    def _hold(self, _a: Args) -> None:
        if self.armed and not self._on_ground:
            self._brake()
        self._event("hold")

    def _brake(self, attitude: AttitudeDemand | None = None) -> None:
        """Stop and hold: a velocity path brakes where it is (handing its braking state to the planner
        would overshoot and come back), a plan stops at its stopping distance. ``attitude``: the
        attitude to turn to meanwhile (None: as it goes)."""
        if self.ref is not None and self.ref.flying:
            self.ref.fly(self._t, Demand.stop(), attitude or AttitudeDemand())
            return
        x, R = self._stop_point()
        self._retarget(x, R if attitude is None or attitude.R_wb is None else attitude.R_wb)

    def _offboard(self, _a: Args) -> None:
        self._applied = None
        self._event("offboard")

    def _level_now(self) -> None:
        """A stick mode begins level (the heading kept): the attitude switch tilts it."""
        if self.ref is not None and self.armed and not self._on_ground:
            self.ref.turn(self._t, AttitudeDemand.target(level_with_yaw(self._ref_pose()[1])))

    def _posctl(self, _a: Args) -> None:
        self._level_now()
        self._event("position mode")

    def _altctl(self, _a: Args) -> None:
        self._level_now()
        self._event("altitude mode")

    def _orbit(self, a: Args) -> None:
        o = self._orbit_of(a)
        if self.ref is None:
            self._start_ref_from_vehicle()
        self.orbit = o
        self._event(f"orbit: radius {o.radius_m:.1f} m at {o.capped_speed(self.p['REF_A_MAX']):.1f} m/s")

    def _follow(self, _a: Args) -> None:
        if self.ref is None:
            self._start_ref_from_vehicle()
        self._event("follow target" + ("" if self.follow.fresh(self._t) else ": no target yet, holding"))

    def _mission(self, a: Args) -> None:
        self.mission.start(self, a.first, a.last)

    def _idle(self, a: Args) -> None:
        pass

    def _takeoff_done(self, _a: Args) -> None:
        self.landed = LandedState.IN_AIR
        self._event("takeoff complete: hold")

    def _touchdown(self, _a: Args) -> None:
        self.landed = LandedState.ON_GROUND
        self._do_disarm("landed: disarmed")

    def _idle_timeout(self, a: Args) -> None:
        self._do_disarm(a.text or "auto-disarmed", Severity.NOTICE)

    def _failsafe_disarm(self, a: Args) -> None:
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
        if c == Command.FENCE_SET:
            if not (math.isfinite(params[0]) and math.isfinite(params[1])):
                return Result.DENIED, "fence set: list id and count needed"
            return self.fence_set(int(params[0]), int(params[1]))
        if c == Command.RALLY_SET:
            if not (math.isfinite(params[0]) and math.isfinite(params[1])):
                return Result.DENIED, "rally set: list id and count needed"
            r, why = self.mission.store.commit_rally(int(params[0]), int(params[1]))
            if r == Result.ACCEPTED:
                n = len(self.mission.store.rally)
                self._event(f"{n} rally points" if n else "rally points cleared")
            return r, why
        if c == Command.MISSION_CURRENT:
            if not math.isfinite(params[0]):
                return Result.DENIED, "mission current: no item"
            return self.mission.set_current(self, int(params[0]))
        if c == Command.CHANGE_SPEED:
            return self._change_speed(params[1])
        if c == Command.MISSION_START and self.mode == FlightMode.MISSION and not math.isfinite(params[0]) \
                and not math.isfinite(params[1]):
            return Result.ACCEPTED, ""  # flying the mission already, and no items given: nothing to restart
        trigger = COMMAND_TRIGGERS.get(c)
        if trigger is None:
            return Result.UNSUPPORTED, f"{c.name} is not a flight command"
        return self._fire(trigger, command_args(c, params))

    def _change_speed(self, speed: float) -> tuple[Result, str]:
        """MAV_CMD_DO_CHANGE_SPEED: the auto modes' speed from their next target (<= 0 or NaN: the default)."""
        self.cruise_m_s = speed if math.isfinite(speed) and speed > 0 else None
        self._event(f"speed {self.cruise():.1f} m/s")
        return Result.ACCEPTED, ""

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

    def apply_failsafe(self, d: Decision) -> None:
        """Take a failsafe's action (autopilot/failsafe.py), unless the vehicle already does as much.
        PX4's position and altitude fallbacks need the sticks: without them, a hold."""
        action, text = d.action, d.text
        if action == Action.WARN:
            self._event(d.text, Severity.WARNING)
            return
        if action in (Action.POSCTL, Action.ALTCTL) and not self.sticks.fresh(self._t):
            action, text = Action.HOLD, f"{d.text}, no sticks: hold"
        d = Decision(d.failsafe, action, d.age_s, text)
        if not escalates(action, self.mode, self.armed) or FAILSAFE_TRIGGERS[action] == MODE_TRIGGERS.get(self.mode):
            doing = f": already {self.mode.name.lower()}" if self.armed else ""
            self._event(f"failsafe: {d.text}{doing}", Severity.CRITICAL)
            return
        if action != Action.DISARM:  # a disarm's own status text is the failsafe's
            self._event(f"failsafe: {d.text}", Severity.CRITICAL)
        self._fire(FAILSAFE_TRIGGERS[action], Args(text=f"failsafe: {d.text}", failsafe=True))

    def takeoff_pending(self, t: float) -> None:
        """A takeoff was asked for and waits (the flight kernels of a first start): armed on the ground,
        the vehicle does not auto-disarm meanwhile; the idle time counts again from now."""
        if self.armed and not self.in_air:
            self._armed_t = t
            if self._landed_t is not None:
                self._landed_t = t

    # --- the envelope and feasibility (autopilot/feasibility.py) ------------------------------------
    def _envelope(self, x: NDArray[np.float64]) -> str:
        d = float(np.linalg.norm(x - self.home))
        if d > self.p["SP_POS_MAX"]:
            return f"{d:.0f} m from home > SP_POS_MAX"
        if x[2] - self.home[2] < self.p["SP_ALT_MIN"]:
            return f"height {x[2] - self.home[2]:.2f} m < SP_ALT_MIN"
        if self.fence.refuses_targets:  # PX4's geofence_allows_position: not with GF_ACTION none or warning
            return self.fence.target_ok(x)
        return ""

    def w_max(self) -> float:
        """The rotors' top speed now [rad/s]: MOT_W_MAX at the battery's voltage."""
        return self.p["MOT_W_MAX"] * self.w_max_scale

    def feasibility(self, R_wb: NDArray[np.float64], a_w=(0.0, 0.0, 0.0)) -> Feasibility | None:
        """The thrusts a hold at R_wb, accelerating at a_w, asks for (None: no model)."""
        fm = self.feasibility_model
        if fm is None:
            return None
        fm.w_max = self.w_max()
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
            np.array([self.w_max(), self.p["FEAS_MARGIN"], self.p["REF_A_MAX"]]).tobytes()
        if self._feasible_cache is not None and self._feasible_cache[0] == key:
            return self._feasible_cache[1]
        f = self.feasibility(R_wb, a)
        assert f is not None  # None only without a model, returned above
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
        fm.w_max = self.w_max()
        c = self._a_max_cache
        if c is None or c[0] != fm.w_max or (not np.array_equal(c[1], R) and self._t - c[2] >= A_MAX_EVERY_S):
            self._a_max_cache = (fm.w_max, R, self._t, fm.max_accelerations(R))
        if self.mode == FlightMode.OFFBOARD and self._force_n is not None:
            margin = fm.check_force(R, self._force_n).margin
        else:
            margin = fm.check(R, r[REF.A]).margin
        assert self._a_max_cache is not None  # computed above when it was None
        return margin, self._a_max_cache[3].copy()

    def force_fresh(self) -> bool:
        """Is a force (or a collective thrust) flown now, the position loop off?"""
        return self._force_n is not None

    def _force_refused(self, R_wb: NDArray[np.float64], f_b: NDArray[np.float64]) -> str:
        fm = self.feasibility_model
        if fm is None:
            return "force and thrust setpoints need the vehicle model"
        fm.w_max = self.w_max()
        f = fm.check_force(R_wb, np.asarray(f_b, float) * fm.force_full_scale_n)
        why = f.reason()
        if not why and f.margin < self.p["FEAS_MARGIN"]:
            why = f"margin {f.margin:.2f} < FEAS_MARGIN"
        return why

    # --- inputs: setpoints, sticks, a target -----------------------------------------------------------
    def setpoint(self, rec, t: float, y: NDArray[np.float64]) -> str:
        """Take an offboard setpoint (a decoded messages.SETPOINT); '' or why it was refused. A refusal
        is counted, and told at most every REJECT_TEXT_EVERY_S per reason. It is flown from the next
        update on (:class:`autopilot.modes.offboard.OffboardInput` pairs it)."""
        self._t, self._y = t, y
        try:
            sp = ob.Setpoint.of_record(rec, t)
            why = ob.check(sp) or self._setpoint_refused(sp)
        except (ValueError, KeyError) as exc:
            why = f"malformed setpoint: {exc}"
        if why:
            self.rejected_setpoints += 1
            last = self._rejected_at.get(why)
            if last is None or t - last >= REJECT_TEXT_EVERY_S or t < last:
                self._rejected_at[why] = t
                self._event("setpoint rejected: " + why, Severity.WARNING)
            return why
        self.offboard.take(sp)
        return ""

    def _setpoint_refused(self, sp: ob.Setpoint) -> str:
        """The envelope (positions, the axes not given: the reference's) and the model (attitudes,
        forces, a pose's move)."""
        m = sp.mask
        if m & SM.POSITION:
            xr, _ = self._ref_pose()
            x = np.array([sp.x_w[0] if m & SM.POS_XY else xr[0], sp.x_w[1] if m & SM.POS_XY else xr[1],
                          sp.x_w[2] if m & SM.POS_Z else xr[2]])
            why = self._envelope(x)
            if why and not (not self.in_air and x[2] <= self.rest_z):  # on the ground: a setpoint there idles
                return "outside the envelope: " + why
        if m & SM.FORCE:
            return self._force_refused(sp.R_wb, sp.f_b)
        if m & SM.THRUST and m & SM.ATTITUDE and not m & SM.TRANSLATION:
            return self._force_refused(sp.R_wb, np.array([0.0, 0.0, float(sp.f_b[2])]))
        if sp.all_position():  # a pose: held at its attitude, with its acceleration, and the move to it
            xr, Rr = self._ref_pose()
            R = sp.R_wb if m & SM.ATTITUDE else so3.rot_z(sp.yaw_rad) if m & SM.YAW else \
                (self.ref.target[1] if self.ref is not None else Rr)
            a = sp.a_w if m & SM.ACCELERATION else None
            return self.infeasible(R, a, sp.x_w - xr)
        if m & SM.ATTITUDE:
            return self.infeasible(sp.R_wb)
        return ""

    def on_sticks(self, rec, t: float) -> str:
        """A MANUAL record (the sticks); '' or why it is ignored (COM_RC_IN_MODE)."""
        return self.sticks.take(Sticks.of_record(rec, t))

    def on_target(self, pos_w, vel_w, t: float) -> None:
        """A followed target's position and velocity (world ENU; vel_w None: not given)."""
        here = self._y[STATE.X] if self._y is not None else self.home
        self.follow.take(Target(t, np.asarray(pos_w, float), None if vel_w is None else np.asarray(vel_w, float)),
                         here)

    def setpoint_age(self, t: float) -> float | None:
        """Simulated seconds since the last valid offboard setpoint (None: none yet)."""
        return self.offboard.age(t)

    def sticks_age(self, t: float) -> float | None:
        return self.sticks.age(t)

    def orbit_status(self) -> tuple[NDArray[np.float64], float, float, int] | None:
        """In ORBIT: (centre, radius, speed, yaw behaviour); else None."""
        if self.mode != FlightMode.ORBIT or self.orbit is None:
            return None
        o = self.orbit
        return o.centre_w.copy(), o.radius_m, o.capped_speed(self.p["REF_A_MAX"]), int(o.yaw)

    # --- periodic -----------------------------------------------------------------------------
    def update(self, t: float, y: NDArray[np.float64]) -> Output:
        """Transitions that depend on time and state; what to do this period."""
        self._t, self._y = t, y
        self._ground_hold = False  # set by landing_step, in LAND and in a mission's landing
        m = self.mode
        if m != FlightMode.MISSION:
            self.mission.pause()
        if m != FlightMode.OFFBOARD:
            self._force_n = None
        if m == FlightMode.TRAJECTORY:
            tr = self.trajectory
            return Output(OutputKind.FLY, ref=tr.at(t) if hasattr(tr, "at") else tr.sample(t)[0])
        if not self.armed:
            self.landed = LandedState.ON_GROUND
            self._on_ground = True
            return Output(OutputKind.HOLD)
        return STEPS[m](self)

    def _idle_output(self) -> Output:
        return Output(OutputKind.HOLD, spin_rad_s=self.spin_sign * self.p["IDLE_SPIN"])

    def _fly_output(self) -> Output:
        assert self.ref is not None  # the flying modes' steps run with a reference
        self.ref.advance(self._t)
        return Output(OutputKind.FLY, ref=self.ref.sample(self._t))

    def _step_idle(self) -> Output:
        return self._on_the_ground()

    def _on_the_ground(self) -> Output:
        """Armed on the ground: idle; landed after LND_DET_T at rest; the auto-disarm."""
        t = self._t
        if self.landed != LandedState.ON_GROUND and (self._touch_t is None or self._resting()
                                                     and t - self._touch_t >= self.p["LND_DET_T"]):
            self.landed = LandedState.ON_GROUND
            self._landed_t = t
            self.ref = None
            if self._touch_t is not None:
                self._event("landed")
        if self.landed == LandedState.ON_GROUND:
            since, param = (self._landed_t, "COM_DISARM_LAND") if self._flown and self._landed_t is not None \
                else (self._armed_t, "COM_DISARM_PRFLT")
            limit = self.p[param]
            if limit > 0 and t - since > limit:
                what = "after landing" if param == "COM_DISARM_LAND" else "without takeoff"
                self._fire(Trigger.IDLE_TIMEOUT, Args(text=f"auto-disarmed: {limit:g} s on the ground {what}"))
                return Output(OutputKind.HOLD)
        return self._idle_output()

    def _lift_off(self) -> None:
        """From the ground: a reference at the vehicle, level; TAKEOFF until clear."""
        x, R = self._pose()
        self.ref = FlightReference(self.limits(self.p["REF_V_MAX"]), self._t, x, level_with_yaw(R))
        self._on_ground = False
        self._lifting = True
        self._touch_t = None
        self._low_thrust_since = None
        self._flown = True
        self.landed = LandedState.TAKEOFF
        self._applied = None
        self._event("lift-off")

    def _ground_mode(self, asks_up: bool, apply: Callable[[], Output]) -> Output:
        """A mode that may idle on the ground (table.GROUND_MODES): lift off when its input asks up,
        land on a ground contact when its reference is not above the ground."""
        if self._on_ground:
            if not asks_up:
                return self._on_the_ground()
            self._lift_off()
        if self.ref is None:  # in the air without one (a forced arm in flight): from the vehicle's motion
            self._start_ref_from_vehicle(self.p["REF_V_MAX"], moving=True)
        out = apply()
        if self._lifting and self.foot_height() > LIFTOFF_CLEAR_M:
            self._lifting = False
            self.landed = LandedState.IN_AIR
            self._applied = None
        elif not self._lifting and self.landed in (LandedState.TAKEOFF, LandedState.LANDING):
            self.landed = LandedState.IN_AIR  # clear of the ground: a lift-off done, or a landing given up (HOLD)
        down = not self._lifting and out.ref is not None and out.ref[REF.X][2] <= self.rest_z + 0.05 and not asks_up
        if not down:
            self._low_thrust_since = None  # the pressing timer counts only while the reference is on the ground
        if down and self._touched():
            self._on_ground = True
            self._touch_t = self._t
            self.landed = LandedState.LANDING
            self._event("ground contact: rotors to idle")
            return self._idle_output()
        return out

    def _level_if_lifting(self, att: AttitudeDemand) -> AttitudeDemand:
        if not self._lifting:
            return att
        assert self.ref is not None
        return AttitudeDemand.target(self.ref.plan.target[1])

    def _step_hold(self) -> Output:
        if self._on_ground:
            return self._on_the_ground()
        return self._ground_mode(False, self._fly_output)

    def _step_takeoff(self) -> Output:
        out = self._fly_output()
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        if self.reached(TAKEOFF_DONE_M):
            self._fire(Trigger.TAKEOFF_DONE)
        elif self._y[STATE.X][2] - self.home[2] - self.rest_height > 0.1:
            self.landed = LandedState.TAKEOFF
        return out

    def _step_return(self) -> Output:
        self.landed = LandedState.IN_AIR
        out = self._fly_output()
        if self.reached(HOME_REACHED_M):
            self._fire(Trigger.HOME_REACHED)
            return self._fly_output()
        return out

    def _step_land(self) -> Output:
        assert self.ref is not None  # the flying modes' steps run with a reference
        self.ref.advance(self._t)
        ref = self.landing_step(self.ref.sample(self._t))
        if not self.armed:
            return Output(OutputKind.HOLD)
        if self._ground_hold:
            return self._idle_output()
        return Output(OutputKind.FLY, ref=ref)

    def _step_mission(self) -> Output:
        if self.ref is not None:
            self.ref.advance(self._t)
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        ref = self.mission.update(self, self._t, self._y)
        if not self.armed:  # the mission landed
            return Output(OutputKind.HOLD)
        if self._ground_hold:
            return self._idle_output()
        return Output(OutputKind.FLY, ref=ref)

    # offboard
    def _step_offboard(self) -> Output:
        p = self.offboard.pairing(self._t)
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        R_now = so3.quat_to_rot(self._y[STATE.Q])
        up = self._on_ground and ob.asks_up(p, float(self._y[STATE.X][2]), self._weight_fraction(), R_now)
        return self._ground_mode(up, lambda: self._fly_offboard(p))

    def _weight_fraction(self) -> float:
        fm = self.feasibility_model
        if fm is None:
            return math.inf
        mdl = fm.model
        return mdl.m_total * mdl.g / fm.force_full_scale_n

    def _fly_offboard(self, p: ob.Pairing) -> Output:
        t, ref = self._t, self.ref
        if self._force_n is not None and p.flown is not ob.Flown.FORCE:
            self._end_force()
            ref = self.ref
            self._event("force setpoints stopped: " + ("to the setpoints" if p.translation else "holding here"),
                        Severity.NOTICE)
        key = p.key() + (self._lifting,)
        if key != self._applied:
            self._applied = key
            att = self._level_if_lifting(p.attitude)
            assert ref is not None  # OFFBOARD flies a reference (its entry, or _end_force's)
            ref.limits = self.limits(self.p["REF_V_MAX"])
            if p.flown is ob.Flown.POSE:
                tr = p.translation
                assert tr is not None  # a POSE pairing has a translation setpoint
                R = att.R_wb if att.kind is AttitudeKind.TARGET else ref.target[1]
                assert R is not None  # a TARGET demand carries its attitude
                v_ff = tr.v_w if tr.mask & SM.VELOCITY else None
                a_ff = tr.a_w if tr.mask & SM.ACCELERATION else None
                ref.set_target(t, tr.x_w, R, v_ff=v_ff, a_ff=a_ff)
            elif p.flown is ob.Flown.PATH:
                assert p.translation is not None  # a PATH pairing has a translation setpoint
                ref.fly(t, p.translation.demand(), att)
            elif p.flown in (ob.Flown.ATTITUDE, ob.Flown.FORCE):
                if ref.flying:
                    ref.fly(t, Demand.stop(), att)
                else:
                    ref.turn(t, att)
            elif ref.flying:  # BRAKE: nothing fresh
                ref.fly(t, Demand.stop(), att)
            else:
                ref.turn(t, att)
        if p.flown is ob.Flown.FORCE:
            return self._force_output(ob.body_force(p))
        return self._fly_output()

    def _end_force(self) -> None:
        """A force flight ends (its setpoints stale, or another mode): the reference from the vehicle's
        pose and motion, braking within the limits (the whole position loop's gain on its velocity
        flipped the VAs: 26 m/s^2 asked at 1.3 m/s); the attitude the force flew is kept."""
        R_f = self.ref.sample(self._t)[REF.Q] if self.ref is not None else None
        self._force_n = None
        self._start_ref_from_vehicle(self.p["REF_V_MAX"], moving=True)
        if R_f is not None:
            assert self.ref is not None  # _start_ref_from_vehicle sets it
            self.ref.turn(self._t, AttitudeDemand.target(so3.quat_to_rot(R_f)))
        self._applied = None

    def _force_output(self, f_b: NDArray[np.float64]) -> Output:
        """A body force (a fraction of full thrust): the reference's attitude, and at the vehicle's own
        position and velocity (no position error) an acceleration that makes (8) ask for the body
        force: m_b a + m g E3 = R_wb f_b."""
        fm = self.feasibility_model
        assert fm is not None  # force setpoints are refused without a model
        self._force_n = np.asarray(f_b, float) * fm.force_full_scale_n
        assert self.ref is not None  # the flying modes' steps run with a reference
        self.ref.advance(self._t)
        r = self.ref.sample(self._t).copy()
        mdl, y = fm.model, self._y
        assert y is not None  # set by update/command/setpoint before anything reads it
        r[REF.X], r[REF.V] = y[STATE.X], y[STATE.V]
        r[REF.A] = (so3.quat_to_rot(y[STATE.Q]) @ self._force_n - mdl.m_total * mdl.g * E3) / mdl.m_b
        return Output(OutputKind.FLY, ref=r)

    # the sticks
    def _step_posctl(self) -> Output:
        return self._step_sticks(altitude=False)

    def _step_altctl(self) -> Output:
        return self._step_sticks(altitude=True)

    def _step_sticks(self, altitude: bool) -> Output:
        t = self._t
        assert self._y is not None  # set by update/command/setpoint before anything reads it
        R_ref = self._ref_pose()[1] if self.ref is not None else so3.quat_to_rot(self._y[STATE.Q])
        v_path = self.ref.path.v if self.ref is not None and self.ref.path is not None else (0.0, 0.0, 0.0)
        cmd = self.sticks.altctl(t, R_ref, np.array(v_path)) if altitude else self.sticks.posctl(t, R_ref)
        up = self._on_ground and cmd.climb_m_s > ob.TAKEOFF_CLIMB_M_S

        def fly() -> Output:
            assert self.ref is not None  # _ground_mode flies only with a reference
            self.ref.limits = self.limits(self.p["REF_V_MAX"])
            self.ref.fly(t, cmd.demand, self._level_if_lifting(cmd.attitude), cmd.v_max)
            return self._fly_output()
        return self._ground_mode(up, fly)

    # orbit, follow
    def _step_orbit(self) -> Output:
        t, o = self._t, self.orbit
        assert o is not None and self.ref is not None  # ORBIT is entered with an orbit, in the air
        r = self.ref.sample(t)
        yaw_rate = self.sticks.posctl(t, so3.quat_to_rot(r[REF.Q])).attitude.w_w[2] \
            if o.yaw is OrbitYaw.RC_CONTROLLED else 0.0
        demand, att = o.command(r[REF.X], heading_of(so3.quat_to_rot(r[REF.Q])), self.p["REF_A_MAX"], yaw_rate)
        self.ref.limits = self.limits(self.p["REF_V_MAX"])
        self.ref.fly(t, demand, att)
        self.landed = LandedState.IN_AIR
        return self._fly_output()

    def _step_follow(self) -> Output:
        t = self._t
        assert self.ref is not None  # FOLLOW is entered in the air, with a reference
        r = self.ref.sample(t)
        demand, att, v_max = self.follow.command(t, self.home, heading_of(so3.quat_to_rot(r[REF.Q])), r[REF.X])
        self.ref.limits = self.limits(self.p["REF_V_MAX"])
        self.ref.fly(t, demand, att, v_max)
        self.landed = LandedState.IN_AIR
        return self._fly_output()


# --- the table's code: a guard's check and an action per enum value; a step per mode -----------------
_F = FlightManager
GUARD_CHECKS: dict[Guard, Callable[[FlightManager, Args], str]] = {
    Guard.NOT_YET_ARMED: _F._check_not_yet_armed, Guard.NOT_YET_DISARMED: _F._check_not_yet_disarmed,
    Guard.PRE_ARM: _F._check_pre_arm, Guard.MODE_ARMABLE: _F._check_mode_armable,
    Guard.DISARM_SAFE: _F._check_disarm_safe, Guard.ARMED: _F._check_armed,
    Guard.AIRBORNE_NOW: _F._check_airborne_now, Guard.NOT_FLYING: _F._check_not_flying,
    Guard.TAKEOFF_HEIGHT: _F._check_takeoff_height, Guard.IN_ENVELOPE: _F._check_in_envelope,
    Guard.TARGET_FEASIBLE: _F._check_target_feasible, Guard.CLIMB_FEASIBLE: _F._check_climb_feasible,
    Guard.OFFBOARD_SIGNAL: _F._check_offboard_signal, Guard.STICKS: _F._check_sticks,
    Guard.ORBIT_VALID: _F._check_orbit_valid, Guard.MISSION_LOADED: _F._check_mission_loaded,
    Guard.MISSION_ITEMS: _F._check_mission_items, Guard.DISARMED: _F._check_disarmed,
}  # SOURCE is the row's own: FlightManager._fire
assert set(GUARD_CHECKS) == set(Guard) - {Guard.SOURCE}

ACTIONS: dict[Act, Callable[[FlightManager, Args], None]] = {
    Act.ARM: _F._arm, Act.DISARM: _F._disarm, Act.TAKEOFF: _F._takeoff, Act.LAND: _F._land, Act.RETURN: _F._return,
    Act.REPOSITION: _F._reposition, Act.HOLD: _F._hold, Act.OFFBOARD: _F._offboard, Act.POSCTL: _F._posctl,
    Act.ALTCTL: _F._altctl, Act.ORBIT: _F._orbit, Act.FOLLOW: _F._follow, Act.MISSION: _F._mission,
    Act.IDLE: _F._idle, Act.TAKEOFF_DONE: _F._takeoff_done, Act.TOUCHDOWN: _F._touchdown,
    Act.IDLE_TIMEOUT: _F._idle_timeout, Act.FAILSAFE_DISARM: _F._failsafe_disarm,
}
assert set(ACTIONS) == set(Act)

STEPS: dict[FlightMode, Callable[[FlightManager], Output]] = {
    FlightMode.IDLE: _F._step_idle, FlightMode.TAKEOFF: _F._step_takeoff, FlightMode.HOLD: _F._step_hold,
    FlightMode.OFFBOARD: _F._step_offboard, FlightMode.LAND: _F._step_land, FlightMode.RETURN: _F._step_return,
    FlightMode.MISSION: _F._step_mission, FlightMode.POSCTL: _F._step_posctl, FlightMode.ALTCTL: _F._step_altctl,
    FlightMode.ORBIT: _F._step_orbit, FlightMode.FOLLOW: _F._step_follow,
}  # TRAJECTORY: update() itself (a scripted reference, armed or not)
assert set(STEPS) == set(FlightMode) - {FlightMode.TRAJECTORY}
assert set(STEPS) >= GROUND_MODES
