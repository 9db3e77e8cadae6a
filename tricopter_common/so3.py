"""SO(3) and S^2 math at numpy level (paper frames: world z up, Q maps base to world).

Quaternions are (w, x, y, z) everywhere in this project; :func:`to_scipy` / :func:`from_scipy` are
the one wrapper for scipy's (x, y, z, w) order. The hot-path tuple kernels are in
:mod:`tricopter_common.vec3`; these are for set-up, tests, logs and metrics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def hat(r: ArrayLike) -> Array:
    """S(r) of eq. (A3): hat(r) @ b == cross(r, b)."""
    r = np.asarray(r, dtype=float)
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def vee(m: ArrayLike) -> Array:
    """S^{-1} of eq. (A3); the skew part of m is used."""
    m = np.asarray(m, dtype=float)
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


def rot_x(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def q_r(g1: float, g2: float, g3: float) -> Array:
    """Q_r(g1, g2, g3) of eq. (A4), exactly as printed.

    Each printed factor is the transpose of the usual active rotation (the matrix is passive), so
    Q_r(0, g, 0) = R_y(-g). See docs/model.md, "Q_r is passive".
    """
    return rot_x(g1).T @ rot_y(g2).T @ rot_z(g3).T


def psi(q_d: ArrayLike, q: ArrayLike) -> Array | float:
    """Attitude error Psi(Q, Q_d) = 2 - sqrt(1 + tr(Q_d^T Q)) of eq. (A1); broadcasts over (..., 3, 3)."""
    q_d = np.asarray(q_d, dtype=float)
    q = np.asarray(q, dtype=float)
    tr = np.einsum("...ij,...ij->...", q_d, q)  # tr(Q_d^T Q)
    return 2.0 - np.sqrt(np.maximum(1.0 + tr, 0.0))


def quat_to_rot(q: ArrayLike) -> Array:
    """Rotation matrix (..., 3, 3) of unit quaternions (..., 4) in (w, x, y, z) order."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def to_scipy(q_wxyz: ArrayLike) -> Array:
    """(w, x, y, z) -> scipy's (x, y, z, w)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def from_scipy(q_xyzw: ArrayLike) -> Array:
    """scipy's (x, y, z, w) -> (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def rot_to_quat(r: ArrayLike) -> Array:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (..., 3, 3)."""
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs 0.3 s of every process's start

    q = from_scipy(Rotation.from_matrix(np.asarray(r, dtype=float)).as_quat())
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_normalize(q: ArrayLike) -> Array:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def expm_so3(w: ArrayLike) -> Array:
    """exp(S(w)) (Rodrigues)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(w, dtype=float)).as_matrix()


def orthonormality_error(r: ArrayLike) -> float:
    """max |R^T R - I| over a stack of matrices."""
    r = np.asarray(r, dtype=float)
    e = np.einsum("...ki,...kj->...ij", r, r) - np.eye(3)
    return float(np.max(np.abs(e)))
