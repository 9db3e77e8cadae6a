"""Reference pose trajectories with analytic derivatives.

A sample is the 19-float reference r of :mod:`tricopter_common.layout` (REF):
x_d (3), v_d (3), a_d (3) in I_R; q_d (4, w x y z, Q_d base -> world); b_omega_d (3) and
b_omega_d' (3) in the desired body frame (dQ_d/dt = Q_d S(b_omega_d)).
(9) needs x_d to its second derivative and Q_d to its second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tricopter_common import so3
from tricopter_common.layout import REF, REF_SIZE


def pack_reference(x_d: ArrayLike, v_d: ArrayLike, a_d: ArrayLike, R_d: ArrayLike, w_d: ArrayLike,
                   w_dot_d: ArrayLike) -> NDArray[np.float64]:
    """Stack samples into an (n, 19) reference array (x_d (n, 3); the others broadcast to n)."""
    x_d = np.atleast_2d(x_d)
    n = x_d.shape[0]
    out = np.empty((n, REF_SIZE))
    out[:, REF.X] = x_d
    out[:, REF.V] = np.broadcast_to(v_d, (n, 3))
    out[:, REF.A] = np.broadcast_to(a_d, (n, 3))
    out[:, REF.Q] = so3.rot_to_quat(np.broadcast_to(R_d, (n, 3, 3)))
    out[:, REF.W] = np.broadcast_to(w_d, (n, 3))
    out[:, REF.W_DOT] = np.broadcast_to(w_dot_d, (n, 3))
    return out


@dataclass(frozen=True)
class Figure8Roll:
    """Section V: x_d = [sin(0.03 t); sin(0.06 t); 2], Q_d = Q_r(0, pi t / 105, 0).

    Q_r of (A4) is passive, so Q_d(t) = R_y(-pi t / 105) and b_omega_d = (0, -pi/105, 0)
    (paper-notes, Conventions).
    """

    a_x: float = 1.0
    a_y: float = 1.0
    w_x: float = 0.03
    w_y: float = 0.06
    z: float = 2.0
    rot_period_s: float = 210.0

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.size
        z = np.zeros(n)
        x = np.column_stack([self.a_x * np.sin(self.w_x * t), self.a_y * np.sin(self.w_y * t), z + self.z])
        v = np.column_stack([self.a_x * self.w_x * np.cos(self.w_x * t),
                             self.a_y * self.w_y * np.cos(self.w_y * t), z])
        a = np.column_stack([-self.a_x * self.w_x ** 2 * np.sin(self.w_x * t),
                             -self.a_y * self.w_y ** 2 * np.sin(self.w_y * t), z])
        rate = 2.0 * math.pi / self.rot_period_s
        # Q_r(0, g, 0) = R_y(-g); one vectorised path for any n, so a process that samples one
        # instant gets bit-identical references to a run that samples them all at once.
        R = _rot_y_stack(-rate * t)
        w = np.tile([0.0, -rate, 0.0], (n, 1))
        return pack_reference(x, v, a, R, w, np.zeros((n, 3)))


@dataclass(frozen=True)
class HoverPose:
    """A constant pose: position x (I_R) and attitude R_wb."""

    x: tuple = (0.0, 0.0, 2.0)
    R_wb: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.size
        return pack_reference(np.tile(self.x, (n, 1)), np.zeros(3), np.zeros(3), np.asarray(self.R_wb),
                              np.zeros(3), np.zeros(3))


def _rot_y_stack(ang: NDArray[np.float64]) -> NDArray[np.float64]:
    c, s = np.cos(ang), np.sin(ang)
    R = np.zeros((ang.size, 3, 3))
    R[:, 0, 0] = c
    R[:, 0, 2] = s
    R[:, 1, 1] = 1.0
    R[:, 2, 0] = -s
    R[:, 2, 2] = c
    return R


@dataclass(frozen=True)
class Tabulated:
    """A trajectory sampled once on the time grid t_k = k dt_ns 1e-9 (the SITL's timebase), then
    looked up: a process sampling instant by instant gets exactly the values of a one-process run
    that sampled the same grid at once."""

    dt_ns: int
    refs: NDArray[np.float64]

    @staticmethod
    def grid(duration_s: float, rate_hz: float) -> tuple[int, NDArray[np.float64]]:
        dt_ns = int(round(1e9 / rate_hz))
        n = int(round(duration_s * rate_hz)) + 1
        return dt_ns, cast(NDArray[np.float64], (np.arange(n, dtype=np.int64) * dt_ns) * 1e-9)  # int64 * float: float64

    @classmethod
    def of(cls, traj, duration_s: float, rate_hz: float) -> Tabulated:
        dt_ns, t = cls.grid(duration_s, rate_hz)
        return cls(dt_ns, traj.sample(t))

    def at(self, t: float) -> NDArray[np.float64]:
        """The sample at one instant (scalar fast path of sample())."""
        k = min(max(int(round(t * 1e9 / self.dt_ns)), 0), len(self.refs) - 1)
        return self.refs[k]

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        k = np.clip(np.rint(np.atleast_1d(np.asarray(t, dtype=float)) * 1e9 / self.dt_ns).astype(np.int64),
                    0, len(self.refs) - 1)
        return self.refs[k]
