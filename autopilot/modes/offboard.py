"""The offboard contract: which setpoints are held, when they are fresh, what they ask for together.

PX4's rules (its ``offboardCheck.cpp``, ``mavlink_receiver.cpp``, ``FlightTaskOffboard``), as this
vehicle flies them (docs/mavlink.md "Offboard"):

* Offboard is *available* while the last valid setpoint is younger than COM_OF_LOSS_T (any type
  this vehicle can fly). Nothing else: no stream rate, no time on the ground or in the air.
* A setpoint has a translation part (SET_POSITION_TARGET_*: position, velocity, acceleration per
  axis group, yaw, yaw rate) or a rotation part (SET_ATTITUDE_TARGET: attitude or body rates,
  collective thrust, or the body-force extension). The newest of each is kept; each is *fresh*
  for SP_FRESH_S (PX4's 2 Hz minimum), and the two fresh ones are flown together:

  | fresh | flown |
  |---|---|
  | a body force (FORCE) | the force at the setpoint's attitude, the position loop off (precedence) |
  | translation, every axis a position | the planner to the pose (velocity, acceleration: feed-forward) |
  | translation, any other | the velocity path (autopilot/velocity_path.py) |
  | translation + attitude or body rates | ... with that attitude; the rotation's thrust is ignored |
  | translation + yaw or yaw rate | ... level with that heading, or turning at that rate about up |
  | rotation with thrust alone | the thrust along body up at the attitude (or rates), the position loop off |
  | rotation without thrust alone | the position held, at that attitude (or rates) |
  | nothing | brake at REF_A_MAX and hold; COM_OF_LOSS_T after the last one, the loss failsafe |

Pure: the caller gives the simulated time; the flight manager checks each setpoint against the
envelope and the vehicle model before :meth:`OffboardInput.take` keeps it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.flight_reference import AttitudeDemand, AttitudeKind
from autopilot.velocity_path import Demand
from tricopter_common import so3
from tricopter_common.messages import SetpointMask as SM

Array = NDArray[np.float64]
SP_FRESH_S = 0.5  # a setpoint this recent (simulated) is flown (PX4: 2 Hz at least)
Q_NORM_TOL = 1e-3
# PX4's takeoff triggers (FlightTask::_checkTakeoff): a position 0.2 m above, a climb faster than 0.3 m/s
TAKEOFF_ABOVE_M = 0.2
TAKEOFF_CLIMB_M_S = 0.3
TAKEOFF_ACCEL_M_S2 = 0.3  # an acceleration setpoint's: upward by more than this


class Flown(enum.Enum):
    """What the fresh setpoints ask the reference for."""

    POSE = "pose"  # the planner: every axis a position
    PATH = "path"  # the velocity path
    FORCE = "force"  # a body force (or a collective thrust) at an attitude; the position loop off
    ATTITUDE = "attitude"  # the position held, the attitude (or rates) as asked
    BRAKE = "brake"  # nothing fresh: brake and hold


@dataclass(frozen=True)
class Setpoint:
    """One checked SETPOINT at simulated time ``t`` (messages.SETPOINT's fields, as arrays)."""

    t: float
    mask: SM
    x_w: Array
    q_wb: Array
    v_w: Array
    a_w: Array
    f_b: Array
    w_b: Array
    yaw_rad: float
    yaw_rate_rad_s: float

    @staticmethod
    def of_record(rec, t: float) -> Setpoint:
        """From a decoded SETPOINT record (numpy structured scalar or a dict of its fields)."""
        def vec(name: str) -> Array:
            return np.array(rec[name], dtype=float)

        return Setpoint(float(t), SM(int(rec["mask"])), vec("x_w"), vec("q_wb"), vec("v_w"), vec("a_w"), vec("f_b"),
                        vec("w_b"), float(rec["yaw_rad"]), float(rec["yaw_rate_rad_s"]))

    @property
    def R_wb(self) -> Array:
        return so3.quat_to_rot(self.q_wb / np.linalg.norm(self.q_wb))

    def all_position(self) -> bool:
        """Every axis a position (velocity and acceleration, if any, complete as feed-forward)."""
        m = self.mask
        return bool(m & SM.POS_XY and m & SM.POS_Z) and m & SM.VELOCITY in (SM(0), SM.VELOCITY) \
            and m & SM.ACCELERATION in (SM(0), SM.ACCELERATION)

    def demand(self) -> Demand:
        """The translation as the velocity path's per-axis demand (NaN: not at that level)."""
        m = self.mask

        def axes(v: Array, xy: SM, z: SM) -> tuple[float, float, float]:
            return (float(v[0]) if m & xy else math.nan, float(v[1]) if m & xy else math.nan,
                    float(v[2]) if m & z else math.nan)

        return Demand(axes(self.x_w, SM.POS_XY, SM.POS_Z), axes(self.v_w, SM.VEL_XY, SM.VEL_Z),
                      axes(self.a_w, SM.ACC_XY, SM.ACC_Z))


def check(sp: Setpoint) -> str:
    """'' if the setpoint is one this vehicle can fly (its own content; the envelope and the model
    are the manager's), else why not."""
    m = sp.mask
    if not m:
        return "setpoint sets nothing"
    if m & ~(SM.TRANSLATION | SM.ROTATION):
        return f"unknown mask bits {int(m & ~(SM.TRANSLATION | SM.ROTATION)):#x}"
    vals = np.concatenate([sp.x_w, sp.q_wb, sp.v_w, sp.a_w, sp.f_b, sp.w_b, [sp.yaw_rad, sp.yaw_rate_rad_s]])
    if not np.all(np.isfinite(vals)):
        return "non-finite setpoint"
    if m & SM.YAW and m & SM.YAW_RATE:
        return "both a yaw and a yaw rate"
    if m & SM.TRANSLATION and not m & (SM.POSITION | SM.VELOCITY | SM.ACCELERATION):
        return "a yaw without a position, velocity or acceleration"
    if m & SM.ATTITUDE and m & SM.BODY_RATES:
        return "both an attitude and body rates"
    if m & (SM.ATTITUDE | SM.FORCE) and abs(float(np.linalg.norm(sp.q_wb)) - 1.0) > Q_NORM_TOL:
        return f"attitude quaternion norm {float(np.linalg.norm(sp.q_wb)):.4f} != 1"
    why = _force_refusal(sp) or _thrust_refusal(sp)
    if why:
        return why
    if m & SM.ROTATION and not m & (SM.ATTITUDE | SM.BODY_RATES):
        return "a rotation setpoint without an attitude or body rates"
    return ""


def _force_refusal(sp: Setpoint) -> str:
    """:func:`check`'s part for a body force: '' if there is none or it can be flown."""
    m = sp.mask
    if m & SM.FORCE:
        if not m & SM.ATTITUDE:
            return "force setpoint without an attitude"
        if m & SM.THRUST:
            return "both a body force and a thrust"
        if float(np.max(np.abs(sp.f_b))) > 1.0:
            return "force outside [-1, 1]"
    return ""


def _thrust_refusal(sp: Setpoint) -> str:
    """:func:`check`'s part for a thrust: '' if there is none or it can be flown."""
    m = sp.mask
    if m & SM.THRUST:
        if not m & (SM.ATTITUDE | SM.BODY_RATES):
            return "thrust without an attitude or body rates"
        if not 0.0 <= float(sp.f_b[2]) <= 1.0:
            return "thrust outside [0, 1]"
    return ""


def attitude_of(tr: Setpoint | None, ro: Setpoint | None) -> AttitudeDemand:
    """The attitude the fresh setpoints ask for: the rotation's attitude or body rates, else the
    translation's heading (level) or yaw rate (about world up), else keep it."""
    if ro is not None and ro.mask & SM.ATTITUDE:
        return AttitudeDemand.target(ro.R_wb)
    if ro is not None and ro.mask & SM.BODY_RATES:
        return AttitudeDemand.rates(w_b=tuple(float(c) for c in ro.w_b))  # type: ignore[arg-type]
    if tr is not None and tr.mask & SM.YAW:
        return AttitudeDemand.target(so3.rot_z(tr.yaw_rad))
    if tr is not None and tr.mask & SM.YAW_RATE:
        return AttitudeDemand.rates(w_w=(0.0, 0.0, tr.yaw_rate_rad_s))
    return AttitudeDemand()


@dataclass(frozen=True)
class Pairing:
    """What the fresh setpoints ask for together (module docstring's table)."""

    flown: Flown
    translation: Setpoint | None
    rotation: Setpoint | None
    attitude: AttitudeDemand

    def key(self) -> tuple[int, int]:
        """Changes when a new setpoint is flown or one goes stale: the manager applies it then only."""
        return (id(self.translation), id(self.rotation))


class OffboardInput:
    """The newest translation and rotation setpoints, and when the last valid one came."""

    def __init__(self) -> None:
        self.translation: Setpoint | None = None
        self.rotation: Setpoint | None = None
        self.last_t = -math.inf

    def take(self, sp: Setpoint) -> None:
        """Keep a checked setpoint (:func:`check`, and the manager's envelope and model). One with both
        parts (a Zenoh client's full pose) is both the newest translation and the newest rotation."""
        if sp.mask & SM.TRANSLATION:
            self.translation = sp
        if sp.mask & SM.ROTATION:
            self.rotation = sp
        self.last_t = sp.t

    def clear(self) -> None:
        self.translation = self.rotation = None

    def excuse(self, t_from: float, t_to: float) -> None:
        """Not count [t_from, t_to] as silence: a command that waited that long before it could be judged
        (autopilot/node.py's held commands) sees the setpoints as old as they were, less the wait, and the
        loss timer goes on from there. A stream that stopped during the wait is not silent either: a client
        blocked in its call for the answer stops it (MAVSDK 4's synchronous ``offboard.start()`` stops its
        20 Hz setpoints about 3 s into a held start), and resumes it once answered."""
        if not math.isfinite(self.last_t) or t_to <= t_from:
            return
        if self.last_t <= t_from:
            self.last_t += t_to - t_from
        elif self.last_t < t_to:
            self.last_t = t_to

    def age(self, t: float) -> float | None:
        """Simulated seconds since the last valid setpoint (None: none yet)."""
        return t - self.last_t if math.isfinite(self.last_t) else None

    def available(self, t: float, loss_s: float) -> bool:
        """PX4's offboard availability: the last valid setpoint younger than COM_OF_LOSS_T."""
        age = self.age(t)
        return age is not None and age <= loss_s

    def pairing(self, t: float) -> Pairing:
        """The fresh setpoints, paired (the module docstring's table)."""
        tr = self.translation if self.translation is not None and t - self.translation.t <= SP_FRESH_S else None
        ro = self.rotation if self.rotation is not None and t - self.rotation.t <= SP_FRESH_S else None
        if ro is not None and ro.mask & SM.FORCE:
            return Pairing(Flown.FORCE, None, ro, AttitudeDemand.target(ro.R_wb))
        att = attitude_of(tr, ro)
        if tr is not None:
            pose = tr.all_position() and att.kind is not AttitudeKind.RATES
            return Pairing(Flown.POSE if pose else Flown.PATH, tr, ro, att)
        if ro is not None:
            return Pairing(Flown.FORCE if ro.mask & SM.THRUST else Flown.ATTITUDE, None, ro, att)
        return Pairing(Flown.BRAKE, None, None, att)


def body_force(p: Pairing) -> Array:
    """A FORCE pairing's body force, a fraction of full thrust (body FLU): the extension's vector, or
    the collective thrust along body up."""
    ro = p.rotation
    assert ro is not None
    return ro.f_b.copy() if ro.mask & SM.FORCE else np.array([0.0, 0.0, float(ro.f_b[2])])


def asks_up(p: Pairing, z_w: float, weight_fraction: float, R_wb: Array) -> bool:
    """Does the pairing ask a vehicle on the ground (CM at world height ``z_w``, attitude ``R_wb``) to
    lift off? A position TAKEOFF_ABOVE_M above, a climb faster than TAKEOFF_CLIMB_M_S, an upward
    acceleration, or a force whose world up part beats the weight (``weight_fraction``: the weight
    as a fraction of full thrust)."""
    if p.flown is Flown.FORCE:
        return float((R_wb @ body_force(p))[2]) > weight_fraction
    tr = p.translation
    if tr is None:
        return False
    m = tr.mask
    if m & SM.POS_Z and tr.x_w[2] > z_w + TAKEOFF_ABOVE_M:
        return True
    if m & SM.VEL_Z and tr.v_w[2] > TAKEOFF_CLIMB_M_S:
        return True
    return bool(m & SM.ACC_Z and not m & SM.POSITION and tr.a_w[2] > TAKEOFF_ACCEL_M_S2)


__all__ = ["SP_FRESH_S", "Flown", "OffboardInput", "Pairing", "Setpoint", "asks_up", "attitude_of",
           "body_force", "check"]
