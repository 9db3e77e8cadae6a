"""The kinematics the view draws, from a state vector: the gimbal's angles and frames, the rotor speeds
and thrusts, and the continuous attitude of the plot channel. Pure floats and numpy; no SDK.

**The gimbal frame** of VA i is ``G_i = Q_i R_z(-phi_i)`` (docs/model.md 2.8): the VA frame Q_i
(va_q(i), VA -> base) without the rotor's spin phase phi_i. Its z axis is the thrust axis ``q_i =
Q_i e3`` exactly; without the phase the frame does not strobe at the rotor's ~100 rad/s in a 30 Hz
view, and its x, y axes are those of the gimbal's inner ring (the encoders' frame). The outer ring's
frame is ``O_i = M R_x(theta_1)``.

**Continuous attitude** (the plot channel): the rotation vector of Q (axis times angle, the log map of
SO(3)) made continuous along time (:func:`continuous_rotvec`): of its two representations with an
angle below a full turn, ``theta a`` and ``-(2 pi - theta) a`` (theta in [0, pi]), the one nearest the
previous sample. So its angle runs over [0, 360) deg: continuous through 180 deg (upside down, where
Euler angles and the plain log map, whose angle is folded into [0, 180], jump), and it wraps back to
~0 only where a full turn completes (as a heading wraps at 360 deg). Beyond a full turn no rotation
vector can be continuous (the exp map is singular at |w| = 2 pi for turns off its axis), so it does
not try.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tricopter_common.gimbal import GIMBAL_AZ_RAD, GIMBAL_EL_RAD, MOUNT
from tricopter_common.layout import N_VA, REF, STATE, va_q, va_w

Array = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

# --- quaternions, the gimbal, thrust ------------------------------------------------------------------------
# Plain floats, not numpy: at 3x3 numpy's per-call overhead is most of the cost (a frame of 30 vehicles
# calls these ~100 times per vehicle).

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]
_M = tuple(tuple(float(c) for c in row) for row in MOUNT)  # the gimbal mount M (docs/model.md 2.8)
_M_NP = np.array(MOUNT, dtype=float)
# q(M) = q(R_z(az)) (x) q(R_y(-el)), as MOUNT is made (not from the matrix: scipy's import would cost
# the view's start 0.3 s)
_Q_M: Quat = (math.cos(0.5 * GIMBAL_AZ_RAD) * math.cos(0.5 * GIMBAL_EL_RAD),
              math.sin(0.5 * GIMBAL_AZ_RAD) * math.sin(0.5 * GIMBAL_EL_RAD),
              -math.cos(0.5 * GIMBAL_AZ_RAD) * math.sin(0.5 * GIMBAL_EL_RAD),
              math.sin(0.5 * GIMBAL_AZ_RAD) * math.cos(0.5 * GIMBAL_EL_RAD))


def _unit4(q: Sequence[float]) -> Quat:
    w, x, y, z = (float(c) for c in q[:4])
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _mv(m: tuple[tuple[float, ...], ...], v: Sequence[float]) -> Vec:
    return (m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2], m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2])


def _mtv(m: tuple[tuple[float, ...], ...], v: Sequence[float]) -> Vec:
    return (m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2], m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2])


@dataclass(frozen=True)
class VaPose:
    """One VA's attitude relative to the base, from Q_i (docs/model.md 2.8)."""

    theta_1: float  # the outer joint (encoder 1) [rad]
    theta_2: float  # the inner joint (encoder 2) [rad]
    phi: float  # the rotor's spin phase [rad]
    q_G: Quat  # the gimbal frame G_i = Q_i R_z(-phi) (w, x, y, z)
    axis_b: Vec  # the thrust axis q_i = Q_i e3 = G_i e3, I_b
    q_O: Quat  # the outer ring's frame O_i = M R_x(theta_1) = G_i R_y(-theta_2)


def va_pose(q_bi: Sequence[float]) -> VaPose:
    """The encoder angles, the spin phase and the gimbal frame of Q_i (VA -> base): as
    ``tricopter_common.gimbal.joint_angles`` (theta_1 = 0 at the lock, q_i = +-a)."""
    w, x, y, z = _unit4(q_bi)
    e1 = (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y))  # Q_i e1
    e3 = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))  # Q_i e3
    m = _mtv(_M, e3)  # M^T q_i = (sin t2, -sin t1 cos t2, cos t1 cos t2)
    t2 = math.asin(max(-1.0, min(1.0, m[0])))
    t1 = math.atan2(-m[1], m[2]) if math.hypot(m[1], m[2]) > 1e-12 else 0.0
    c1, s1, c2, s2 = math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2)
    x_G = _mv(_M, (c2, s1 * s2, -c1 * s2))  # G e1, G = M R_x(t1) R_y(t2)
    y_G = _mv(_M, (0.0, c1, s1))  # G e2
    phi = math.atan2(y_G[0] * e1[0] + y_G[1] * e1[1] + y_G[2] * e1[2], x_G[0] * e1[0] + x_G[1] * e1[1] + x_G[2] * e1[2])
    cb, sb = math.cos(0.5 * phi), -math.sin(0.5 * phi)  # q (x) R_z(-phi)
    q_G = (w * cb - z * sb, x * cb + y * sb, y * cb - x * sb, w * sb + z * cb)
    return VaPose(t1, t2, phi, q_G, e3, _outer_q(t1))


