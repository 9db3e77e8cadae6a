"""Allocation-free 3-vector, 3x3-matrix and quaternion kernels for the JIT-compiled hot paths.

Vectors are 3-tuples, matrices are 3-tuples of row 3-tuples, quaternions are (w, x, y, z)
4-tuples. Numba keeps tuples in registers, so the plant derivative and the 1 kHz controllers
allocate nothing per call. These are kernels (tricopter_common/jit.py) that only other kernels
call. The numpy-level equivalents for everything outside the hot path live in
:mod:`tricopter_common.so3`.
"""

from __future__ import annotations

import math

from tricopter_common.gimbal_mount import GIMBAL_AZ_RAD, GIMBAL_EL_RAD, GIMBAL_MOUNT_Q, OUTER_AXIS  # noqa: F401
from tricopter_common.jit import kernel


@kernel("(V3, V3)")
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@kernel("(V3, V3)")
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel("(f8, V3)")
def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@kernel("(V3, V3)")
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel("(V3, V3)")
def cross(a, b):
    """a x b, i.e. S(a) b with S of eq. (A3)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel("(V3,)")
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel("(M3, V3)")
def mv(m, a):
    """M a."""
    return (dot(m[0], a), dot(m[1], a), dot(m[2], a))


@kernel("(M3, V3)")
def mtv(m, a):
    """M^T a."""
    return (
        m[0][0] * a[0] + m[1][0] * a[1] + m[2][0] * a[2],
        m[0][1] * a[0] + m[1][1] * a[1] + m[2][1] * a[2],
        m[0][2] * a[0] + m[1][2] * a[1] + m[2][2] * a[2],
    )


@kernel("(M3, i8)")
def col(m, j):
    return (m[0][j], m[1][j], m[2][j])


@kernel("(M3,)")
def transpose(m):
    return (col(m, 0), col(m, 1), col(m, 2))


@kernel("(M3, M3)")
def mm(a, b):
    """A B."""
    bt = transpose(b)
    return (
        (dot(a[0], bt[0]), dot(a[0], bt[1]), dot(a[0], bt[2])),
        (dot(a[1], bt[0]), dot(a[1], bt[1]), dot(a[1], bt[2])),
        (dot(a[2], bt[0]), dot(a[2], bt[1]), dot(a[2], bt[2])),
    )


@kernel("(M3, M3)")
def mtm(a, b):
    """A^T B."""
    return mm(transpose(a), b)


@kernel("(M3,)")
def trace(m):
    return m[0][0] + m[1][1] + m[2][2]


@kernel("(Q4,)")
def quat_to_rot(q):
    """Rotation matrix of a unit quaternion (w, x, y, z): active, R v = q v q*."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


@kernel("(Q4, Q4)")
def quat_mul(p, q):
    """Hamilton product p (x) q; R(p (x) q) = R(p) R(q)."""
    return (
        p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
        p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
        p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
        p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
    )


@kernel("(Q4, V3)")
def quat_rate_right(q, w):
    """dq/dt for dR/dt = R S(w) (w in the moving frame): 0.5 q (x) (0, w)."""
    return (
        0.5 * (-q[1] * w[0] - q[2] * w[1] - q[3] * w[2]),
        0.5 * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1]),
        0.5 * (q[0] * w[1] - q[1] * w[2] + q[3] * w[0]),
        0.5 * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0]),
    )


@kernel("(Q4, V3)")
def quat_rate_left(q, w):
    """dq/dt for dR/dt = S(w) R (w in the fixed frame): 0.5 (0, w) (x) q."""
    return (
        0.5 * (-w[0] * q[1] - w[1] * q[2] - w[2] * q[3]),
        0.5 * (w[0] * q[0] + w[1] * q[3] - w[2] * q[2]),
        0.5 * (-w[0] * q[3] + w[1] * q[0] + w[2] * q[1]),
        0.5 * (w[0] * q[2] - w[1] * q[1] + w[2] * q[0]),
    )


