"""The plant and the controller in one process, in one JIT loop (the fast path of scenarios), on
the truth (run_periods) or on the sensors through the estimator (run_sensed_periods).

Same kernels as the separate processes use: control_step at the control period, then
advance() of the plant with the torques held (zero-order hold). Order per period k:
  u_k = controller(y(t_k), ref(t_k));  y(t_{k+1}) = plant(y(t_k), u_k, t_k .. t_{k+1}).
"""

from __future__ import annotations

from autopilot.controller import control_step
from autopilot.estimator import C_IN_A_ROW, estimate
from plant.integrator import advance
from plant.sensor_models import M_BA, M_BG, sense
from tricopter_common.jit import kernel


@kernel(lazy=True)  # typed at its first call, after the plant and autopilot kernels are loaded
def run_periods(y, t0, refs, k0, n, C, mem, dt, P, h, steps, work, u, aux, log_y, log_u, log_aux):
    """Run n control periods starting at index k0 (time t0 + k0 dt), logging every period."""
    for k in range(k0, k0 + n):
        t = t0 + k * dt
        log_y[k, :] = y
        control_step(y, refs[k], C, mem, dt, u, aux)
        log_u[k, :] = u
        log_aux[k, :] = aux
        advance(t, y, u, P, h, steps, work)


@kernel(lazy=True)  # typed at its first call, after the plant, sensor, estimator and autopilot kernels are loaded
def run_sensed_periods(y, refs, k0, n, C, cmem, dt, P, h, steps, work, u, aux, S, smem, Z, rd, E, ext, x, Pe, hx, hP,
                       himu, hk, cnt, va_mem, F, tmp, H, PHt, K, Sm, y_hat, y_ctl, log_y, log_y_hat, log_x,
                       log_p_diag, log_P, log_u, log_rd, log_bias, log_aux, log_in_a_row, outdoor):
    """n control periods from index k0 flown on sensors (the order of sitl/sensed_loop.py):
    readings r_k of y(t_k), the estimate from r_k and the last period's torques, u_k from the
    estimate (0 until it is valid), y(t_{k+1}) = plant(y(t_k), u_k); logging every period (the
    estimate's rows NaN until valid, the covariance every 1000th period). outdoor: the estimator's
    and the sensors' variant (None indoors, True with GNSS: autopilot/estimator.estimate)."""
    for k in range(k0, k0 + n):
        log_y[k, :] = y
        for a in range(3):
            log_bias[k, a] = smem[M_BG + a]
            log_bias[k, 3 + a] = smem[M_BA + a]
        sense(y, k, S, smem, Z[k], rd, outdoor)
        log_rd[k, :] = rd
        ok = estimate(rd, ext, u, k, E, x, Pe, hx, hP, himu, hk, cnt, va_mem, F, tmp, H, PHt, K, Sm, y_hat, outdoor)
        log_in_a_row[k] = cnt[C_IN_A_ROW]
        if ok:
            log_y_hat[k, :] = y_hat
            log_x[k, :] = x
            for a in range(Pe.shape[0]):
                log_p_diag[k, a] = Pe[a, a]
            if k % 1000 == 0:
                log_P[k, :, :] = Pe
            y_ctl[:] = y_hat  # (the controller may not change the estimate)
            control_step(y_ctl, refs[k], C, cmem, dt, u, aux)
            log_aux[k, :] = aux
        else:
            u[:] = 0.0
        log_u[k, :] = u
        advance(k * dt, y, u, P, h, steps, work)
