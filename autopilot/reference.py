"""Smooth, limited pose references from setpoint steps (C^3 in time).

:class:`SmoothReference` turns pose setpoints (a position and an arbitrary attitude, e.g. rolled
90 deg or upside down) into the 19-float reference r (:mod:`tricopter_common.layout`), with bounded
velocity, acceleration and jerk of the position and bounded body rate and body angular
acceleration of the attitude. Every plan starts from the reference's own state (value and first
three derivatives), so a new setpoint mid-flight never makes the reference jump in velocity,
acceleration or jerk (nor in attitude, body rate, angular acceleration or its derivative).

Method
------
Position and attitude are planned the same way, as a curve ``y(t)`` in R^3 from a start state
``(y0, v0, a0, j0)`` to a target at rest, made of polynomial pieces joined with equal value,
velocity, acceleration and jerk (C^3; the snap jumps at the joins, as at the ends of any septic).
The fastest plan within the limits is taken from these families, each with one free duration:

* **blend-cruise-stop** (the usual winner): the *velocity* is a quintic Hermite blend from
  ``(v0, a0, j0)`` to a cruise velocity ``v_c`` over ``T_a``, then constant ``v_c`` over ``T_b``,
  then a quintic smoothstep from ``v_c`` to rest over ``T_c``. The stop is the shortest one within
  the limits for the speed ``s = |v_c|``: ``T_c = max(1.875 s / a_max, sqrt(5.7735 s / j_max))``
  (peaks of the smoothstep's first and second derivatives: 15/8 and 10/sqrt(3)). The Hermite
  integrals give the end of the blend in closed form, so for a given ``T_a`` the cruise velocity
  is parallel to ``E = y1 - y0 - T_a v0/2 - T_a^2 a0/10 - T_a^3 j0/120`` and its speed is the
  largest that respects ``v_max`` and leaves ``T_b >= 0`` (the largest is the fastest, see
  :func:`_cruise`). From rest this is the straight-line ramp-cruise-ramp profile.
* **settle-then-cruise** (only when ``a0`` or ``j0`` is non-zero, i.e. a replan mid-ramp): the
  velocity first blends over ``T_1`` to its natural end ``v0 + 0.6 a0 T_1 + 0.15 j0 T_1^2``, which
  takes acceleration and jerk to zero without overshooting ``a0``, then the fastest
  blend-cruise-stop from there (whose limits are analytic). Without it, 15 of 60 random
  mid-flight replans found no plan within the limits (up to 14 % over); with it, none.
* **septic** (the brief's method, only as a fallback when the others find nothing feasible): one
  7th-order polynomial per axis from the start state to the target at rest over a common duration.

Why not only the septic: from rest, a septic never cruises, so its duration is set by its peak
velocity 35/16 D/T: a 10 m step with the default limits takes 10.94 s, blend-cruise-stop 6.875 s
(the time-optimal jerk-limited S-curve, only C^2, takes 6.25 s). For short, acceleration-limited
steps the two coincide (sqrt(7.5 D/a) vs sqrt(7.513 D/a)).

The free duration is searched on a geometric grid (100 points, 50 for settle-then-cruise): the
candidates are tried in order of total duration, each first checked on samples (33 per piece) and,
if it passes, exactly; the first to pass both is the best grid point (settle-then-cruise candidates,
costly to build, are built only while they could still be the answer: :func:`_search`). Then the
feasibility boundary below it is refined by three finer grids (relative resolution ~1e-5).
The exact check: the peaks of ``|v|``, ``|a|``, ``|j|`` of every piece are taken at the real roots
in [0, 1] of ``d/ds |f(s)|^2`` (isolated between the roots of its derivatives, recursively, and
polished by safeguarded Newton steps; ``|f|^2`` is also evaluated at the ends, at 1/4, 1/2, 3/4 and
at the roots of its second derivative); a plan is feasible if every peak is within ``limit * (1 +
1e-9)``. If no candidate of any family is feasible (when the start state itself violates the
limits, e.g. when feed-forward makes the relative start velocity exceed ``v_max``), the plan with
the smallest worst peak/limit ratio on samples is taken: the limits are then exceeded, as little as
this search finds.

Attitude: ``R(t) = R_c exp(S(phi(t)))`` with ``R_c`` the reference attitude at replanning and
``phi`` planned as above from ``(0, w_c, wdot_c, wddot_c + w_c x wdot_c / 2)`` (the exact initial
derivatives of the exponential coordinates, from ``w = J_r(phi) phi'`` at ``phi = 0``) to
``log(R_c^T R_target)`` (principal, ``|phi| <= pi``; for exactly pi scipy's axis; when the start
is moving and ``|phi| > pi/2``, the way round through ``2 pi - |phi|`` is also planned and the
faster kept). The body rate is ``w = J_r(phi) phi'`` (right Jacobian) and ``w'``, ``w''`` are
analytic (power series in ``|phi|^2`` for the coefficients of ``J_r``; no finite differences).
The singular values of ``J_r`` are 1 and ``|sinc(|phi|/2)| <= 1``, so the exact polynomial bound
``|phi'| <= w_max`` bounds ``|w|``. When the path is a straight line through 0 (start at rest or
rotating about the target axis) ``w' = phi''`` and is checked exactly as a polynomial; otherwise
``|w'|`` is checked on samples (49 per piece, the three largest refined by zooming). The planner
also bounds ``|phi'''|`` by ``4 wdot_max^2 / w_max`` (an internal limit, inactive for large
rotations) so that tiny rotations do not get arbitrarily short, violent stops.

Feed-forward (``v_ff``, ``a_ff``) is *added* to the planned motion: the target moves as
``x_T(t') = x_target + v_ff tau + a_ff tau^2 / 2`` (``tau = t' - t``, for all later ``t'``) and the
planner plans the motion relative to it, from the relative state to rest, so the reference is
``x_T(t') + y(t')``: continuous at ``t``, equal to the moving target once the plan has finished
(:meth:`SmoothReference.settled`). The limits apply to the relative motion; the feed-forward
motion itself is the caller's responsibility.

Limits: :attr:`SmoothReference.limits` may be reassigned at any time; the new limits apply from
the next :meth:`~SmoothReference.set_target` on (the current plan is kept as it is).

Re-sent setpoints: a :meth:`~SmoothReference.set_target` whose target equals the current one
(within 1e-9 m and 1e-9 rad, without feed-forward, now or before, and under the limits of the
current plan or once it has finished) keeps the current plan, which already goes there from the
same state (clients stream unchanged setpoints at 20-50 Hz).

Conventions: quaternions ``(w, x, y, z)``, base -> world. The quaternion sign follows continuity
along and across plans (it is not forced to ``w >= 0``; ``R(q) = R(-q)``). Times before the
last :meth:`~SmoothReference.set_target` (or :meth:`~SmoothReference.reset`) are clamped to it, in
:meth:`~SmoothReference.sample` and in :meth:`~SmoothReference.set_target` alike.

Cost (bench/reference_speed.py, 2-core Xeon): the planner, its checks and the sampling are numba
kernels with explicit signatures (tricopter_common/jit.py), compiled, or loaded from the JIT cache,
by ``jit.load`` (the first SmoothReference does it; ~14 s the first time, ~0.5 s from the cache).
A replan costs about 0.3 ms from rest and about 1 ms mid-flight (median; p99 within ~3 ms),
:meth:`~SmoothReference.sample` ~1 us; a re-sent target under 0.1 ms. :func:`warm_up` runs them all
once.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray

from tricopter_common import jit, so3
from tricopter_common.layout import R_A, R_Q, R_V, R_W, R_W_DOT, R_X, REF, REF_SIZE
from tricopter_common.vec3 import add, cross, dot, norm, scale, sub

Array = NDArray[np.float64]

_ROT_TOL = 1e-6          # orthonormality / determinant tolerance of an input rotation
_LIMIT_TOL = 1e-9        # relative slack of the limit checks (rounding)
_LIM = 1.0 + _LIMIT_TOL
_MIN_SEG_S = 1e-12       # pieces shorter than this are dropped
_GRID_N = 100            # grid points of each family's parameter
_ATT_JERK_FACTOR = 4.0   # internal |phi'''| bound: factor * wdot_max^2 / w_max
_SMOOTHSTEP_D1 = 1.875                 # max of d/ds (10 s^3 - 15 s^4 + 6 s^5)
_SMOOTHSTEP_D2 = 10.0 / math.sqrt(3.0)  # max |d^2/ds^2| of the same
_SEPTIC_V, _SEPTIC_A, _SEPTIC_J = 35.0 / 16.0, 7.5132, 52.5  # rest-to-rest septic peaks (x D/T^k)
_SAME_POS_M = 1e-9       # a re-sent target within this (and _SAME_ROT_RAD) keeps the current plan
_SAME_ROT_RAD = 1e-9


def _kernel(sig: str, entry: bool = False):
    """A kernel (tricopter_common/jit.py) with numpy's floating-point semantics (inf / nan instead
    of ZeroDivisionError: overflowing candidates are infeasible); V3 a 3-tuple, B1 a plan block
    (f8[::1]). One specialisation per kernel: with lazy typing, every literal int
    argument of the calls would compile its own copy of the kernel and of all it calls. Only the
    entry points are callable from Python."""
    return jit.kernel(sig.replace("B1", "f8[::1]"), entry=entry, error_model="numpy")


# --- limits --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReferenceLimits:
    """Limits of the reference: position speed, acceleration, jerk; body rate and its derivative.

    Speeds, accelerations and rates are Euclidean norms of the vectors.
    """

    v_max_m_s: float = 2.0
    a_max_m_s2: float = 2.0
    j_max_m_s3: float = 8.0
    w_max_rad_s: float = 1.0
    wdot_max_rad_s2: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            try:
                x = float(val)
            except (TypeError, ValueError):
                raise ValueError(f"ReferenceLimits.{f.name} must be a finite number > 0, got {val!r}") from None
            if isinstance(val, bool) or not (math.isfinite(x) and x > 0.0):
                raise ValueError(f"ReferenceLimits.{f.name} must be a finite number > 0, got {val!r}")


_Design = tuple[float, float, float, bool, float]  # _plan_into's (v, a, j, check_acc, wdot)


def _designs(lim: ReferenceLimits) -> tuple[_Design, _Design, _Design]:
    """Kernel arguments (v, a, j, check_acc, wdot) of the position, the attitude on a straight path
    in exponential coordinates (w' = phi'', checked exactly) and on a curved one (|w'| checked on
    samples, |phi''| not checked); wdot = 0: no |w'| check."""
    jw = _ATT_JERK_FACTOR * lim.wdot_max_rad_s2**2 / lim.w_max_rad_s
    pos = (float(lim.v_max_m_s), float(lim.a_max_m_s2), float(lim.j_max_m_s3), True, 0.0)
    line = (float(lim.w_max_rad_s), float(lim.wdot_max_rad_s2), float(jw), True, 0.0)
    curved = (float(lim.w_max_rad_s), float(lim.wdot_max_rad_s2), float(jw), False, float(lim.wdot_max_rad_s2))
    return pos, line, curved


