"""The plant and the controller in one process, in one JIT loop (the fast path of scenarios).

Same kernels as the separate processes use: control_step at the control period, then
advance() of the plant with the torques held (zero-order hold). Order per period k:
  u_k = controller(y(t_k), ref(t_k));  y(t_{k+1}) = plant(y(t_k), u_k, t_k .. t_{k+1}).
"""

from __future__ import annotations

from autopilot.controller import control_step
from plant.integrator import advance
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
