"""Fixed-step RK4 on the plant state, kept on SO(3) by normalising the four quaternions per step.

The step h is a parameter (PlantConfig.step_s, default 0.5 ms: docs/model.md "Numerics"). The
inputs are held (zero-order hold) over each step, as the autopilot's commands are.
"""

from __future__ import annotations

import math

import numpy as np

from plant.dynamics import PlantKernel, derivative_w, kernel_type
from plant.wind import wind_velocity_w
from tricopter_common.jit import kernel
from tricopter_common.layout import N_STATE, Y_QUATS
from tricopter_common.params import ParameterError

_P = {"P": kernel_type}


@kernel("(f8[::1],)")
def normalize_quaternions(y):
    for o in Y_QUATS:
        n = math.sqrt(y[o] ** 2 + y[o + 1] ** 2 + y[o + 2] ** 2 + y[o + 3] ** 2)
        for a in range(4):
            y[o + a] /= n


@kernel("(f8[::1], f8[::1], P, f8, f8[:, ::1], V3, V3)", types=_P)
def rk4_step_w(y, u, P: PlantKernel, h, work, wind0, wind1):
    """One classical RK4 step of size h in place on y; work is a (5, N_STATE) scratch array.

    The wind velocity is given at the step's ends and interpolated linearly for the midpoint
    stages: its gusts reach 20 rad/s, so at h = 0.5 ms the interpolation error is ~1e-5 of the
    gust amplitude, and the wind costs one evaluation per step instead of four. The four stages
    share one call of the derivative: LLVM inlines (and compiles) it once instead of four times,
    a third of the plant's compile time; the arithmetic is the same, bit for bit.
    """
    n = y.shape[0]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    yt = work[4]
    wm = (0.5 * (wind0[0] + wind1[0]), 0.5 * (wind0[1] + wind1[1]), 0.5 * (wind0[2] + wind1[2]))
    for s in range(4):
        if s == 0:
            src, wind = y, wind0
        else:  # y + c k_s with c = h/2, h/2, h
            src, wind = yt, (wind1 if s == 3 else wm)
            c = h if s == 3 else 0.5 * h
            k = work[s - 1]
            for j in range(n):
                yt[j] = y[j] + c * k[j]
        derivative_w(src, u, P, wind, work[s])
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    normalize_quaternions(y)


@kernel("(f8, f8[::1], f8[::1], P, f8, f8[:, ::1])", types=_P, lazy=True)
def rk4_step(t, y, u, P: PlantKernel, h, work):
    """One RK4 step from time t (wind evaluated at t and t + h)."""
    rk4_step_w(y, u, P, h, work, wind_velocity_w(t, P.wind), wind_velocity_w(t + h, P.wind))


@kernel("(f8, f8[::1], f8[::1], P, f8, i8, f8[:, ::1])", types=_P, entry=True)
def advance(t0, y, u, P: PlantKernel, h, n_steps, work):
    """n_steps RK4 steps from t0 in place; returns the new time t0 + n_steps h."""
    w0 = wind_velocity_w(t0, P.wind)
    for k in range(n_steps):
        w1 = wind_velocity_w(t0 + (k + 1) * h, P.wind)
        rk4_step_w(y, u, P, h, work, w0, w1)
        w0 = w1
    return t0 + n_steps * h


def steps_per_period(rate_hz: float, step_s: float) -> int:
    """RK4 steps per control period; raises ParameterError unless the period is a whole number."""
    ratio = 1.0 / rate_hz / step_s
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * ratio:
        raise ParameterError(f"step_s: the control period {1.0 / rate_hz:g} s must be a whole number of plant steps")
    return steps


def new_work() -> np.ndarray:
    return np.zeros((5, N_STATE))


@kernel("(f8, f8[:, ::1], f8[:, ::1], P, f8, i8, f8[:, ::1])", types=_P, entry=True)
def advance_fleet(t0, Y, U, P: PlantKernel, h, n_steps, work):
    """:func:`advance` for every vehicle of a fleet (row i of Y with row i of U), one call per
    period: a call from Python costs ~10-25 us, mostly unpacking P, paid once instead of N times.
    Each row steps exactly as advance() steps it alone (vehicle 0 of a fleet is bit-identical to a
    vehicle flying alone). Returns t0 + n_steps h."""
    for i in range(Y.shape[0]):
        advance(t0, Y[i], U[i], P, h, n_steps, work)
    return t0 + n_steps * h
