"""Smooth, limited pose references from setpoint steps (C^3 in time).

:class:`SmoothReference` turns pose setpoints (a position and an arbitrary attitude, e.g. rolled
90 deg or upside down) into the 19-float reference of :mod:`autopilot.trajectories`, with bounded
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
  :func:`_cruise_times`). From rest this is the straight-line ramp-cruise-ramp profile.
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

The free duration is searched on a geometric grid (100 points, 50 for settle-then-cruise), all
candidates checked at once on samples (33 per piece), the fastest passing ones exactly in order,
and the feasibility boundary below the best point refined by three finer grids (relative
resolution ~1e-5). The exact check: the peaks of ``|v|``, ``|a|``, ``|j|`` of every piece are
taken at the real roots of ``d/ds |f(s)|^2``; a plan is feasible if every peak is within
``limit * (1 + 1e-9)``. If no candidate of any family is feasible (when the start state itself
violates the limits, e.g. when feed-forward makes the relative start velocity exceed ``v_max``),
the plan with the smallest worst peak/limit ratio on samples is taken: the limits are then
exceeded, as little as this search finds.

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

Conventions: quaternions ``(w, x, y, z)``, base -> world. The quaternion sign follows continuity
along and across plans (it is not forced to ``w >= 0``; ``R(q) = R(-q)``). Times before the
current plan's start are clamped to the start, in :meth:`~SmoothReference.sample` and in
:meth:`~SmoothReference.set_target` alike. Planning costs ~20-40 ms from rest and ~50-250 ms
mid-flight (numpy, one core); :meth:`~SmoothReference.sample` ~50 us.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Callable

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from autopilot.trajectories import REF_SIZE
from tricopter_common import so3

Array = NDArray[np.float64]

_ROT_TOL = 1e-6          # orthonormality / determinant tolerance of an input rotation
_LIMIT_TOL = 1e-9        # relative slack of the limit checks (rounding)
_MIN_SEG_S = 1e-12       # pieces shorter than this are dropped
_GRID_N = 100            # grid points of each family's parameter
_ATT_JERK_FACTOR = 4.0   # internal |phi'''| bound: factor * wdot_max^2 / w_max
_SMOOTHSTEP_D1 = 1.875                 # max of d/ds (10 s^3 - 15 s^4 + 6 s^5)
_SMOOTHSTEP_D2 = 10.0 / math.sqrt(3.0)  # max |d^2/ds^2| of the same
_SEPTIC_V, _SEPTIC_A, _SEPTIC_J = 35.0 / 16.0, 7.5132, 52.5  # rest-to-rest septic peaks (x D/T^k)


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


# --- piecewise polynomials -----------------------------------------------------------------------

# Quintic Hermite basis on s in [0, 1] (coefficients low -> high): value at 0, slope at 0,
# curvature at 0, value at 1 (slope and curvature at 1 are zero).
_H0 = np.array([1.0, 0.0, 0.0, -10.0, 15.0, -6.0])
_H1 = np.array([0.0, 1.0, 0.0, -6.0, 8.0, -3.0])
_H2 = np.array([0.0, 0.0, 0.5, -1.5, 1.5, -0.5])
_H5 = np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])
_NC = 8  # coefficients per piece (degree 7)
# position coefficients 1..6 of a Hermite-velocity piece from (v0 T, a0 T^2, j0 T^3, v1 T)
_HERMITE_POS = np.stack([_H0, _H1, _H2, _H5], axis=1) / np.arange(1.0, 7.0)[:, None]
_POWERS = np.arange(float(_NC))
# _DER[k] @ c: coefficients of the k-th derivative in s of a piece with coefficients c.
_DER = np.stack([np.linalg.matrix_power(np.diag(np.arange(1.0, _NC), 1), k) for k in range(4)])

# Septic: c4..c7 from p(1), p'(1), p''(1), p'''(1).
_SEPTIC_INV = np.linalg.inv(np.array([[1.0, 1.0, 1.0, 1.0],
                                      [4.0, 5.0, 6.0, 7.0],
                                      [12.0, 20.0, 30.0, 42.0],
                                      [24.0, 60.0, 120.0, 210.0]]))


def _hermite(p0: Array, v0: Array, a0: Array, j0: Array, v1: Array, T: Array) -> Array:
    """Batch (N, 8, 3) of position coefficients (in s = tau / T) of pieces whose velocity is the
    quintic Hermite blend from (v0, a0, j0) to (v1, 0, 0) over T; rows (N, 3) or (3,), T (N,)."""
    T = np.asarray(T, dtype=float)[:, None]
    c = np.zeros((T.shape[0], _NC, 3))
    c[:, 0] = p0
    c[:, 1:7] = _HERMITE_POS @ np.stack(np.broadcast_arrays(v0 * T, a0 * T**2, j0 * T**3, v1 * T), axis=1)
    return c


def _linear(p0: Array, v: Array, T: Array) -> Array:
    c = np.zeros((np.shape(T)[0], _NC, 3))
    c[:, 0] = p0
    c[:, 1] = v * np.asarray(T)[:, None]
    return c


def _septic_coefs(p0: Array, v0: Array, a0: Array, j0: Array, p1: Array, T: Array) -> Array:
    """Batch (N, 8, 3): septic from (p0, v0, a0, j0) to (p1, 0, 0, 0) over T (N,)."""
    T = np.asarray(T, dtype=float)[:, None]
    c = np.zeros((T.shape[0], _NC, 3))
    c[:, 0] = p0
    c[:, 1] = v0 * T
    c[:, 2] = a0 * T**2 / 2.0
    c[:, 3] = j0 * T**3 / 6.0
    rhs = np.stack([p1 - c[:, 0] - c[:, 1] - c[:, 2] - c[:, 3], -(c[:, 1] + 2.0 * c[:, 2] + 3.0 * c[:, 3]),
                    -(2.0 * c[:, 2] + 6.0 * c[:, 3]), -6.0 * c[:, 3]], axis=1)
    c[:, 4:] = _SEPTIC_INV @ rhs
    return c


class _Plan:
    """A C^3 curve in R^3 made of polynomial pieces, from tau = 0; at rest at ``end`` afterwards.

    Pieces: durations (P,) and position coefficients (P, 8, 3) in s = (tau - start) / T.
    """

    __slots__ = ("durations", "starts", "duration", "end", "dc", "_starts")

    def __init__(self, durations: ArrayLike, coefs: ArrayLike, end: ArrayLike):
        durations = np.asarray(durations, dtype=float).reshape(-1)
        keep = durations > _MIN_SEG_S
        self.durations = durations[keep]
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])[: self.durations.size]
        self.duration = float(np.sum(self.durations))
        self._starts = self.starts.tolist()
        self.end = np.array(end, dtype=float)
        # dc[i, k] = coefficients (in s) of the k-th time derivative of piece i (physical units).
        c = np.asarray(coefs, dtype=float).reshape(-1, _NC, 3)[keep]
        scale = self.durations[:, None] ** -np.arange(4.0)[None, :]
        self.dc = np.einsum("kab,nbj->nkaj", _DER, c) * scale[:, :, None, None]

    @classmethod
    def rest(cls, y: ArrayLike) -> "_Plan":
        return cls(np.zeros(0), np.zeros((0, _NC, 3)), y)

    def eval(self, tau: ArrayLike) -> Array:
        """(4, m, 3): value and first three derivatives at times tau (clamped to [0, duration])."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        out = np.zeros((4, tau.size, 3))
        out[0] = self.end
        if self.durations.size:
            inside = tau < self.duration
            ti = tau[inside]
            idx = np.clip(np.searchsorted(self.starts, ti, side="right") - 1, 0, self.durations.size - 1)
            s = np.clip((ti - self.starts[idx]) / self.durations[idx], 0.0, 1.0)[:, None, None]
            coef = self.dc[idx]  # (m, 4, 8, 3)
            val = coef[:, :, _NC - 1]
            for i in range(_NC - 2, -1, -1):
                val = val * s + coef[:, :, i]
            out[:, inside] = val.transpose(1, 0, 2)
        return out

    def eval1(self, tau: float) -> Array:
        """(4, 3): value and first three derivatives at one time tau (clamped to [0, duration])."""
        if not tau < self.duration:
            out = np.zeros((4, 3))
            out[0] = self.end
            return out
        i = max(bisect.bisect_right(self._starts, tau) - 1, 0)
        s = min(max((tau - self.starts[i]) / self.durations[i], 0.0), 1.0)
        return s ** _POWERS @ self.dc[i]

    def sample_taus(self, per_piece: int) -> Array:
        """Sample times, ``per_piece`` per piece including its ends."""
        s = np.linspace(0.0, 1.0, per_piece)
        return (self.starts[:, None] + self.durations[:, None] * s[None, :]).ravel()


