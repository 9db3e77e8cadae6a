"""The autopilot's pure core: a state in, actuator torques out; commands, setpoints, failsafes.

No clock (the caller gives the simulated time of each state and the wall-clock age of the last
one), no transport. :class:`autopilot.node.AutopilotNode` puts it between the Zenoh messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot import geofence as gf
from autopilot.allocation import VA_LOST
from autopilot.battery import BatteryMonitor, BatteryReading
from autopilot.calibration import Calibrator
from autopilot.config import ControllerGains
from autopilot.controller import AUX_F, AUX_SIZE, TricopterController
from autopilot.failsafe import (
    Action,
    Decision,
    Failsafe,
    FailsafeMonitor,
    Situation,
    battery_decision,
    geofence_decision,
)
from autopilot.fault_detect import ActuatorFault, FaultDetector, allocation_faults
from autopilot.injection import InjectionRequest, refuse_injection
from autopilot.modes import FlightManager, OutputKind
from autopilot.params import SPECS, ParamStore
from autopilot.two_rotor import CONTACT_LEAN_RATE, TOUCHDOWN_LEAN_BELOW_M, TOUCHDOWN_LEAN_RAD
from tricopter_common.layout import STATE
from tricopter_common.messages import CalKind, Command, LandedState, Result, Severity
from tricopter_common.params import ParameterError, VehicleParams

GROUND_CLEAR_M = 0.1  # fault detection only this far above the ground's rest height
FENCE_CHECK_S = 0.02  # the geofence is checked this often (simulated; PX4's navigator: every 200 ms)


def gains_from(params: ParamStore) -> ControllerGains:
    p = params
    return ControllerGains(K_Q=(p["ATT_KQ_X"], p["ATT_KQ_Y"], p["ATT_KQ_Z"]),
                           K_omega=(p["ATT_KW_X"], p["ATT_KW_Y"], p["ATT_KW_Z"]), k_x=p["POS_KX"],
                           k_v=p["POS_KV"], gamma=p["VA_GAMMA"], Lambda=p["VA_LAMBDA"], eta=p["VA_ETA"])


@dataclass
class LinkHealth:
    """The bridge's latest link status: a GCS heartbeat ``gcs_age_s`` old at simulated time ``t_s``."""

    t_s: float
    gcs_heard: bool
    gcs_age_s: float

    def age_at(self, t: float) -> float | None:
        """The GCS heartbeat's age at simulated time t (None: no GCS heard yet); it grows on when the
        bridge's messages stop, so a dead bridge is a lost link too."""
        if not self.gcs_heard:
            return None
        return self.gcs_age_s + max(0.0, t - self.t_s)