# --- constants of the pieces ---------------------------------------------------------------------

# Quintic Hermite basis on s in [0, 1] (coefficients low -> high): value at 0, slope at 0,
# curvature at 0, value at 1 (slope and curvature at 1 are zero).
_H0 = np.array([1.0, 0.0, 0.0, -10.0, 15.0, -6.0])
_H1 = np.array([0.0, 1.0, 0.0, -6.0, 8.0, -3.0])
_H2 = np.array([0.0, 0.0, 0.5, -1.5, 1.5, -0.5])
_H5 = np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])
_NC = 8  # coefficients per piece (degree 7)
# position coefficients 1..6 of a Hermite-velocity piece from (v0 T, a0 T^2, j0 T^3, v1 T)
_HERMITE_POS = np.stack([_H0, _H1, _H2, _H5], axis=1) / np.arange(1.0, 7.0)[:, None]
# _FALL[k, m] = (m + 1) ... (m + k): coefficient m of the k-th s-derivative is _FALL[k, m] c[m + k].
_FALL = np.array([[math.prod(range(m + 1, m + k + 1)) for m in range(_NC)] for k in range(4)], dtype=float)

# Septic: c4..c7 from p(1), p'(1), p''(1), p'''(1).
_SEPTIC_INV = np.linalg.inv(np.array([[1.0, 1.0, 1.0, 1.0],
                                      [4.0, 5.0, 6.0, 7.0],
                                      [12.0, 20.0, 30.0, 42.0],
                                      [24.0, 60.0, 120.0, 210.0]]))

# A plan ("block", one float64 array): pieces from tau = 0, at rest at `end` afterwards.
#   [0] number of pieces n <= 4, [1] duration, [2:5] end, [5:9] starts, [9:13] durations,
#   [13:] dc: (4 pieces, 4 derivatives, 8 coefficients, 3 axes), dc[i, k] = coefficients in
#   s = (tau - start_i) / T_i of the k-th *time* derivative of piece i (physical units).
_PMAX = 4
_B_N, _B_DUR, _B_END, _B_ST, _B_DU, _B_DC = 0, 1, 2, 5, 9, 13
_BLOCK = _B_DC + _PMAX * 4 * _NC * 3
# The reference's state ("S"): [0] t_min (times are clamped to it), [1] t0 (the plan's tau = 0),
# [2:5] x_target, [5:8] v_ff, [8:11] a_ff, [11:15] q_c, then the position and the attitude block.
_S_TMIN, _S_T0, _S_X, _S_VFF, _S_AFF, _S_QC, _S_POS = 0, 1, 2, 5, 8, 11, 15
_S_ATT = _S_POS + _BLOCK
_S_SIZE = _S_ATT + _BLOCK
# The reference's full state at an instant (_eval_into): the sample layout (REF), then the
# position jerk and w''.
_ST_JERK = REF_SIZE
_ST_W_DDOT = REF_SIZE + 3
_STATE_SIZE = REF_SIZE + 6


class _Plan:
    """Read-only view of a plan block (see _BLOCK): durations (P,), starts (P,), duration, end,
    dc (P, 4, 8, 3)."""

    __slots__ = ("block",)

    def __init__(self, block: Array):
        self.block = block

    @property
    def n(self) -> int:
        return int(self.block[_B_N])

    @property
    def durations(self) -> Array:
        return self.block[_B_DU:_B_DU + self.n]

    @property
    def starts(self) -> Array:
        return self.block[_B_ST:_B_ST + self.n]

    @property
    def duration(self) -> float:
        return float(self.block[_B_DUR])

    @property
    def end(self) -> Array:
        return self.block[_B_END:_B_END + 3]

    @property
    def dc(self) -> Array:
        return self.block[_B_DC:].reshape(_PMAX, 4, _NC, 3)[: self.n]


# --- kernels: plan blocks ------------------------------------------------------------------------


@_kernel("(i8,)")
def _vec(n):
    """np.zeros(n): all the kernels' scratch arrays are made here (one specialisation)."""
    a = np.empty(n)
    for i in range(n):
        a[i] = 0.0
    return a


@_kernel("(f8[::1], i8, f8[::1], i8, i8, V3, B1)")
def _make_block(D, do, C, co, P, end, B):
    """Block of the pieces with durations D[do:do+P] and position coefficients in s C[co:] (P, 8, 3)
    (flat); pieces not longer than _MIN_SEG_S are dropped."""
    for i in range(B.size):
        B[i] = 0.0
    n = 0
    acc = 0.0
    for p in range(P):
        T = D[do + p]
        if T > _MIN_SEG_S:
            B[_B_ST + n] = acc
            B[_B_DU + n] = T
            acc += T
            iT = 1.0 / T
            sc = 1.0
            for k in range(4):  # sc = T^-k
                o = _B_DC + (n * 4 + k) * 24
                for m in range(_NC - k):
                    f = _FALL[k, m]
                    for c in range(3):
                        B[o + 3 * m + c] = C[co + (p * _NC + m + k) * 3 + c] * f * sc
                sc *= iT
            n += 1
    B[_B_N] = n
    B[_B_DUR] = acc
    for c in range(3):
        B[_B_END + c] = end[c]


@_kernel("(B1, i8, i8, i8, f8)")
def _piece_val(B, o, p, k, s):
    """k-th time derivative of piece p of the block at B[o:] at s (Horner)."""
    q = o + _B_DC + (p * 4 + k) * 24 + 21
    x, y, z = B[q], B[q + 1], B[q + 2]
    for _ in range(_NC - 1):
        q -= 3
        x = x * s + B[q]
        y = y * s + B[q + 1]
        z = z * s + B[q + 2]
    return (x, y, z)


@_kernel("(B1, i8, f8)")
def _locate(B, o, tau):
    """(piece, s) of time tau in the block at B[o:], or (-1, 0) once the plan has finished."""
    if not tau < B[o + _B_DUR]:
        return -1, 0.0
    n = int(B[o + _B_N])
    p = 0
    while p + 1 < n and B[o + _B_ST + p + 1] <= tau:
        p += 1
    s = (tau - B[o + _B_ST + p]) / B[o + _B_DU + p]
    return p, min(max(s, 0.0), 1.0)


# --- kernels: SO(3) kinematics of exponential coordinates -----------------------------------------

_NSER = 30  # enough for |phi|^2 <= 80 to ~1e-16 relative
# J_r(phi) = I - alpha(u) S(phi) + beta(u) S(phi)^2, u = |phi|^2 (entire series in u).
_ALPHA = np.array([(-1.0) ** k / math.factorial(2 * k + 2) for k in range(_NSER)])
_BETA = np.array([(-1.0) ** k / math.factorial(2 * k + 3) for k in range(_NSER)])
# columns: alpha, alpha_u, alpha_uu, beta, beta_u, beta_uu as power series in u
_SERIES = np.zeros((_NSER, 6))
for _j, _c in enumerate((_ALPHA, npoly.polyder(_ALPHA), npoly.polyder(_ALPHA, 2),
                         _BETA, npoly.polyder(_BETA), npoly.polyder(_BETA, 2))):
    _SERIES[: _c.size, _j] = _c
_POW = np.arange(float(_NSER))


def _series_reach(n: int) -> float:
    """The largest u (<= 100) at which the terms of the series from the n-th on sum to < 1e-18 in
    every column (all columns are entire series with factorially decaying coefficients)."""
    if n >= _NSER:
        return math.inf
    tail = lambda u: float(np.max(np.abs(_SERIES[n:]).T @ (u ** _POW[n:])))  # noqa: E731
    lo, hi = 0.0, 100.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if tail(mid) < 1e-18 else (lo, mid)
    return lo


# _SERIES_U[n]: up to this u, the first n + 1 terms are enough (the rest sum to < 1e-18)
_SERIES_U = np.array([_series_reach(n + 1) for n in range(_NSER)])


