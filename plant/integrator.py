"""Fixed-step RK4 on the plant state, kept on SO(3) by normalising the four quaternions per step.

The step h is a parameter (PlantConfig.step_s, default 0.5 ms: docs/model.md "Numerics"). The
inputs are held (zero-order hold) over each step, as the autopilot's commands are.
"""

from __future__ import annotations

import math

import numpy as np

from plant.dynamics import PlantKernel, derivative_w, kernel_type, saturate_va
from plant.wind import wind_velocity_w
from tricopter_common import vec3 as v3
from tricopter_common.jit import kernel
from tricopter_common.layout import N_STATE, Y_QUATS, Y_VA0, Y_VA_STRIDE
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
    """One classical RK4 step of size h in place on y, u in the VA frames I_i; work is new_work()'s
    scratch (rows 0-4).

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
    """One RK4 step from time t (wind evaluated at t and t + h); u in the VA frames I_i."""
    rk4_step_w(y, u, P, h, work, wind_velocity_w(t, P.wind), wind_velocity_w(t + h, P.wind))


@kernel("(f8[::1], f8[::1], P, f8[::1])", types=_P)
def gimbal_to_va(y, u_g, P: PlantKernel, u_va):
    """The VA torques u_g, about each gimbal frame's axes (the actuator command, docs/model.md
    2.8), limited there (the motors' limits, ActuatorLimits) and turned into the VA frames I_i of
    state y: u_va = R_z(phi_i)^T sat(u_g,i) with each VA's spin phase."""
    for i in range(3):
        o = Y_VA0 + Y_VA_STRIDE * i
        c, s = v3.spin_phase(v3.quat_to_rot(v3.at4(y, o)))
        a = v3.from_gimbal(c, s, saturate_va(i, u_g, y, P.lim_on, P.tau_gimbal, P.tau_spin, P.w_max))
        u_va[3 * i] = a[0]
        u_va[3 * i + 1] = a[1]
        u_va[3 * i + 2] = a[2]


@kernel("(f8, f8[::1], f8[::1], P, f8, i8, f8[:, ::1])", types=_P, entry=True)
def advance(t0, y, u, P: PlantKernel, h, n_steps, work):
    """n_steps RK4 steps from t0 in place, with the VA torques u (about the gimbal frames' axes)
    turned into the VA frames at t0 and held there, as the paper's u_i in I_i (zero-order hold);
    returns the new time t0 + n_steps h."""
    u_va = work[WORK_U]
    gimbal_to_va(y, u, P, u_va)
    w0 = wind_velocity_w(t0, P.wind)
    for k in range(n_steps):
        w1 = wind_velocity_w(t0 + (k + 1) * h, P.wind)
        rk4_step_w(y, u_va, P, h, work, w0, w1)
        w0 = w1
    return t0 + n_steps * h


def steps_per_period(rate_hz: float, step_s: float) -> int:
    """RK4 steps per control period; raises ParameterError unless the period is a whole number."""
    ratio = 1.0 / rate_hz / step_s
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * ratio:
        raise ParameterError(f"step_s: the control period {1.0 / rate_hz:g} s must be a whole number of plant steps")
    return steps


WORK_U = 5  # the row of the work array that holds the period's torques in the VA frames


def new_work() -> np.ndarray:
    """The integrator's scratch: RK4's stages (rows 0-4) and the period's VA-frame torques."""
    return np.zeros((WORK_U + 1, N_STATE))


@kernel("(f8, f8[:, ::1], f8[:, ::1], P, f8, i8, f8[:, ::1], f8[:, ::1])", types=_P, entry=True)
def advance_fleet(t0, Y, U, P: PlantKernel, h, n_steps, work, K):
    """:func:`advance` for every vehicle of a fleet (row i of Y with row i of U, its rotors'
    thrust fractions K[i] into P.rotor_k), one call per period: a call from Python costs ~10-25
    us, mostly unpacking P, paid once instead of N times. Each row steps exactly as advance()
    steps it alone (vehicle 0 of a fleet is bit-identical to a vehicle flying alone). Returns
    t0 + n_steps h."""
    for i in range(Y.shape[0]):
        for a in range(3):
            P.rotor_k[a] = K[i, a]
        advance(t0, Y[i], U[i], P, h, n_steps, work)
    return t0 + n_steps * h
