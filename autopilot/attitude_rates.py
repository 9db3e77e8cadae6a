"""An attitude driven by commanded rates: body rates (SET_ATTITUDE_TARGET with its attitude
ignored) and rates about world axes (a yaw rate: a velocity setpoint's, the yaw stick's, an orbit's).

Each control period :meth:`RateAttitude.advance` moves the body rate toward the rate asked for,
the body-frame target ``w_b + R^T w_w`` (a rate about the world's up axis stays about it as the
vehicle turns), with :func:`autopilot.velocity_path.track_step`: its rate of change within
``wdot_max`` and that rate's own change within ``WDDOT_FACTOR wdot_max^2 / w_max`` (the planner's
internal bound, autopilot/reference.py). The attitude integrates the body rate: ``q <- q exp(dtheta)``.
With no rate asked the rotation brakes and the attitude stays where it stopped.

Pure: the caller gives the (simulated) time of each step.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from autopilot.velocity_path import MAX_STEP_S, track_step

Array = NDArray[np.float64]
Vec = tuple[float, float, float]
WDDOT_FACTOR = 4.0  # as autopilot/reference.py's _ATT_JERK_FACTOR
ZERO: Vec = (0.0, 0.0, 0.0)
FREE = (False, False, False)


def _qmul(p: tuple[float, ...], q: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Hamilton product p (x) q (plain floats: tricopter_common.vec3's is a kernel, for kernels)."""
    return (p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
            p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
            p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
            p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0])


def _exp_quat(r: Vec) -> tuple[float, float, float, float]:
    """exp of a rotation vector as a quaternion (w, x, y, z)."""
    th = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    k = math.sin(th / 2.0) / th if th > 1e-8 else 0.5 - th * th / 48.0
    return math.cos(th / 2.0), k * r[0], k * r[1], k * r[2]


def _rt(q: tuple[float, float, float, float], v: Vec) -> Vec:
    """R(q)^T v: a world vector in the body frame."""
    w, x, y, z = q
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return (r00 * v[0] + r10 * v[1] + r20 * v[2], r01 * v[0] + r11 * v[1] + r21 * v[2],
            r02 * v[0] + r12 * v[1] + r22 * v[2])


class RateAttitude:
    """q (w, x, y, z, body -> world), body rate w_b and its rate, driven toward commanded rates."""

    def __init__(self, t: float, q_wb: ArrayLike, w_b: ArrayLike = ZERO, wdot_b: ArrayLike = ZERO) -> None:
        q = np.asarray(q_wb, dtype=float).reshape(4)
        n = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(q)) and abs(n - 1.0) < 1e-6):
            raise ValueError(f"q_wb must be a unit quaternion, got {q_wb!r}")
        self.t = float(t)
        self.q = tuple(float(c) / n for c in q)
        self.w: Vec = tuple(float(c) for c in np.asarray(w_b, dtype=float).reshape(3))  # type: ignore[assignment]
        self.wdot: Vec = tuple(float(c) for c in np.asarray(wdot_b, dtype=float).reshape(3))  # type: ignore[assignment]
        self.w_b_sp: Vec = ZERO
        self.w_w_sp: Vec = ZERO

    def advance(self, t: float, w_b_sp: Vec, w_w_sp: Vec, w_max: float, wdot_max: float) -> None:
        """From the last time to ``t``: toward body rate ``w_b_sp`` plus the world rate ``w_w_sp``."""
        self.w_b_sp, self.w_w_sp = w_b_sp, w_w_sp
        span = float(t) - self.t
        if not span > 0.0:
            return
        n = max(1, math.ceil(span / MAX_STEP_S - 1e-9))
        dt = span / n
        wddot_max = WDDOT_FACTOR * wdot_max * wdot_max / w_max
        for _ in range(n):
            ww = _rt(self.q, w_w_sp)  # type: ignore[arg-type]
            target = (w_b_sp[0] + ww[0], w_b_sp[1] + ww[1], w_b_sp[2] + ww[2])
            n_t = math.sqrt(target[0] ** 2 + target[1] ** 2 + target[2] ** 2)
            if n_t > w_max:  # the rate asked, body and world together, within w_max
                target = (target[0] * w_max / n_t, target[1] * w_max / n_t, target[2] * w_max / n_t)
            dth, self.w, self.wdot = track_step(self.w, self.wdot, target, ZERO, FREE, ZERO, w_max, wdot_max,
                                                wddot_max, dt)
            q = _qmul(self.q, _exp_quat(dth))
            qn = math.sqrt(sum(c * c for c in q))
            self.q = tuple(c / qn for c in q)
        self.t = float(t)

    def sample(self, t: float) -> tuple[Array, Array, Array]:
        """(q, w_b, wdot_b) at t, extrapolated from the last step."""
        tau = max(float(t) - self.t, 0.0)
        r = cast(Vec, tuple(self.w[c] * tau + 0.5 * self.wdot[c] * tau * tau for c in range(3)))
        q = np.array(_qmul(self.q, _exp_quat(r)))
        q /= np.linalg.norm(q)
        w = np.array([self.w[c] + self.wdot[c] * tau for c in range(3)])
        return q, w, np.array(self.wdot)

    def standing(self) -> bool:
        """Not rotating, and no rate asked."""
        return (max(abs(c) for c in self.w) < 1e-4 and max(abs(c) for c in self.wdot) < 1e-3
                and not any(self.w_b_sp) and not any(self.w_w_sp))