@_kernel("(f8,)")
def _series(u):
    """alpha, alpha_u, alpha_uu, beta, beta_u, beta_uu at u (Horner, over the terms that matter)."""
    n = 0
    while not u <= _SERIES_U[n]:  # the last threshold is inf (and nan runs the whole series)
        n += 1
        if n == _NSER - 1:
            break
    s0 = s1 = s2 = s3 = s4 = s5 = 0.0
    for i in range(n, -1, -1):
        s0 = s0 * u + _SERIES[i, 0]
        s1 = s1 * u + _SERIES[i, 1]
        s2 = s2 * u + _SERIES[i, 2]
        s3 = s3 * u + _SERIES[i, 3]
        s4 = s4 * u + _SERIES[i, 4]
        s5 = s5 * u + _SERIES[i, 5]
    return s0, s1, s2, s3, s4, s5


@_kernel("(V3, V3, V3)")
def _wdot(phi, d1, d2):
    """w' of w = J_r(phi) phi' (3-tuples; see _body_rates_one)."""
    u = dot(phi, phi)
    u1 = 2.0 * dot(phi, d1)
    al, al_u, _, be, be_u, _ = _series(u)
    al1, be1 = al_u * u1, be_u * u1
    c1 = cross(phi, d1)
    c1d = cross(phi, d2)
    c2 = cross(phi, c1)
    c2d = add(cross(d1, c1), cross(phi, c1d))
    return add(add(sub(sub(d2, scale(al1, c1)), scale(al, c1d)), scale(be1, c2)), scale(be, c2d))


@_kernel("(V3, V3, V3, V3)", entry=True)
def _rates(p, v1, v2, v3):
    """w = J_r(phi) phi' and its first two time derivatives (from phi and its first three derivatives; 3-tuples):
    the kernel of sample(); :func:`_wdot` is its w' alone, for the |w'| checks."""
    u = dot(p, p)
    u1 = 2.0 * dot(p, v1)
    u2 = 2.0 * (dot(v1, v1) + dot(p, v2))
    al, al_u, al_uu, be, be_u, be_uu = _series(u)
    al1, al2 = al_u * u1, al_uu * u1 * u1 + al_u * u2
    be1, be2 = be_u * u1, be_uu * u1 * u1 + be_u * u2
    c1 = cross(p, v1)
    c1d = cross(p, v2)
    c1dd = add(cross(v1, v2), cross(p, v3))
    c2 = cross(p, c1)
    c2d = add(cross(v1, c1), cross(p, c1d))
    c2dd = add(add(cross(v2, c1), scale(2.0, cross(v1, c1d))), cross(p, c1dd))
    w = add(sub(v1, scale(al, c1)), scale(be, c2))
    wd = add(add(sub(sub(v2, scale(al1, c1)), scale(al, c1d)), scale(be1, c2)), scale(be, c2d))
    wdd = add(add(add(sub(sub(sub(v3, scale(al2, c1)), scale(2.0 * al1, c1d)), scale(al, c1dd)),
                      scale(be2, c2)), scale(2.0 * be1, c2d)), scale(be, c2dd))
    return w, wd, wdd


def _body_rates_one(phi: Iterable[float], d1: Iterable[float], d2: Iterable[float], d3: Iterable[float]):
    """:func:`_rates` for 3-vectors (the per-sample hot path, as sample() computes it)."""
    return _rates(*(tuple(float(c) for c in x) for x in (phi, d1, d2, d3)))