def _poly_peak_norm(f: Array) -> float:
    """max over s in [0, 1] of |f(s)| for a vector polynomial f (coefficients (n, 3), low -> high)."""
    g = np.zeros(2 * f.shape[0] - 1)
    for j in range(3):
        g += np.convolve(f[:, j], f[:, j])
    cands = [0.0, 1.0, 0.25, 0.5, 0.75]
    gd = npoly.polyder(g)
    scale = float(np.max(np.abs(gd))) if gd.size else 0.0
    if scale > 0.0:
        n = gd.size
        while n > 1 and abs(gd[n - 1]) <= 1e-13 * scale:
            n -= 1
        if n > 1:
            r = npoly.polyroots(gd[:n])
            r = r[np.abs(r.imag) <= 1e-7].real
            r = r[(r >= -1e-9) & (r <= 1.0 + 1e-9)]
            cands.extend(np.clip(r, 0.0, 1.0).tolist())
    return float(math.sqrt(max(float(np.max(npoly.polyval(np.array(cands), g))), 0.0)))


# --- the planner ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Design:
    v: float              # speed limit (also the cruise speed bound)
    a: float              # acceleration used to design the stop ramp
    j: float              # jerk limit (design and check)
    check_acc: bool       # False: |y''| is not checked (a curved attitude path checks |w'| instead)
    wdot: float | None = None  # limit of |w'| of R_c exp(S(y)) (attitude on a curved path), or None

    @property
    def tau(self) -> float:
        return max(self.v / self.a, self.a / self.j, math.sqrt(self.v / self.j))

    def ramp_time(self, s: float) -> float:
        return max(_SMOOTHSTEP_D1 * s / self.a, math.sqrt(_SMOOTHSTEP_D2 * s / self.j))

    def rest_to_rest_septic(self, D: float) -> float:
        return max(_SEPTIC_V * D / self.v, math.sqrt(_SEPTIC_A * D / self.a), (_SEPTIC_J * D / self.j) ** (1 / 3))

    def derivative_limits(self) -> list[tuple[int, float]]:
        return [(1, self.v), (3, self.j)] + ([(2, self.a)] if self.check_acc else [])


