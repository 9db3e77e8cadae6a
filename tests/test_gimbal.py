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
from tricopter_common import gimbal, jit, so3, vec3
from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.params import paper_plant

V3 = jit.FromPython(vec3)  # the helper kernels, called from Python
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


def test_the_lock_is_along_the_outer_axis():
    assert gimbal.lock_margin_deg(gimbal.gimbal_frame(0.3, math.pi / 2)) == pytest.approx(0.0, abs=1e-6)
    assert gimbal.lock_margin_deg(gimbal.gimbal_frame(0.3, -math.pi / 2)) == pytest.approx(0.0, abs=1e-6)
    assert gimbal.gimbal_frame(0.3, math.pi / 2)[:, 2] == pytest.approx(gimbal.A_OUTER)
    # the attitudes the vehicle flies keep away from it: thrust along body z (upright, upside
    # down), along +-y (rolled 90 deg about x), along +-x (pitched 90 deg)
    assert gimbal.lock_margin_deg(np.eye(3)) == pytest.approx(45.0)
    assert gimbal.lock_margin_deg(so3.rot_x(math.pi)) == pytest.approx(45.0)
    assert gimbal.lock_margin_deg(so3.rot_x(-math.pi / 2)) == pytest.approx(69.3, abs=0.1)
    assert gimbal.lock_margin_deg(so3.rot_y(math.pi / 2)) == pytest.approx(52.2, abs=0.1)


@pytest.mark.usefixtures("kernels")
@given(angle, off_lock, angle)
def test_the_kernels_spin_phase_is_the_gimbals(th1, th2, phi):
    """vec3's kernels (the plant's and the controller's) and gimbal.py (numpy) agree."""
    R = gimbal.gimbal_frame(th1, th2) @ so3.rot_z(phi)
    c, s = V3.spin_phase(tuple(tuple(float(a) for a in row) for row in R))
    assert (c, s) == pytest.approx((math.cos(phi), math.sin(phi)), abs=1e-9)
    u = (0.3, -0.2, 0.1)
    assert V3.from_gimbal(c, s, V3.to_gimbal(c, s, u)) == pytest.approx(u, abs=1e-12)
    assert np.allclose(V3.from_gimbal(c, s, u), R.T @ gimbal.gimbal_frame(th1, th2) @ u, atol=1e-9)


def _gimbal_view(y: np.ndarray) -> np.ndarray:
    """The state as the encoders, ESC and gyro give it: each VA as its gimbal frame (no spin phase)
    and its angular velocity in that frame, rebuilt from the joint angles and rates alone."""
    yg = y.copy()
    for i in range(N_VA):
        R = so3.quat_to_rot(y[va_q(i)])
        th1, th2, _ = gimbal.joint_angles(R)
        rates = gimbal.joint_rates(R, y[va_w(i)], y[STATE.W])
        yg[va_q(i)], yg[va_w(i)] = gimbal.va_from_joints(th1, th2, *rates, y[STATE.W])
    return yg


@settings(max_examples=30)
@given(st.lists(angle, min_size=3, max_size=3), st.integers(0, 2**31))
def test_the_controller_is_equivariant_under_the_spin_phase(phases, seed):
    """Q_i R_z(a), R_z(-a) m_omega_i in: the same torques about the gimbal frame's axes out, so
    the same physical torques (docs/model.md 2.8)."""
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
        assert np.allclose(u2, u1, rtol=1e-9, atol=1e-12)
        assert np.abs(u1).max() > 1e-3  # torques that matter


def test_the_paper_flight_on_the_encoders_is_the_flight_on_the_true_va_state():
    """Section V's start (upside down, wind, the paper's model errors) for 3 s: once fed the true VA
    attitudes (spin phase included), once only the gimbal frames and rates rebuilt from the
    joints. The trajectories agree to rounding: the spin phase, which nothing measures, is not
    needed."""
    TricopterController.warm_up()
    cfg = paper_plant(wind=True)
    ref = Figure8Roll().sample(np.arange(3000) * 1e-3)
    runs = []
    for via_joints in (False, True):
        sim = PlantSim(cfg, initial_state(), 1000.0)
        ctl = TricopterController(paper_controller_model())
        ys = []
        for k in range(ref.shape[0]):
            sim.step(ctl.update(_gimbal_view(sim.y) if via_joints else sim.y.copy(), ref[k]))
            ys.append(sim.y.copy())
        runs.append(np.array(ys))
    truth, joints = runs
    assert np.abs(truth[:, STATE.X] - joints[:, STATE.X]).max() < 1e-8
    assert np.abs(truth[:, STATE.Q] - joints[:, STATE.Q]).max() < 1e-8
    # the phases differed (the rotors spun), and it flew: from upside down towards the reference
    assert abs(gimbal.joint_angles(so3.quat_to_rot(truth[-1, va_q(0)]))[2]) > 1e-3
    assert np.isfinite(joints).all() and not np.allclose(joints[-1, STATE.X], joints[0, STATE.X])
