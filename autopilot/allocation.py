"""Thrust allocation (8) with the Moore-Penrose pseudoinverse, and the VA commands (11)-(12).

    A = [I, I, I; b_T I + S(A_1), b_T I + S(A_2), b_T I + S(A_3)],  A_i = Q_i ^m p + ^b p_i
    [F_1; F_2; F_3]_d = A^# w,  A^# = A^T (A A^T)^-1

where w = [Q^T (m_b v_r' - g_S); w_r' - H] is the base wrench asked of the thrusts.
"""

from __future__ import annotations

import math

import numpy as np

from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel

# A desired thrust below this [N] has no direction: keep the VA where it points (eq. (12) needs
# ||F|| != 0; the paper relies on gravity for that).
F_MIN_N = 1e-9


@kernel("(V3, V3, V3, f8, V3, V3)")
def allocate(A1, A2, A3, b_T, w_top, w_bot):
    """(8): the minimum-norm thrusts (F_1, F_2, F_3) (base frame) with A F = w."""
    K = np.empty((6, 6))
    z = np.empty(6)
    # A A^T = [3 I, sum B_i^T; sum B_i, sum B_i B_i^T], B_i = b_T I + S(A_i)
    SB = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    SBB = SB
    for Ai in (A1, A2, A3):
        B = v3.madd(((b_T, 0.0, 0.0), (0.0, b_T, 0.0), (0.0, 0.0, b_T)), v3.hat(Ai))
        SB = v3.madd(SB, B)
        SBB = v3.madd(SBB, v3.mm(B, v3.transpose(B)))
    for a in range(3):
        z[a] = w_top[a]
        z[3 + a] = w_bot[a]
        for b in range(3):
            K[a, b] = 3.0 if a == b else 0.0
            K[a, 3 + b] = SB[b][a]
            K[3 + a, b] = SB[a][b]
            K[3 + a, 3 + b] = SBB[a][b]
    v3.chol_solve6(K, z)
    zt = (z[0], z[1], z[2])
    zb = (z[3], z[4], z[5])
    # F_i = z_top + B_i^T z_bot, B_i^T z = b_T z - A_i x z
    F1 = v3.add(zt, v3.sub(v3.scale(b_T, zb), v3.cross(A1, zb)))
    F2 = v3.add(zt, v3.sub(v3.scale(b_T, zb), v3.cross(A2, zb)))
    F3 = v3.add(zt, v3.sub(v3.scale(b_T, zb), v3.cross(A3, zb)))
    return F1, F2, F3


@kernel("(V3, f8, f8, V3)")
def va_command(F, b_F, spin_sign, q_fallback):
    """(11)-(12): pointing q_i,d = F/||F|| and spin w_i,d = sign sqrt(||F|| / b_F)."""
    n = v3.norm(F)
    if n < F_MIN_N:
        return q_fallback, 0.0
    return v3.scale(1.0 / n, F), spin_sign * math.sqrt(n / b_F)


def allocation_matrix(A_i: np.ndarray, b_T: float) -> np.ndarray:
    """A of (8) as a dense 6x9 array (numpy; for tests and docs). A_i: (3, 3), one row per VA."""
    from tricopter_common.so3 import hat

    A = np.zeros((6, 9))
    for i in range(3):
        A[0:3, 3 * i:3 * i + 3] = np.eye(3)
        A[3:6, 3 * i:3 * i + 3] = b_T * np.eye(3) + hat(A_i[i])
    return A


# --- the allocation with faulty actuators (docs/faults.md "Reallocation") -----------------------------
# Each VA's mode in the controller's memory (floats, as the rest of it): free, its gimbal jammed
# (the thrust only along the axis it points at, s q_i with s >= 0), or its rotor lost (no thrust).
VA_FREE, VA_JAMMED, VA_LOST = 0.0, 1.0, 2.0
# K's damping: a lost rotor leaves the two others' map rank 5 (det [I, I; B_j, B_k] = det S(A_k -
# A_j) = 0). The damping then only drops the wrench component that no thrust can make: F = C^T z
# with C^T n = 0 along K's null vector n, however large z's component along n.
K_DAMP = 1e-6