_S_POW = np.linspace(0.0, 1.0, 33)[:, None] ** np.arange(float(_NC))[None, :]  # sample points of s


def _sampled_ratio(durs: Array, coefs: Array, d: _Design) -> Array:
    """Worst peak / limit on 33 samples per piece, for a batch: durs (N, P), coefs (N, P, 8, 3).

    Never larger than the exact ratio (up to rounding); non-finite results count as infeasible.
    """
    valid = durs > _MIN_SEG_S
    T = np.where(valid, durs, 1.0)
    vals = _S_POW @ (_DER @ coefs[:, :, None])  # (N, P, 4, 33, 3)
    vals *= (T[..., None] ** -np.arange(4.0))[..., None, None]
    peaks = np.where(valid[..., None], np.linalg.norm(vals, axis=-1).max(axis=-1), 0.0)  # (N, P, 4)
    r = np.zeros(durs.shape[0])
    for k, L in d.derivative_limits():
        r = np.maximum(r, peaks[..., k].max(axis=1) / L)
    if d.wdot is not None:
        wd = _body_rates(*(vals[:, :, k].reshape(-1, 3) for k in range(3)))[1]
        wd = np.linalg.norm(wd, axis=1).reshape(vals.shape[0], vals.shape[1], -1)
        r = np.maximum(r, np.where(valid, wd.max(axis=-1), 0.0).max(axis=1) / d.wdot)
    return np.nan_to_num(r, nan=np.inf)


def _exact_ratio(plan: _Plan, d: _Design) -> float:
    """Worst peak / limit: exact polynomial peaks; |w'| on 49 samples per piece, zoomed at the top."""
    r = 0.0
    for i in range(plan.durations.size):
        for k, L in d.derivative_limits():
            r = max(r, _poly_peak_norm(plan.dc[i, k]) / L)
    if d.wdot is not None and plan.durations.size:

        def norms(taus: Array) -> Array:
            dd = plan.eval(taus)
            return np.linalg.norm(_body_rates(dd[0], dd[1], dd[2])[1], axis=1)

        taus0 = plan.sample_taus(49)
        n0 = norms(taus0)
        best = float(np.max(n0))
        for i0 in np.argsort(n0)[-3:]:  # zoom on the three largest samples
            taus, i = taus0, int(i0)
            for _ in range(3):
                taus = np.linspace(taus[max(i - 1, 0)], taus[min(i + 1, taus.size - 1)], 17)
                n = norms(taus)
                i = int(np.argmax(n))
                best = max(best, float(n[i]))
        r = max(r, best / d.wdot)
    return r if math.isfinite(r) else math.inf


