"""The VA as a two-axis gimbal (tricopter_common/gimbal.py, docs/model.md 2.8): its kinematics, and
that the controller needs only what the encoders, the ESC and the gyro measure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.config import paper_controller_model
from autopilot.controller import TricopterController
from autopilot.trajectories import Figure8Roll
from plant.fleet import PlantSim
from sitl.scenario import initial_state
from tricopter_common import gimbal, so3
from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.params import paper_plant

angle = st.floats(-math.pi, math.pi)
off_lock = st.floats(-1.4, 1.4)  # theta_2 within 80 deg of the lock
rate = st.floats(-200.0, 200.0)
vec = st.tuples(rate, rate, rate)


@given(angle, off_lock, angle)
def test_joint_angles_invert_the_gimbal(th1, th2, phi):
    R = gimbal.gimbal_frame(th1, th2) @ so3.rot_z(phi)
    a1, a2, p = gimbal.joint_angles(R)
    assert np.allclose(gimbal.gimbal_frame(a1, a2) @ so3.rot_z(p), R, atol=1e-9)
    assert a2 == pytest.approx(th2, abs=1e-9)
    assert np.allclose(gimbal.gimbal_frame(a1, a2)[:, 2], R[:, 2], atol=1e-12)  # the thrust axis: the encoders'


@given(angle, off_lock, angle, vec, vec)
def test_measured_rates_rebuild_the_va_state_up_to_its_phase(th1, th2, phi, m_omega, omega_b):
    R = gimbal.gimbal_frame(th1, th2) @ so3.rot_z(phi)
    m_omega, omega_b = np.array(m_omega), np.array(omega_b)
    d1, d2, spin = gimbal.joint_rates(R, m_omega, omega_b)
    q_g, w_g = gimbal.va_from_joints(*gimbal.joint_angles(R)[:2], d1, d2, spin, omega_b)
    assert np.allclose(so3.quat_to_rot(q_g), gimbal.gimbal_frame(th1, th2), atol=1e-9)
    assert np.allclose(w_g, so3.rot_z(phi) @ m_omega, atol=1e-6 * (1 + np.abs(m_omega).max()))


def test_the_lock_is_along_the_base_x_axis():
    assert gimbal.lock_margin_deg(gimbal.gimbal_frame(0.3, math.pi / 2)) == pytest.approx(0.0, abs=1e-6)
    assert gimbal.lock_margin_deg(gimbal.gimbal_frame(math.pi / 2, 0.0)) == pytest.approx(90.0)  # rolled 90
    assert gimbal.lock_margin_deg(gimbal.gimbal_frame(math.pi, 0.0)) == pytest.approx(90.0)  # upside down


def _gimbal_view(y: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """The state as the encoders, ESC and gyro give it: each VA as its gimbal frame (no spin phase)
    and its angular velocity in that frame, rebuilt from the joint angles and rates alone."""
    yg = y.copy()
    frames = []
    for i in range(N_VA):
        R = so3.quat_to_rot(y[va_q(i)])
        th1, th2, _ = gimbal.joint_angles(R)
        rates = gimbal.joint_rates(R, y[va_w(i)], y[STATE.W])
        yg[va_q(i)], yg[va_w(i)] = gimbal.va_from_joints(th1, th2, *rates, y[STATE.W])
        frames.append(gimbal.gimbal_frame(th1, th2))
    return yg, frames


@settings(max_examples=30)
@given(st.lists(angle, min_size=3, max_size=3), st.integers(0, 2**31))
def test_the_controller_is_equivariant_under_the_spin_phase(phases, seed):
    """Q_i R_z(a), R_z(-a) m_omega_i in: R_z(-a) u_i out, the same physical torque (docs/model.md 2.8)."""
    rng = np.random.default_rng(seed)
    TricopterController.warm_up()
    y = initial_state()
    y[STATE.W] = rng.normal(0, 1, 3)
    for i in range(N_VA):
        y[va_q(i)] = so3.quat_normalize(y[va_q(i)] + rng.normal(0, 0.3, 4))
        y[va_w(i)] = rng.normal(0, 5, 3) + (0, 0, 100)
    ys = y.copy()
    for i, a in enumerate(phases):
        ys[va_q(i)] = so3.rot_to_quat(so3.quat_to_rot(y[va_q(i)]) @ so3.rot_z(a))
        ys[va_w(i)] = so3.rot_z(a).T @ y[va_w(i)]
    ref = Figure8Roll().sample(np.array([0.3]))[0]
    c1, c2 = TricopterController(paper_controller_model()), TricopterController(paper_controller_model())
    for _ in range(3):  # the memory (previous q_i,d, spin commands) is phase-free too
        u1, u2 = c1.update(y, ref).copy(), c2.update(ys, ref).copy()
        for i, a in enumerate(phases):
            assert np.allclose(so3.rot_z(a) @ u2[3 * i:3 * i + 3], u1[3 * i:3 * i + 3], rtol=1e-9, atol=1e-12)


def test_the_paper_flight_on_the_encoders_is_the_flight_on_the_true_va_state():
    """Section V's start (upside down, wind, the paper's model errors) for 3 s: once fed the true VA
    attitudes, once only the gimbal frames and rates rebuilt from the joints, with the torques
    turned into each VA's frame by the plant (gimbal.torque_to_va). The trajectories agree to
    rounding: the spin phase, which nothing measures, is not needed."""
    TricopterController.warm_up()
    cfg = paper_plant(wind=True)
    ref = Figure8Roll().sample(np.arange(3000) * 1e-3)
    runs = []
    for via_joints in (False, True):
        sim = PlantSim(cfg, initial_state(), 1000.0)
        ctl = TricopterController(paper_controller_model())
        ys = []
        for k in range(ref.shape[0]):
            if via_joints:
                yg, frames = _gimbal_view(sim.y)
                u_g = ctl.update(yg, ref[k])
                u = np.concatenate([gimbal.torque_to_va(so3.quat_to_rot(sim.y[va_q(i)]), frames[i],
                                                        u_g[3 * i:3 * i + 3]) for i in range(N_VA)])
            else:
                u = ctl.update(sim.y.copy(), ref[k]).copy()
            sim.step(u)
            ys.append(sim.y.copy())
        runs.append(np.array(ys))
    truth, joints = runs
    assert np.abs(truth[:, STATE.X] - joints[:, STATE.X]).max() < 1e-8
    assert np.abs(truth[:, STATE.Q] - joints[:, STATE.Q]).max() < 1e-8
    # and it flew: from upside down (Q(0) = Q_r(0, 179 deg, 0)) towards the reference
    assert np.isfinite(joints).all() and not np.allclose(joints[-1, STATE.X], joints[0, STATE.X])
