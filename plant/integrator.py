"""Fixed-step RK4 on the plant state, kept on SO(3) by normalising the four quaternions per step.

The step h is a parameter (PlantConfig.step_s, default 0.5 ms: docs/model.md "Numerics"). The
inputs are held (zero-order hold) over each step, as the autopilot's commands are.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant.dynamics import PlantKernel, derivative


@njit(cache=True, nogil=True)
def normalize_quaternions(y):
    for o in (3, 13, 20, 27):
        n = math.sqrt(y[o] ** 2 + y[o + 1] ** 2 + y[o + 2] ** 2 + y[o + 3] ** 2)
        for a in range(4):
            y[o + a] /= n


@njit(cache=True, nogil=True)
def rk4_step(t, y, u, P: PlantKernel, h, work):
    """One classical RK4 step of size h in place on y; work is a (5, 34) scratch array."""
    n = y.shape[0]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    yt = work[4]
    derivative(t, y, u, P, k1)
    for j in range(n):
        yt[j] = y[j] + 0.5 * h * k1[j]
    derivative(t + 0.5 * h, yt, u, P, k2)
    for j in range(n):
        yt[j] = y[j] + 0.5 * h * k2[j]
    derivative(t + 0.5 * h, yt, u, P, k3)
    for j in range(n):
        yt[j] = y[j] + h * k3[j]
    derivative(t + h, yt, u, P, k4)
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    normalize_quaternions(y)


@njit(cache=True, nogil=True)
def advance(t0, y, u, P: PlantKernel, h, n_steps, work):
    """n_steps RK4 steps from t0 in place; returns the new time t0 + n_steps h."""
    for k in range(n_steps):
        rk4_step(t0 + k * h, y, u, P, h, work)
    return t0 + n_steps * h


def new_work() -> np.ndarray:
    return np.zeros((5, 34))
