"""Filter consistency of the base's error-state EKF (issue 12; autopilot/estimator.py).

20 seeded hovers of 60 s on the indoor sensors, closed loop (sitl/sensed_loop.py), the paper's
vehicle with its model errors in a fresh breeze, as tests/test_estimator.py flies them. Once a
second (the covariance SensedRun keeps) the error state is taken against the plant's truth in the
filter's own conventions (estimator.py): dp, dv of the IMU's point, dtheta on the right
(R_true = R_hat Exp(dtheta)), db_g, db_a, and the scale errors ds_a = S_a - 1, ds_g = S_g - 1. Its
NEES e^T P^-1 e over the 21 dof, averaged over the runs, must lie in the two-sided 95 % band of the
mean of 20 chi-square(21) variables in at least 90 % of the samples after 10 s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from autopilot.config import paper_controller_model
from autopilot.estimator import E_BA, E_BG, E_P, E_SA, E_SG, E_TH, E_V, X_BA, X_BG, X_P, X_Q, X_SA, X_SG, X_V
from autopilot.trajectories import HoverPose
from plant.sensor_models import M_SA, M_SG
from plant.state import make_state
from sitl.sensed_loop import SensedRun, fly_on_sensors
from tricopter_common import so3
from tricopter_common.layout import STATE
from tricopter_common.params import paper_plant
from tricopter_common.sensor_params import SensorSuite

RATE = 1000.0  # Hz, the control and IMU rate
SECONDS = 60.0
SEEDS = tuple(range(1, 21))  # the sensor seeds: one vehicle each
SETTLE_S = 10.0  # the samples the band is checked on start here
P_EVERY = 1000  # fly_on_sensors keeps the full covariance every 1000th period (1 s)
HOVER_X_M = (0.0, 0.0, 2.0)
# The base's error states, by the filter's names (the barometer's and GNSS's, outdoors, are not in it).
BLOCKS = {"p": E_P, "v": E_V, "theta": E_TH, "b_g": E_BG, "b_a": E_BA, "s_a": E_SA, "s_g": E_SG}
IDX = np.array([o + a for o in BLOCKS.values() for a in range(3)])
NAMES = [f"{n}_{ax}" for n in BLOCKS for ax in "xyz"]
N_DOF = IDX.size

pytestmark = pytest.mark.slow  # 20 closed-loop minutes of flight: ~95 s on the 2-core machine


@dataclass
class Consistency:
    """One run's error states and covariances at the covariance samples after SETTLE_S."""

    seed: int
    t_s: NDArray[np.float64]  # (m,)
    err: NDArray[np.float64]  # (m, N_DOF), truth - estimate, the order of IDX
    P: NDArray[np.float64]  # (m, N_DOF, N_DOF)
    init_s: float  # when the estimate became valid
    fused: int
    rejected: int
    resets: int
    diverged: bool
    hover_err_max_m: float  # the truth's distance from the hover point after SETTLE_S


def error_state(run: SensedRun, k: NDArray[np.intp]) -> NDArray[np.float64]:
    """The error state (truth - estimate, the filter's conventions) at periods k, (len(k), N_DOF)."""
    y, x = run.y[k], run.x_est[k]
    r_imu_b = np.asarray(run.sensors.suite.imu.lever_arm_b_m)
    R_wb = Rotation.from_quat(so3.to_scipy(y[:, STATE.Q]))
    R_wb_hat = Rotation.from_quat(so3.to_scipy(x[:, X_Q:X_Q + 4]))
    w_b = y[:, STATE.W]
    mem = run.sensors.mem
    s_g, s_a = mem[M_SG:M_SG + 3] - 1.0, mem[M_SA:M_SA + 3] - 1.0  # the true scale errors (constant)
    e = np.zeros((k.size, N_DOF))
    col = {n: 3 * i for i, n in enumerate(BLOCKS)}
    # the IMU's point: p = x + R r, v = v_cm + R (w x r)
    e[:, col["p"]:col["p"] + 3] = y[:, STATE.X] + R_wb.apply(r_imu_b) - x[:, X_P:X_P + 3]
    e[:, col["v"]:col["v"] + 3] = y[:, STATE.V] + R_wb.apply(np.cross(w_b, r_imu_b)) - x[:, X_V:X_V + 3]
    e[:, col["theta"]:col["theta"] + 3] = (R_wb_hat.inv() * R_wb).as_rotvec()
    e[:, col["b_g"]:col["b_g"] + 3] = run.bias_true[k, 0:3] - x[:, X_BG:X_BG + 3]
    e[:, col["b_a"]:col["b_a"] + 3] = run.bias_true[k, 3:6] - x[:, X_BA:X_BA + 3]
    e[:, col["s_a"]:col["s_a"] + 3] = s_a - x[:, X_SA:X_SA + 3]
    e[:, col["s_g"]:col["s_g"] + 3] = s_g - x[:, X_SG:X_SG + 3]
    return e