def _outer_q(theta_1: float) -> Quat:
    """q(M) (x) q(R_x(theta_1)): the outer ring's frame O_i."""
    mw, mx, my, mz = _Q_M
    c, s = math.cos(0.5 * theta_1), math.sin(0.5 * theta_1)
    return (mw * c - mx * s, mx * c + mw * s, my * c + mz * s, mz * c - my * s)


def va_poses(q_bi: ArrayLike) -> list[VaPose]:
    """:func:`va_pose` of each of n quaternions Q_i (n, 4) at once (numpy over the n: a fleet's frame
    computes all its VAs in one call; equal to va_pose's to rounding, tests/test_view_scene.py)."""
    q = np.atleast_2d(np.asarray(q_bi, dtype=float))
    q = q / np.sqrt((q * q).sum(axis=1, keepdims=True))
    w, x, y, z = q.T
    e1 = np.stack((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)), axis=1)
    e3 = np.stack((2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)), axis=1)
    m = e3 @ _M_NP  # rows M^T q_i = (sin t2, -sin t1 cos t2, cos t1 cos t2)
    t2 = np.arcsin(np.clip(m[:, 0], -1.0, 1.0))
    t1 = np.where(np.hypot(m[:, 1], m[:, 2]) > 1e-12, np.arctan2(-m[:, 1], m[:, 2]), 0.0)
    c1, s1, c2, s2 = np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2)
    x_G = np.stack((c2, s1 * s2, -c1 * s2), axis=1) @ _M_NP.T  # G e1, G = M R_x(t1) R_y(t2)
    y_G = np.stack((np.zeros_like(c1), c1, s1), axis=1) @ _M_NP.T  # G e2
    phi = np.arctan2((y_G * e1).sum(axis=1), (x_G * e1).sum(axis=1))
    cb, sb = np.cos(0.5 * phi), -np.sin(0.5 * phi)
    q_G = np.stack((w * cb - z * sb, x * cb + y * sb, y * cb - x * sb, w * sb + z * cb), axis=1)
    mw, mx, my, mz = _Q_M
    c, s = np.cos(0.5 * t1), np.sin(0.5 * t1)
    q_O = np.stack((mw * c - mx * s, mx * c + mw * s, my * c + mz * s, mz * c - my * s), axis=1)
    return [VaPose(a, b, p, tuple(g), tuple(e), tuple(o))  # type: ignore[arg-type]
            for a, b, p, g, e, o in zip(t1.tolist(), t2.tolist(), phi.tolist(), q_G.tolist(), e3.tolist(),
                                         q_O.tolist(), strict=True)]


def va_gimbal(q_bi: ArrayLike) -> tuple[Array, Array, Array, Array]:
    """(theta_1, theta_2, phi, q_G) of VA quaternions Q_i (VA -> base), shape (n, 4), as arrays
    (:func:`va_pose` of each)."""
    poses = [va_pose(q) for q in np.atleast_2d(np.asarray(q_bi, dtype=float))]
    return (np.array([p.theta_1 for p in poses]), np.array([p.theta_2 for p in poses]),
            np.array([p.phi for p in poses]), np.array([p.q_G for p in poses]))


def va_quats(y: ArrayLike) -> Array:
    """The three Q_i of a state vector, (3, 4)."""
    y = np.asarray(y, dtype=float)
    return np.stack([y[va_q(i)] for i in range(N_VA)])


def rotor_speeds_rad_s(y: ArrayLike) -> Array:
    """m_omega_i . e3 per VA [rad/s]: the absolute axial rate, spin included (signed; Fig. 2(f))."""
    y = np.asarray(y, dtype=float)
    return np.array([y[va_w(i)][2] for i in range(N_VA)])


def rotor_thrusts_n(y: ArrayLike, b_F: float) -> Array:
    """f_i = b_F (m_omega_i . e3)^2 per VA [N] (eq. (2), docs/model.md 1): the plant's thrusts."""
    w3 = rotor_speeds_rad_s(y)
    return b_F * w3 * w3


@dataclass(frozen=True)
class _Kin:
    x_w: Vec
    q_wb: Quat
    vas: tuple[VaPose, ...]
    w3: Vec  # m_omega_i . e3 [rad/s]


_KIN_MEMO: dict[bytes, _Kin] = {}  # a frame's transforms, entities and plots share one state's kinematics