def _cross(a: Array, b: Array) -> Array:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _body_rates(phi: Array, d1: Array, d2: Array, d3: Array | None = None):
    """Vectorised numpy twin of :func:`_rates` and :func:`_wdot` (rows (m, 3); the second
    derivative only with d3), kept as their independent cross-check."""
    u = np.einsum("ij,ij->i", phi, phi)
    u1 = 2.0 * np.einsum("ij,ij->i", phi, d1)
    u2 = 2.0 * (np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", phi, d2))
    al, al_u, al_uu, be, be_u, be_uu = (u[:, None] ** _POW[None, :] @ _SERIES).T
    al1, al2 = al_u * u1, al_uu * u1 * u1 + al_u * u2
    be1, be2 = be_u * u1, be_uu * u1 * u1 + be_u * u2
    c1 = _cross(phi, d1)
    c1d = _cross(phi, d2)
    c2 = _cross(phi, c1)
    c2d = _cross(d1, c1) + _cross(phi, c1d)
    c = lambda x: x[:, None]  # noqa: E731
    w = d1 - c(al) * c1 + c(be) * c2
    wd = d2 - c(al1) * c1 - c(al) * c1d + c(be1) * c2 + c(be) * c2d
    if d3 is None:
        return w, wd, None
    c1dd = _cross(d1, d2) + _cross(phi, d3)
    c2dd = _cross(d2, c1) + 2.0 * _cross(d1, c1d) + _cross(phi, c1dd)
    wdd = (d3 - c(al2) * c1 - 2.0 * c(al1) * c1d - c(al) * c1dd
           + c(be2) * c2 + 2.0 * c(be1) * c2d + c(be) * c2dd)
    return w, wd, wdd


# --- kernels: limit checks -----------------------------------------------------------------------


@_kernel("(f8, f8)")
def _upd(r, x):
    """max(r, x), nan counting as infinite."""
    if x > r:
        return x
    if x != x:
        return math.inf
    return r


_S33 = np.arange(33.0) / 32.0  # the sample points of the sampled checks, i / 32


@_kernel("(B1, i8, f8[::1])")
def _norms33(B, o, out):
    """|f(s)| at the 33 points _S33 of the vector polynomial with coefficients B[o:o+24] ((8, 3),
    low -> high); the coefficients are loaded first so that the loop vectorises."""
    c0x, c0y, c0z, c1x, c1y, c1z = B[o], B[o + 1], B[o + 2], B[o + 3], B[o + 4], B[o + 5]
    c2x, c2y, c2z, c3x, c3y, c3z = B[o + 6], B[o + 7], B[o + 8], B[o + 9], B[o + 10], B[o + 11]
    c4x, c4y, c4z, c5x, c5y, c5z = B[o + 12], B[o + 13], B[o + 14], B[o + 15], B[o + 16], B[o + 17]
    c6x, c6y, c6z, c7x, c7y, c7z = B[o + 18], B[o + 19], B[o + 20], B[o + 21], B[o + 22], B[o + 23]
    for i in range(33):
        s = _S33[i]
        x = ((((((c7x * s + c6x) * s + c5x) * s + c4x) * s + c3x) * s + c2x) * s + c1x) * s + c0x
        y = ((((((c7y * s + c6y) * s + c5y) * s + c4y) * s + c3y) * s + c2y) * s + c1y) * s + c0y
        z = ((((((c7z * s + c6z) * s + c5z) * s + c4z) * s + c3z) * s + c2z) * s + c1z) * s + c0z
        out[i] = math.sqrt(x * x + y * y + z * z)


@_kernel("(B1, f8, f8, f8, b1, f8, f8)")
def _sampled_ratio(B, v, a, j, check_acc, wdot, stop):
    """Worst peak / limit on 33 samples per piece of the block B (never larger than the exact ratio,
    up to rounding; nan counts as infinite). Returns as soon as the ratio exceeds `stop`."""
    r = 0.0
    n = int(B[_B_N])
    nrm = _vec(33)
    for p in range(n):  # the polynomial limits first (cheap), then |w'|
        for k in range(1, 4):
            if k == 2 and not check_acc:
                continue
            L = v if k == 1 else (a if k == 2 else j)
            _norms33(B, _B_DC + (p * 4 + k) * 24, nrm)
            for i in range(33):
                r = _upd(r, nrm[i] / L)
            if r > stop:
                return r
    if wdot > 0.0:
        for p in range(n):
            for i in range(33):
                s = i * (1.0 / 32.0)
                r = _upd(r, norm(_wdot(_piece_val(B, 0, p, 0, s), _piece_val(B, 0, p, 1, s),
                                       _piece_val(B, 0, p, 2, s))) / wdot)
            if r > stop:
                return r
    return r


@_kernel("(f8[::1], i8, i8, f8)")
def _polyval(c, o, n, x):
    """c[o] + c[o+1] x + ... + c[o+n-1] x^(n-1) (Horner)."""
    y = c[o + n - 1]
    for i in range(n - 2, -1, -1):
        y = y * x + c[o + i]
    return y


@_kernel("(f8[::1], i8, i8, i8, f8, f8, f8)")
def _bracketed_root(c, f, df, n, a, b, fa):
    """Root in [a, b] of the polynomial c[f:f+n], monotone there, with a sign change; c[df:df+n-1]
    its derivative. Newton steps, bisection when they leave the bracket."""
    x = 0.5 * (a + b)
    for _ in range(200):
        fx = _polyval(c, f, n, x)
        if fx == 0.0:
            return x
        if (fx < 0.0) == (fa < 0.0):
            a, fa = x, fx
        else:
            b = x
        dfx = _polyval(c, df, n - 1, x)
        xn = x - fx / dfx if dfx != 0.0 else 0.5 * (a + b)
        if not (a < xn < b):
            xn = 0.5 * (a + b)
        if abs(xn - x) <= 1e-15 or b - a <= 1e-15:
            return xn
        x = xn
    return x


@_kernel("(B1, i8, i8)")
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def _peak_sq(B, p, k):  # noqa: C901
    """max over s in [0, 1] of |f(s)|^2, f = the k-th derivative of piece p of the block B: at the
    ends, 1/4, 1/2, 3/4, the real roots in [0, 1] of g' (g = |f|^2) and those of g''. The roots are
    isolated level by level, from the highest derivative of g' down: between consecutive roots of
    g^(m+1), g^(m) is monotone and has a root where it changes sign."""
    o = _B_DC + (p * 4 + k) * 24
    g = _vec(2 * _NC - 1)
    for c in range(3):
        for i in range(_NC):
            fi = B[o + 3 * i + c]
            if fi != 0.0:
                for m in range(_NC):
                    g[i + m] += fi * B[o + 3 * m + c]
    best = max(_polyval(g, 0, 15, 0.0), _polyval(g, 0, 15, 1.0), _polyval(g, 0, 15, 0.25), _polyval(g, 0, 15, 0.5),
               _polyval(g, 0, 15, 0.75))
    sc = 0.0
    for i in range(14):
        sc = max(sc, abs((i + 1) * g[i + 1]))
    if not sc > 0.0:
        return best
    n = 14  # coefficients of g'; drop negligible top ones
    while n > 1 and abs(n * g[n]) <= 1e-13 * sc:
        n -= 1
    if n <= 1:
        return best
    d = n - 1  # degree of g'
    # Dm[m w:] = coefficients of the m-th derivative of g', degree d - m
    w = d + 1
    Dm = _vec(w * w)
    for i in range(n):
        Dm[i] = (i + 1) * g[i + 1]
    for m in range(1, d + 1):
        for i in range(d - m + 1):
            Dm[m * w + i] = (i + 1) * Dm[(m - 1) * w + i + 1]
    pts = _vec(d + 2)
    new = _vec(d + 2)
    npts = 0  # roots in (0, 1) of the current level, ascending; level d (constant) has none
    for m in range(d - 1, -1, -1):
        nc = d - m + 1
        nn = 0
        a = 0.0
        fa = _polyval(Dm, m * w, nc, a)
        for e in range(npts + 1):
            b = pts[e] if e < npts else 1.0
            fb = _polyval(Dm, m * w, nc, b)
            if fa == 0.0:
                if nn == 0 or new[nn - 1] < a:
                    new[nn] = a
                    nn += 1
            elif fb != 0.0 and (fa < 0.0) != (fb < 0.0):
                new[nn] = _bracketed_root(Dm, m * w, (m + 1) * w, nc, a, b, fa)
                nn += 1
            a, fa = b, fb
        if fa == 0.0 and (nn == 0 or new[nn - 1] < 1.0):
            new[nn] = 1.0
            nn += 1
        if m == 1:  # roots of g'': g is evaluated there too (covers tangential roots of g')
            for i in range(nn):
                best = max(best, _polyval(g, 0, 15, new[i]))
        pts, new = new, pts
        npts = nn
    for i in range(npts):
        best = max(best, _polyval(g, 0, 15, pts[i]))
    return best


@_kernel("(B1, f8)")
def _wd_norm(B, tau):
    p, s = _locate(B, 0, tau)
    if p < 0:
        return 0.0  # at rest at the end
    return norm(_wdot(_piece_val(B, 0, p, 0, s), _piece_val(B, 0, p, 1, s), _piece_val(B, 0, p, 2, s)))


@_kernel("(f8[::1],)")
def _top3(x):
    """Indices of the three largest of x (as the last three of a stable ascending sort; nan largest)."""
    t0 = t1 = t2 = -1  # t2: the largest
    for i in range(x.size):
        # i comes after all earlier indices: among equal values it ranks higher
        if t2 < 0 or not x[i] < x[t2]:
            t0, t1, t2 = t1, t2, i
        elif t1 < 0 or not x[i] < x[t1]:
            t0, t1 = t1, i
        elif t0 < 0 or not x[i] < x[t0]:
            t0 = i
    return (t0, t1, t2)


@_kernel("(B1, f8, f8, f8, b1, f8)", entry=True)
def _exact_ratio(B, v, a, j, check_acc, wdot):
    """Worst peak / limit of the block B: exact polynomial peaks; |w'| on 49 samples per piece,
    zoomed (3 x 17 points) at the three largest."""
    n = int(B[_B_N])
    r = 0.0
    for p in range(n):
        r = _upd(r, math.sqrt(max(_peak_sq(B, p, 1), 0.0)) / v)
        r = _upd(r, math.sqrt(max(_peak_sq(B, p, 3), 0.0)) / j)
        if check_acc:
            r = _upd(r, math.sqrt(max(_peak_sq(B, p, 2), 0.0)) / a)
    if wdot > 0.0 and n > 0:
        N0 = 49 * n
        taus0 = _vec(N0)
        n0 = _vec(N0)
        best = 0.0
        for p in range(n):
            st, du = B[_B_ST + p], B[_B_DU + p]
            for i in range(49):
                s = i * (1.0 / 48.0) if i < 48 else 1.0
                taus0[p * 49 + i] = st + du * s
                n0[p * 49 + i] = _wd_norm(B, st + du * s)
                best = _upd(best, n0[p * 49 + i])
        for i0 in _top3(n0):
            lo, hi = taus0[max(i0 - 1, 0)], taus0[min(i0 + 1, N0 - 1)]
            for _ in range(3):
                step = (hi - lo) / 16.0
                ib, vb = 0, -1.0
                for i in range(17):
                    x = i * step + lo if i < 16 else hi
                    val = _wd_norm(B, x)
                    best = _upd(best, val)
                    if val > vb:
                        ib, vb = i, val
                lo, hi = (max(ib - 1, 0) * step + lo, (ib + 1) * step + lo if ib + 1 < 16 else hi)
        r = _upd(r, best / wdot)
    return r if r < math.inf else math.inf


# --- kernels: the plan families ------------------------------------------------------------------


@_kernel("(f8, f8, i8, f8[::1])", entry=True)
def _geomspace(start, stop, n, out):
    """np.geomspace(start, stop, n) for 0 < start, stop, up to rounding (~1e-15 relative): by the
    constant ratio, re-anchored every 8 points (several times cheaper than a power per point)."""
    lr = math.log(stop / start) / (n - 1)
    r = math.exp(lr)
    x = start
    for i in range(n - 1):
        if i % 8 == 0:
            x = start * math.exp(i * lr)
        out[i] = x
        x *= r
    out[0] = start
    out[n - 1] = stop


@_kernel("(V3, f8, f8, f8, f8, f8)")
def _cruise_k(Ev, Ta, v, ca, cj, kj):
    """Cruise and stop times and the cruise velocity of a blend-cruise-stop plan (see _cruise;
    ca = 1.875 / a_max, kj = 5.7735 / j_max, cj = sqrt(kj)).

    ``Ev`` is what the cruise and the stop must cover after a blend of duration ``Ta``:
    ``v_c (Ta/2 + T_b + T_c/2) = Ev`` with the stop ``T_c = ramp_time(|v_c|)``. The total time
    ``|E|/s + (Ta + T_c(s))/2`` decreases with the speed s up to the speed at which the cruise
    vanishes (in both the acceleration- and the jerk-limited branch of T_c), so the fastest speed
    is min(v_max, that speed): the root of ``s (Ta + T_c(s)) / 2 = |E|``.
    """
    E = norm(Ev)
    s_a = 4.0 * E / (Ta + math.sqrt(Ta * Ta + 8.0 * ca * E))  # ca s^2 + Ta s = 2E
    cap = min(v, s_a)
    rc = math.sqrt(cap)
    if cj * rc * rc * rc + Ta * rc * rc - 2.0 * E < 0.0:
        s = cap  # the root below is above sqrt(cap): no need to find it
    else:
        r = min(math.sqrt(2.0 * E / Ta), np.cbrt(2.0 * E / cj))
        for _ in range(60):  # Newton from above on cj r^3 + Ta r^2 = 2E, r = sqrt(s) (convex, increasing)
            dg = 3.0 * cj * r * r + 2.0 * Ta * r
            step = (cj * r * r * r + Ta * r * r - 2.0 * E) / dg if dg > 0.0 else 0.0
            r = r - step
            if not abs(step) > 1e-15 * r:
                break
        s = min(v, min(s_a, max(r, 0.0) ** 2))
    Tc = 0.0
    Tb = 0.0
    if s > 0.0:
        Tc = max(ca * s, math.sqrt(kj * s))
        Tb = E / s - (Ta + Tc) / 2.0
    if not Tb > _MIN_SEG_S:
        Tb = 0.0
    iden = 1.0 / (Ta / 2.0 + Tb + Tc / 2.0)
    return Tb, Tc, (Ev[0] * iden, Ev[1] * iden, Ev[2] * iden)


@_kernel("(V3, f8, f8, f8, f8)")
def _cruise(Ev, Ta, v, a, j):
    """:func:`_cruise_k` with its constants ca = 1.875 / a and cj = sqrt(5.7735 / j)."""
    kj = _SMOOTHSTEP_D2 / j
    return _cruise_k(Ev, Ta, v, _SMOOTHSTEP_D1 / a, math.sqrt(kj), kj)


@_kernel("(f8[::1], i8, V3, V3, V3, V3, V3, f8)")
def _hermite_into(C, q, p0, v0, a0, j0, v1, T):
    """Position coefficients (in s = tau / T) of a piece whose velocity is the quintic Hermite blend
    from (v0, a0, j0) to (v1, 0, 0) over T."""
    T2 = T * T
    T3 = T2 * T
    for c in range(3):
        x0, x1, x2, x3 = v0[c] * T, a0[c] * T2, j0[c] * T3, v1[c] * T
        C[q + c] = p0[c]
        for m in range(6):
            C[q + 3 * (m + 1) + c] = (_HERMITE_POS[m, 0] * x0 + _HERMITE_POS[m, 1] * x1
                                      + _HERMITE_POS[m, 2] * x2 + _HERMITE_POS[m, 3] * x3)
        C[q + 21 + c] = 0.0


@_kernel("(f8[::1], i8, V3, V3, f8)")
def _linear_into(C, q, p0, vel, T):
    for c in range(3):
        C[q + c] = p0[c]
        C[q + 3 + c] = vel[c] * T
        for m in range(2, _NC):
            C[q + 3 * m + c] = 0.0


@_kernel("(V3, V3, V3, V3, V3, f8)")
def _blend_end(y0, v0, a0, j0, v1, T):
    """End of a Hermite blend from (y0, v0, a0, j0) to v1 over T."""
    T2 = T * T
    T3 = T2 * T
    return (y0[0] + T * (v0[0] + v1[0]) / 2.0 + a0[0] * T2 / 10.0 + j0[0] * T3 / 120.0,
            y0[1] + T * (v0[1] + v1[1]) / 2.0 + a0[1] * T2 / 10.0 + j0[1] * T3 / 120.0,
            y0[2] + T * (v0[2] + v1[2]) / 2.0 + a0[2] * T2 / 10.0 + j0[2] * T3 / 120.0)


@_kernel("(V3, V3, V3, V3, V3, f8, f8, f8, f8, f8[::1], i8, f8[::1], i8)")
def _blend_cruise_stop(y0, v0, a0, j0, y1, Ta, v, a, j, D, do, C, co):
    """Hermite velocity blend from the state to v_c over Ta, cruise at v_c, smoothstep to rest at y1.

    The Hermite integrals put the end of the blend at y0 + Ta (v0 + v_c)/2 + Ta^2 a0/10 +
    Ta^3 j0/120, so v_c is parallel to E = y1 - y0 - Ta v0/2 - Ta^2 a0/10 - Ta^3 j0/120.
    """
    z = (0.0, 0.0, 0.0)
    Ev = sub(sub(y1, y0), _blend_end(z, v0, a0, j0, z, Ta))
    Tb, Tc, vc = _cruise(Ev, Ta, v, a, j)
    pa = _blend_end(y0, v0, a0, j0, vc, Ta)
    pb = add(pa, scale(Tb, vc))
    _hermite_into(C, co, y0, v0, a0, j0, vc, Ta)
    _linear_into(C, co + 24, pa, vc, Tb)
    _hermite_into(C, co + 48, pb, vc, z, z, z, Tc)
    D[do], D[do + 1], D[do + 2] = Ta, Tb, Tc
    return 3


@_kernel("(V3, V3, V3, f8[::1], i8, i8, f8, f8, f8, f8[::1], f8[::1], f8[::1], f8[::1])")
def _stage2(pm, vm, y1, G, i0, n, v, a, j, feas, rat, tot, newt):
    """Blend-cruise-stop from (pm, vm, 0, 0) over the blend times G[i0:i0+n] (ascending): the index
    of the fastest point within the limits (exact and analytic here: the blend is
    vm + (v_c - vm) H5(s), so |v| <= max(|vm|, |v_c|) and |a|, |j| peak at 1.875 and
    5.7735 |v_c - vm| / Ta^k), or of the least violating one; feas[i] tells whether point i is
    within the limits. rat, tot, newt: scratch of G's size.

    :func:`_cruise_k` at every point, in two passes: first without its Newton iteration, branch-free
    (the compiler vectorises it), then, in the search, again with it where it is needed."""
    ebx, eby, ebz = y1[0] - pm[0], y1[1] - pm[1], y1[2] - pm[2]
    vmx, vmy, vmz = vm
    ka, kj = _SMOOTHSTEP_D1 / a, _SMOOTHSTEP_D2 / j
    cj = math.sqrt(kj)
    for i in range(i0, i0 + n):
        g = G[i]
        hg = 0.5 * g
        ex, ey, ez = ebx - hg * vmx, eby - hg * vmy, ebz - hg * vmz
        E = math.sqrt(ex * ex + ey * ey + ez * ez)
        s_a = 4.0 * E / (g + math.sqrt(g * g + 8.0 * ka * E))
        s = min(v, s_a)
        rc = math.sqrt(s)
        newt[i] = 0.0 if cj * rc * rc * rc + g * rc * rc - 2.0 * E < 0.0 else 1.0
        pos = s > 0.0
        Tc = max(ka * s, math.sqrt(kj * s)) if pos else 0.0
        Tb = E / s - (g + Tc) / 2.0 if pos else 0.0
        Tb = Tb if Tb > _MIN_SEG_S else 0.0
        iden = 1.0 / (g / 2.0 + Tb + Tc / 2.0)
        dx, dy, dz = ex * iden - vmx, ey * iden - vmy, ez * iden - vmz
        dv = math.sqrt(dx * dx + dy * dy + dz * dz)
        ig = 1.0 / g
        rat[i] = max(ka * ig * dv, kj * ig * ig * dv)
        tot[i] = g + Tb + Tc
    kf, tf = -1, math.inf
    kr, rr = i0, math.inf
    Eb = (ebx, eby, ebz)
    for i in range(i0, i0 + n):
        g = G[i]
        if g >= tf:  # G ascends and the total is at least g: no later point can be faster
            break
        if newt[i] != 0.0:
            Tb, Tc, vc = _cruise_k(sub(Eb, scale(0.5 * g, vm)), g, v, ka, cj, kj)
            dv = norm(sub(vc, vm))
            ig = 1.0 / g
            rat[i] = max(ka * ig * dv, kj * ig * ig * dv)
            tot[i] = g + Tb + Tc
        feas[i] = rat[i] <= _LIM
        if feas[i] and tot[i] < tf:
            kf, tf = i, tot[i]
        if rat[i] < rr:
            kr, rr = i, rat[i]
    if kf >= 0:
        return kf, tf
    return kr, math.inf


@_kernel("(V3, V3, V3, V3, f8, f8)")
def _settle(y0, v0, a0, j0, T, v):
    """End (velocity, position) of the settling blend of settle-then-cruise over T."""
    vm = add(add(v0, scale(0.6 * T, a0)), scale(0.15 * T * T, j0))
    nv = norm(vm)
    if nv > v:
        vm = scale(v / nv, vm)
    return vm, _blend_end(y0, v0, a0, j0, vm, T)


@_kernel("(f8[:, ::1], f8[::1], f8, f8, f8)")
def _settle_bound(st, y1, T1, v, j):
    """A lower bound of the duration of any settle-then-cruise plan over T1 within the limits: its
    second stage covers |y1 - p_m| at speeds <= v_max, and changes the velocity by |v_m| from and to
    zero acceleration with |jerk| <= j_max, which takes at least 2 sqrt(|v_m| / j_max)."""
    vm, pm = _settle((st[0, 0], st[0, 1], st[0, 2]), (st[1, 0], st[1, 1], st[1, 2]),
                     (st[2, 0], st[2, 1], st[2, 2]), (st[3, 0], st[3, 1], st[3, 2]), T1, v)
    dist = norm(sub((y1[0], y1[1], y1[2]), pm))
    return T1 + 0.999999 * max(dist / v, 2.0 * math.sqrt(norm(vm) / j))


@_kernel("(f8[:, ::1], f8, f8, f8, f8, b1, f8, f8[::1], f8[::1], B1)")
def _settle_ok(st, T1, v, a, j, check_acc, wdot, Dr, Cr, tmp):
    """False if the settling blend of settle-then-cruise over T1 alone fails the sampled check (then
    the whole plan does: the sampled ratio is a maximum over the pieces), without the costly second
    stage."""
    y0 = (st[0, 0], st[0, 1], st[0, 2])
    v0 = (st[1, 0], st[1, 1], st[1, 2])
    a0 = (st[2, 0], st[2, 1], st[2, 2])
    j0 = (st[3, 0], st[3, 1], st[3, 2])
    vm, _ = _settle(y0, v0, a0, j0, T1, v)
    _hermite_into(Cr, 0, y0, v0, a0, j0, vm, T1)
    Dr[0] = T1
    _make_block(Dr, 0, Cr, 0, 1, y0, tmp)
    return _sampled_ratio(tmp, v, a, j, check_acc, wdot, _LIM) <= _LIM


@_kernel("(V3, V3, V3, V3, V3, f8, f8, f8, f8, f8, f8[::1], i8, f8[::1], i8)")
def _settle_then_cruise(y0, v0, a0, j0, y1, T1, v, a, j, tau_d, D, do, C, co):
    """Two stages: over T1 the velocity blends to its natural end v_m = v0 + 0.6 a0 T1 + 0.15 j0 T1^2
    (clipped to |v_m| <= v_max): the acceleration is then a0 (1 - 4s^3 + 3s^4) plus the bump
    j0 T1 s (1-s)^2 (1+2s), so a0 causes no overshoot and acceleration and jerk reach zero; then the
    fastest blend-cruise-stop from that state (grid of 160 blend times, refined once)."""
    z = (0.0, 0.0, 0.0)
    vm, pm = _settle(y0, v0, a0, j0, T1, v)
    Dd = norm(sub(y1, pm))
    T_rr = max(_SEPTIC_V * Dd / v, max(math.sqrt(_SEPTIC_A * Dd / a), np.cbrt(_SEPTIC_J * Dd / j)))
    G = _vec(160 + 33)
    feas = _vec(160 + 33)
    rat, tot, newt = _vec(160 + 33), _vec(160 + 33), _vec(160 + 33)
    _geomspace(1e-3 * tau_d, 50.0 * tau_d + T_rr, 160, G)
    k, total = _stage2(pm, vm, y1, G, 0, 160, v, a, j, feas, rat, tot, newt)
    if feas[k] and k > 0 and not feas[k - 1]:  # refine once between the last infeasible and k
        lo, hi = G[k - 1], G[k]
        step = (hi - lo) / 32.0
        for i in range(1, 33):
            G[160 + i] = i * step + lo if i < 32 else hi
        k2, total2 = _stage2(pm, vm, y1, G, 161, 32, v, a, j, feas, rat, tot, newt)
        if feas[k2] and total2 < total:
            k = k2
    Ta = G[k]
    Tb, Tc, vc = _cruise(sub(sub(y1, pm), scale(0.5, scale(Ta, vm))), Ta, v, a, j)
    pa = add(pm, scale(Ta / 2.0, add(vm, vc)))
    pb = add(pa, scale(Tb, vc))
    _hermite_into(C, co, y0, v0, a0, j0, vm, T1)
    _hermite_into(C, co + 24, pm, vm, z, z, vc, Ta)
    _linear_into(C, co + 48, pa, vc, Tb)
    _hermite_into(C, co + 72, pb, vc, z, z, z, Tc)
    D[do], D[do + 1], D[do + 2], D[do + 3] = T1, Ta, Tb, Tc
    return 4


@_kernel("(V3, V3, V3, V3, V3, f8, f8[::1], i8, f8[::1], i8)")
def _septic(y0, v0, a0, j0, y1, T, D, do, C, co):
    """Septic from (y0, v0, a0, j0) to (y1, 0, 0, 0) over T."""
    for c in range(3):
        c0, c1, c2, c3 = y0[c], v0[c] * T, a0[c] * T * T / 2.0, j0[c] * T * T * T / 6.0
        r0 = y1[c] - c0 - c1 - c2 - c3
        r1 = -(c1 + 2.0 * c2 + 3.0 * c3)
        r2 = -(2.0 * c2 + 6.0 * c3)
        r3 = -6.0 * c3
        C[co + c], C[co + 3 + c], C[co + 6 + c], C[co + 9 + c] = c0, c1, c2, c3
        for m in range(4):
            C[co + 3 * (4 + m) + c] = (_SEPTIC_INV[m, 0] * r0 + _SEPTIC_INV[m, 1] * r1 + _SEPTIC_INV[m, 2] * r2
                              + _SEPTIC_INV[m, 3] * r3)
    D[do] = T
    return 1


@_kernel("(i8, f8[:, ::1], f8[::1], f8, f8, f8, f8, f8, f8[::1], i8, f8[::1], i8)")
def _build(fam, st, y1, x, v, a, j, tau_d, D, do, C, co):
    """Pieces of family fam (0 blend-cruise-stop, 1 settle-then-cruise, 2 septic) with free
    parameter x from the state st (4, 3) to y1 at rest: P durations into D[do:], their position
    coefficients in s (P, 8, 3) into C[co:] (flat); returns P."""
    y0 = (st[0, 0], st[0, 1], st[0, 2])
    v0 = (st[1, 0], st[1, 1], st[1, 2])
    a0 = (st[2, 0], st[2, 1], st[2, 2])
    j0 = (st[3, 0], st[3, 1], st[3, 2])
    t1 = (y1[0], y1[1], y1[2])
    if fam == 0:
        return _blend_cruise_stop(y0, v0, a0, j0, t1, x, v, a, j, D, do, C, co)
    if fam == 1:
        return _settle_then_cruise(y0, v0, a0, j0, t1, x, v, a, j, tau_d, D, do, C, co)
    return _septic(y0, v0, a0, j0, t1, x, D, do, C, co)


# --- kernels: the search -------------------------------------------------------------------------


@_kernel("(f8[::1],)")
def _argsort(x):
    """Stable ascending argsort, nan last (insertion sort: the grids are short and nearly sorted)."""
    n = x.size
    idx = np.empty(n, dtype=np.int64)  # the one int array
    for i in range(n):
        xi = x[i]
        k = i
        while k > 0 and (xi < x[idx[k - 1]] or (x[idx[k - 1]] != x[idx[k - 1]] and xi == xi)):
            idx[k] = idx[k - 1]
            k -= 1
        idx[k] = i
    return idx


@_kernel("(i8, f8[:, ::1], f8[::1], f8[::1], f8, f8, f8, b1, f8, f8, B1)", entry=True)
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def _search(fam, st, y1, grid, v, a, j, check_acc, wdot, tau_d, out):  # noqa: C901
    """Fastest feasible plan of a one-parameter family into the block `out`; returns (feasible,
    total duration, ratio). The grid's candidates are tried in order of total duration (sampled
    check, then exact; ties in grid order); then three finer grids (24 intervals each) at the
    feasibility boundary below the best point (first sampled-feasible point), and the exact check
    there. If no grid point is feasible: the one with the smallest sampled ratio.

    Settle-then-cruise candidates are costly to build (each has its own search), so they are built
    lazily, in order of a lower bound of their duration (_settle_bound), only while a candidate
    within the limits could still be faster than the fastest one built and not yet checked, and
    not at all when their first piece alone fails the sampled check (_settle_ok): the outcome is
    the same as building them all."""
    N = grid.size
    PC = _PMAX * _NC * 3
    P = 3 if fam == 0 else (4 if fam == 1 else 1)
    D = _vec(N * _PMAX)
    C = _vec(N * PC)
    totals = _vec(N)
    status = _vec(N)  # 0: unknown, 1: feasible, 2: not
    built = _vec(N)
    lb = _vec(N)
    for i in range(N):
        lb[i] = _settle_bound(st, y1, grid[i], v, j) if fam == 1 else -math.inf
    order = _argsort(lb)
    nb = 0  # candidates built, in the order of lb
    end = (y1[0], y1[1], y1[2])
    tmp = _vec(_BLOCK)
    Dr = _vec(_PMAX)
    Cr = _vec(PC)

    best = -1
    while True:
        c = -1  # the fastest built candidate not checked yet (ties: the lowest index)
        for i in range(N):
            if built[i] == 1.0 and status[i] == 0.0 and (c < 0 or totals[i] < totals[c]):
                c = i
        if nb < N and (c < 0 or not totals[c] < lb[order[nb]]):
            i = order[nb]
            nb += 1
            if fam == 1 and not _settle_ok(st, grid[i], v, a, j, check_acc, wdot, Dr, Cr, tmp):
                status[i] = 2.0  # infeasible whatever its second stage
                continue
            _build(fam, st, y1, grid[i], v, a, j, tau_d, D, i * _PMAX, C, i * PC)
            tot = 0.0
            for p in range(P):
                tot += D[i * _PMAX + p]
            totals[i] = tot if tot == tot else math.inf  # nan (overflow): last
            built[i] = 1.0
            continue
        if c < 0:
            break
        _make_block(D, c * _PMAX, C, c * PC, P, end, tmp)
        ok = (_sampled_ratio(tmp, v, a, j, check_acc, wdot, _LIM) <= _LIM
              and _exact_ratio(tmp, v, a, j, check_acc, wdot) <= _LIM)
        status[c] = 1.0 if ok else 2.0
        if ok:
            best = c
            break
    if best < 0:  # none feasible: the least violating, of all
        ib, rb = 0, math.inf
        for i in range(N):
            if built[i] == 0.0:
                _build(fam, st, y1, grid[i], v, a, j, tau_d, D, i * _PMAX, C, i * PC)
                tot = 0.0
                for p in range(P):
                    tot += D[i * _PMAX + p]
                totals[i] = tot if tot == tot else math.inf
            _make_block(D, i * _PMAX, C, i * PC, P, end, tmp)
            r = _sampled_ratio(tmp, v, a, j, check_acc, wdot, math.inf)
            if r < rb:
                ib, rb = i, r
        _make_block(D, ib * _PMAX, C, ib * PC, P, end, out)
        return False, totals[ib], rb

    total = totals[best]
    _make_block(D, best * _PMAX, C, best * PC, P, end, out)
    if best > 0:
        if status[best - 1] == 0.0:  # (not pre-rejected)
            if built[best - 1] == 0.0:
                _build(fam, st, y1, grid[best - 1], v, a, j, tau_d, D, (best - 1) * _PMAX, C, (best - 1) * PC)
            _make_block(D, (best - 1) * _PMAX, C, (best - 1) * PC, P, end, tmp)
            ok = (_sampled_ratio(tmp, v, a, j, check_acc, wdot, _LIM) <= _LIM
                  and _exact_ratio(tmp, v, a, j, check_acc, wdot) <= _LIM)
            status[best - 1] = 1 if ok else 2
        if status[best - 1] == 2.0:
            lo, hi = grid[best - 1], grid[best]
            fine = _vec(25)
            for _ in range(3):
                _geomspace(lo, hi, 25, fine)
                jg = -1
                for jj in range(1, 24):
                    if fam == 1 and not _settle_ok(st, fine[jj], v, a, j, check_acc, wdot, Dr, Cr, tmp):
                        continue
                    Pr = _build(fam, st, y1, fine[jj], v, a, j, tau_d, Dr, 0, Cr, 0)
                    _make_block(Dr, 0, Cr, 0, Pr, end, tmp)
                    if _sampled_ratio(tmp, v, a, j, check_acc, wdot, _LIM) <= _LIM:
                        jg = jj
                        break
                if jg < 0:
                    lo = fine[23]
                    continue
                if jg > 1:
                    lo = fine[jg - 1]
                hi = fine[jg]
            for f in (1.0, 1.0 + 1e-4, 1.0 + 1e-3, 1.0 + 1e-2, 1.0 + 3e-2):
                x = hi * f
                if x >= grid[best]:
                    break
                Pr = _build(fam, st, y1, x, v, a, j, tau_d, Dr, 0, Cr, 0)
                _make_block(Dr, 0, Cr, 0, Pr, end, tmp)
                if _exact_ratio(tmp, v, a, j, check_acc, wdot) <= _LIM:
                    if tmp[_B_DUR] < total:
                        total = tmp[_B_DUR]
                        for q in range(_BLOCK):
                            out[q] = tmp[q]
                    break
    return True, total, 1.0


def _better(a: tuple[bool, float, float], b: tuple[bool, float, float]) -> bool:
    """True if choice b = (feasible, total, ratio) is better than choice a."""
    if a[0] != b[0]:
        return b[0]
    if a[0]:
        return not a[1] <= b[1]
    return not a[2] <= b[2]


def _plan_into(st: Array, y1: Array, v: float, a: float, j: float, check_acc: bool, wdot: float,
               out: Array) -> tuple[bool, float, float]:
    """Fastest plan from the state st (4, 3: y and its first three derivatives) to y1 at rest, into `out`;
    returns (feasible, total, ratio). The kernel arguments (v, a, j, check_acc, wdot) are those of
    _designs."""
    if not st[1:].any() and np.array_equal(st[0], y1):
        out[:] = 0.0
        out[_B_END:_B_END + 3] = y1
        return True, 0.0, 0.0
    tau_d = max(v / a, a / j, math.sqrt(v / j))
    D = float(np.linalg.norm(y1 - st[0]))
    T_rr = max(_SEPTIC_V * D / v, math.sqrt(_SEPTIC_A * D / a), (_SEPTIC_J * D / j) ** (1 / 3))
    grid = np.empty(_GRID_N)
    _geomspace(1e-3 * tau_d, 50.0 * tau_d + T_rr, _GRID_N, grid)
    best = _search(0, st, y1, grid, v, a, j, check_acc, wdot, tau_d, out)
    tmp = np.empty(_BLOCK)
    if st[2:].any():  # accelerating: also settle acceleration and jerk first
        g2 = np.empty(_GRID_N // 2)
        _geomspace(1e-3 * tau_d, 10.0 * tau_d, _GRID_N // 2, g2)
        alt = _search(1, st, y1, g2, v, a, j, check_acc, wdot, tau_d, tmp)
        if _better(best, alt):
            best = alt
            out[:] = tmp
    if not best[0]:
        ref = max(T_rr, tau_d)
        _geomspace(0.02 * ref, 20.0 * ref, _GRID_N, grid)
        alt = _search(2, st, y1, grid, v, a, j, check_acc, wdot, tau_d, tmp)
        if _better(best, alt):
            best = alt
            out[:] = tmp
    return best


# --- kernels: sampling ---------------------------------------------------------------------------


@_kernel("(f8[::1], f8, f8[::1])", entry=True)
def _eval_into(S, t, out):
    """The reference at time t (clamped to S[_S_TMIN]) into out: the (19,) sample layout, then (if
    out has room) the position jerk and w''."""
    tau = max(t, S[_S_TMIN]) - S[_S_T0]
    z = (0.0, 0.0, 0.0)
    o = _S_POS
    p, s = _locate(S, o, tau)
    if p >= 0:
        x0, x1, x2, x3 = (_piece_val(S, o, p, 0, s), _piece_val(S, o, p, 1, s), _piece_val(S, o, p, 2, s),
                          _piece_val(S, o, p, 3, s))
    else:
        x0, x1, x2, x3 = (S[o + _B_END], S[o + _B_END + 1], S[o + _B_END + 2]), z, z, z
    for c in range(3):
        vf, af = S[_S_VFF + c], S[_S_AFF + c]
        out[R_X + c] = x0[c] + (S[_S_X + c] + vf * tau + 0.5 * af * tau * tau)
        out[R_V + c] = x1[c] + (vf + af * tau)
        out[R_A + c] = x2[c] + af
    o = _S_ATT
    p, s = _locate(S, o, tau)
    if p >= 0:
        phi, d1, d2, d3 = (_piece_val(S, o, p, 0, s), _piece_val(S, o, p, 1, s), _piece_val(S, o, p, 2, s),
                           _piece_val(S, o, p, 3, s))
    else:
        phi, d1, d2, d3 = (S[o + _B_END], S[o + _B_END + 1], S[o + _B_END + 2]), z, z, z
    w, wd, wdd = _rates(phi, d1, d2, d3)
    th = math.sqrt(dot(phi, phi))
    k = math.sin(th / 2.0) / th if th > 1e-4 else 0.5 - th * th / 48.0  # sin(th/2)/th
    e0, e1, e2, e3 = math.cos(th / 2.0), k * phi[0], k * phi[1], k * phi[2]
    cw, cx, cy, cz = S[_S_QC], S[_S_QC + 1], S[_S_QC + 2], S[_S_QC + 3]
    qw = cw * e0 - cx * e1 - cy * e2 - cz * e3
    qx = cw * e1 + cx * e0 + cy * e3 - cz * e2
    qy = cw * e2 - cx * e3 + cy * e0 + cz * e1
    qz = cw * e3 + cx * e2 - cy * e1 + cz * e0
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[R_Q], out[R_Q + 1], out[R_Q + 2], out[R_Q + 3] = qw / qn, qx / qn, qy / qn, qz / qn
    for c in range(3):
        out[R_W + c] = w[c]
        out[R_W_DOT + c] = wd[c]
    if out.size >= _STATE_SIZE:
        for c in range(3):
            out[_ST_JERK + c] = x3[c]
            out[_ST_W_DDOT + c] = wdd[c]


@_kernel("(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1])", entry=True)
def _start_states(state, x1, vff, aff, q1, rel, att, phi):
    """From the reference's state at replanning (_eval_into layout) and the target: the position
    start state relative to the (moving) target, rel (4, 3); the start state of the exponential
    coordinates, att (4, 3): (0, w, w', w'' + w x w' / 2); and their target, phi = log(q^-1 q1) as
    scipy's Rotation.from_quat(...).as_rotvec() computes it (principal, |phi| <= pi)."""
    for c in range(3):
        rel[0, c] = state[R_X + c] - x1[c]
        rel[1, c] = state[R_V + c] - vff[c]
        rel[2, c] = state[R_A + c] - aff[c]
        rel[3, c] = state[_ST_JERK + c]
        att[0, c] = 0.0
        att[1, c] = state[R_W + c]
        att[2, c] = state[R_W_DOT + c]
    w = (state[R_W], state[R_W + 1], state[R_W + 2])
    wd = (state[R_W_DOT], state[R_W_DOT + 1], state[R_W_DOT + 2])
    wxwd = cross(w, wd)
    for c in range(3):
        att[3, c] = state[_ST_W_DDOT + c] + 0.5 * wxwd[c]
    # q^-1 q1 (Hamilton product, (w, x, y, z))
    pw, px, py, pz = state[R_Q], -state[R_Q + 1], -state[R_Q + 2], -state[R_Q + 3]
    qw, qx, qy, qz = q1[0], q1[1], q1[2], q1[3]
    rw = pw * qw - (px * qx + py * qy + pz * qz)
    rx = pw * qx + qw * px + (py * qz - pz * qy)
    ry = pw * qy + qw * py + (pz * qx - px * qz)
    rz = pw * qz + qw * pz + (px * qy - py * qx)
    # scipy: normalise, canonical sign (w > 0, else the first non-zero of x, y, z positive), log
    n = math.sqrt(rx * rx + ry * ry + rz * rz + rw * rw)
    rx, ry, rz, rw = rx / n, ry / n, rz / n, rw / n
    if rw < 0.0 or (rw == 0.0 and (rx < 0.0 or (rx == 0.0 and (ry < 0.0 or (ry == 0.0 and rz < 0.0))))):
        rx, ry, rz, rw = -rx, -ry, -rz, -rw
    angle = 2.0 * math.atan2(math.sqrt(rx * rx + ry * ry + rz * rz), rw)
    if angle <= 1e-3:
        a2 = angle * angle
        k = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        k = angle / math.sin(angle / 2.0)
    phi[0], phi[1], phi[2] = k * rx, k * ry, k * rz


def stop_distance(speed_m_s: float, limits: ReferenceLimits) -> float:
    """How far the planner's stop (the quintic smoothstep of blend-cruise-stop) travels from a
    cruise at ``speed_m_s`` to rest: ``s T_c / 2`` with ``T_c = max(1.875 s / a_max,
    sqrt(5.7735 s / j_max))`` (module docstring). A target that far ahead is reached by a pure
    stop, with no overshoot and no coming back."""
    s = abs(speed_m_s)
    if s <= 0.0:
        return 0.0
    T_c = max(1.875 * s / limits.a_max_m_s2, math.sqrt(5.7735 * s / limits.j_max_m_s3))
    return 0.5 * s * T_c


def warm_up() -> None:
    """Load the kernels (tricopter_common/jit.py) and run every one once, so that the first plans in
    the control loop do not pay for first-touch costs."""
    ref = SmoothReference(ReferenceLimits(), 0.0, np.zeros(3), np.eye(3))
    ref.set_target(0.0, [1.0, 0.0, 0.0], so3.rot_x(2.0))
    ref.set_target(0.3, [0.0, 1.0, 0.0], so3.rot_y(1.0) @ so3.rot_z(2.0))  # mid-ramp, curved path
    ref.set_target(0.4, [0.0, 0.0, 0.0], np.eye(3), v_ff=[3.0, 0.0, 0.0])  # infeasible: septic too
    ref.sample(0.5)
    ref.jerk(0.5)


# --- input checks --------------------------------------------------------------------------------


def _time(t: float) -> float:
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"time must be a finite number, got {t!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"time must be finite, got {t!r}")
    return t


def _vec3(x: ArrayLike, name: str) -> Array:
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}")
    return a


def _sample(r: ArrayLike) -> Array:
    """A finite (19,) reference sample with a unit quaternion, as a copy."""
    try:
        a = np.array(r, dtype=float).reshape(REF_SIZE)
    except (TypeError, ValueError):
        raise ValueError(f"start must be a ({REF_SIZE},) reference sample") from None
    if not np.all(np.isfinite(a)):
        raise ValueError("start must be finite")
    n = float(np.linalg.norm(a[REF.Q]))
    if abs(n - 1.0) > 1e-6:
        raise ValueError(f"start's quaternion has norm {n:g}, not 1")
    a[REF.Q] /= n
    return a


def _rotation(R: ArrayLike, name: str) -> tuple[Array, Array]:
    """Validated rotation matrix, projected onto SO(3) (removes the <= 1e-6 input error), and its
    unit quaternion (w, x, y, z), w >= 0."""
    try:
        a = np.array(R, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3x3 rotation matrix, got {R!r}") from None
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3x3 rotation matrix")
    if so3.orthonormality_error(a) > _ROT_TOL or abs(np.linalg.det(a) - 1.0) > _ROT_TOL:
        raise ValueError(f"{name} is not a rotation (orthonormal with det 1, tolerance {_ROT_TOL:g})")
    from scipy.spatial.transform import Rotation  # imported on first use (a slow import; see so3)

    rot = Rotation.from_matrix(a)
    q = so3.from_scipy(rot.as_quat())
    return rot.as_matrix(), (-q if q[0] < 0.0 else q)


# --- the reference generator ---------------------------------------------------------------------


class SmoothReference:
    """Setpoint steps -> C^3 pose references within :class:`ReferenceLimits` (see module docstring)."""

    def __init__(self, limits: ReferenceLimits, t: float, x: ArrayLike, R_wb: ArrayLike):
        jit.load(("tricopter_common.vec3", __name__))  # a no-op once loaded
        self.limits = limits
        self.reset(t, x, R_wb)

    @property
    def limits(self) -> ReferenceLimits:
        """The limits of the next plans (reassign before set_target; the current plan is kept)."""
        return self._limits

    @limits.setter
    def limits(self, limits: ReferenceLimits) -> None:
        if not isinstance(limits, ReferenceLimits):
            raise TypeError("limits must be a ReferenceLimits")
        self._limits = limits
        self._designs = _designs(limits)

    # state (the array self._S, see _S_SIZE): position x_T + v_ff tau + a_ff tau^2/2 + pos(tau);
    # attitude q_c * exp(att(tau)); tau = max(t, t_min) - t0.

    def reset(self, t: float, x: ArrayLike, R_wb: ArrayLike) -> None:
        """Jump: at rest at pose (x, R_wb) from time t."""
        t = _time(t)
        x = _vec3(x, "x")
        R, q = _rotation(R_wb, "R_wb")
        S = np.zeros(_S_SIZE)
        S[_S_TMIN] = S[_S_T0] = t
        S[_S_X:_S_X + 3] = x
        S[_S_QC:_S_QC + 4] = q
        self._commit(S, x, R, np.zeros(3), np.zeros(3))

    def _commit(self, S: Array, x: Array, R: Array, vff: Array, aff: Array) -> None:
        self._S = S
        self._t_min, self._t0 = float(S[_S_TMIN]), float(S[_S_T0])
        self._x_tgt, self._R_tgt, self._v_ff, self._a_ff = x, R, vff, aff
        self._pos = _Plan(S[_S_POS:_S_POS + _BLOCK])
        self._att = _Plan(S[_S_ATT:_S_ATT + _BLOCK])
        self._end = max(self._pos.duration, self._att.duration)
        self._plan_limits = self._limits

    def set_target(self, t: float, x_target: ArrayLike, R_target: ArrayLike,
                   v_ff: ArrayLike | None = None, a_ff: ArrayLike | None = None,
                   v_start: ArrayLike | None = None, start: ArrayLike | None = None) -> None:
        """Replan from the reference's state at t (clamped to the last set_target / reset) to the
        target at rest (moving with v_ff, a_ff if given). A target equal to the current one keeps
        the current plan (see the module docstring). ``v_start``: start instead moving at that
        velocity, with no acceleration or jerk (a handover from a vehicle in motion: it brakes
        within the limits rather than at once). ``start``: start instead from this reference sample
        (19, tricopter_common.layout.REF: pose, velocity, acceleration, body rate and its rate; no
        jerk), a handover from another reference (autopilot/flight_reference.py) without a jump in
        any of them. Invalid input raises ValueError and changes nothing."""
        t = _time(t)
        x1 = _vec3(x_target, "x_target")
        R1, q1 = _rotation(R_target, "R_target")
        vff = np.zeros(3) if v_ff is None else _vec3(v_ff, "v_ff")
        aff = np.zeros(3) if a_ff is None else _vec3(a_ff, "a_ff")
        v0 = None if v_start is None else _vec3(v_start, "v_start")
        s0 = None if start is None else _sample(start)
        t = max(t, self._t_min)
        if v0 is None and s0 is None and self._same_target(t, x1, R1, vff, aff):
            self._t_min = t
            self._S[_S_TMIN] = t
            return
        state = np.empty(_STATE_SIZE)
        _eval_into(self._S, t, state)
        if s0 is not None:
            state[:REF_SIZE] = s0
            state[REF_SIZE:] = 0.0
        if v0 is not None:
            state[REF.V] = v0
            state[REF.A] = 0.0
            state[_ST_JERK:_ST_JERK + 3] = 0.0
        rel, att_state, phi_t = np.empty((4, 3)), np.empty((4, 3)), np.empty(3)
        _start_states(state, x1, vff, aff, q1, rel, att_state, phi_t)
        pos_d, line_d, curved_d = self._designs

        S = np.empty(_S_SIZE)
        _plan_into(rel, np.zeros(3), *pos_d, S[_S_POS:_S_POS + _BLOCK])

        # On a straight path through phi = 0, w' = phi'' exactly: check it as a polynomial.
        m = att_state.copy()
        m[0] = phi_t
        sv = np.linalg.svd(m, compute_uv=False)
        design = line_d if sv[1] <= 1e-12 * sv[0] else curved_d
        att_block = S[_S_ATT:_S_ATT + _BLOCK]
        choice = _plan_into(att_state, phi_t, *design, att_block)
        th = math.sqrt(float(phi_t @ phi_t))
        if th > math.pi / 2.0 and att_state[1:].any():  # moving: also try the other way round
            alt_block = np.empty(_BLOCK)
            alt = _plan_into(att_state, phi_t * (1.0 - 2.0 * math.pi / th), *design, alt_block)
            if _better(choice, alt):
                att_block[:] = alt_block

        # commit (nothing above mutates self)
        S[_S_TMIN] = S[_S_T0] = t
        S[_S_X:_S_X + 3] = x1
        S[_S_VFF:_S_VFF + 3] = vff
        S[_S_AFF:_S_AFF + 3] = aff
        S[_S_QC:_S_QC + 4] = state[REF.Q]
        self._commit(S, x1, R1, vff, aff)

    def _same_target(self, t: float, x1: Array, R1: Array, vff: Array, aff: Array) -> bool:
        """The target of the current plan, re-sent: same pose within _SAME_POS_M and _SAME_ROT_RAD,
        no feed-forward (before or now), and the current plan made under the current limits or
        finished (at rest there, whatever the limits)."""
        if vff.any() or aff.any() or self._v_ff.any() or self._a_ff.any():
            return False
        dx = x1 - self._x_tgt
        if not math.sqrt(float(dx @ dx)) <= _SAME_POS_M:
            return False
        # |R1 - R|_F = 2 sqrt(2) |sin(angle / 2)|
        if not float(np.linalg.norm(R1 - self._R_tgt)) <= math.sqrt(2.0) * _SAME_ROT_RAD:
            return False
        return (self._plan_limits is self._limits or self._plan_limits == self._limits
                or t - self._t0 >= self._end)

    def _tau(self, t: float) -> float:
        return max(_time(t), self._t_min) - self._t0

    def sample(self, t: float) -> Array:
        """(19,) reference: x_d, v_d, a_d (world); q_d (w, x, y, z); w_d, w_d' (desired body frame)."""
        out = np.empty(REF_SIZE)
        _eval_into(self._S, _time(t), out)
        return out

    def jerk(self, t: float) -> Array:
        """(3,) position jerk (world)."""
        out = np.empty(_STATE_SIZE)
        _eval_into(self._S, _time(t), out)
        return out[_ST_JERK:_ST_JERK + 3].copy()

    def settled(self, t: float) -> bool:
        """True once both the position and the attitude plan have finished."""
        return self._tau(t) >= self._end

    def position_settled(self, t: float) -> bool:
        """True once the position plan has finished (whatever the attitude plan does)."""
        return self._tau(t) >= self._pos.duration

    def attitude_settled(self, t: float) -> bool:
        """True once the attitude plan has finished (whatever the position plan does)."""
        return self._tau(t) >= self._att.duration

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_target, R_target) of the current plan, i.e. of the last set_target / reset (R projected
        onto SO(3)) that replanned; with feed-forward, x_target is the target's position at the time
        of set_target."""
        return self._x_tgt.copy(), self._R_tgt.copy()
