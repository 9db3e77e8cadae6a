"""Fixed-step RK4 on the plant state, kept on SO(3) by normalising the four quaternions per step.

The step h is a parameter (PlantConfig.step_s, default 0.5 ms: docs/model.md "Numerics"). The
inputs are held (zero-order hold) over each step, as the autopilot's commands are.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant.dynamics import PlantKernel, derivative_w
from plant.wind import wind_velocity_w


@njit(cache=True, nogil=True)
def normalize_quaternions(y):
    for o in (3, 13, 20, 27):
        n = math.sqrt(y[o] ** 2 + y[o + 1] ** 2 + y[o + 2] ** 2 + y[o + 3] ** 2)
        for a in range(4):
            y[o + a] /= n


@njit(cache=True, nogil=True)
def rk4_step_w(y, u, P: PlantKernel, h, work, wind0, wind1):
    """One classical RK4 step of size h in place on y; work is a (5, 34) scratch array.

    The wind velocity is given at the step's ends and interpolated linearly for the midpoint
    stages: its gusts reach 20 rad/s, so at h = 0.5 ms the interpolation error is ~1e-5 of the
    gust amplitude, and the wind costs one evaluation per step instead of four.
    """
    n = y.shape[0]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    yt = work[4]
    wm = (0.5 * (wind0[0] + wind1[0]), 0.5 * (wind0[1] + wind1[1]), 0.5 * (wind0[2] + wind1[2]))
    derivative_w(y, u, P, wind0, k1)
    for j in range(n):
        yt[j] = y[j] + 0.5 * h * k1[j]
    derivative_w(yt, u, P, wm, k2)
    for j in range(n):
        yt[j] = y[j] + 0.5 * h * k2[j]
    derivative_w(yt, u, P, wm, k3)
    for j in range(n):
        yt[j] = y[j] + h * k3[j]
    derivative_w(yt, u, P, wind1, k4)
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    normalize_quaternions(y)


@njit(cache=True, nogil=True)
def rk4_step(t, y, u, P: PlantKernel, h, work):
    """One RK4 step from time t (wind evaluated at t and t + h)."""
    rk4_step_w(y, u, P, h, work, wind_velocity_w(t, P.wind), wind_velocity_w(t + h, P.wind))


@njit(cache=True, nogil=True)
def advance(t0, y, u, P: PlantKernel, h, n_steps, work):
    """n_steps RK4 steps from t0 in place; returns the new time t0 + n_steps h."""
    w0 = wind_velocity_w(t0, P.wind)
    for k in range(n_steps):
        w1 = wind_velocity_w(t0 + (k + 1) * h, P.wind)
        rk4_step_w(y, u, P, h, work, w0, w1)
        w0 = w1
    return t0 + n_steps * h


def new_work() -> np.ndarray:
    return np.zeros((5, 34))
