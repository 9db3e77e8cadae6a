"""The closed loop in one process flown on sensors: plant -> sensor models -> estimator ->
controller, once per control period: one JIT loop (sitl/closed_loop.run_sensed_periods), or,
with ``faults``, a Python loop around the same kernels (the faults are Python).

Order per period k: readings r_k from y(t_k) (plant/sensor_models.py), estimate y^_k from r_k and
the torques of the last period (autopilot/estimator.py), u_k = controller(y^_k, ref_k), then
y(t_{k+1}) = plant(y(t_k), u_k). Until the estimator has its first vision sample the VAs get no
torque. ``faults`` changes the readings between the sensors and the estimator (vision dropped,
offset): the tests' seam for sensor faults.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from autopilot.config import ControllerGains
from autopilot.controller import AUX_SIZE, TricopterController
from autopilot.estimator import C_IN_A_ROW, E_SIZE, X_SIZE, Estimator
from plant.fleet import PlantSim
from plant.sensor_models import SensorModels
from tricopter_common.layout import N_READING, N_STATE
from tricopter_common.params import PlantConfig, VehicleParams
from tricopter_common.sensor_params import SensorSuite

Fault = Callable[[int, NDArray[np.float64]], None]  # (k, readings) -> None, changes readings in place


@dataclass
class SensedRun:
    t: NDArray[np.float64]  # (n,) s
    y: NDArray[np.float64]  # (n, N_STATE) the truth at t_k
    y_hat: NDArray[np.float64]  # (n, N_STATE) the estimate at t_k (NaN until valid)
    x_est: NDArray[np.float64]  # (n, X_SIZE) the filter's nominal state
    p_diag: NDArray[np.float64]  # (n, E_SIZE) its covariance's diagonal
    estimator_p: NDArray[np.float64]  # (n, E_SIZE, E_SIZE) its covariance, every 1000th period (others 0)
    u: NDArray[np.float64]  # (n, 9)
    readings: NDArray[np.float64]  # (n, N_READING) as the estimator got them
    bias_true: NDArray[np.float64]  # (n, 6) the IMU's gyro and accelerometer biases at t_k
    aux: NDArray[np.float64]  # (n, AUX_SIZE) the controller's diagnostics
    in_a_row: NDArray[np.float64]  # (n,) aiding samples rejected in a row after period k's update
    sensors: SensorModels
    estimator: Estimator
    diverged_at_s: float | None = None  # the run stopped there: the state stopped being finite


def fly_on_sensors(cfg: PlantConfig, model: VehicleParams, suite: SensorSuite, y0: NDArray[np.float64],
                   refs: NDArray[np.float64], rate_hz: float = 1000.0, delayed: bool = True,
                   faults: Fault | None = None, progress: bool = False,
                   gains: ControllerGains | None = None, jit_loop: bool = True) -> SensedRun:
    """Fly the references refs (n, 19), one per period, from the true state y0. Stops early
    (``diverged_at_s``, the arrays cut there) if the state stops being finite. The JIT loop
    unless ``faults`` are given or ``jit_loop`` is False (the same results: a test checks)."""
    TricopterController.warm_up()
    n = refs.shape[0]
    sim = PlantSim(cfg, y0, rate_hz)
    ctl = TricopterController(model, gains, rate_hz=rate_hz)
    sens = SensorModels(suite, rate_hz, cfg.vehicle.g)
    lim = cfg.limits.gimbal_torque_max_nm if cfg.limits.enabled else float("inf")
    est = Estimator(suite, rate_hz, model.g, model.J_p, delayed=delayed, torque_limit_nm=lim)
    Z = sens.normals(n)
    out = SensedRun(t=np.arange(n) / rate_hz, y=np.zeros((n, N_STATE)), y_hat=np.full((n, N_STATE), np.nan),
                    x_est=np.full((n, X_SIZE), np.nan), p_diag=np.full((n, E_SIZE), np.nan),
                    estimator_p=np.zeros((n, E_SIZE, E_SIZE)), u=np.zeros((n, 9)),
                    readings=np.zeros((n, N_READING)), bias_true=np.zeros((n, 6)), aux=np.zeros((n, AUX_SIZE)),
                    in_a_row=np.zeros(n),
                    sensors=sens, estimator=est)
    if faults is None and jit_loop:
        return _fly_jit(cfg, sim, ctl, sens, est, Z, refs, out, progress)
    u = np.zeros(9)
    bar = tqdm(total=n, unit="step", unit_scale=True, disable=not progress, desc="paper-fig2", mininterval=0.5)
    for k in range(n):
        out.y[k] = sim.y
        out.bias_true[k, 0:3], out.bias_true[k, 3:6] = sens.gyro_bias, sens.accel_bias  # the ones of period k
        rd = sens.read(sim.y, k, Z[k])
        if faults is not None:
            faults(k, rd)
        out.readings[k] = rd
        y_hat = est.update(rd, k, u)
        out.in_a_row[k] = est.cnt[C_IN_A_ROW]
        if y_hat is None:
            u = np.zeros(9)
        else:
            out.y_hat[k] = y_hat
            out.x_est[k] = est.x
            out.p_diag[k] = np.diag(est.P)
            if k % 1000 == 0:
                out.estimator_p[k] = est.P
            u = ctl.update(y_hat.copy(), refs[k]).copy()
            out.aux[k] = ctl.aux
        out.u[k] = u
        sim.step(u)
        if k % 1000 == 999:
            bar.update(1000)
        if not np.all(np.isfinite(sim.y)):
            out.diverged_at_s = (k + 1) / rate_hz
            for f in ("t", "y", "y_hat", "x_est", "p_diag", "estimator_p", "u", "readings", "bias_true", "aux",
                      "in_a_row"):
                setattr(out, f, getattr(out, f)[:k + 1])
            break
    bar.close()
    return out


CHUNK = 1000  # periods per call of the JIT loop: the progress bar's and the divergence check's step


def _fly_jit(cfg: PlantConfig, sim: PlantSim, ctl: TricopterController, sens: SensorModels, est: Estimator,
             Z: NDArray[np.float64], refs: NDArray[np.float64], out: SensedRun, progress: bool) -> SensedRun:
    from plant.dynamics import pack_plant
    from plant.integrator import new_work
    from sitl.closed_loop import run_sensed_periods

    n = refs.shape[0]
    y, u, y_ctl, rd = sim.y.copy(), np.zeros(9), np.zeros(N_STATE), np.zeros(N_READING)
    P, work = pack_plant(cfg), new_work()
    ext = np.zeros_like(est._ext)  # no external poses in one process

    def call(k0: int, m: int) -> None:
        run_sensed_periods(y, refs, k0, m, ctl.kernel, ctl.mem, ctl.dt, P, cfg.step_s, sim.steps, work, u, ctl.aux,
                           sens.S, sens.mem, Z, rd, est.E, ext, est.x, est.P, est.hx, est.hP, est.himu, est.hk,
                           est.cnt, est.va_mem, est._F, est._tmp, est._H, est._PHt, est._K, est._S, est.y_hat, y_ctl,
                           out.y, out.y_hat, out.x_est, out.p_diag, out.estimator_p, out.u, out.readings,
                           out.bias_true, out.aux, out.in_a_row, est.outdoor)

    call(0, 0)  # typed and compiled (or loaded) before the loop
    bar = tqdm(total=n, unit="step", unit_scale=True, disable=not progress, desc="paper-fig2", mininterval=0.5)
    k = 0
    while k < n:
        m = min(CHUNK, n - k)
        call(k, m)
        k += m
        bar.update(m)
        if not np.all(np.isfinite(y)):
            bad = ~np.all(np.isfinite(out.y[k - m:k]), axis=1)
            end = k - m + int(np.argmax(bad)) if bad.any() else k  # the state of period `end` is the first bad one
            out.diverged_at_s = end * ctl.dt
            for f in ("t", "y", "y_hat", "x_est", "p_diag", "estimator_p", "u", "readings", "bias_true", "aux",
                      "in_a_row"):
                setattr(out, f, getattr(out, f)[:end])
            break
    bar.close()
    return out