@kernel("(f8[:, ::1], V3, f8, V3, f8)")
def _add_block(K, Ai, b_T, qi, mode):
    """K += C_i C_i^T for VA i: C_i = [I; B_i] (free), [q_i; B_i q_i] (jammed), nothing (lost)."""
    if mode == VA_LOST:
        return
    B = v3.madd(((b_T, 0.0, 0.0), (0.0, b_T, 0.0), (0.0, 0.0, b_T)), v3.hat(Ai))
    if mode == VA_JAMMED:
        c = qi + v3.mv(B, qi)
        for a in range(6):
            for b in range(6):
                K[a, b] += c[a] * c[b]
        return
    BBt = v3.mm(B, v3.transpose(B))
    for a in range(3):
        K[a, a] += 1.0
        for b in range(3):
            K[a, 3 + b] += B[b][a]
            K[3 + a, b] += B[a][b]
            K[3 + a, 3 + b] += BBt[a][b]


@kernel("(V3, f8, V3, f8, V3, V3)")
def _thrust_of(Ai, b_T, qi, mode, zt, zb):
    """F_i = C_i^T z: z_top + B_i^T z_bot (free), s q_i with s = q_i . z_top + (B_i q_i) . z_bot
    (jammed; s < 0 is returned as is, for the caller to drop), 0 (lost)."""
    if mode == VA_LOST:
        return (0.0, 0.0, 0.0)
    if mode == VA_JAMMED:
        Bq = v3.add(v3.scale(b_T, qi), v3.cross(Ai, qi))
        return v3.scale(v3.dot(qi, zt) + v3.dot(Bq, zb), qi)
    return v3.add(zt, v3.sub(v3.scale(b_T, zb), v3.cross(Ai, zb)))


@kernel("(V3, V3, V3, f8, V3, V3, V3, V3, V3, f8, f8, f8)")
def _solve_faulty(A1, A2, A3, b_T, w_top, w_bot, q1, q2, q3, m1, m2, m3):
    K = np.zeros((6, 6))
    _add_block(K, A1, b_T, q1, m1)
    _add_block(K, A2, b_T, q2, m2)
    _add_block(K, A3, b_T, q3, m3)
    z = np.empty(6)
    for a in range(6):
        K[a, a] += K_DAMP
        z[a] = w_top[a] if a < 3 else w_bot[a - 3]
    v3.chol_solve6(K, z)
    zt = (z[0], z[1], z[2])
    zb = (z[3], z[4], z[5])
    return (_thrust_of(A1, b_T, q1, m1, zt, zb), _thrust_of(A2, b_T, q2, m2, zt, zb),
            _thrust_of(A3, b_T, q3, m3, zt, zb))


@kernel("(V3, V3, V3, f8, V3, V3, V3, V3, V3, f8, f8, f8)")
def allocate_faulty(A1, A2, A3, b_T, w_top, w_bot, q1, q2, q3, m1, m2, m3):
    """(8) on the actuators left: the least-squares, minimum-norm thrusts with A_f F = w, where a
    jammed VA i (mode VA_JAMMED) contributes only s q_i along its axis q_i (base frame) and a lost
    rotor (VA_LOST) nothing. A jammed rotor asked for a pull (s < 0) is dropped and the rest solved
    again. With every VA free this is :func:`allocate` (to K_DAMP)."""
    F1, F2, F3 = _solve_faulty(A1, A2, A3, b_T, w_top, w_bot, q1, q2, q3, m1, m2, m3)
    n1 = VA_LOST if m1 == VA_JAMMED and v3.dot(F1, q1) < 0.0 else m1
    n2 = VA_LOST if m2 == VA_JAMMED and v3.dot(F2, q2) < 0.0 else m2
    n3 = VA_LOST if m3 == VA_JAMMED and v3.dot(F3, q3) < 0.0 else m3
    if n1 != m1 or n2 != m2 or n3 != m3:
        F1, F2, F3 = _solve_faulty(A1, A2, A3, b_T, w_top, w_bot, q1, q2, q3, n1, n2, n3)
    return F1, F2, F3
