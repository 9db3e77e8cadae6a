"""FOLLOW: PX4's follow-target mode from FOLLOW_TARGET messages, with its FLW_TGT_* parameters.

The target's position and velocity (world ENU, from the bridge) are smoothed (FLW_TGT_RS: 0 none,
toward 1 more, an exponential filter per message); the vehicle keeps FLW_TGT_DST from it
horizontally, at FLW_TGT_FA from the target's course (0 in front, 180 behind, clockwise positive
seen from above; a target slower than COURSE_MIN_M_S keeps its last course, and a first one that
stands still is taken as facing the vehicle's way), FLW_TGT_HT above home (FLW_TGT_ALT_M 0, and
1: the ground is flat here) or above the target (2). The velocity path flies to that point with
the target's velocity as feed-forward, within FLW_TGT_MAX_VEL plus the target's speed; the heading
turns toward the target about world up. A target quiet for TARGET_TIMEOUT_S: the vehicle brakes
and holds until it is heard again (PX4's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.flight_reference import AttitudeDemand
from autopilot.modes.orbit import K_HEADING, wrap_pi
from autopilot.params import ParamStore
from autopilot.velocity_path import Demand

Array = NDArray[np.float64]
TARGET_TIMEOUT_S = 3.0
COURSE_MIN_M_S = 0.3


@dataclass(frozen=True)
class Target:
    t: float
    pos_w: Array
    vel_w: Array | None


class Follow:
    """The smoothed target and the point to keep from it."""

    def __init__(self, params: ParamStore) -> None:
        self.p = params
        self.last: Target | None = None
        self.pos_w: Array | None = None
        self.vel_w = np.zeros(3)
        self.course: float | None = None

    def take(self, tg: Target, here_w: Array) -> None:
        """A FOLLOW_TARGET (as world ENU)."""
        rs = self.p["FLW_TGT_RS"]
        vel = tg.vel_w
        if vel is None and self.last is not None and tg.t > self.last.t:
            vel = (tg.pos_w - self.last.pos_w) / (tg.t - self.last.t)
        if self.pos_w is None:
            self.pos_w = tg.pos_w.copy()
            self.vel_w = np.zeros(3) if vel is None else vel.copy()
        else:
            self.pos_w = rs * self.pos_w + (1.0 - rs) * tg.pos_w
            if vel is not None:
                self.vel_w = rs * self.vel_w + (1.0 - rs) * vel
        sp = math.hypot(self.vel_w[0], self.vel_w[1])
        if sp >= COURSE_MIN_M_S:
            self.course = math.atan2(self.vel_w[1], self.vel_w[0])
        elif self.course is None:  # standing still: as if it faced away from the vehicle
            d = self.pos_w - here_w
            self.course = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1e-3 else 0.0
        self.last = tg

    def fresh(self, t: float) -> bool:
        return self.last is not None and t - self.last.t <= TARGET_TIMEOUT_S

    def point(self, home_w: Array) -> Array:
        """Where the vehicle keeps itself (world ENU)."""
        p = self.p
        assert self.pos_w is not None and self.course is not None
        # FLW_TGT_FA: clockwise from the course seen from above (ENU: a negative angle about up)
        ang = self.course - math.radians(p["FLW_TGT_FA"])
        d = p["FLW_TGT_DST"]
        z = (self.pos_w[2] if int(p["FLW_TGT_ALT_M"]) == 2 else home_w[2]) + p["FLW_TGT_HT"]
        return np.array([self.pos_w[0] + d * math.cos(ang), self.pos_w[1] + d * math.sin(ang), z])

    def command(self, t: float, home_w: Array, heading_rad: float,
                x_ref_w: Array) -> tuple[Demand, AttitudeDemand, float]:
        """(demand, attitude, speed limit) this period; a stale target: brake and hold."""
        if not self.fresh(t) or self.pos_w is None:
            return Demand.stop(), AttitudeDemand.rates(), math.inf
        # the target moves on between messages: extrapolate it to now
        dt = t - self.last.t if self.last is not None else 0.0
        pt = self.point(home_w) + self.vel_w * dt
        v = self.vel_w
        demand = Demand(pos_w=tuple(float(c) for c in pt), vel_w=(float(v[0]), float(v[1]), math.nan))  # type: ignore[arg-type]
        tg = self.pos_w + self.vel_w * dt
        d = tg - x_ref_w
        rate = K_HEADING * wrap_pi(math.atan2(d[1], d[0]) - heading_rad) if math.hypot(d[0], d[1]) > 0.5 else 0.0
        v_max = self.p["FLW_TGT_MAX_VEL"] + float(np.linalg.norm(v))
        return demand, AttitudeDemand.rates(w_w=(0.0, 0.0, rate)), v_max
