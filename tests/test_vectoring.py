"""autopilot.vectoring: the VA sliding-mode pointing/spin controller (13)-(18) with E1.

Closed-loop harness: the real plant with a huge base (m_b = 1e6 kg, J = 1e6 I) so the base is
effectively fixed, no air loads, calm; plant step 0.5 ms, controller at 1 kHz with zero-order hold,
each VA commanded to a fixed pointing direction q_d (base frame) and spin w_d:
b_w_d = w_d q_d, b_w_d' = 0, a_hat = the centripetal acceleration Q_i (w_i x (w_i x p)) of the VA
CM (the pivot is fixed), Q^T g_p from the model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.config import ControllerGains, pack_controller
from autopilot.vectoring import va_alpha, vectoring_torque
from plant.dynamics import pack_plant
from plant.integrator import advance, new_work
from plant.state import make_state, unpack
from tricopter_common import jit, so3, vec3
from tricopter_common.layout import STATE
from tricopter_common.params import GroundContact, PlantConfig, paper_model_errors, paper_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
v3 = jit.FromPython(vec3)
va_alpha, vectoring_torque = jit.from_python(va_alpha), jit.from_python(vectoring_torque)

C_TRUE = pack_controller(paper_vehicle(), ControllerGains())
ZERO = (0.0, 0.0, 0.0)


def t3(a):
    return tuple(float(c) for c in a)


def run_vas(qds, w_ds, seconds, C=C_TRUE, g=1e-12, q0=None, compensate_gravity=True):
    """Closed loop of the three VAs on a fixed base; returns (1 - q_i.q_d, w_i3 - w_d, w_i, u).

    With gravity the huge base stands on very stiff ground contact, so that it is held (not in
    free fall, where the VAs would feel no gravity relative to the base).
    """
    vp = paper_vehicle().replace(m_b=1e6, J=1e6 * np.eye(3), g=g, rho=0.0)
    contact = GroundContact()
    z0 = 0.0
    if g > 1.0:
        contact = GroundContact(enabled=True, stiffness_n_m=1e10, damping_n_s_m=3e8)
        z0 = 0.15 - vp.m_total * g / (3 * 1e10)  # static sag
    P = pack_plant(PlantConfig(vehicle=vp, contact=contact))
    y = make_state(x=(0.0, 0.0, z0), R_bi=q0)
    work, u, t = new_work(), np.zeros(9), 0.0
    p = (0.0, 0.0, vp.d)
    Qt_gp = (0.0, 0.0, -C.m_p * g if compensate_gravity else 0.0)  # base level: Q = I
    for _ in range(int(round(seconds * 1000))):
        s = unpack(y)
        w_b = t3(s["omega_b"])
        for i in range(3):
            Qi = v3.m3(np.ascontiguousarray(s["R_bi"][i]))
            wi = t3(s["omega_m"][i])
            a_hat = v3.mv(Qi, v3.cross(wi, v3.cross(wi, p)))
            ui, _ = vectoring_torque(Qi, wi, w_b, t3(qds[i]), t3(w_ds[i] * np.asarray(qds[i])), ZERO,
                                     a_hat, Qt_gp, C)
            u[3 * i:3 * i + 3] = v3.to_gimbal(*v3.spin_phase(Qi), ui)  # advance() takes the gimbal frame's
        t = advance(t, y, u, P, 0.0005, 2, work)
    assert np.all(np.isfinite(y)), "closed loop produced NaN"
    if g > 1.0:
        held = abs(y[STATE.X][2] - z0) < 1e-6 and np.linalg.norm(np.r_[y[STATE.V], y[STATE.W]]) < 1e-6
        assert held, "the base was not held"
    s = unpack(y)
    point = np.array([1.0 - s["R_bi"][i][:, 2] @ qds[i] for i in range(3)])
    spin = np.array([s["omega_m"][i][2] - w_ds[i] for i in range(3)])
    return point, spin, s["omega_m"], u


def random_targets(seed, max_angle_deg=150.0):
    rng = np.random.default_rng(seed)
    qds = []
    for _ in range(100):  # rejection sampling, bounded
        q = rng.normal(size=3)
        q /= np.linalg.norm(q)
        if math.degrees(math.acos(np.clip(q[2], -1, 1))) < max_angle_deg:
            qds.append(q)
        if len(qds) == 3:
            break
    w = rng.uniform(60.0, 400.0, 3) * rng.choice([-1.0, 1.0], 3)
    return np.array(qds), w


# --- closed loop ---------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_va_reaches_random_pointing_and_spin(seed):
    qds, w_ds = random_targets(seed)
    point, spin, wm, _ = run_vas(qds, w_ds, 1.0)
    # measured: 1 - q.q_d ~ 1e-14 .. 1e-10, relative spin error ~ 1e-14 .. 3e-11
    assert np.all(point < 1e-8), f"pointing error 1 - q.q_d = {point} for targets {qds}, spins {w_ds}"
    rel = np.abs(spin) / np.abs(w_ds)
    assert np.all(rel < 1e-6), f"relative spin error {rel} for spins {w_ds}"
    # no residual nutation: the VA turns only about its own axis
    assert np.max(np.abs(wm[:, :2])) < 1e-4 * np.max(np.abs(w_ds))


@pytest.mark.parametrize("angle_deg", [150.0, 170.0, 179.0])
def test_va_large_slews(angle_deg):
    th = math.radians(angle_deg)
    qd = np.array([math.sin(th) * math.cos(0.3), math.sin(th) * math.sin(0.3), math.cos(th)])
    w_ds = np.array([300.0, -300.0, 100.0])
    point, spin, _, _ = run_vas([qd, qd, qd], w_ds, 0.6)
    assert np.all(point < 1e-8), f"{angle_deg} deg slew: pointing error {point}"
    assert np.all(np.abs(spin) < 1e-6 * np.abs(w_ds)), f"{angle_deg} deg slew: spin error {spin}"


def test_va_from_tilted_start_under_gravity():
    """Gravity on, the base held by the ground: (18c) compensates the gravity moment about the pivot."""
    q0 = Rotation.from_rotvec([[0.5, 0.2, 0.0], [-0.3, 0.9, 0.1], [0.0, -1.2, 0.4]]).as_matrix()
    qds = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -0.6, 0.8]])
    w_ds = np.array([-250.0, 200.0, -80.0])
    point, spin, _, _ = run_vas(qds, w_ds, 1.0, g=9.81, q0=q0)
    # measured: 2.2e-7 and 3.8e-8 for the tilted VAs, 2.2e-7 relative spin error. The residual is the
    # zero-order hold of the compensation torque, which turns in the spinning VA frame (it drops
    # 4x at 2 kHz); it is 0 for the VA pointing straight up.
    assert np.all(point < 1e-6), f"pointing error {point}"
    assert np.all(np.abs(spin) < 1e-6 * np.abs(w_ds)), f"spin error {spin}"
    # the compensation matters: without Q^T g_p in (18c) the tilted VAs sag measurably
    point0, _, _, _ = run_vas(qds, w_ds, 1.0, g=9.81, q0=q0, compensate_gravity=False)
    assert np.all(point0[1:] > 10 * point[1:]), f"gravity not felt? {point0} vs {point}"


def test_va_with_section_v_model_errors():
    """With the printed parameter errors the pointing still converges; the spin keeps an offset
    from the b_T b_F error (measured 3.1 % at 300 rad/s)."""
    C = pack_controller(paper_vehicle().with_errors(paper_model_errors()), ControllerGains())
    qds, w_ds = random_targets(42)
    point, spin, _, _ = run_vas(qds, w_ds, 1.0, C=C)
    assert np.all(point < 1e-6), f"pointing error with model errors {point}"
    rel = np.abs(spin) / np.abs(w_ds)
    assert np.all(rel < 0.06), f"relative spin error with model errors {rel} (spins {w_ds})"


# --- the control law at known states ---------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-400.0, 400.0))
def test_torque_at_equilibrium_only_cancels_propeller_and_gravity(seed, w3):
    """At q = q_d, w = w_d e3 (base at rest), u = -Q_i^T (M_p + d q x Q^T g_p): the law only
    holds off the propeller torque b_T b_F w3^2 q and the gravity moment about the pivot."""
    Qi_np = Rotation.random(random_state=seed).as_matrix()
    Qi = v3.m3(Qi_np)
    qi = Qi_np[:, 2]
    Qt_gp = np.random.default_rng(seed).normal(size=3) * C_TRUE.m_p * 9.81
    u, psi = vectoring_torque(Qi, (0.0, 0.0, w3), ZERO, t3(qi), t3(w3 * qi), ZERO, ZERO, t3(Qt_gp), C_TRUE)
    assert psi == pytest.approx(0.0, abs=1e-14)  # 1 - q.q of a unit vector: a few ulps of 1
    Mp = C_TRUE.b_T * C_TRUE.b_F * w3 * w3 * qi
    grav = np.cross(C_TRUE.d * qi, Qt_gp)  # moment of Q^T g_p at the CM about the pivot
    np.testing.assert_allclose(u, -Qi_np.T @ (Mp + grav), rtol=1e-9, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_psi_output_is_pointing_error(seed):
    rng = np.random.default_rng(seed)
    Qi_np = Rotation.random(random_state=seed).as_matrix()
    qd = rng.normal(size=3)
    qd /= np.linalg.norm(qd)
    _, psi = vectoring_torque(v3.m3(Qi_np), t3(rng.normal(size=3)), t3(rng.normal(size=3)), t3(qd),
                              t3(rng.normal(size=3)), ZERO, ZERO, ZERO, C_TRUE)
    assert psi == pytest.approx(1.0 - Qi_np[:, 2] @ qd, abs=1e-14)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_va_alpha_is_rate_of_desired_rate_in_va_frame(seed):
    """(18b) with E1: d/dt (Q_i^T b_w_d) along dQ_i = Q_i S(w_i) - S(w_b) Q_i, b_w_d' given."""
    rng = np.random.default_rng(seed)
    Qi = Rotation.random(random_state=seed).as_matrix()
    wi, wb, bwd, bwd_dot = (rng.normal(size=3) * s for s in (50.0, 2.0, 100.0, 10.0))
    dQi = Qi @ so3.hat(wi) - so3.hat(wb) @ Qi
    eps = 1e-6
    f = lambda s: (Qi + s * dQi).T @ (bwd + s * bwd_dot)  # noqa: E731
    expect = (f(eps) - f(-eps)) / (2 * eps)
    got = va_alpha(v3.m3(Qi), t3(wi), t3(wb), t3(bwd), t3(bwd_dot))
    np.testing.assert_allclose(got, expect, rtol=1e-7, atol=1e-6)