class Autopilot:
    """State in, actuator torques out; parameter and flight commands; the failsafes."""

    def __init__(self, model: VehicleParams, params: ParamStore, rate_hz: float, rest_height_m: float,
                 feet_b: NDArray[np.float64] | None = None) -> None:
        self.params = params
        self.ctl = TricopterController(model, gains_from(params), rate_hz)
        self.fm = FlightManager(params, model.spin_sign, rest_height_m, model=model, feet_b=feet_b)
        self.failsafes = FailsafeMonitor(params)
        self.link: LinkHealth | None = None
        self._pver = params.version
        self.t = 0.0
        self.y: NDArray[np.float64] | None = None
        # flying on sensors: simulated seconds since the estimator last fused an aiding sample (or
        # started), set by the node before each state; None flying on the truth (no such failsafe)
        self.aid_age_s: float | None = None
        # flying on sensors: the last IMU sample (gyro [rad/s], accelerometer [m/s^2], body), set by the node
        self.imu_b: NDArray[np.float64] | None = None
        # actuator fault detection: the torques and pointing commands of the last period, compared
        # with how the vehicle moved since (autopilot/fault_detect.py)
        self.fd = FaultDetector(model, params, rate_hz)
        self._u_prev = np.zeros(9)
        self._aux_prev = np.zeros(AUX_SIZE)
        self._flew = False  # the last period's output flew (not a hold on the ground)
        self._alloc_faults = ActuatorFault(0)  # the detected faults the allocation flies on
        self._two_rotor = False  # one rotor flown as lost: the landing leans at its touchdown
        # the sensors this vehicle has that a dropout can stop (plant.faults.Sensor values), set by the process
        self.sensors: frozenset[int] = frozenset()
        self.injected: list[InjectionRequest] = []  # accepted failure injections, for the node to send
        self.cal = Calibrator(params, self.fm.event, model.g)  # MAV_CMD_PREFLIGHT_CALIBRATION
        self.battery = BatteryMonitor(params)  # the plant's battery reading (on_battery), none: an ideal pack
        self.fm.battery_refusal = self.battery.arming_refusal
        # the geofence's breaches, on the state flown (the estimate, on sensors), braking as the reference does
        self.fence_mon = gf.FenceMonitor(self.fm.fence, params["REF_A_MAX"], self._fence_react_s())
        self._fence_next_t = 0.0
        self.fence_t_s = math.nan  # when the last breach began (simulated)

    def on_state(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        self.t, self.y = t, y
        if self.params.version != self._pver:
            self._pver = self.params.version
            self.ctl.set_gains(gains_from(self.params))
            self.fm.set_fence_params()
        fm = self.fm
        if t >= self._fence_next_t or t < self._fence_next_t - 1.0:
            self._fence_next_t = t + FENCE_CHECK_S
            self._check_fence(t, y)
        if fm.armed:
            # in the air, and clear of the ground: a touchdown's contact forces are not the actuators'
            flying = self._flew and fm.landed in (LandedState.IN_AIR, LandedState.LANDING) \
                and fm.foot_height() > GROUND_CLEAR_M
            for d in self.fd.update(t, y, self._u_prev, self._aux_prev, flying):
                fm.event(d.text, Severity.CRITICAL)
        else:
            self.fd.disarmed()
        if self.fd.latched != self._alloc_faults:  # fly on the actuators left (docs/faults.md "Reallocation")
            self._alloc_faults = self.fd.latched
            modes, loss = allocation_faults(self.fd.latched, self.fd.loss)
            self.ctl.set_faults(modes, loss)
            two = int(np.count_nonzero(modes == VA_LOST)) == 1
            if two and not self._two_rotor:  # say why the base stands on its edge, and what it ignores
                fm.event("two rotors: flying edge-on, attitudes not flown", Severity.WARNING)
            self._two_rotor = two
            fm.edge_landing = two
        if self._two_rotor:  # on two rotors, a touchdown on the base's edge, then onto its feet
            self.ctl.set_lean(self._lean(t))
        sp_age = fm.setpoint_age(t)
        rc_age = fm.sticks_age(t)
        dl_age = self.link.age_at(t) if self.link else None
        ekf_age = self.aid_age_s
        act_age = self.fd.age(t)
        # nothing active and no input ever heard (a scripted flight on the truth): nothing can fire or clear
        if self.failsafes.active or sp_age is not None or dl_age is not None or ekf_age is not None \
                or act_age is not None or rc_age is not None:
            self._failsafes({Failsafe.OFFBOARD_LOSS: sp_age, Failsafe.DATALINK_LOSS: dl_age,
                             Failsafe.ESTIMATOR: ekf_age, Failsafe.ACTUATOR: act_age, Failsafe.STICKS_LOSS: rc_age})
        # the land detector's inputs: last period's desired rotor thrusts (none if it did not fly), from which
        # it computes the commanded upward thrust only when it asks (a landing), and the IMU on sensors
        fm.thrust_b = self._aux_prev[AUX_F:AUX_F + 9] if self._flew else None
        fm.imu_b = self.imu_b
        if self.cal.busy:  # on the raw samples: a calibration measures what the offsets take off
            if fm.armed:
                self.cal.armed()
            else:
                self.cal.sample(t, self.imu_b)
        out = fm.update(t, y)
        if out.kind is OutputKind.HOLD:
            u = self.ctl.hold_vas(y, out.spin_rad_s)
            self._aux_prev[:] = 0.0  # no pointing command
            self._flew = False
        else:
            assert out.ref is not None  # a FLY output carries its reference
            u = self.ctl.update(y, out.ref)
            self._aux_prev[:] = self.ctl.aux
            self._flew = True
        self._u_prev[:] = u
        return u

    def _lean(self, t: float) -> float:
        """On two rotors, how far the edge-on attitude leans toward level [rad]: none in the air,
        TOUCHDOWN_LEAN_RAD just above the ground, then growing in contact (two_rotor.py)."""
        fm = self.fm
        if fm.landed != LandedState.LANDING:
            return 0.0
        if fm.contact_t is not None:
            return min(0.5 * math.pi, TOUCHDOWN_LEAN_RAD + CONTACT_LEAN_RATE * (t - fm.contact_t))
        return TOUCHDOWN_LEAN_RAD if fm.foot_height() < TOUCHDOWN_LEAN_BELOW_M else 0.0

    def _fence_react_s(self) -> float:
        """The stopping point's extra time: a jerk-limited brake's v a / (2 j) over v|v| / (2 a)."""
        p = self.params
        return 0.5 * p["REF_A_MAX"] / p["REF_J_MAX"] + FENCE_CHECK_S

    def _check_fence(self, t: float, y: NDArray[np.float64]) -> None:
        """A breach's GF_ACTION once (through the failsafe table), in the air; back inside clears it."""
        fm, mon = self.fm, self.fence_mon
        if mon.fence is not fm.fence:
            mon.set_fence(fm.fence)
            mon.a_max_m_s2, mon.t_react_s = self.params["REF_A_MAX"], self._fence_react_s()
        if not fm.armed:
            if self.failsafes.active & Failsafe.GEOFENCE:
                self.failsafes.active &= ~Failsafe.GEOFENCE
            if mon.breached:  # the pre-arm check tests the position itself; a breach starts in the air
                mon.breached = gf.Breach.NONE
            return
        if not fm.in_air:
            return
        ev = mon.update(t, y[STATE.X], y[STATE.V])
        if ev is None:
            return
        if ev.change is gf.FenceChange.ENTERED:
            self.fence_t_s = t
            d = geofence_decision(ev.text, self.params)
            if d.action != Action.WARN:
                self.failsafes.active |= Failsafe.GEOFENCE
            fm.apply_failsafe(d)
        else:
            self.failsafes.active &= ~Failsafe.GEOFENCE
            fm.event(ev.text, Severity.NOTICE)

    def on_battery(self, t_s: float, r: BatteryReading) -> None:
        """A battery reading made at simulated time t_s: its level's failsafe (battery_decision, once
        per level reached in the air), the rotors' top speed for the feasibility and fault checks."""
        fm = self.fm
        rose = self.battery.update(t_s, r, fm.armed)
        if not fm.armed and self.failsafes.active & Failsafe.BATTERY:
            self.failsafes.active &= ~Failsafe.BATTERY
        if rose is not None:
            d = battery_decision(rose, r.remaining, self.params)
            if d.action != Action.WARN and fm.in_air:
                self.failsafes.active |= Failsafe.BATTERY
                fm.apply_failsafe(d)
            else:  # a warning, or armed on the ground (where arming below BAT_LOW_THR is refused)
                fm.apply_failsafe(Decision(d.failsafe, Action.WARN, 0.0, d.text))
        # in 1 % steps, and only a step away: the feasibility's caches hold through the reading's noise
        scale = self.battery.top_speed_scale(t_s)
        if abs(scale - fm.w_max_scale) >= 0.01 or (scale == 1.0) != (fm.w_max_scale == 1.0):
            fm.w_max_scale = self.fd.w_max_scale = 1.0 if scale >= 0.995 else round(scale, 2)

    def on_link(self, t_s: float, gcs_heard: bool, gcs_age_s: float) -> None:
        """The bridge's link status, made at simulated time t_s."""
        self.link = LinkHealth(t_s, gcs_heard, gcs_age_s)

    def state_age(self, age_wall_s: float | None) -> None:
        """Wall seconds since the last plant state (None: none yet); the state-loss failsafe."""
        if not self.failsafes.active and (age_wall_s is None or not age_wall_s > self.params["COM_STATE_TO"]):
            return  # FailsafeMonitor.quiet() of this one age, without its dict: called every loop
        self._failsafes({Failsafe.STATE_LOSS: age_wall_s})

    def _failsafes(self, ages: dict[Failsafe, float | None]) -> None:
        if self.failsafes.quiet(ages):  # the usual case, every period: nothing can change
            return
        fm = self.fm
        s = Situation(fm.armed, fm.in_air, fm.mode, ages, fm.sticks.present_at_arming)
        fired, cleared = self.failsafes.update(s)
        for d in fired:
            fm.apply_failsafe(d)
        for f in Failsafe if cleared else ():
            if cleared & f:
                fm.event(f"failsafe cleared: {f.name.lower().replace('_', ' ')} over",  # pyright: ignore[reportOptionalMemberAccess]  # iterated Flag members are named
                         Severity.NOTICE)

    def command(self, cmd: int, p: tuple[float, ...], name: str, state_age_s: float = 0.0) -> tuple[Result, str, float]:
        """(result, text, value). Parameter commands here; flight commands to the FlightManager.

        state_age_s: wall time since the last plant state; arming with a stale state is refused."""
        if cmd == Command.PARAM_SET:
            try:
                v = self.params.set(name, p[0])
                return Result.ACCEPTED, name, v
            except ParameterError as exc:
                return Result.DENIED, str(exc), self.params.values.get(name, math.nan)
        if cmd == Command.PARAM_GET:
            try:
                return Result.ACCEPTED, name, self.params.get(name)
            except ParameterError as exc:
                return Result.DENIED, str(exc), math.nan
        if cmd == Command.PARAM_LIST:
            return Result.ACCEPTED, f"{len(SPECS)} parameters", float(len(SPECS))
        if cmd == Command.INJECT_FAILURE:
            return self._inject(p)
        if cmd == Command.CALIBRATE:
            if p[0] not in tuple(CalKind):
                return Result.DENIED, f"calibration {p[0]:g}: unknown", math.nan
            r, text = self.cal.start(CalKind(int(p[0])), self.t, self.fm.armed, self.imu_b is not None)
            return r, text, math.nan
        if cmd == Command.ARM and self.cal.busy and p[0] != 1.0:  # PX4: no arming while calibrating
            return Result.TEMPORARILY_REJECTED, "arming refused: calibrating", math.nan
        if self.y is None and cmd == Command.MISSION_SET:  # an upload needs no vehicle state
            r, text = self.fm.mission.commit(self.fm, int(p[0]), int(p[1])) if all(map(math.isfinite, p[:2])) \
                else (Result.DENIED, "mission set: mission id and count needed")
            return r, text, math.nan
        if self.y is None and cmd == Command.FENCE_SET:
            r, text = self.fm.fence_set(int(p[0]), int(p[1])) if all(map(math.isfinite, p[:2])) \
                else (Result.DENIED, "fence set: list id and count needed")
            return r, text, math.nan
        if self.y is None and cmd == Command.RALLY_SET:
            r, text = self.fm.mission.store.commit_rally(int(p[0]), int(p[1])) if all(map(math.isfinite, p[:2])) \
                else (Result.DENIED, "rally set: list id and count needed")
            return r, text, math.nan
        if self.y is None:
            return Result.TEMPORARILY_REJECTED, "no plant state yet", math.nan
        if cmd == Command.ARM and state_age_s > self.params["COM_STATE_TO"] and p[0] != 1.0:
            return Result.TEMPORARILY_REJECTED, f"arming refused: state stale ({state_age_s:.2f} s)", math.nan
        r, text = self.fm.command(cmd, p, self.t, self.y)
        return r, text, math.nan

    def _inject(self, p: tuple[float, ...]) -> tuple[Result, str, float]:
        """MAV_CMD_INJECT_FAILURE, mapped by the bridge: gated by SYS_FAILURE_EN (DENIED when 0, as
        PX4's SYS_FAILURE_EN), then checked; accepted ones go to the plant (:attr:`injected`)."""
        if not self.params["SYS_FAILURE_EN"]:
            return Result.DENIED, "failure injection off (SYS_FAILURE_EN 0)", math.nan
        why, req = refuse_injection(p, self.sensors)
        if req is None:
            return Result.UNSUPPORTED, why, math.nan
        self.injected.append(req)
        self.fm.event(f"failure injected: {req.describe()}", Severity.WARNING)
        return Result.ACCEPTED, f"injected: {req.describe()}", math.nan