def _cruise_times(Evec: Array, Ta: Array, d: _Design) -> tuple[Array, Array, Array]:
    """Cruise and stop times and the cruise velocity of blend-cruise-stop plans (vectorised).

    ``Evec`` (..., 3) is what the cruise and the stop must cover after a blend of duration ``Ta``
    (...): ``v_c (Ta/2 + T_b + T_c/2) = Evec`` with the stop ``T_c = ramp_time(|v_c|)``. The total
    time ``|E|/s + (Ta + T_c(s))/2`` decreases with the speed s up to the speed at which the cruise
    vanishes (in both the acceleration- and the jerk-limited branch of T_c), so the fastest speed
    is min(v_max, that speed): the root of ``s (Ta + T_c(s)) / 2 = |E|``.
    """
    E = np.linalg.norm(Evec, axis=-1)
    ca = _SMOOTHSTEP_D1 / d.a
    cj = math.sqrt(_SMOOTHSTEP_D2 / d.j)
    s_a = 4.0 * E / (Ta + np.sqrt(Ta * Ta + 8.0 * ca * E))  # ca s^2 + Ta s = 2E
    r = np.minimum(np.sqrt(2.0 * E / Ta), np.cbrt(2.0 * E / cj))
    for _ in range(60):  # Newton from above on cj r^3 + Ta r^2 = 2E, r = sqrt(s) (convex, increasing)
        dg = 3.0 * cj * r * r + 2.0 * Ta * r
        step = np.where(dg > 0.0, (cj * r**3 + Ta * r * r - 2.0 * E) / np.where(dg > 0.0, dg, 1.0), 0.0)
        r = r - step
        if not np.any(np.abs(step) > 1e-15 * r):
            break
    s = np.minimum(d.v, np.minimum(s_a, np.maximum(r, 0.0) ** 2))
    pos = s > 0.0
    Tc = np.where(pos, np.maximum(_SMOOTHSTEP_D1 * s / d.a, np.sqrt(_SMOOTHSTEP_D2 * s / d.j)), 0.0)
    Tb = np.where(pos, E / np.where(pos, s, 1.0) - (Ta + Tc) / 2.0, 0.0)
    Tb = np.where(Tb > _MIN_SEG_S, Tb, 0.0)
    vc = Evec / (Ta / 2.0 + Tb + Tc / 2.0)[..., None]
    return Tb, Tc, vc


Pieces = tuple[Array, Array]  # batch: durations (N, P), coefficients (N, P, 8, 3)


def _blend_cruise_stop(st: Array, y1: Array, Ta: Array, d: _Design) -> Pieces:
    """Hermite velocity blend from the state to v_c over Ta, cruise at v_c, smoothstep to rest at y1.

    The Hermite integrals put the end of the blend at y0 + Ta (v0 + v_c)/2 + Ta^2 a0/10 +
    Ta^3 j0/120, so v_c is parallel to E = y1 - y0 - Ta v0/2 - Ta^2 a0/10 - Ta^3 j0/120.
    """
    y0, v0, a0, j0 = st
    T = Ta[:, None]
    Evec = (y1 - y0) - T * v0 / 2.0 - a0 * T**2 / 10.0 - j0 * T**3 / 120.0
    Tb, Tc, vc = _cruise_times(Evec, Ta, d)
    pa = y0 + T * (v0 + vc) / 2.0 + a0 * T**2 / 10.0 + j0 * T**3 / 120.0
    pb = pa + vc * Tb[:, None]
    z = np.zeros_like(vc)
    coefs = np.stack([_hermite(y0, v0, a0, j0, vc, Ta), _linear(pa, vc, Tb), _hermite(pb, vc, z, z, z, Tc)], axis=1)
    return np.stack([Ta, Tb, Tc], axis=1), coefs


