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
