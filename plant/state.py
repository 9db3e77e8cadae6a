"""Layout of the plant state vector y (34 floats) and numpy-level views of it.

    y[0:3]    x        base CM position, world I_R [m]
    y[3:7]    q_wb     base attitude Q (base -> world), quaternion (w, x, y, z)
    y[7:10]   v        base CM velocity, world [m/s]
    y[10:13]  omega_b  base angular velocity wrt I_R, in I_b [rad/s]
    VA i (i = 0, 1, 2), at o = 13 + 7 i:
    y[o:o+4]  q_bi     VA attitude Q_i (VA i -> base), quaternion
    y[o+4:o+7] omega_m absolute angular velocity of VA i wrt I_R, in I_i (spin included) [rad/s]
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tricopter_common import so3

N_STATE = 34
X, Q, V, W = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13)


def va_q(i: int) -> slice:
    return slice(13 + 7 * i, 17 + 7 * i)


def va_w(i: int) -> slice:
    return slice(17 + 7 * i, 20 + 7 * i)


QUAT_SLICES = (Q, va_q(0), va_q(1), va_q(2))


def make_state(x=(0.0, 0.0, 0.0), R_wb=None, v=(0.0, 0.0, 0.0), omega_b=(0.0, 0.0, 0.0),
               R_bi=None, omega_m=None) -> NDArray[np.float64]:
    """Build y from physical quantities; R_bi and omega_m are length-3 sequences (one per VA)."""
    y = np.zeros(N_STATE)
    y[X] = x
    y[Q] = so3.rot_to_quat(np.eye(3) if R_wb is None else R_wb)
    y[V] = v
    y[W] = omega_b
    for i in range(3):
        y[va_q(i)] = so3.rot_to_quat(np.eye(3) if R_bi is None else R_bi[i])
        y[va_w(i)] = (0.0, 0.0, 0.0) if omega_m is None else omega_m[i]
    return y


def unpack(y: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Physical quantities of a state (or a stack of states, (..., 34))."""
    y = np.asarray(y, dtype=float)
    return {
        "x": y[..., X], "R_wb": so3.quat_to_rot(y[..., Q]), "v": y[..., V], "omega_b": y[..., W],
        "R_bi": np.stack([so3.quat_to_rot(y[..., va_q(i)]) for i in range(3)], axis=-3),
        "omega_m": np.stack([y[..., va_w(i)] for i in range(3)], axis=-2),
    }