def _stage2(pm: Array, vm: Array, y1: Array, G: Array, d: _Design):
    """Blend-cruise-stop from rows (pm, vm, 0, 0) over blend-time grids G (N, M): the fastest
    point of each row within the limits (exact and analytic here: the blend is
    vm + (v_c - vm) H5(s), so |v| <= max(|vm|, |v_c|) and |a|, |j| peak at 1.875 and 5.7735
    |v_c - vm| / Ta^k), or the least violating one."""
    Evec = (y1 - pm)[:, None, :] - G[..., None] * vm[:, None, :] / 2.0
    Tb, Tc, vc = _cruise_times(Evec, G, d)
    dv = np.linalg.norm(vc - vm[:, None, :], axis=-1)
    ratio = np.maximum(_SMOOTHSTEP_D1 * dv / G / d.a, _SMOOTHSTEP_D2 * dv / G**2 / d.j)
    feas = ratio <= 1.0 + _LIMIT_TOL
    k = np.where(feas.any(axis=1), np.argmin(np.where(feas, G + Tb + Tc, np.inf), axis=1), np.argmin(ratio, axis=1))
    rows = np.arange(G.shape[0])
    return k, feas, (G[rows, k], Tb[rows, k], Tc[rows, k], vc[rows, k]), (G + Tb + Tc)[rows, k]


def _settle_then_cruise(st: Array, y1: Array, T1: Array, d: _Design) -> Pieces:
    """Two stages: over T1 the velocity blends to its natural end v_m = v0 + 0.6 a0 T1 + 0.15 j0 T1^2
    (clipped to |v_m| <= v_max): the acceleration is then a0 (1 - 4s^3 + 3s^4) plus the bump
    j0 T1 s (1-s)^2 (1+2s), so a0 causes no overshoot and acceleration and jerk reach zero; then the
    fastest blend-cruise-stop from that state (grid of 160 blend times, refined once)."""
    y0, v0, a0, j0 = st
    T = T1[:, None]
    vm = v0 + 0.6 * a0 * T + 0.15 * j0 * T**2
    n = np.linalg.norm(vm, axis=1, keepdims=True)
    vm = vm * np.where(n > d.v, d.v / np.where(n > 0.0, n, 1.0), 1.0)
    pm = y0 + T * (v0 + vm) / 2.0 + a0 * T**2 / 10.0 + j0 * T**3 / 120.0
    D = np.linalg.norm(y1 - pm, axis=1)
    T_rr = np.maximum.reduce([_SEPTIC_V * D / d.v, np.sqrt(_SEPTIC_A * D / d.a), np.cbrt(_SEPTIC_J * D / d.j)])
    G = np.geomspace(np.full(D.shape, 1e-3 * d.tau), 50.0 * d.tau + T_rr, 160, axis=1)
    k, feas, best, total = _stage2(pm, vm, y1, G, d)
    rows = np.arange(G.shape[0])
    refine = feas[rows, k] & (k > 0) & ~feas[rows, np.maximum(k - 1, 0)]
    lo = np.where(refine, G[rows, np.maximum(k - 1, 0)], G[rows, k])
    k2, feas2, best2, total2 = _stage2(pm, vm, y1, np.linspace(lo, G[rows, k], 33, axis=1)[:, 1:], d)
    use2 = refine & feas2[rows, k2] & (total2 < total)
    Ta, Tb, Tc, vc = (np.where(use2[(...,) + (None,) * (b.ndim - 1)], b2, b) for b, b2 in zip(best, best2))
    pa = pm + Ta[:, None] * (vm + vc) / 2.0
    pb = pa + vc * Tb[:, None]
    z = np.zeros_like(vc)
    coefs = np.stack([_hermite(y0, v0, a0, j0, vm, T1), _hermite(pm, vm, z, z, vc, Ta),
                      _linear(pa, vc, Tb), _hermite(pb, vc, z, z, z, Tc)], axis=1)
    return np.stack([T1, Ta, Tb, Tc], axis=1), coefs


def _septic(st: Array, y1: Array, T: Array, d: _Design) -> Pieces:
    return T[:, None], _septic_coefs(st[0], st[1], st[2], st[3], y1, T)[:, None]


@dataclass
class _Choice:
    feasible: bool
    total: float
    ratio: float
    plan: _Plan


