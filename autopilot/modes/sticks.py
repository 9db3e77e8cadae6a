"""The sticks (MAVLink MANUAL_CONTROL, PX4's normalisation): their source, their freshness, and what
PX4's POSITION and ALTITUDE modes make of them, as this vehicle flies them.

* POSCTL (PX4's FlightTaskManualPosition): pitch and roll a velocity in the heading frame (forward,
  right) up to MPC_VEL_MANUAL, throttle a climb rate up to MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN, yaw
  a rate about world up up to MPC_MAN_Y_MAX; each stick through PX4's deadzone (MPC_HOLD_DZ) and
  expo (MPC_*_EXPO). Centred, the velocity path brakes and holds the point it stopped at.
* ALTCTL (FlightTaskManualAltitude): pitch and roll a horizontal acceleration, the one a tilt of
  MPC_MAN_TILT_MAX would give (g tan tilt) at full stick, less a drag that makes full stick's
  terminal speed min(MPC_VEL_MANUAL, REF_V_MAX); no position hold: centred, the vehicle slows by
  that drag alone. Throttle and yaw as POSCTL; the height is held when the throttle is centred.
* The attitude switch (what no multirotor has): while MAN_ATT_SW's button or aux channel is held,
  roll and pitch tilt the vehicle up to MAN_ATT_MAX about its heading frame and the horizontal
  velocity is zero, so the position holds while the vehicle tilts in place; the heading is the
  one it had when the switch closed (the yaw stick waits), and on release it turns back level.

All limits are capped by REF_V_MAX and REF_W_MAX (the reference's). Pure: times are simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.flight_reference import AttitudeDemand
from autopilot.params import ParamStore
from autopilot.velocity_path import Demand
from tricopter_common import so3
from tricopter_common.messages import SticksState

Array = NDArray[np.float64]
G = 9.81
TAKEOFF_THROTTLE = 0.3  # PX4's stick takeoff: the climb it asks for beats the takeoff trigger (0.3 m/s)
ARM_THROTTLE_MAX = 0.0  # arming in a stick mode: the throttle not above centre (PX4: low throttle)
# COM_RC_IN_MODE values (PX4's): 0 RC only (there is none), 4 disabled: no sticks; 3 the first source kept
RC_IN_NONE = frozenset({0, 4})
RC_IN_KEEP_FIRST = 3


def deadzone(x: float, dz: float) -> float:
    """PX4's math::deadzone: 0 within ``dz``, then linear to +-1."""
    x = max(-1.0, min(1.0, x))
    return 0.0 if abs(x) <= dz else (x - math.copysign(dz, x)) / (1.0 - dz)


def expo(x: float, e: float) -> float:
    """PX4's math::expo: (1 - e) x + e x^3."""
    x = max(-1.0, min(1.0, x))
    return (1.0 - e) * x + e * x * x * x


def expo_deadzone(x: float, e: float, dz: float) -> float:
    return expo(deadzone(x, dz), e)


@dataclass(frozen=True)
class Sticks:
    """One MANUAL record at simulated time ``t`` (messages.MANUAL's fields)."""

    t: float
    pitch: float
    roll: float
    throttle: float
    yaw: float
    aux: tuple[float, ...]
    buttons: int
    extensions: int
    source: tuple[int, int]  # (link, sender)

    @staticmethod
    def of_record(rec, t: float) -> Sticks:
        return Sticks(float(t), float(rec["pitch"]), float(rec["roll"]), float(rec["throttle"]), float(rec["yaw"]),
                      tuple(float(a) for a in rec["aux"]), int(rec["buttons"]), int(rec["extensions"]),
                      (int(rec["link"]), int(rec["sender"])))

    def attitude_switch(self, sw: int) -> bool:
        """MAN_ATT_SW held: 1-16 button N, 17-22 aux channel N-16 above half."""
        if 1 <= sw <= 16:
            return bool(self.buttons >> (sw - 1) & 1)
        if 17 <= sw <= 22:
            i = sw - 17
            return bool(self.extensions >> i & 1) and self.aux[i] > 0.5
        return False


