"""A velocity path: the reference's position when a velocity or an acceleration is commanded.

The planner of :mod:`autopilot.reference` flies to a *target*. A velocity setpoint, the sticks,
an orbit or a followed target instead command a motion that goes on: each control period
:meth:`VelocityPath.advance` moves the reference's position, velocity and acceleration toward
what is commanded, within the limits, and the pose controller tracks the result as any other
reference (position, velocity and acceleration all continuous; the jerk bounded).

What is commanded, per world axis (a :class:`Demand`; NaN: not at that level, PX4's
``trajectory_setpoint`` convention):

* a **position** (with its velocity and acceleration as feed-forward): the velocity asked is the
  feed-forward plus the speed from which the axis can still stop at the position,
  ``min(v_max, sqrt(2 a_p e), K_POS e)`` for a distance ``e`` (the linear part near the
  position, ``K_POS``, keeps the last centimetres from chattering);
* a **velocity** (with the acceleration as feed-forward);
* an **acceleration**, flown while the speed is under ``v_max`` (at the limit, the part of it
  that would go faster is cut).

The velocity asked for is limited to ``v_max`` (its norm over the axes that have one), and the
acceleration that reaches it is the fastest that can still stop at it with jerk ``j_max``:
``min(a_max, sqrt(2 j_max e_v), K_VEL e_v)`` along the velocity error ``e_v``, plus the
feed-forward, its norm within ``a_max``. The acceleration then moves toward that at most
``j_max dt`` per step, and the position and velocity follow exactly for a constant jerk over
the step. With nothing commanded but zero velocity, the path brakes at ``a_max`` and stands
still: the position it stops at is then held by the pose controller, with no drift.

Pure: no clock; the caller gives the time of each step (simulated). :meth:`sample` between
steps extrapolates from the last one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
Vec = tuple[float, float, float]

K_POS = 1.5  # [1/s] the position law's slope near the position (a time constant of 0.67 s; 2 overshot 0.5 m steps)
K_VEL = 200.0  # [1/s] the velocity law's slope near the velocity (below ~4e-4 m/s of error, at 8 m/s^3)
POS_ACCEL_SHARE = 0.5  # the position law stops with this share of a_max: the velocity law needs the rest
POS_JERK_SHARE = 4.0  # the position law's linear slope is at most j_max / (this x its acceleration)
FF_ACCEL_SHARE = 0.5  # an acceleration feed-forward is flown up to this share of a_max: the rest corrects
MAX_STEP_S = 0.002  # advance() integrates in steps of at most this [s]
SETTLED_V = 1e-3  # [m/s] below this speed (and SETTLED_A) with zero velocity asked, the path stands still
SETTLED_A = 1e-2  # [m/s^2]
NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class Demand:
    """What the path is asked for, per world axis (ENU); NaN: not commanded at that level."""

    pos_w: Vec = NAN3
    vel_w: Vec = NAN3
    acc_w: Vec = NAN3

    @staticmethod
    def stop() -> Demand:
        """Zero velocity on every axis: brake and stand still."""
        return Demand(vel_w=(0.0, 0.0, 0.0))

    def check(self) -> str:
        """'' if every axis has a position, a velocity or an acceleration, and no value is infinite."""
        for c, name in enumerate("xyz"):
            vals = (self.pos_w[c], self.vel_w[c], self.acc_w[c])
            if any(math.isinf(v) for v in vals):
                return f"axis {name}: infinite value"
            if all(math.isnan(v) for v in vals):
                return f"axis {name}: no position, velocity or acceleration"
        return ""


@dataclass(frozen=True)
class PathLimits:
    v_max: float  # [m/s] the speed
    a_max: float  # [m/s^2] the acceleration
    j_max: float  # [m/s^3] the jerk


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _clamp_norm(v: Vec, n_max: float) -> Vec:
    n = _norm(v)
    if n <= n_max or n == 0.0:
        return v
    s = n_max / n
    return (v[0] * s, v[1] * s, v[2] * s)


def approach_speed(e: float, v_max: float, a: float, k_lin: float) -> float:
    """The speed from which a distance (or a velocity error) ``e`` >= 0 is still covered braking at
    ``a``: ``sqrt(2 a e)``, linear (slope ``k_lin``) near 0, at most ``v_max``."""
    return min(v_max, math.sqrt(2.0 * a * e), k_lin * e)


def position_speed(e: float, limits: PathLimits) -> float:
    """The speed toward a position ``e`` >= 0 away: the one from which it still stops braking at
    ``a = POS_ACCEL_SHARE a_max`` after the jerk ramp to it, ``v`` with ``e = v^2 / 2a + v a / j``;
    linear near 0, with a slope within ``j / (POS_JERK_SHARE a)`` (with a high a_max and a low j_max
    the acceleration turns round slowly: a steeper slope overshot and never settled)."""
    a, j = POS_ACCEL_SHARE * limits.a_max, limits.j_max
    r = a * a / j
    v_brake = math.sqrt(r * r + 2.0 * a * e) - r
    return min(limits.v_max, v_brake, min(K_POS, j / (POS_JERK_SHARE * a)) * e)


def track_step(v: Vec, a: Vec, v_target: Vec, a_ff: Vec, free: tuple[bool, bool, bool], a_free: Vec,
               v_max: float, a_max: float, j_max: float, dt: float) -> tuple[Vec, Vec, Vec]:
    """One step of the jerk-limited tracker of a rate (a velocity, or a body rate): from rate ``v``
    and its derivative ``a``, toward ``v_target`` (with ``a_ff``) on the axes not ``free``, and
    with derivative ``a_free`` on the free ones (an acceleration axis). Returns (the increment of
    the integral over dt, the new v, the new a), exact for the constant jerk over the step."""
    a_ff = _clamp_norm(a_ff, FF_ACCEL_SHARE * a_max)
    # the error at the end of the step as it goes (at the start, it overshot by a_max dt)
    e = cast(Vec, tuple(0.0 if free[c] else v_target[c] - (v[c] + a[c] * dt) for c in range(3)))
    n = _norm(e)
    s = approach_speed(n, a_max, j_max, K_VEL) if n > 0.0 else 0.0
    a_des = [a_ff[c] + (e[c] / n * s if n > 0.0 else 0.0) for c in range(3)]
    if any(free):
        for c in range(3):
            if free[c]:
                a_des[c] = a_free[c]
        # the speed (all axes) within v_max: near it the free axes' acceleration is cut so that the
        # speed grows no faster than it can still stop growing at v_max; over it, it is brought back
        sp = _norm(v)
        if sp > 0.0:
            u = (v[0] / sp, v[1] / sp, v[2] / sp)
            out = sum(a_des[c] * u[c] for c in range(3))
            over = sp - v_max
            room = approach_speed(-over, math.inf, j_max, K_VEL) if over <= 0.0 \
                else -approach_speed(over, a_max, j_max, K_VEL)
            uf2 = sum(u[c] * u[c] for c in range(3) if free[c])
            if out > room and uf2 > 1e-12:
                lam = (out - room) / uf2
                for c in range(3):
                    if free[c]:
                        a_des[c] -= lam * u[c]
    a_des_t = _clamp_norm((a_des[0], a_des[1], a_des[2]), a_max)
    da = _clamp_norm((a_des_t[0] - a[0], a_des_t[1] - a[1], a_des_t[2] - a[2]), j_max * dt)
    jerk = (da[0] / dt, da[1] / dt, da[2] / dt)
    dx = tuple(v[c] * dt + 0.5 * a[c] * dt * dt + jerk[c] * dt ** 3 / 6.0 for c in range(3))
    v1 = tuple(v[c] + a[c] * dt + 0.5 * jerk[c] * dt * dt for c in range(3))
    a1 = (a[0] + da[0], a[1] + da[1], a[2] + da[2])
    return dx, v1, a1  # type: ignore[return-value]


class VelocityPath:
    """The position, velocity and acceleration of a reference driven by :class:`Demand` s."""

    def __init__(self, t: float, x_w: ArrayLike, v_w: ArrayLike = (0.0, 0.0, 0.0),
                 a_w: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        self.t = float(t)
        self.x: Vec = _vec(x_w, "x_w")
        self.v: Vec = _vec(v_w, "v_w")
        self.a: Vec = _vec(a_w, "a_w")
        self.demand = Demand.stop()

    def advance(self, t: float, demand: Demand, limits: PathLimits) -> None:
        """Move the path from its last time to ``t`` (simulated), toward ``demand`` within ``limits``."""
        self.demand = demand
        span = float(t) - self.t
        if not span > 0.0:
            return
        n = max(1, math.ceil(span / MAX_STEP_S - 1e-9))
        dt = span / n
        pos, vel, acc = demand.pos_w, demand.vel_w, demand.acc_w
        # an axis with nothing commanded (Demand.check's complaint) brakes and stands, never NaN
        vel = tuple(0.0 if math.isnan(pos[c]) and math.isnan(vel[c]) and math.isnan(acc[c]) else vel[c]
                    for c in range(3))  # type: ignore[assignment]
        free = tuple(math.isnan(pos[c]) and math.isnan(vel[c]) for c in range(3))
        a_ff = tuple(0.0 if free[c] or math.isnan(acc[c]) else acc[c] for c in range(3))
        a_free = tuple(acc[c] if free[c] else 0.0 for c in range(3))
        for _ in range(n):
            # the position axes together: straight toward the position, at the speed of its distance
            vt = [0.0 if math.isnan(vel[c]) else vel[c] for c in range(3)]
            e = [pos[c] - self.x[c] if not math.isnan(pos[c]) else 0.0 for c in range(3)]
            n_e = _norm(e)  # type: ignore[arg-type]
            if n_e > 0.0:
                s_e = position_speed(n_e, limits) / n_e
                for c in range(3):
                    vt[c] += e[c] * s_e
            v_target = _clamp_norm((vt[0], vt[1], vt[2]), limits.v_max)
            dx, self.v, self.a = track_step(self.v, self.a, v_target, a_ff, free, a_free,  # type: ignore[arg-type]
                                            limits.v_max, limits.a_max, limits.j_max, dt)
            self.x = (self.x[0] + dx[0], self.x[1] + dx[1], self.x[2] + dx[2])
        self.t = float(t)

    def sample(self, t: float) -> tuple[Array, Array, Array]:
        """(x, v, a) at t: the last step's, extrapolated with its acceleration (t before it: the step's)."""
        tau = max(float(t) - self.t, 0.0)
        x = np.array([self.x[c] + self.v[c] * tau + 0.5 * self.a[c] * tau * tau for c in range(3)])
        v = np.array([self.v[c] + self.a[c] * tau for c in range(3)])
        return x, v, np.array(self.a)

    def standing(self) -> bool:
        """At rest, with nothing but zero velocity (or a reached position) asked."""
        if _norm(self.v) > SETTLED_V or _norm(self.a) > SETTLED_A:
            return False
        d = self.demand
        for c in range(3):
            if not math.isnan(d.pos_w[c]):
                if abs(d.pos_w[c] - self.x[c]) > 1e-3 or not math.isnan(d.vel_w[c]) and d.vel_w[c] != 0.0:
                    return False
            elif not math.isnan(d.vel_w[c]):
                if d.vel_w[c] != 0.0 or not math.isnan(d.acc_w[c]) and d.acc_w[c] != 0.0:
                    return False
            elif d.acc_w[c] != 0.0:
                return False
        return True


def _vec(v: ArrayLike, name: str) -> Vec:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return float(a[0]), float(a[1]), float(a[2])
