"""Flight modes, arming, landing detection and the offboard contract: a pure state machine.

Inputs: the vehicle state (sim time t [s], y), commands and setpoints. Output per update: what the
controllers should do (hold the VAs on the ground, or fly a reference). No clock, no transport.

Modes (messages.FlightMode): IDLE (on the ground; disarmed: gimbals hold, rotors stopped; armed:
rotors at idle), TAKEOFF, HOLD, OFFBOARD, LAND, RETURN, MISSION (autopilot/mission.py), TRAJECTORY
(a scripted reference). As in
PX4: offboard is entered only after setpoints arrived at >= 2 Hz for 1 s; when they stop, the
offboard-loss failsafe (autopilot/failsafe.py) applies COM_OBL_ACT through :meth:`apply_failsafe`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.failsafe import Action, Decision, escalates
from autopilot.mission import MissionRunner
from autopilot.params import ParamStore
from autopilot.reference import ReferenceLimits, SmoothReference, stop_distance
from tricopter_common import so3
from tricopter_common.layout import REF, STATE
from tricopter_common.messages import Command, FlightMode, LandedState, Result, SetpointMask, Severity

log = logging.getLogger("autopilot.modes")

AUTO_DISARM_IDLE_S = 10.0  # armed on the ground without taking off: disarm (PX4 COM_DISARM_PRFLT)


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
    return math.degrees(math.acos(max(-1.0, min(1.0, R_wb[2, 2]))))


class FlightManager:
    """Modes and transitions of one vehicle. ``rest_height_m``: base CM height when landed.

    Public to the mission runner (autopilot/mission.py ``Vehicle``): ``p``, ``mode``, ``armed``,
    ``landed``, :attr:`rest_z`, :meth:`event`, :meth:`has_reference`, :meth:`reference`,
    :meth:`reached`, :meth:`take_off_to`, :meth:`mark_in_air`, :meth:`go_to`,
    :meth:`start_landing`, :meth:`landing_step`, :meth:`hold`, :meth:`return_home`."""

    def __init__(self, params: ParamStore, spin_sign: int, rest_height_m: float,
                 home_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.p = params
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
        p = self.p
        return ReferenceLimits(v_max_m_s=v_max or p["REF_V_MAX"], a_max_m_s2=p["REF_A_MAX"],
                               j_max_m_s3=p["REF_J_MAX"], w_max_rad_s=p["REF_W_MAX"],
                               wdot_max_rad_s2=p["REF_WDOT_MAX"])

    def _pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        y = self._y
        return y[STATE.X].copy(), so3.quat_to_rot(y[STATE.Q])

    def _ref_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        r = self.ref.sample(self._t)
        return r[REF.X].copy(), so3.quat_to_rot(r[REF.Q])

    def _stop_point(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where a hold should stop: ahead of the reference by the planner's own stopping distance,
        so a vehicle switched to hold while moving brakes to a stop instead of overshooting the
        point of the switch and coming back (0.32 m at 1.5 m/s before)."""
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
        return (y[STATE.X][2] - self.rest_z < 0.05 and float(np.linalg.norm(y[STATE.V])) < 0.2
                and float(np.linalg.norm(y[STATE.W])) < 0.5)

    # --- the interface of the mission runner (autopilot/mission.py Vehicle) -------------------------
    @property
    def rest_z(self) -> float:
        """The base CM's world height when landed at home [m]."""
        return self.home[2] + self.rest_height

    def has_reference(self) -> bool:
        """Is there a flight reference (none before a takeoff and after a disarm)?"""
        return self.ref is not None

    def reference(self) -> NDArray[np.float64]:
        """The reference r now (tricopter_common.layout.REF)."""
        return self.ref.sample(self._t)

    def reached(self, tol_m: float) -> bool:
        """Has the reference settled, with the vehicle within tol_m of it?"""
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
        _, R = self._ref_pose()
        heading = level_with_yaw(R) if not math.isfinite(yaw_rad) else so3.rot_z(yaw_rad)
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
        self._event("landing")

    def landing_step(self, ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance a landing: once level, descend; LND_DET_T at rest on the ground is a touchdown,
        which disarms. ``ref``: the reference now; returns this period's."""
        t = self._t
        if not self._landing_descent and self.ref.settled(t):
            # level: now descend below the ground so touchdown is certain; the reference's speed
            # limit is the landing speed
            x, R = self._ref_pose()
            below = self.rest_z - 0.5
            self._retarget(np.array([x[0], x[1], below]), R, v_max=self.p["LND_SPEED"])
            self._landing_descent = True
            ref = self.ref.sample(t)
        if self._landing_descent and self.on_ground():
            if self._on_ground_since is None:
                self._on_ground_since = t
            elif t - self._on_ground_since >= self.p["LND_DET_T"]:
                self._on_ground_since = None
                self.landed = LandedState.ON_GROUND
                self._do_disarm("landed: disarmed")
        else:
            self._on_ground_since = None
        return ref

    def hold(self) -> tuple[Result, str]:
        """Switch to HOLD (SET_MODE HOLD)."""
        return self.set_mode(FlightMode.HOLD)

    def return_home(self) -> tuple[Result, str]:
        """Switch to RETURN (the RETURN command)."""
        return self._return()

    # --- commands -----------------------------------------------------------------------------
    def command(self, cmd: int, params: tuple[float, ...], t: float, y: NDArray[np.float64]) -> tuple[Result, str]:
        """Apply a command; returns its result and a reason (empty when accepted)."""
        self._t, self._y = t, y
        try:
            c = Command(cmd)
        except ValueError:
            return Result.UNSUPPORTED, f"unknown command {cmd}"
        if c == Command.ARM:
            return self._arm(force=params[0] == 1.0)
        if c == Command.DISARM:
            return self._disarm(force=params[0] == 1.0)
        if c == Command.TAKEOFF:
            return self._takeoff(params[0])
        if c == Command.LAND:
            return self._land()
        if c == Command.RETURN:
            return self._return()
        if c == Command.REPOSITION:
            return self._reposition(params)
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
        if c == Command.MISSION_START:
            if self.mode == FlightMode.MISSION and not math.isfinite(params[0]) and not math.isfinite(params[1]):
                return Result.ACCEPTED, ""
            return self._start_mission(params[0], params[1])
        return Result.UNSUPPORTED, f"{c.name} is not a flight command"

    def _arm(self, force: bool) -> tuple[Result, str]:
        if self.armed:
            return Result.ACCEPTED, "already armed"
        if not force:
            if not np.all(np.isfinite(self._y)):
                return Result.DENIED, "arming refused: state not finite"
            if not self.on_ground():
                return Result.DENIED, "arming refused: not on the ground"
            tilt = tilt_deg(so3.quat_to_rot(self._y[STATE.Q]))
            if tilt > self.p["ARM_TILT_MAX"]:
                return Result.DENIED, f"arming refused: tilted {tilt:.0f} deg > ARM_TILT_MAX"
        self.armed = True
        self.mode = FlightMode.IDLE
        self._armed_idle_since = self._t
        self._event("armed" + (" (forced)" if force else ""))
        return Result.ACCEPTED, ""

    def _disarm(self, force: bool) -> tuple[Result, str]:
        if not self.armed:
            return Result.ACCEPTED, "already disarmed"
        if self.landed != LandedState.ON_GROUND and not self.on_ground() and not force:
            return Result.DENIED, "disarm refused: in the air (use force to kill)"
        self._do_disarm("disarmed" + (" (forced)" if force else ""))
        return Result.ACCEPTED, ""

    def _do_disarm(self, why: str, severity: Severity = Severity.INFO) -> None:
        self.armed = False
        self.mode = FlightMode.IDLE
        self.ref = None
        self._event(why, severity)

    def _takeoff(self, height: float) -> tuple[Result, str]:
        if not self.armed:
            return Result.TEMPORARILY_REJECTED, "takeoff refused: not armed"
        if self.landed != LandedState.ON_GROUND and self.mode != FlightMode.IDLE:
            return Result.TEMPORARILY_REJECTED, "takeoff refused: already flying"
        h = height if (math.isfinite(height) and height > 0) else self.p["TKO_HEIGHT"]
        if h > 100.0:
            return Result.DENIED, f"takeoff refused: height {h:g} m > 100 m"
        self.take_off_to(self.rest_z + h)
        self.mode = FlightMode.TAKEOFF
        self._event(f"takeoff to {h:.2f} m")
        return Result.ACCEPTED, ""

    def _in_air_check(self) -> str:
        if not self.armed:
            return "not armed"
        if self.mode == FlightMode.IDLE:
            return "on the ground: take off first"
        return ""

    def _land(self) -> tuple[Result, str]:
        why = self._in_air_check()
        if why:
            return Result.TEMPORARILY_REJECTED, f"land refused: {why}"
        self.start_landing()
        self.mode = FlightMode.LAND
        return Result.ACCEPTED, ""

    def _return(self) -> tuple[Result, str]:
        why = self._in_air_check()
        if why:
            return Result.TEMPORARILY_REJECTED, f"return refused: {why}"
        x, R = self._ref_pose()
        z = max(x[2], self.rest_z + self.p["TKO_HEIGHT"])
        self._retarget(np.array([self.home[0], self.home[1], z]), level_with_yaw(R))
        self.mode = FlightMode.RETURN
        self._event("returning home")
        return Result.ACCEPTED, ""

    def _reposition(self, params: tuple[float, ...]) -> tuple[Result, str]:
        why = self._in_air_check()
        if why:
            return Result.TEMPORARILY_REJECTED, f"reposition refused: {why}"
        x, R = self._ref_pose()
        tgt = np.array([params[i] if math.isfinite(params[i]) else x[i] for i in range(3)])
        why = self._envelope(tgt)
        if why:
            return Result.DENIED, f"reposition refused: {why}"
        if math.isfinite(params[3]):
            R = so3.rot_z(params[3]) @ level_with_yaw(R).T @ R
        self._retarget(tgt, R)
        self.mode = FlightMode.HOLD
        self._event("reposition")
        return Result.ACCEPTED, ""

    def _start_mission(self, first: float, last: float) -> tuple[Result, str]:
        if not self.mission.items:
            return Result.DENIED, "mission refused: no mission uploaded"
        if not self.armed:
            return Result.TEMPORARILY_REJECTED, "mission refused: not armed"
        why = self.mission.check_start(first, last)
        if why:
            return Result.DENIED, f"mission refused: {why}"
        self.mission.start(self, first, last)
        self.mode = FlightMode.MISSION
        return Result.ACCEPTED, ""

    def set_mode(self, mode: int) -> tuple[Result, str]:
        try:
            m = FlightMode(mode)
        except ValueError:
            return Result.UNSUPPORTED, f"unknown mode {mode}"
        if m == self.mode:
            return Result.ACCEPTED, ""
        if m == FlightMode.TAKEOFF:
            return self._takeoff(float("nan"))
        if m == FlightMode.LAND:
            return self._land()
        if m == FlightMode.RETURN:
            return self._return()
        if m == FlightMode.MISSION:
            return self._start_mission(math.nan, math.nan)
        if m == FlightMode.HOLD:
            why = self._in_air_check()
            if why:
                return Result.TEMPORARILY_REJECTED, f"hold refused: {why}"
            x, R = self._stop_point()
            self._retarget(x, R)
            self.mode = FlightMode.HOLD
            self._event("hold")
            return Result.ACCEPTED, ""
        if m == FlightMode.OFFBOARD:
            why = self._in_air_check()
            if why:
                return Result.TEMPORARILY_REJECTED, f"offboard refused: {why}"
            if not self.offboard_stream_ok():
                return Result.TEMPORARILY_REJECTED, "offboard refused: no setpoint stream (>= 2 Hz for 1 s)"
            self.mode = FlightMode.OFFBOARD
            self._event("offboard")
            return Result.ACCEPTED, ""
        if m == FlightMode.IDLE:
            return Result.DENIED, "use land or disarm"
        return Result.UNSUPPORTED, f"mode {m.name} not supported"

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

    def setpoint(self, mask: int, x_w, q_wb, v_ff, a_ff, t: float, y: NDArray[np.float64],
                 apply: bool = True) -> str:
        """Take an offboard pose setpoint; returns '' or the reason it was rejected.

        apply=False checks it and counts it for the stream rule, without replanning (used for all
        but the newest of several queued setpoints)."""
        self._t, self._y = t, y
        why = ""
        vals = np.concatenate([np.ravel(x_w), np.ravel(q_wb), np.ravel(v_ff), np.ravel(a_ff)])
        if not np.all(np.isfinite(vals)):
            why = "non-finite setpoint"
        elif not mask & (SetpointMask.POSITION | SetpointMask.ATTITUDE):
            why = "setpoint has neither position nor attitude"
        elif mask & SetpointMask.POSITION and self._envelope(np.asarray(x_w, float)):
            why = "setpoint outside the envelope: " + self._envelope(np.asarray(x_w, float))
        elif mask & SetpointMask.ATTITUDE and abs(float(np.linalg.norm(q_wb)) - 1.0) > 1e-3:
            why = f"attitude quaternion norm {float(np.linalg.norm(q_wb)):.4f} != 1"
        if why:
            self.rejected_setpoints += 1
            self._event("setpoint rejected: " + why, Severity.WARNING)
            return why
        if t - self._last_sp_t > 0.5:
            self._stream_start = t
        self._last_sp_t = t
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
        m = self.mode
        if m != FlightMode.MISSION:
            self.mission.pause()
        if m == FlightMode.TRAJECTORY:
            tr = self.trajectory
            return Output("fly", ref=tr.at(t) if hasattr(tr, "at") else tr.sample(t)[0])
        if m == FlightMode.IDLE or not self.armed:
            if self.armed and t - self._armed_idle_since > AUTO_DISARM_IDLE_S:
                self._do_disarm(f"auto-disarmed: idle {AUTO_DISARM_IDLE_S:g} s without takeoff", Severity.NOTICE)
            self.landed = LandedState.ON_GROUND
            spin = self.spin_sign * self.p["IDLE_SPIN"] if self.armed else 0.0
            return Output("hold", spin_rad_s=spin)
        if m == FlightMode.MISSION:
            ref = self.mission.update(self, t, y)
            if not self.armed:  # the mission landed
                return Output("hold", spin_rad_s=0.0)
            return Output("fly", ref=ref)
        ref = self.ref.sample(t)
        if m == FlightMode.TAKEOFF:
            if self.ref.settled(t) and np.linalg.norm(y[STATE.X] - ref[REF.X]) < 0.15:
                self.landed = LandedState.IN_AIR
                self.mode = FlightMode.HOLD
                self._event("takeoff complete: hold")
            elif y[STATE.X][2] - self.home[2] - self.rest_height > 0.1:
                self.landed = LandedState.TAKEOFF
        elif m == FlightMode.RETURN:
            if self.ref.settled(t) and np.linalg.norm(y[STATE.X] - ref[REF.X]) < 0.3:
                self._land()
                ref = self.ref.sample(t)
        elif m == FlightMode.LAND:
            ref = self.landing_step(ref)
            if not self.armed:
                return Output("hold", spin_rad_s=0.0)
        if m in (FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.RETURN):
            self.landed = LandedState.IN_AIR
        return Output("fly", ref=ref)

    def apply_failsafe(self, d: Decision) -> None:
        """Take a failsafe's action (autopilot/failsafe.py), unless the vehicle already does as much."""
        if not escalates(d.action, self.mode, self.armed):
            doing = f": already {self.mode.name.lower()}" if self.armed else ""
            self._event(f"failsafe: {d.text}{doing}", Severity.CRITICAL)
            return
        if d.action == Action.DISARM:
            self._do_disarm(f"failsafe: {d.text}", Severity.CRITICAL)
            return
        self._event(f"failsafe: {d.text}", Severity.CRITICAL)
        {Action.HOLD: lambda: self.set_mode(FlightMode.HOLD), Action.LAND: self._land,
         Action.RETURN: self._return}[d.action]()

    def takeoff_pending(self, t: float) -> None:
        """A takeoff was asked for and waits (the flight kernels of a first start): armed on the ground,
        the vehicle does not auto-disarm meanwhile; the idle time counts again from now."""
        if self.armed and self.mode == FlightMode.IDLE:
            self._armed_idle_since = t

    def setpoint_age(self, t: float) -> float | None:
        """Simulated seconds since the last offboard setpoint (None: none yet)."""
        return t - self._last_sp_t if math.isfinite(self._last_sp_t) else None
