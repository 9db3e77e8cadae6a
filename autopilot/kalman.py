"""The Kalman filter's measurement update, generic: any state size, any measurement size, no
rotations (autopilot/estimator.py injects the correction into its nominal state).

Loops, no LAPACK: a measurement has at most 6 rows, and numpy.linalg tripled the estimator's
first compile. It calls no other kernel (no tricopter_common.vec3), so a first start's
autopilot compiles it while the plant compiles vec3 (docs/sitl.md "Cold start").
"""

from __future__ import annotations

import math

import numpy as np

from tricopter_common.jit import kernel

_M = "f8[:, ::1]"


@kernel(f"({_M}, {_M}, f8[::1], f8[::1], i8, f8, {_M}, {_M}, {_M}, f8[::1])")
# C901: a compiled kernel, kept whole: its branches are the method, and splitting it would add only calls
def update(P, H, res, rvar, m, gate, PHt, S, K, dx):  # noqa: C901
    """The EKF update of covariance P (n x n, n = P.shape[0]) with the first m rows of innovation
    res, Jacobian H (rows >= m, n columns) and white noise variances rvar: returns the
    innovation's chi-square (res^T S^-1 res, S = H P H^T + diag(rvar)) and, unless it exceeds
    ``gate`` (or is NaN, or S is not positive: inf), updates P (symmetrised) and writes the correction
    dx = K res (n). PHt, K (n, >= m), S (>= m, >= m): scratch."""
    n = P.shape[0]
    for i in range(n):
        for j in range(m):
            s = 0.0
            for a in range(n):
                s += P[i, a] * H[j, a]
            PHt[i, j] = s
    for i in range(m):
        for j in range(m):
            s = 0.0
            for a in range(n):
                s += H[i, a] * PHt[a, j]
            S[i, j] = s
        S[i, i] += rvar[i]
    # S = L L^T in place (the lower triangle)
    for j in range(m):
        d = S[j, j]
        for a in range(j):
            d -= S[j, a] * S[j, a]
        if d <= 0.0:
            return math.inf  # not positive: the update would be garbage
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for a in range(j):
                s -= S[i, a] * S[j, a]
            S[i, j] = s / d
    u = np.empty(m)  # L u = res: chi2 = |u|^2
    chi2 = 0.0
    for i in range(m):
        s = res[i]
        for a in range(i):
            s -= S[i, a] * u[a]
        u[i] = s / S[i, i]
        chi2 += u[i] * u[i]
    if not chi2 <= gate:  # (NaN too: a NaN innovation must not reach P)
        return chi2
    # K = PHt S^-1: each row k solves S k^T = PHt[row]^T (two triangular solves)
    for r in range(n):
        for i in range(m):
            s = PHt[r, i]
            for a in range(i):
                s -= S[i, a] * K[r, a]
            K[r, i] = s / S[i, i]
        for i in range(m - 1, -1, -1):
            s = K[r, i]
            for a in range(i + 1, m):
                s -= S[a, i] * K[r, a]
            K[r, i] = s / S[i, i]
    # P <- P - K (P H^T)^T, symmetrised; dx = K res
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for a in range(m):
                s += K[i, a] * PHt[j, a]
            s2 = 0.0
            for a in range(m):
                s2 += K[j, a] * PHt[i, a]
            v = 0.5 * (P[i, j] - s + P[j, i] - s2)
            P[i, j] = v
            P[j, i] = v
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += K[i, a] * res[a]
        dx[i] = s
    return chi2