def _search(build: Callable[[Array], Pieces], grid: Array, y1: Array, d: _Design) -> _Choice:
    """Fastest feasible plan of a one-parameter family: sampled check of the whole grid at once,
    exact check in order of duration, then three finer grids (24 intervals each) at the
    feasibility boundary below the best point, and the exact check there."""
    lim = 1.0 + _LIMIT_TOL
    durs, coefs = build(grid)
    totals = durs.sum(axis=1)
    sampled = _sampled_ratio(durs, coefs, d)
    ok: dict[int, bool] = {}

    def ok_i(i: int) -> bool:
        if i not in ok:
            ok[i] = bool(sampled[i] <= lim) and _exact_ratio(_Plan(durs[i], coefs[i], y1), d) <= lim
        return ok[i]

    best = next((int(i) for i in np.argsort(totals, kind="stable") if ok_i(int(i))), None)
    if best is None:
        i = int(np.argmin(sampled))
        return _Choice(False, float(totals[i]), float(sampled[i]), _Plan(durs[i], coefs[i], y1))
    total, plan = float(totals[best]), _Plan(durs[best], coefs[best], y1)
    if best > 0 and not ok_i(best - 1):
        lo, hi = float(grid[best - 1]), float(grid[best])
        for _ in range(3):
            fine = np.geomspace(lo, hi, 25)[1:-1]
            good = _sampled_ratio(*build(fine), d) <= lim
            if not good.any():
                lo = float(fine[-1])
                continue
            j = int(np.argmax(good))
            lo, hi = (float(fine[j - 1]) if j > 0 else lo), float(fine[j])
        for f in (1.0, 1.0 + 1e-4, 1.0 + 1e-3, 1.0 + 1e-2, 1.0 + 3e-2):
            if hi * f >= grid[best]:
                break
            dd, cc = build(np.array([hi * f]))
            p = _Plan(dd[0], cc[0], y1)
            if _exact_ratio(p, d) <= lim:
                if p.duration < total:
                    total, plan = p.duration, p
                break
    return _Choice(True, total, 1.0, plan)


