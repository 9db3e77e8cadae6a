"""The flight reference: a planned pose, or a position driven by a velocity path and an attitude
driven by rates, handed over between them without a jump.

Three sources, each owning a part of the reference r (tricopter_common.layout.REF):

* the planner (:class:`autopilot.reference.SmoothReference`), to a target pose: position and
  attitude, unless one of the others owns that part;
* a :class:`autopilot.velocity_path.VelocityPath` for the position, while velocities,
  accelerations or moving targets are commanded (:meth:`FlightReference.fly`);
* a :class:`autopilot.attitude_rates.RateAttitude` for the attitude, while rates are commanded.

Switching a part to another source starts that source from the reference's own state at that
time (value and rates), so the reference stays continuous in position, velocity, acceleration,
attitude, body rate and its rate. :meth:`advance` moves the path and the rates to the time of each
control period; :meth:`sample` reads the reference at any time (between periods the path and the
rates extrapolate from their last step). The interface is the planner's, so the flight manager
flies either the same way.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from autopilot.attitude_rates import RateAttitude
from autopilot.reference import ReferenceLimits, SmoothReference
from autopilot.velocity_path import Demand, PathLimits, VelocityPath
from tricopter_common import so3
from tricopter_common.layout import REF

Array = NDArray[np.float64]
ZERO3 = (0.0, 0.0, 0.0)


class AttitudeKind(enum.Enum):
    HOLD = "hold"  # keep what the attitude does: a plan goes on to its target, rates brake to a stop
    TARGET = "target"  # plan to an attitude
    RATES = "rates"  # turn at body rates and rates about world axes


@dataclass(frozen=True)
class AttitudeDemand:
    """What the attitude is asked for: a target (``R_wb``), or rates (``w_b`` body, ``w_w`` world)."""

    kind: AttitudeKind = AttitudeKind.HOLD
    R_wb: Array | None = None
    w_b: tuple[float, float, float] = ZERO3
    w_w: tuple[float, float, float] = ZERO3

    @staticmethod
    def target(R_wb: ArrayLike) -> AttitudeDemand:
        return AttitudeDemand(AttitudeKind.TARGET, np.asarray(R_wb, dtype=float))

    @staticmethod
    def rates(w_b: tuple[float, float, float] = ZERO3, w_w: tuple[float, float, float] = ZERO3) -> AttitudeDemand:
        return AttitudeDemand(AttitudeKind.RATES, None, tuple(map(float, w_b)), tuple(map(float, w_w)))  # type: ignore[arg-type]


HOLD_ATTITUDE = AttitudeDemand()


@dataclass
class _Flying:
    demand: Demand = field(default_factory=Demand.stop)
    v_max: float = math.inf  # a speed limit below the reference's (a stick's full deflection)


class FlightReference:
    """A reference pose with bounded rates, from a planned target or commanded motion."""

    def __init__(self, limits: ReferenceLimits, t: float, x: ArrayLike, R_wb: ArrayLike) -> None:
        self.plan = SmoothReference(limits, t, x, R_wb)
        self.path: VelocityPath | None = None
        self.rates: RateAttitude | None = None
        self._flying = _Flying()

    # --- the planner's interface -------------------------------------------------------------------
    @property
    def limits(self) -> ReferenceLimits:
        return self.plan.limits

    @limits.setter
    def limits(self, limits: ReferenceLimits) -> None:
        self.plan.limits = limits

    def set_target(self, t: float, x_target: ArrayLike, R_target: ArrayLike, v_ff: ArrayLike | None = None,
                   a_ff: ArrayLike | None = None, v_start: ArrayLike | None = None) -> None:
        """Plan position and attitude to the target (autopilot/reference.py), from the reference's
        state at t whatever owned it."""
        start = None if self.path is None and self.rates is None else self.sample(t)
        self.plan.set_target(t, x_target, R_target, v_ff=v_ff, a_ff=a_ff, v_start=v_start, start=start)
        self.path = self.rates = None

    @property
    def target(self) -> tuple[Array, Array]:
        """(position, attitude) the reference is going to: the plan's, or where the path and the
        rates are now."""
        x, R = self.plan.target
        if self.path is not None:
            x = np.array(self.path.x)
        if self.rates is not None:
            R = so3.quat_to_rot(np.array(self.rates.q))
        return x, R

    def settled(self, t: float) -> bool:
        """Every part at rest at its target (a path standing still, rates braked to a stop)."""
        pos = self.path.standing() if self.path is not None else None
        att = self.rates.standing() if self.rates is not None else None
        if pos is None and att is None:
            return self.plan.settled(t)
        if pos is None:
            pos = self.plan.position_settled(t)
        if att is None:
            att = self.plan.attitude_settled(t)
        return bool(pos and att)

    def sample(self, t: float) -> Array:
        """(19,) reference at t (tricopter_common.layout.REF)."""
        r = self.plan.sample(t)
        if self.path is not None:
            r[REF.X], r[REF.V], r[REF.A] = self.path.sample(t)
        if self.rates is not None:
            r[REF.Q], r[REF.W], r[REF.W_DOT] = self.rates.sample(t)
        return r

    # --- commanded motion -----------------------------------------------------------------------
    @property
    def flying(self) -> bool:
        """Is the position on the velocity path (rather than planned to a target)?"""
        return self.path is not None

    def fly(self, t: float, demand: Demand, attitude: AttitudeDemand = HOLD_ATTITUDE,
            v_max: float = math.inf) -> None:
        """From t on: the position toward ``demand`` on the velocity path (speed within ``v_max`` and
        the reference's limit), the attitude as ``attitude`` asks. :meth:`advance` moves them."""
        now = self.sample(t)
        if self.path is None:
            self.path = VelocityPath(t, now[REF.X], now[REF.V], now[REF.A])
        self._flying = _Flying(demand, v_max)
        self.turn(t, attitude, now)

    def turn(self, t: float, attitude: AttitudeDemand, now: Array | None = None) -> None:
        """The attitude from t on: to a target (planned), at rates, or as it goes (HOLD)."""
        if attitude.kind is AttitudeKind.HOLD:
            if self.rates is not None:
                self.rates.w_b_sp = self.rates.w_w_sp = ZERO3
            return
        if attitude.kind is AttitudeKind.RATES:
            if self.rates is None:
                r = self.sample(t) if now is None else now
                self.rates = RateAttitude(t, r[REF.Q], r[REF.W], r[REF.W_DOT])
            self.rates.w_b_sp, self.rates.w_w_sp = attitude.w_b, attitude.w_w
            return
        assert attitude.R_wb is not None  # HOLD and RATES returned above: a TARGET carries its attitude
        x_plan, R_plan = self.plan.target
        if self.rates is not None:  # the plan takes the attitude over from the rates' state
            self.plan.set_target(t, x_plan, attitude.R_wb, start=self.sample(t) if now is None else now)
            self.rates = None
        elif not np.allclose(attitude.R_wb, R_plan, atol=1e-9, rtol=0.0):
            self.plan.set_target(t, x_plan, attitude.R_wb)

    def advance(self, t: float) -> None:
        """Move the path and the rates to t (each control period, before sampling)."""
        lim = self.plan.limits
        if self.path is not None:
            f = self._flying
            self.path.advance(t, f.demand, PathLimits(min(lim.v_max_m_s, f.v_max), lim.a_max_m_s2, lim.j_max_m_s3))
        if self.rates is not None:
            self.rates.advance(t, self.rates.w_b_sp, self.rates.w_w_sp, lim.w_max_rad_s, lim.wdot_max_rad_s2)

    @property
    def demand(self) -> Demand | None:
        """What the path is asked for (None: planned)."""
        return self._flying.demand if self.path is not None else None