def _kinematics(y: Sequence[float]) -> _Kin:
    """x, Q and the VAs' poses of a state vector (memoised on its bytes: the tf, the scene and the plot
    of one sample compute them once)."""
    key = np.asarray(y, dtype=float).tobytes()
    kin = _KIN_MEMO.get(key)
    if kin is None:
        if len(_KIN_MEMO) >= 256:
            _KIN_MEMO.clear()
        kin = _KIN_MEMO[key] = _kinematics_of(np.frombuffer(key).tolist())
    return kin


def _kinematics_of(yl: list[float], vas: Sequence[VaPose] | None = None) -> _Kin:
    if vas is None:
        vas = [va_pose(yl[STATE.va(i):STATE.va(i) + 4]) for i in range(N_VA)]
    w3 = tuple(float(yl[STATE.va(i) + STATE.VA_W + 2]) for i in range(N_VA))
    return _Kin(tuple(float(c) for c in yl[STATE.X]), _unit4(yl[STATE.Q]), tuple(vas), w3)  # type: ignore[arg-type]


_VA_Q_IDX = np.concatenate([np.arange(STATE.va(i), STATE.va(i) + 4) for i in range(N_VA)])


def prime_kinematics(ys: Sequence[ArrayLike]) -> None:
    """Compute the kinematics of several state vectors in one batch (:func:`va_poses` over all their
    VAs) into the memo the frame's transforms, entities and plots then read: a fleet's frame."""
    keys, todo = [], []
    for y in ys:
        key = np.asarray(y, dtype=float).tobytes()
        if key not in _KIN_MEMO and key not in keys:
            keys.append(key)
            todo.append(np.frombuffer(key))
    if not todo:
        return
    if len(_KIN_MEMO) + len(todo) > 256:
        _KIN_MEMO.clear()
    poses = va_poses(np.stack(todo)[:, _VA_Q_IDX].reshape(-1, 4))
    for k, (key, y) in enumerate(zip(keys, todo, strict=True)):
        _KIN_MEMO[key] = _kinematics_of(y.tolist(), poses[N_VA * k:N_VA * (k + 1)])


def _ref_pose(r: ArrayLike | None) -> tuple[Vec, Quat] | None:
    """(x_d, q_d) of a reference, None without one or with a non-finite one."""
    if r is None:
        return None
    rl = r.tolist() if isinstance(r, np.ndarray) else list(cast(Iterable, r))  # a sequence, not a scalar
    x_d, q_d = rl[REF.X], rl[REF.Q]
    if not all(math.isfinite(c) for c in (*x_d, *q_d)) or sum(c * c for c in q_d) < 1e-12:
        return None  # no reference yet (NaN), or no attitude in it (a zero quaternion)
    return (float(x_d[0]), float(x_d[1]), float(x_d[2])), _unit4(q_d)


# --- the continuous attitude ---------------------------------------------------------------------------------


def rotvec(q_wxyz: ArrayLike) -> Array:
    """The log map of a unit quaternion: axis * angle [rad], angle in [0, pi]."""
    return np.array(_rotvec(_unit4(np.asarray(q_wxyz, dtype=float).tolist())))


def _rotvec(q: Quat) -> Vec:
    w, x, y, z = q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)  # ~ angle * axis near the identity
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def continuous_rotvec(q_wxyz: ArrayLike, prev_rad: ArrayLike | None = None) -> Array:
    """The rotation vector of q nearest ``prev_rad`` of its two with an angle below a full turn:
    v = theta a (the log map, theta in [0, pi]) or v - 2 pi a = -(2 pi - theta) a. Without ``prev_rad``, v."""
    q = _unit4(np.asarray(q_wxyz, dtype=float).tolist())
    prev = None if prev_rad is None else tuple(float(c) for c in np.asarray(prev_rad, dtype=float).tolist())
    return np.array(_continuous_rotvec(q, prev))


def _continuous_rotvec(q: Quat, prev: Sequence[float] | None) -> Vec:
    v = _rotvec(q)
    theta = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if prev is None or theta < 1e-9:  # at the identity the other one (2 pi about any axis) is never nearer
        return v
    k = 1.0 - TWO_PI / theta  # v - 2 pi v / theta
    alt = (k * v[0], k * v[1], k * v[2])
    d_v = (v[0] - prev[0]) ** 2 + (v[1] - prev[1]) ** 2 + (v[2] - prev[2]) ** 2
    d_alt = (alt[0] - prev[0]) ** 2 + (alt[1] - prev[1]) ** 2 + (alt[2] - prev[2]) ** 2
    return alt if d_alt < d_v else v


class AttitudeUnwrapper:
    """The continuous rotation vector of one vehicle's attitude, sample after sample (the state of
    :func:`continuous_rotvec`); reset when the time goes back (a replay restarted)."""

    def __init__(self) -> None:
        self._prev: Array | None = None
        self._t_s = -math.inf

    def update(self, t_s: float, q_wxyz: ArrayLike) -> Array:
        if t_s < self._t_s:
            self._prev = None
        self._t_s = t_s
        self._prev = continuous_rotvec(q_wxyz, self._prev)
        return self._prev