@kernel("(f8[:, ::1],)")
def m3(a):
    """3x3 array -> tuple matrix."""
    return ((a[0, 0], a[0, 1], a[0, 2]), (a[1, 0], a[1, 1], a[1, 2]), (a[2, 0], a[2, 1], a[2, 2]))


@kernel("(f8[::1], i8)")
def at3(a, o):
    """a[o:o + 3] of a 1-D array as a 3-tuple (a state or reference slice: plant/state.py)."""
    return (a[o], a[o + 1], a[o + 2])


@kernel("(f8[::1], i8)")
def at4(a, o):
    """a[o:o + 4] of a 1-D array as a 4-tuple (a quaternion)."""
    return (a[o], a[o + 1], a[o + 2], a[o + 3])


@kernel("(f8[:, ::1], i8)")
def row(a, i):
    """Row i of an (n, 3) array as a 3-tuple."""
    return (a[i, 0], a[i, 1], a[i, 2])


@kernel("(V3,)")
def hat(a):
    """S(a) of eq. (A3) as a tuple matrix."""
    return ((0.0, -a[2], a[1]), (a[2], 0.0, -a[0]), (-a[1], a[0], 0.0))


@kernel("(M3, M3)")
def madd(a, b):
    return (add(a[0], b[0]), add(a[1], b[1]), add(a[2], b[2]))


@kernel("(M3, M3)")
def msub(a, b):
    return (sub(a[0], b[0]), sub(a[1], b[1]), sub(a[2], b[2]))


@kernel("(f8, M3)")
def mscale(s, a):
    return (scale(s, a[0]), scale(s, a[1]), scale(s, a[2]))


@kernel("(f8[:, ::1], f8[::1])")
def chol_solve6(K, b):
    """Solve K z = b in place (b <- z) for a 6x6 SPD K (K is overwritten by its Cholesky factor)."""
    n = 6
    for j in range(n):
        s = K[j, j]
        for k in range(j):
            s -= K[j, k] * K[j, k]
        ljj = math.sqrt(s)
        K[j, j] = ljj
        for i in range(j + 1, n):
            s = K[i, j]
            for k in range(j):
                s -= K[i, k] * K[j, k]
            K[i, j] = s / ljj
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= K[i, k] * b[k]
        b[i] = s / K[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= K[k, i] * b[k]
        b[i] = s / K[i, i]


# --- the VA as a gimbal (docs/model.md 2.8, tricopter_common/gimbal.py) ---------------------------

# the mount's constants: tricopter_common/gimbal_mount.py (no numba there, for the bridge)


@kernel("(M3,)")
def spin_phase(Ri):
    """(cos phi, sin phi) of a VA attitude Q_i = G_i R_z(phi): its spin phase relative to its
    gimbal frame G_i = M R_x(theta_1) R_y(theta_2), whose axes are y_G = q_i x a / |q_i x a| and
    x_G = y_G x q_i (q_i = Q_i e3, a = OUTER_AXIS = M e_x). At the gimbal lock (q_i = +-a) G_i is
    taken as Q_i itself."""
    q = (Ri[0][2], Ri[1][2], Ri[2][2])
    yg = cross(q, OUTER_AXIS)
    n = norm(yg)
    if n < 1e-9:
        return 1.0, 0.0
    yg = scale(1.0 / n, yg)
    xg = cross(yg, q)
    c0 = (Ri[0][0], Ri[1][0], Ri[2][0])
    return dot(xg, c0), dot(yg, c0)


@kernel("(f8, f8, V3)")
def to_gimbal(c, s, a):
    """R_z(phi) a: a vector of the VA frame I_i in its gimbal frame G_i (c, s: spin_phase)."""
    return (c * a[0] - s * a[1], s * a[0] + c * a[1], a[2])


@kernel("(f8, f8, V3)")
def from_gimbal(c, s, a):
    """R_z(phi)^T a: a vector of the gimbal frame G_i in the VA frame I_i (c, s: spin_phase)."""
    return (c * a[0] + s * a[1], -s * a[0] + c * a[1], a[2])