def heading_of(R_wb: Array) -> float:
    """The heading [rad, ENU, about up] of the body x axis (of y - 90 deg when x is vertical)."""
    bx = R_wb[:, 0]
    if math.hypot(bx[0], bx[1]) < 1e-3:
        by = R_wb[:, 1]
        return math.atan2(by[1], by[0]) - math.pi / 2
    return math.atan2(bx[1], bx[0])


@dataclass(frozen=True)
class StickCommand:
    """What the sticks ask of the reference this period."""

    demand: Demand
    attitude: AttitudeDemand
    v_max: float
    climb_m_s: float  # the climb rate asked (the takeoff trigger on the ground)


class StickInput:
    """The sticks heard, from the source COM_RC_IN_MODE selects; their freshness; the modes' commands."""

    def __init__(self, params: ParamStore) -> None:
        self.p = params
        self.last: Sticks | None = None
        self.source: tuple[int, int] | None = None  # COM_RC_IN_MODE 3: the first one heard, kept
        self.ignored = 0  # from another source, or sticks disabled
        self.present_at_arming = False
        self._att_heading: float | None = None  # the attitude switch held: the heading it keeps
        self._was_switched = False

    def take(self, s: Sticks) -> str:
        """Keep a MANUAL record unless COM_RC_IN_MODE refuses its source; '' or why not."""
        mode = int(self.p["COM_RC_IN_MODE"])
        if mode in RC_IN_NONE:
            self.ignored += 1
            return f"sticks ignored (COM_RC_IN_MODE {mode})"
        if mode == RC_IN_KEEP_FIRST:
            if self.source is None:
                self.source = s.source
            elif s.source != self.source:
                self.ignored += 1
                return "sticks ignored: another source is kept (COM_RC_IN_MODE 3)"
        self.last = s
        return ""

    def age(self, t: float) -> float | None:
        return None if self.last is None else t - self.last.t

    def fresh(self, t: float) -> bool:
        age = self.age(t)
        return age is not None and age <= self.p["COM_RC_LOSS_T"]

    def state(self, t: float) -> SticksState:
        if self.last is None:
            return SticksState.NONE
        return SticksState.PRESENT if self.fresh(t) else SticksState.LOST

    def armed(self, t: float) -> None:
        """The vehicle armed: PX4 raises a stick loss only if sticks were present then."""
        self.present_at_arming = self.fresh(t)

    def arming_refusal(self, t: float) -> str:
        """'' if a stick mode may be armed in: sticks fresh, the throttle not above centre."""
        if not self.fresh(t):
            return "no sticks (MANUAL_CONTROL within COM_RC_LOSS_T)"
        assert self.last is not None
        if self.last.throttle > ARM_THROTTLE_MAX + self.p["MPC_HOLD_DZ"]:
            return "throttle above centre"
        return ""

    # --- the modes --------------------------------------------------------------------------------
    def _vertical(self, s: Sticks) -> float:
        p = self.p
        v_ref = p["REF_V_MAX"]
        z = expo_deadzone(s.throttle, p["MPC_Z_MAN_EXPO"], p["MPC_HOLD_DZ"])
        return z * min(p["MPC_Z_VEL_MAX_UP"] if z > 0 else p["MPC_Z_VEL_MAX_DN"], v_ref)

    def _yaw_rate(self, s: Sticks) -> float:
        """About world up (ENU: counter-clockwise +); the stick's right is clockwise."""
        p = self.p
        r = expo_deadzone(s.yaw, p["MPC_YAW_EXPO"], p["MPC_HOLD_DZ"])
        return -r * min(math.radians(p["MPC_MAN_Y_MAX"]), p["REF_W_MAX"])

    def _horizontal(self, s: Sticks) -> tuple[float, float]:
        """(forward, right) in [-1, 1] after deadzone and expo, their norm within 1."""
        p = self.p
        e, dz = p["MPC_XY_MAN_EXPO"], p["MPC_HOLD_DZ"]
        f, r = expo_deadzone(s.pitch, e, dz), expo_deadzone(s.roll, e, dz)
        n = math.hypot(f, r)
        return (f / n, r / n) if n > 1.0 else (f, r)

    def _attitude(self, s: Sticks | None, R_ref: Array) -> tuple[AttitudeDemand, bool]:
        """The attitude demand, and whether the attitude switch holds the position."""
        p = self.p
        if s is not None and s.attitude_switch(int(p["MAN_ATT_SW"])):
            if self._att_heading is None:
                self._att_heading = heading_of(R_ref)
            a = math.radians(p["MAN_ATT_MAX"])
            roll = max(-1.0, min(1.0, s.roll)) * a  # right side down: about body x (FLU)
            pitch = max(-1.0, min(1.0, s.pitch)) * a  # forward: nose down, about body y (FLU)
            R = so3.rot_z(self._att_heading) @ so3.rot_x(roll) @ so3.rot_y(pitch)
            self._was_switched = True
            return AttitudeDemand.target(R), True
        self._att_heading = None
        if self._was_switched:  # released: back to level, the heading kept
            self._was_switched = False
            return AttitudeDemand.target(so3.rot_z(heading_of(R_ref))), False
        rate = self._yaw_rate(s) if s is not None else 0.0
        # the yaw stick centred: the attitude goes on as it was (a plan to level ends there, rates brake)
        return (AttitudeDemand.rates(w_w=(0.0, 0.0, rate)) if rate else AttitudeDemand()), False

    def posctl(self, t: float, R_ref: Array) -> StickCommand:
        """POSCTL: velocity in the heading frame, climb rate, yaw rate; stale sticks: hold."""
        s = self.last if self.fresh(t) else None
        att, tilting = self._attitude(s, R_ref)
        if s is None:
            return StickCommand(Demand.stop(), att, math.inf, 0.0)
        v_xy = min(self.p["MPC_VEL_MANUAL"], self.p["REF_V_MAX"])
        f, r = (0.0, 0.0) if tilting else self._horizontal(s)
        psi = heading_of(R_ref) if self._att_heading is None else self._att_heading
        c, sn = math.cos(psi), math.sin(psi)
        # forward (c, sn), right (sn, -c) in ENU
        vx, vy = v_xy * (f * c + r * sn), v_xy * (f * sn - r * c)
        vz = self._vertical(s)
        return StickCommand(Demand(vel_w=(vx, vy, vz)), att, math.inf, vz)

    def altctl(self, t: float, R_ref: Array, v_path_w: Array) -> StickCommand:
        """ALTCTL: horizontal acceleration less drag, climb rate, yaw rate; stale sticks: hold."""
        s = self.last if self.fresh(t) else None
        att, tilting = self._attitude(s, R_ref)
        if s is None:
            return StickCommand(Demand.stop(), att, math.inf, 0.0)
        p = self.p
        v_term = min(p["MPC_VEL_MANUAL"], p["REF_V_MAX"])
        a_full = min(G * math.tan(math.radians(p["MPC_MAN_TILT_MAX"])), p["REF_A_MAX"])
        tau = v_term / a_full  # the drag's time constant: full stick's terminal speed is v_term
        vz = self._vertical(s)
        if tilting:
            return StickCommand(Demand(vel_w=(0.0, 0.0, vz)), att, math.inf, vz)
        f, r = self._horizontal(s)
        psi = heading_of(R_ref)
        c, sn = math.cos(psi), math.sin(psi)
        ax = a_full * (f * c + r * sn) - float(v_path_w[0]) / tau
        ay = a_full * (f * sn - r * c) - float(v_path_w[1]) / tau
        return StickCommand(Demand(vel_w=(math.nan, math.nan, vz), acc_w=(ax, ay, math.nan)), att, v_term, vz)