def _fly(seed: int) -> Consistency:
    """One seeded hover, reduced to its covariance samples (a run's full covariances are ~150 MB)."""
    n = int(SECONDS * RATE)
    refs = HoverPose(x=HOVER_X_M).sample(np.arange(n) / RATE)
    run = fly_on_sensors(paper_plant(wind=True), paper_controller_model(), SensorSuite(profile="indoor", seed=seed),
                         make_state(x=HOVER_X_M), refs)
    k = np.arange(int(SETTLE_S * RATE), run.t.size, P_EVERY)
    valid = np.isfinite(run.x_est[:, 0])
    est = run.estimator
    return Consistency(
        seed=seed, t_s=run.t[k], err=error_state(run, k), P=run.estimator_p[k][:, IDX[:, None], IDX[None, :]],
        init_s=float(run.t[np.argmax(valid)]) if valid.any() else np.inf,
        fused=est.fused, rejected=est.rejected, resets=est.resets, diverged=run.diverged_at_s is not None,
        hover_err_max_m=float(np.linalg.norm(run.y[int(SETTLE_S * RATE):, STATE.X] - HOVER_X_M, axis=1).max()))


@pytest.fixture(scope="module")
def runs() -> list[Consistency]:
    t0 = time.perf_counter()
    out = [_fly(s) for s in SEEDS]
    print(f"\n{len(SEEDS)} hovers of {SECONDS:g} s: {time.perf_counter() - t0:.1f} s wall")
    return out


def _nees(r: Consistency) -> NDArray[np.float64]:
    """e^T P^-1 e per sample (m,)."""
    return np.einsum("ki,ki->k", r.err, np.linalg.solve(r.P, r.err[..., None])[..., 0])


def test_every_run_initialised_and_hovered(runs):
    """The band below is checked on real flights, not on NaNs or on a filter that stopped fusing."""
    n_vision = SECONDS * 100.0  # 100 Hz
    for r in runs:
        assert not r.diverged, r.seed
        assert r.init_s < 0.1, (r.seed, r.init_s)  # the first vision sample (5 ms latency)
        assert r.t_s.size == int((SECONDS - SETTLE_S) * RATE / P_EVERY), (r.seed, r.t_s.size)
        assert np.all(np.isfinite(r.err)) and np.all(np.linalg.eigvalsh(r.P) > 0.0), r.seed
        assert r.fused > 0.99 * n_vision and r.resets == 0, (r.seed, r.fused, r.resets)
        assert r.hover_err_max_m < 0.02, (r.seed, r.hover_err_max_m)  # the paper's bound


def test_the_mean_nees_stays_in_its_95_percent_band(runs):
    n_runs = len(runs)
    nees = np.array([_nees(r) for r in runs])  # (runs, samples)
    mean = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], n_runs * N_DOF) / n_runs
    inside = np.mean((mean >= lo) & (mean <= hi))
    # per-state normalised squared errors (each ~1 when consistent): where to look if it fails
    ratio = np.mean([np.mean(r.err ** 2 / np.diagonal(r.P, axis1=1, axis2=2), axis=0) for r in runs], axis=0)
    why = (f"inside {inside:.2f} of [{lo:.2f}, {hi:.2f}], mean NEES {mean.mean():.2f} (dof {N_DOF}); e^2/P: "
           + " ".join(f"{n}={v:.2f}" for n, v in zip(NAMES, ratio, strict=True)))
    print("\n" + why)
    assert inside >= 0.90, why
