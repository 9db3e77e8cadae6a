"""Building and reading the plant state vector y from physical quantities.

The layout of y (which float is what) is :mod:`tricopter_common.layout`, the one definition the
plant, the autopilot and the bridge share; this module only converts to and from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tricopter_common import so3
from tricopter_common.layout import N_STATE, N_VA, STATE, va_q, va_w


def make_state(x: ArrayLike = (0.0, 0.0, 0.0), R_wb: ArrayLike | None = None, v: ArrayLike = (0.0, 0.0, 0.0),
               omega_b: ArrayLike = (0.0, 0.0, 0.0), R_bi: Sequence[ArrayLike] | None = None,
               omega_m: Sequence[ArrayLike] | None = None) -> NDArray[np.float64]:
    """Build y from physical quantities; R_bi and omega_m are length-3 sequences (one per VA)."""
    y = np.zeros(N_STATE)
    y[STATE.X] = x
    y[STATE.Q] = so3.rot_to_quat(np.eye(3) if R_wb is None else R_wb)
    y[STATE.V] = v
    y[STATE.W] = omega_b
    for i in range(N_VA):
        y[va_q(i)] = so3.rot_to_quat(np.eye(3) if R_bi is None else R_bi[i])
        y[va_w(i)] = (0.0, 0.0, 0.0) if omega_m is None else omega_m[i]
    return y


def paper_initial_state() -> NDArray[np.float64]:
    """Section V: x(0) = [-1; -1; 0], Q(0) = Q_r(0, 179 deg, 0), Q_i(0) = I, all rates zero."""
    return make_state(x=(-1.0, -1.0, 0.0), R_wb=so3.q_r(0.0, math.radians(179.0), 0.0))


def unpack(y: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Physical quantities of a state (or a stack of states, (..., 34))."""
    y = np.asarray(y, dtype=float)
    return {
        "x": y[..., STATE.X], "R_wb": so3.quat_to_rot(y[..., STATE.Q]), "v": y[..., STATE.V],
        "omega_b": y[..., STATE.W],
        "R_bi": np.stack([so3.quat_to_rot(y[..., va_q(i)]) for i in range(N_VA)], axis=-3),
        "omega_m": np.stack([y[..., va_w(i)] for i in range(N_VA)], axis=-2),
    }
