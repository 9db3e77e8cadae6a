"""The estimator (autopilot/estimator.py) in the closed loop on the indoor sensors (sitl/sensed_loop.py).

The vehicle is the paper's, with its model errors, hovering at 2 m or flying a fast figure 8
(0.5 m/s); errors are against the plant's truth. Section V on these sensors is in
tests/test_scenario.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.config import paper_controller_model
from autopilot.estimator import E_BA, E_BG, E_SA, X_BA, X_BG, X_SA
from autopilot.trajectories import Figure8Roll, HoverPose
from plant.state import make_state
from sitl.sensed_loop import SensedRun, fly_on_sensors
from tricopter_common.layout import READING, STATE
from tricopter_common.params import paper_plant
from tricopter_common.sensor_params import SensorSuite, VisionParams

RATE = 1000.0


def _hover(seconds: float, suite: SensorSuite | None = None, faults=None, wind: bool = False) -> SensedRun:
    refs = HoverPose().sample(np.arange(int(seconds * RATE)) / RATE)
    return fly_on_sensors(paper_plant(wind=wind), paper_controller_model(), suite or SensorSuite(),
                          make_state(x=(0.0, 0.0, 2.0)), refs, faults=faults)


def _pos_err(run: SensedRun) -> np.ndarray:
    return np.linalg.norm(run.y_hat[:, STATE.X] - run.y[:, STATE.X], axis=1)


@pytest.fixture(scope="module")
def hover20() -> SensedRun:
    return _hover(20.0, wind=True)


def test_it_hovers_on_the_indoor_sensors(hover20):
    run = hover20
    last = run.t >= 10.0
    e_x = np.linalg.norm(run.y[:, STATE.X] - (0.0, 0.0, 2.0), axis=1)
    assert e_x[last].max() < 0.02  # the paper's bound, in a fresh breeze, against the truth
    assert np.median(_pos_err(run)[last]) < 0.5e-3  # vision 0.5 mm
    q_err = np.abs(np.sum(run.y_hat[last][:, STATE.Q] * run.y[last][:, STATE.Q], axis=1))
    assert np.degrees(2 * np.arccos(np.minimum(1.0, q_err))).max() < 0.1
    est = run.estimator
    assert est.fused > 1900 and est.rejected < 0.01 * est.fused


def test_the_biases_converge_within_3_sigma_in_10_s(hover20):
    """Gyro biases against their truth; accelerometer biases against what is observable of them in
    a hover: the bias plus the scale error times the specific force it holds (docs/estimator.md)."""
    run = hover20
    k = int(10.0 * RATE)
    s = run.sensors
    sig = np.sqrt(run.p_diag[k])
    b_g, b_a = run.bias_true[k, 0:3], run.bias_true[k, 3:6]
    assert np.all(np.abs(run.x_est[k, X_BG:X_BG + 3] - b_g) < 3 * sig[E_BG:E_BG + 3])
    # the accelerometer: bias and scale error are states, but a hover's constant specific force
    # observes only their combination on each axis, b + s f (the effective bias)
    f_hold = np.array([0.0, 0.0, 9.81])
    true_eff = b_a + (s.mem[9:12] - 1.0) * f_hold
    est_eff = run.x_est[k, X_BA:X_BA + 3] + run.x_est[k, X_SA:X_SA + 3] * f_hold
    P = run.estimator_p[k]
    var_eff = np.array([P[E_BA + a, E_BA + a] + f_hold[a] ** 2 * P[E_SA + a, E_SA + a]
                        + 2 * f_hold[a] * P[E_BA + a, E_SA + a] for a in range(3)])
    assert np.all(np.abs(est_eff - true_eff) < 3 * np.sqrt(var_eff))


def test_delayed_fusion_halves_the_error_of_fusing_on_arrival():
    """20 ms of vision latency on a figure 8 at 0.5 m/s: fusing each sample at its capture time
    against fusing it when it arrives."""
    suite = SensorSuite(vision=VisionParams(latency_s=0.020))
    traj = Figure8Roll(a_x=0.5, a_y=0.25, w_x=1.0, w_y=2.0)
    refs = traj.sample(np.arange(int(8.0 * RATE)) / RATE)
    y0 = make_state(x=refs[0, 0:3], v=refs[0, 3:6])
    errs = {}
    for delayed in (True, False):
        run = fly_on_sensors(paper_plant(), paper_controller_model(), suite, y0, refs, delayed=delayed)
        errs[delayed] = np.sqrt(np.mean(_pos_err(run)[run.t >= 3.0] ** 2))
    assert errs[True] <= 0.5 * errs[False], errs


def test_vision_lost_for_one_second_in_a_hover():
    lost = (int(10.0 * RATE), int(11.0 * RATE))

    def drop(k, rd):
        if lost[0] <= k < lost[1]:
            rd[READING.VIS_NEW] = 0.0

    run = _hover(13.0, faults=drop)
    e = _pos_err(run)
    assert e[lost[0]:lost[1]].max() < 0.05  # dead reckoning on the IMU for 1 s
    back = lost[1] + int(1.0 * RATE)
    assert e[back:].max() < 2e-3  # and back under 2 mm within 1 s of vision returning
    assert run.estimator.fused >= 1200 - 100 - 5


def test_a_vision_jump_is_rejected_by_the_gate_and_counted():
    jump = (int(8.0 * RATE), int(8.5 * RATE))

    def shift(k, rd):
        if jump[0] <= k < jump[1] and rd[READING.VIS_NEW]:
            rd[READING.VIS_X] += (10.0, 0.0, 0.0)

    run = _hover(10.0, faults=shift)
    assert run.estimator.rejected >= 49  # each of the 50 samples of the jump
    assert np.nanmax(_pos_err(run)) < 5e-3  # the estimate did not follow it (NaN: before the first vision)


def test_the_va_rates_at_each_periods_end_follow_section_v_recovery():
    """Open loop (the controller on the truth, the sensors and the estimator alongside), Section
    V's first 100 ms, where the VAs turn 0.4-0.9 rad per period: the estimate's transverse rates
    in each VA's gimbal frame against the truth's. Measured: 16 % median error, 60 rad/s at most
    (the model's J_p, 33 % off, is what remains); with the ESC's instantaneous rate taken for the
    period's mean and the gimbal frame's turn counted as a torque, 35 % and 400 rad/s."""
    from autopilot.controller import TricopterController
    from autopilot.estimator import Estimator
    from plant.fleet import PlantSim
    from plant.sensor_models import SensorModels
    from sitl.scenario import initial_state
    from tricopter_common import gimbal, so3
    from tricopter_common.layout import va_q, va_w

    cfg, model = paper_plant(wind=True), paper_controller_model()
    n = 100
    refs = Figure8Roll().sample(np.arange(n) / RATE)
    TricopterController.warm_up()
    sim, ctl = PlantSim(cfg, initial_state(), RATE), TricopterController(model, None, rate_hz=RATE)
    suite = SensorSuite()
    sens, est = SensorModels(suite, RATE, cfg.vehicle.g), Estimator(suite, RATE, model.g, model.J_p)
    u, err, size = np.zeros(9), [], []
    for k in range(n):
        y = sim.y.copy()
        y_hat = est.update(sens.read(y, k), k, u)
        if y_hat is not None and k > 5:
            for i in range(3):
                R = so3.quat_to_rot(y[va_q(i)])
                th1, th2, phi = gimbal.joint_angles(R)
                w_g = so3.rot_z(phi) @ y[va_w(i)]  # the truth in its gimbal frame
                w_in_est = so3.quat_to_rot(y_hat[va_q(i)]).T @ gimbal.gimbal_frame(th1, th2) @ w_g
                err.append(np.linalg.norm((y_hat[va_w(i)] - w_in_est)[:2]))
                size.append(max(1.0, np.linalg.norm(w_g[:2])))
        u = ctl.update(y, refs[k]).copy()
        sim.step(u)
    err, size = np.array(err), np.array(size)
    assert len(err) == 3 * (n - 6)
    assert np.median(err / size) < 0.25
    assert err.max() < 150.0


def test_a_90_deg_roll_keeps_vision_fused():
    """Hover, roll 90 deg in 3 s, hold: gravity moves from the body's z to its y, where the
    accelerometer's scale errors and the gyro's (states both) show. With the gyro's as a walk of
    an effective bias, seed 3 drifted 0.35 deg against vision and the gate rejected 100 samples in
    a row (a reset); the estimator failsafe would have landed it."""
    from tricopter_common.layout import REF

    n, t0, t1 = int(12.0 * RATE), 4.0, 7.0
    t = np.arange(n) / RATE
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)  # minimum jerk
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    s1 = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / (t1 - t0)
    s2 = (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / (t1 - t0) ** 2
    refs = np.zeros((n, REF.SIZE))
    refs[:, REF.X] = (0.0, 0.0, 2.0)
    half = 0.5 * (np.pi / 2) * s
    refs[:, REF.Q] = np.column_stack([np.cos(half), np.sin(half), 0 * half, 0 * half])
    refs[:, REF.W.start] = (np.pi / 2) * s1
    refs[:, REF.W_DOT.start] = (np.pi / 2) * s2
    run = fly_on_sensors(paper_plant(wind=False), paper_controller_model(), SensorSuite(seed=3),
                         make_state(x=(0.0, 0.0, 2.0)), refs)
    assert run.diverged_at_s is None
    q_end = run.y[-1, STATE.Q]
    assert abs(q_end[0]) == pytest.approx(np.cos(np.pi / 4), abs=0.01)  # rolled 90 deg
    assert run.in_a_row.max() < 5 and run.estimator.resets == 0
    assert run.estimator.rejected < 0.01 * run.estimator.fused


@pytest.mark.parametrize("profile", ["indoor", "outdoor"])
def test_the_jit_loop_flies_exactly_as_the_python_loop(profile):
    """sitl/closed_loop.run_sensed_periods against the Python loop around the same kernels (the
    one the faults seam uses): Section V's first 0.3 s, bit for bit."""
    from sitl.scenario import initial_state
    from tricopter_common.sensor_params import GnssParams

    refs = Figure8Roll().sample(np.arange(300) / RATE)
    suite = SensorSuite(profile=profile, gnss=GnssParams.rtk())
    a, b = (fly_on_sensors(paper_plant(wind=True), paper_controller_model(), suite, initial_state(), refs,
                           jit_loop=j) for j in (False, True))
    for f in ("y", "y_hat", "x_est", "p_diag", "estimator_p", "u", "readings", "bias_true", "aux", "in_a_row"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert np.isfinite(b.y_hat[-1]).all() and a.diverged_at_s is None and b.diverged_at_s is None