def _plan(st: Array, y1: Array, d: _Design) -> _Choice:
    """Fastest plan from the state st = (y, y', y'', y''') to y1 at rest."""
    if not np.any(st[1:]) and np.array_equal(st[0], y1):
        return _Choice(True, 0.0, 0.0, _Plan.rest(y1))
    tau = d.tau
    T_rr = d.rest_to_rest_septic(float(np.linalg.norm(y1 - st[0])))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # overflow: infeasible
        best = _search(lambda T: _blend_cruise_stop(st, y1, T, d),
                       np.geomspace(1e-3 * tau, 50.0 * tau + T_rr, _GRID_N), y1, d)
        if np.any(st[2:]):  # accelerating: also settle acceleration and jerk first
            best = _better(best, _search(lambda T: _settle_then_cruise(st, y1, T, d),
                                         np.geomspace(1e-3 * tau, 10.0 * tau, _GRID_N // 2), y1, d))
        if not best.feasible:
            ref = max(T_rr, tau)
            best = _better(best, _search(lambda T: _septic(st, y1, T, d),
                                         np.geomspace(0.02 * ref, 20.0 * ref, _GRID_N), y1, d))
    return best


def _better(a: _Choice, b: _Choice) -> _Choice:
    if a.feasible != b.feasible:
        return a if a.feasible else b
    if a.feasible:
        return a if a.total <= b.total else b
    return a if a.ratio <= b.ratio else b


# --- SO(3) kinematics of exponential coordinates ---------------------------------------------------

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


def _cross(a: Array, b: Array) -> Array:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _body_rates(phi: Array, d1: Array, d2: Array, d3: Array | None = None):
    """w = J_r(phi) phi' and its first two time derivatives (the second only with d3), rows (m, 3)."""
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


def _cr(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _lin(*terms) -> list[float]:
    """sum of c * v over (c, v) pairs, 3-vectors."""
    return [sum(c * v[i] for c, v in terms) for i in range(3)]


def _body_rates_one(phi, d1, d2, d3) -> tuple[list[float], list[float], list[float]]:
    """:func:`_body_rates` for one sample, in Python floats (the per-sample hot path)."""
    phi, d1, d2, d3 = (tuple(map(float, x)) for x in (phi, d1, d2, d3))
    u = _dot(phi, phi)
    u1 = 2.0 * _dot(phi, d1)
    u2 = 2.0 * (_dot(d1, d1) + _dot(phi, d2))
    al, al_u, al_uu, be, be_u, be_uu = (u**_POW @ _SERIES).tolist()
    al1, al2 = al_u * u1, al_uu * u1 * u1 + al_u * u2
    be1, be2 = be_u * u1, be_uu * u1 * u1 + be_u * u2
    c1 = _cr(phi, d1)
    c1d = _cr(phi, d2)
    c1dd = _lin((1.0, _cr(d1, d2)), (1.0, _cr(phi, d3)))
    c2 = _cr(phi, c1)
    c2d = _lin((1.0, _cr(d1, c1)), (1.0, _cr(phi, c1d)))
    c2dd = _lin((1.0, _cr(d2, c1)), (2.0, _cr(d1, c1d)), (1.0, _cr(phi, c1dd)))
    w = _lin((1.0, d1), (-al, c1), (be, c2))
    wd = _lin((1.0, d2), (-al1, c1), (-al, c1d), (be1, c2), (be, c2d))
    wdd = _lin((1.0, d3), (-al2, c1), (-2.0 * al1, c1d), (-al, c1dd), (be2, c2), (2.0 * be1, c2d), (be, c2dd))
    return w, wd, wdd


def _qmul(p: Array, q: Array) -> Array:
    """Hamilton product of (..., 4) quaternions (w, x, y, z)."""
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + _cross(pv, qv)
    return np.concatenate([w, v], axis=-1)


def _qexp(phi: Array) -> Array:
    """Unit quaternion of exp(S(phi)), rows (m, 3) -> (m, 4)."""
    th = np.linalg.norm(phi, axis=-1, keepdims=True)
    return np.concatenate([np.cos(th / 2.0), phi * (0.5 * np.sinc(th / (2.0 * math.pi)))], axis=-1)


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


def _rotation(R: ArrayLike, name: str) -> Array:
    """Validated rotation matrix, projected onto SO(3) (removes the <= 1e-6 input error)."""
    try:
        a = np.array(R, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3x3 rotation matrix, got {R!r}") from None
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3x3 rotation matrix")
    if so3.orthonormality_error(a) > _ROT_TOL or abs(np.linalg.det(a) - 1.0) > _ROT_TOL:
        raise ValueError(f"{name} is not a rotation (orthonormal with det 1, tolerance {_ROT_TOL:g})")
    return Rotation.from_matrix(a).as_matrix()


# --- the reference generator ---------------------------------------------------------------------


class SmoothReference:
    """Setpoint steps -> C^3 pose references within :class:`ReferenceLimits` (see module docstring)."""

    def __init__(self, limits: ReferenceLimits, t: float, x: ArrayLike, R_wb: ArrayLike):
        if not isinstance(limits, ReferenceLimits):
            raise TypeError("limits must be a ReferenceLimits")
        self._limits = limits
        self._pos_design = _Design(limits.v_max_m_s, limits.a_max_m_s2, limits.j_max_m_s3, True)
        # attitude on a straight path in exponential coordinates (w' = phi'') / on a curved one
        self._att_design_line = _Design(limits.w_max_rad_s, limits.wdot_max_rad_s2,
                                        _ATT_JERK_FACTOR * limits.wdot_max_rad_s2**2 / limits.w_max_rad_s, True)
        self._att_design = dataclasses.replace(self._att_design_line, check_acc=False,
                                               wdot=limits.wdot_max_rad_s2)
        self.reset(t, x, R_wb)

    # state: position x_T + v_ff tau + a_ff tau^2/2 + pos(tau); attitude q_c * exp(att(tau)),
    # tau = t - t0.

    def reset(self, t: float, x: ArrayLike, R_wb: ArrayLike) -> None:
        """Jump: at rest at pose (x, R_wb) from time t."""
        t = _time(t)
        x = _vec3(x, "x")
        R = _rotation(R_wb, "R_wb")
        self._t0 = t
        self._x_tgt, self._R_tgt = x, R
        self._v_ff, self._a_ff = np.zeros(3), np.zeros(3)
        self._pos = _Plan.rest(np.zeros(3))
        self._q_c = so3.rot_to_quat(R)
        self._att = _Plan.rest(np.zeros(3))

    def set_target(self, t: float, x_target: ArrayLike, R_target: ArrayLike,
                   v_ff: ArrayLike | None = None, a_ff: ArrayLike | None = None) -> None:
        """Replan from the reference's state at t (clamped to the current plan's start) to the target
        at rest (moving with v_ff, a_ff if given). Invalid input raises ValueError and changes
        nothing."""
        t = _time(t)
        x1 = _vec3(x_target, "x_target")
        R1 = _rotation(R_target, "R_target")
        vff = np.zeros(3) if v_ff is None else _vec3(v_ff, "v_ff")
        aff = np.zeros(3) if a_ff is None else _vec3(a_ff, "a_ff")
        t = max(t, self._t0)
        pos_state = self._pos_state(t)
        q_now, w, wd, wdd = self._att_state(t)

        rel = pos_state - np.stack([x1, vff, aff, np.zeros(3)])
        pos_choice = _plan(rel, np.zeros(3), self._pos_design)

        q1 = so3.rot_to_quat(R1)
        phi_t = Rotation.from_quat(so3.to_scipy(_qmul(np.array([q_now[0], *(-q_now[1:])]), q1))).as_rotvec()
        att_state = np.stack([np.zeros(3), w, wd, wdd + 0.5 * np.cross(w, wd)])
        # On a straight path through phi = 0, w' = phi'' exactly: check it as a polynomial.
        sv = np.linalg.svd(np.vstack([phi_t, att_state[1:]]), compute_uv=False)
        design = self._att_design_line if sv[1] <= 1e-12 * sv[0] else self._att_design
        att_choice = _plan(att_state, phi_t, design)
        th = float(np.linalg.norm(phi_t))
        if th > math.pi / 2.0 and np.any(att_state[1:]):  # moving: also try the other way round
            alt = _plan(att_state, phi_t * (1.0 - 2.0 * math.pi / th), design)
            att_choice = _better(att_choice, alt)

        # commit (nothing above mutates self)
        self._t0 = t
        self._x_tgt, self._R_tgt, self._v_ff, self._a_ff = x1, R1, vff, aff
        self._pos = pos_choice.plan
        self._q_c = q_now
        self._att = att_choice.plan

    def _tau(self, t: float) -> float:
        return max(_time(t) - self._t0, 0.0)

    def _pos_state(self, t: float) -> Array:
        tau = self._tau(t)
        d = self._pos.eval1(tau)
        d[0] += self._x_tgt + self._v_ff * tau + 0.5 * self._a_ff * tau * tau
        d[1] += self._v_ff + self._a_ff * tau
        d[2] += self._a_ff
        return d

    def _att_state(self, t: float) -> tuple[Array, Array, Array, Array]:
        d = self._att.eval1(self._tau(t))
        w, wd, wdd = _body_rates_one(d[0], d[1], d[2], d[3])
        phi = d[0].tolist()
        th = math.sqrt(_dot(phi, phi))
        k = math.sin(th / 2.0) / th if th > 1e-4 else 0.5 - th * th / 48.0  # sin(th/2)/th
        e = (math.cos(th / 2.0), k * phi[0], k * phi[1], k * phi[2])
        cw, cx, cy, cz = self._q_c.tolist()
        q = np.array([cw * e[0] - cx * e[1] - cy * e[2] - cz * e[3],
                      cw * e[1] + cx * e[0] + cy * e[3] - cz * e[2],
                      cw * e[2] - cx * e[3] + cy * e[0] + cz * e[1],
                      cw * e[3] + cx * e[2] - cy * e[1] + cz * e[0]])
        return q / math.sqrt(float(q @ q)), np.array(w), np.array(wd), np.array(wdd)

    def sample(self, t: float) -> Array:
        """(19,) reference: x_d, v_d, a_d (world); q_d (w, x, y, z); w_d, w_d' (desired body frame)."""
        p = self._pos_state(t)
        q, w, wd, _ = self._att_state(t)
        out = np.empty(REF_SIZE)
        out[0:9] = p[0:3].ravel()
        out[9:13] = q
        out[13:16] = w
        out[16:19] = wd
        return out

    def jerk(self, t: float) -> Array:
        """(3,) position jerk (world)."""
        return self._pos_state(t)[3].copy()

    def settled(self, t: float) -> bool:
        """True once both the position and the attitude plan have finished."""
        return self._tau(t) >= max(self._pos.duration, self._att.duration)

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_target, R_target) of the last set_target / reset (R projected onto SO(3)); with
        feed-forward, x_target is the target's position at the time of set_target."""
        return self._x_tgt.copy(), self._R_tgt.copy()
