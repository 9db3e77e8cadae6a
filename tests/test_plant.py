"""The multibody plant: invariants, an independent Newton-Euler reference, kinematics (E1),
long-run orthonormality, ground contact and actuator limits.

Reference model used here (written independently of plant/dynamics.py, Kane's form of
Newton-Euler): generalised speeds nu = [v; b_w; m_w_1; m_w_2; m_w_3] (m_w_i ABSOLUTE, in I_i).
Partial velocities: base CM v, base rate b_w, VA CM

    v_i = v - Q S(b_p_i) b_w - Q Q_i S(p) m_w_i,   p = (0, 0, d),

and VA rate m_w_i. M = sum over bodies of the partial-velocity Gram matrices; the right-hand
side is the generalised active force minus the velocity-product inertia terms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from plant import diagnostics as dg
from plant.dynamics import derivative, mass_matrix, pack_plant, saturate_input
from plant.integrator import advance, gimbal_to_va, new_work, rk4_step
from plant.state import make_state, unpack
from plant.wind import wind_velocity_w
from tricopter_common import gimbal, jit, so3
from tricopter_common.layout import N_STATE, QUAT_SLICES, STATE, va_q, va_w
from tricopter_common.params import ActuatorLimits, GroundContact, PlantConfig, WindParams, paper_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
wind_velocity_w = jit.from_python(wind_velocity_w)

H = 0.0005
E3 = np.array([0.0, 0.0, 1.0])
SETTINGS = settings(max_examples=25, deadline=None)


# --- helpers -------------------------------------------------------------------------------------


def make_cfg(wind="calm", contact=None, limits=None, **veh):
    vp = paper_vehicle().replace(**veh)
    return PlantConfig(vehicle=vp, wind=WindParams(kind=wind),
                       contact=contact or GroundContact(), limits=limits or ActuatorLimits())


FREE = dict(g=1e-12, rho=0.0, b_F=1e-300)  # no gravity, no air loads, no thrust


def random_state(rng, spin=50.0, rate=3.0, pos=1.0, vel=1.0):
    R = Rotation.random(4, random_state=int(rng.integers(2**31))).as_matrix()
    om = [np.r_[rng.uniform(-rate, rate, 2), rng.uniform(-spin, spin)] for _ in range(3)]
    return make_state(x=rng.normal(0, pos, 3), R_wb=R[0], v=rng.normal(0, vel, 3),
                      omega_b=rng.uniform(-rate, rate, 3), R_bi=R[1:], omega_m=om)


def deriv(y, u, P, t=0.0):
    dy = np.zeros(N_STATE)
    derivative(t, y, np.asarray(u, dtype=float), P, dy)
    return dy


def nu_of(y):
    return np.r_[y[STATE.V], y[STATE.W], y[va_w(0)], y[va_w(1)], y[va_w(2)]]


def directional(f, y, dy, eps=1e-5):
    """d/dt f(y(t)) = Df(y) dy by a 4th-order central difference along dy."""
    return (-f(y + 2 * eps * dy) + 8 * f(y + eps * dy) - 8 * f(y - eps * dy) + f(y - 2 * eps * dy)) / (12 * eps)


def reference(y, u, vp, t=0.0, wind=None, cda=None, r_cp=None):
    """Independent M, r of M nu_dot = r (numpy), plus the external loads for the checks."""
    s = unpack(y)
    Q, v, w = s["R_wb"], s["v"], s["omega_b"]
    J, Jp, mb, mp = np.asarray(vp.J), np.asarray(vp.J_p), vp.m_b, vp.m_p
    p = np.array([0.0, 0.0, vp.d])
    gvec = np.array([0.0, 0.0, -vp.g])
    FD = MD = np.zeros(3)
    if wind is not None and vp.rho > 0:
        vr = Q.T @ (np.array(wind_velocity_w(t, wind)) - v)
        FD = 0.5 * vp.rho * cda * np.linalg.norm(vr) * vr
        MD = np.cross(r_cp, FD)
    M = np.zeros((15, 15))
    r = np.zeros(15)
    Vb = np.zeros((3, 15)); Vb[:, 0:3] = np.eye(3)  # noqa: E702
    Wb = np.zeros((3, 15)); Wb[:, 3:6] = np.eye(3)  # noqa: E702
    M += mb * Vb.T @ Vb + Wb.T @ J @ Wb
    r += Vb.T @ (mb * gvec + Q @ FD) + Wb.T @ (MD - np.cross(w, J @ w))
    thrusts = []
    for i in range(3):
        Ri, wi, bp = s["R_bi"][i], s["omega_m"][i], vp.b_p[i]
        ui = np.asarray(u[3 * i:3 * i + 3], dtype=float)
        A = np.zeros((3, 15))
        A[:, 0:3] = np.eye(3)
        A[:, 3:6] = -Q @ so3.hat(bp)
        A[:, 6 + 3 * i:9 + 3 * i] = -Q @ Ri @ so3.hat(p)
        Wi = np.zeros((3, 15)); Wi[:, 6 + 3 * i:9 + 3 * i] = np.eye(3)  # noqa: E702
        # velocity-product part of the VA CM acceleration: (d/dt A) nu with Q' = Q S(w),
        # (Q Q_i)' = Q Q_i S(w_i) (E1)
        a_vp = Q @ (np.cross(w, np.cross(w, bp)) + Ri @ np.cross(wi, np.cross(wi, p)))
        f = vp.b_F * wi[2] ** 2
        F_thrust = Q @ Ri @ (f * E3)
        thrusts.append((F_thrust, f))
        M += mp * A.T @ A + Wi.T @ Jp @ Wi
        r += A.T @ (mp * gvec + F_thrust - mp * a_vp)
        r += Wi.T @ (ui + vp.b_T * f * E3 - np.cross(wi, Jp @ wi))
        r += Wb.T @ (-Ri @ ui)
    return M, r, dict(FD=FD, MD=MD, thrusts=thrusts, gvec=gvec)


# --- state layout --------------------------------------------------------------------------------


def test_state_layout_round_trip():
    rng = np.random.default_rng(0)
    R = Rotation.random(4, random_state=1).as_matrix()
    om = rng.normal(size=(3, 3))
    y = make_state(x=(1, 2, 3), R_wb=R[0], v=(4, 5, 6), omega_b=(7, 8, 9), R_bi=R[1:], omega_m=om)
    assert y.shape == (34,)
    s = unpack(y)
    np.testing.assert_array_equal(s["x"], [1, 2, 3])
    np.testing.assert_array_equal(s["v"], [4, 5, 6])
    np.testing.assert_array_equal(s["omega_b"], [7, 8, 9])
    np.testing.assert_allclose(s["R_wb"], R[0], atol=1e-14)
    np.testing.assert_allclose(s["R_bi"], R[1:], atol=1e-14)
    np.testing.assert_array_equal(s["omega_m"], om)
    assert [sl.start for sl in QUAT_SLICES] == [3, 13, 20, 27]
    assert [va_w(i).start for i in range(3)] == [17, 24, 31]
    # stacked states unpack too
    st2 = unpack(np.stack([y, y]))
    assert st2["R_bi"].shape == (2, 3, 3, 3)


# --- kinematics ----------------------------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_kinematic_rates(seed):
    """dx = v, dQ = Q S(w), dQ_i = Q_i S(w_i) - S(w) Q_i (E1)."""
    P = pack_plant(make_cfg(**FREE))
    y = random_state(np.random.default_rng(seed))
    dy = deriv(y, np.zeros(9), P)
    s = unpack(y)
    np.testing.assert_array_equal(dy[STATE.X], y[STATE.V])
    dQ = directional(lambda z: so3.quat_to_rot(z[STATE.Q]), y, dy)
    np.testing.assert_allclose(dQ, s["R_wb"] @ so3.hat(s["omega_b"]), atol=1e-9)
    for i in range(3):
        Ri, wi = s["R_bi"][i], s["omega_m"][i]
        sl = va_q(i)
        dRi = directional(lambda z, sl=sl: so3.quat_to_rot(z[sl]), y, dy)
        expect = Ri @ so3.hat(wi) - so3.hat(s["omega_b"]) @ Ri
        np.testing.assert_allclose(dRi, expect, atol=1e-8, err_msg=f"VA {i} kinematics (E1)")
        # the world attitude of the VA turns at its absolute rate: (Q Q_i)' = Q Q_i S(w_i)
        dRw = directional(lambda z, sl=sl: so3.quat_to_rot(z[STATE.Q]) @ so3.quat_to_rot(z[sl]), y, dy)
        np.testing.assert_allclose(dRw, s["R_wb"] @ Ri @ so3.hat(wi), atol=1e-8)


@pytest.mark.parametrize("seed", range(4))
def test_va_locked_to_base_keeps_q_i_constant(seed):
    rng = np.random.default_rng(seed)
    y = random_state(rng, rate=5.0)
    s = unpack(y)
    for i in range(3):
        y[va_w(i)] = s["R_bi"][i].T @ s["omega_b"]  # absolute VA rate = base rate
    P = pack_plant(make_cfg(**FREE))
    dy = deriv(y, np.zeros(9), P)
    for i in range(3):
        np.testing.assert_allclose(dy[va_q(i)], 0.0, atol=1e-14,
                                   err_msg="a VA turning with the base must have dQ_i/dt = 0 (E1)")
    assert np.max(np.abs(dy[STATE.Q])) > 0.1  # while the base itself turns


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_va_cm_velocity_is_derivative_of_position(seed):
    """diagnostics' v_i (used for momentum) is d/dt of x_i along the kernel's kinematics."""
    P = pack_plant(make_cfg(**FREE))
    y = random_state(np.random.default_rng(seed))
    dy = deriv(y, np.zeros(9), P)
    _, vas = dg.va_kinematics(y, P)
    for i in range(3):
        dxi = directional(lambda z, i=i: dg.va_kinematics(z, P)[1][i][0], y, dy)
        np.testing.assert_allclose(vas[i][1], dxi, atol=1e-8)


# --- mass matrix ---------------------------------------------------------------------------------


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_mass_matrix_spd_and_matches_reference(seed):
    vp = paper_vehicle()
    P = pack_plant(make_cfg())
    y = random_state(np.random.default_rng(seed))
    M = mass_matrix(y, P)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15)
    ev = np.linalg.eigvalsh(M)
    assert ev.min() > 0.0, f"mass matrix not positive definite: min eigenvalue {ev.min()}"
    M_ref, _, _ = reference(y, np.zeros(9), vp)
    np.testing.assert_allclose(M, M_ref, rtol=0, atol=1e-14)
    # arrow structure: VA blocks couple only to the base, VA diagonal blocks are constant
    Sp = so3.hat([0, 0, vp.d])
    for i in range(3):
        for j in range(3):
            blk = M[6 + 3 * i:9 + 3 * i, 6 + 3 * j:9 + 3 * j]
            if i == j:
                np.testing.assert_allclose(blk, vp.J_p - vp.m_p * Sp @ Sp, atol=1e-16)
            else:
                np.testing.assert_array_equal(blk, 0.0)
    # total mass in the translational block
    np.testing.assert_allclose(M[0:3, 0:3], vp.m_total * np.eye(3), atol=1e-15)


@SETTINGS
@given(st.integers(0, 2**31 - 1))
def test_kinetic_energy_is_quadratic_form_of_mass_matrix(seed):
    P = pack_plant(make_cfg())
    y = random_state(np.random.default_rng(seed))
    nu = nu_of(y)
    T = dg.kinetic_energy(y, P)
    assert 0.5 * nu @ mass_matrix(y, P) @ nu == pytest.approx(T, rel=1e-12)
    # linear momentum is the first block row of M nu
    np.testing.assert_allclose((mass_matrix(y, P) @ nu)[0:3], dg.linear_momentum(y, P), rtol=1e-12, atol=1e-13)


# --- the kernel against the independent Newton-Euler reference -------------------------------------


@pytest.mark.parametrize("loads", ["none", "gravity+thrust", "gravity+thrust+wind"])
@pytest.mark.parametrize("seed", range(6))
def test_accelerations_match_newton_euler_reference(seed, loads):
    rng = np.random.default_rng(100 + seed)
    cfg = {"none": make_cfg(**FREE), "gravity+thrust": make_cfg(rho=0.0),
           "gravity+thrust+wind": make_cfg(wind="fresh_breeze")}[loads]
    vp = cfg.vehicle
    P = pack_plant(cfg)
    y = random_state(rng, spin=400.0, rate=4.0, vel=5.0)
    u = rng.normal(0.0, 0.05, 9)
    t = float(rng.uniform(0, 100))
    dy = deriv(y, u, P, t)
    nud = nu_of(dy)
    M, r, _ = reference(y, u, vp, t, wind=P.wind, cda=np.asarray(cfg.wind.cda_m2), r_cp=np.asarray(cfg.wind.r_cp_b_m))
    res = np.linalg.norm(M @ nud - r) / np.linalg.norm(r)
    assert res < 1e-10, f"M nu_dot != r: relative residual {res:.3e}"
    nud_ref = np.linalg.solve(M, r)
    err = np.linalg.norm(nud - nud_ref) / np.linalg.norm(nud_ref)
    assert err < 1e-10, f"accelerations differ from the Newton-Euler reference by {err:.3e} (relative)"


def test_reference_detects_a_wrong_kinematics_reading():
    """Sanity of the reference itself: the printed (1c) (VA rate relative to the base, without
    the -S(w) Q_i term) gives a different velocity-product term, and the check sees it."""
    rng = np.random.default_rng(5)
    vp = paper_vehicle().replace(g=1e-12, rho=0.0, b_F=1e-300)
    P = pack_plant(make_cfg(**FREE))
    y = random_state(rng, spin=50.0, rate=4.0)
    dy = deriv(y, np.zeros(9), P)
    M, r, _ = reference(y, np.zeros(9), vp)
    s = unpack(y)
    # perturb the reference with the term a relative-rate reading would add: 2 w x Q_i (w_i x p)
    r_bad = r.copy()
    for i in range(3):
        extra = s["R_wb"] @ (2 * np.cross(s["omega_b"], s["R_bi"][i] @ np.cross(s["omega_m"][i], [0, 0, vp.d])))
        r_bad[0:3] -= vp.m_p * extra
    assert np.linalg.norm(M @ nu_of(dy) - r_bad) / np.linalg.norm(r_bad) > 1e-6


# --- balance laws: d/dt momentum = external wrench, d/dt energy = power --------------------------


@pytest.mark.parametrize("seed", range(6))
def test_momentum_rates_equal_external_loads(seed):
    rng = np.random.default_rng(200 + seed)
    cfg = make_cfg(wind="fresh_breeze")
    vp = cfg.vehicle
    P = pack_plant(cfg)
    y = random_state(rng, spin=400.0, rate=4.0, vel=5.0, pos=3.0)
    u = rng.normal(0.0, 0.05, 9)
    t = float(rng.uniform(0, 100))
    dy = deriv(y, u, P, t)
    _, _, ext = reference(y, u, vp, t, wind=P.wind, cda=np.asarray(cfg.wind.cda_m2), r_cp=np.asarray(cfg.wind.r_cp_b_m))
    s, vas = dg.va_kinematics(y, P)
    Q, x = s["R_wb"], s["x"]
    # external force: gravity of all bodies + thrusts + wind; the VA torques u are internal
    F_ext = vp.m_total * ext["gvec"] + Q @ ext["FD"] + sum(Ft for Ft, _ in ext["thrusts"])
    dP = directional(lambda z: dg.linear_momentum(z, P), y, dy)
    np.testing.assert_allclose(dP, F_ext, rtol=1e-8, atol=1e-8 * np.linalg.norm(F_ext))
    # external moment about the world origin
    M_ext = np.cross(x, vp.m_b * ext["gvec"] + Q @ ext["FD"]) + Q @ ext["MD"]
    for (xi, _, Ri_w, _), (Ft, f) in zip(vas, ext["thrusts"], strict=True):
        M_ext = M_ext + np.cross(xi, vp.m_p * ext["gvec"] + Ft) + Ri_w @ (vp.b_T * f * E3)
    dL = directional(lambda z: dg.angular_momentum(z, P), y, dy)
    np.testing.assert_allclose(dL, M_ext, rtol=1e-8, atol=1e-8 * np.linalg.norm(M_ext))
    # power balance: dT/dt = power of external loads + power of the internal VA torques
    pw = vp.m_b * ext["gvec"] @ s["v"] + (Q @ ext["FD"]) @ s["v"] + ext["MD"] @ s["omega_b"]
    for i, ((_, vi, _, wi), (Ft, f)) in enumerate(zip(vas, ext["thrusts"], strict=True)):
        w_rel = wi - s["R_bi"][i].T @ s["omega_b"]
        pw += (vp.m_p * ext["gvec"] + Ft) @ vi + vp.b_T * f * wi[2] + u[3 * i:3 * i + 3] @ w_rel
    dT = directional(lambda z: np.array([dg.kinetic_energy(z, P)]), y, dy)[0]
    assert dT == pytest.approx(pw, rel=1e-7, abs=1e-9 * abs(pw)), "dT/dt != power of the loads"


def _scales(y, P):
    s, vas = dg.va_kinematics(y, P)
    sp = P.m_b * np.linalg.norm(s["v"]) + sum(P.m_p * np.linalg.norm(vi) for _, vi, _, _ in vas)
    sl = (P.m_b * np.linalg.norm(np.cross(s["x"], s["v"])) + np.linalg.norm(P.J @ s["omega_b"])
          + sum(P.m_p * np.linalg.norm(np.cross(xi, vi)) + np.linalg.norm(P.J_p @ wi) for xi, vi, _, wi in vas))
    return sp, sl


@pytest.mark.parametrize("seed", range(8))
def test_free_flight_conserves_momentum_and_energy(seed):
    """g ~ 0, rho = 0, no thrust, calm, u = 0: P, L (origin) and T conserved over 2 s at h = 0.5 ms."""
    P = pack_plant(make_cfg(**FREE))
    y = random_state(np.random.default_rng(300 + seed))
    sp, sl = _scales(y, P)
    P0, L0, T0 = dg.linear_momentum(y, P), dg.angular_momentum(y, P), dg.kinetic_energy(y, P)
    t = advance(0.0, y, np.zeros(9), P, H, 4000, new_work())
    assert t == pytest.approx(2.0)
    dP = np.linalg.norm(dg.linear_momentum(y, P) - P0) / sp
    dL = np.linalg.norm(dg.angular_momentum(y, P) - L0) / sl
    dT = abs(dg.kinetic_energy(y, P) - T0) / T0
    assert dP < 1e-8, f"linear momentum drift {dP:.2e}"
    assert dL < 1e-8, f"angular momentum drift {dL:.2e}"
    assert dT < 1e-8, f"kinetic energy drift {dT:.2e}"


@pytest.mark.parametrize("seed", range(4))
def test_internal_torques_conserve_momentum(seed):
    """Random VA torques (internal, changing every 10 steps) leave P and L unchanged; T changes."""
    rng = np.random.default_rng(400 + seed)
    P = pack_plant(make_cfg(**FREE))
    y = random_state(rng)
    sp, sl = _scales(y, P)
    P0, L0, T0 = dg.linear_momentum(y, P), dg.angular_momentum(y, P), dg.kinetic_energy(y, P)
    work, t = new_work(), 0.0
    for _ in range(400):  # 400 x 10 steps = 2 s
        u = rng.uniform(-2e-3, 2e-3, 9)
        t = advance(t, y, u, P, H, 10, work)
    dP = np.linalg.norm(dg.linear_momentum(y, P) - P0) / sp
    dL = np.linalg.norm(dg.angular_momentum(y, P) - L0) / sl
    assert dP < 1e-8, f"linear momentum drift {dP:.2e}"
    assert dL < 1e-8, f"angular momentum drift {dL:.2e}"
    assert abs(dg.kinetic_energy(y, P) - T0) / T0 > 1e-4  # the torques did work


def test_gravity_only_free_fall():
    """Thrust off, no air: the system CM accelerates at exactly -g E3."""
    P = pack_plant(make_cfg(rho=0.0, b_F=1e-300))
    y = random_state(np.random.default_rng(9))
    m = P.m_b + 3 * P.m_p
    P0 = dg.linear_momentum(y, P)
    advance(0.0, y, np.zeros(9), P, H, 2000, new_work())
    np.testing.assert_allclose(dg.linear_momentum(y, P) - P0, [0, 0, -m * 9.81 * 1.0], atol=1e-9)


def test_rk4_is_fourth_order():
    P = pack_plant(make_cfg(wind="fresh_breeze"))
    y0 = random_state(np.random.default_rng(11), spin=100.0, rate=3.0)
    # dissipative spin sign: with w3 > 0 the printed M_p = +b_T F_p makes the open-loop spin blow up
    # in finite time (J_p33 w3' = b_T b_F w3^2, paper-notes E10)
    y0[[19, 26, 33]] = -np.abs(y0[[19, 26, 33]])
    u = np.random.default_rng(12).normal(0, 1e-3, 9)

    def run(h, n):
        y = y0.copy()
        advance(0.0, y, u, P, h, n, new_work())
        return y

    ref = run(0.25e-3 / 4, 1600 * 4)
    errs = [np.max(np.abs(run(h, int(round(0.4 / h))) - ref)) for h in (4e-3, 2e-3, 1e-3)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for rr in ratios:
        assert 11.0 < rr < 22.0, f"RK4 error ratios {ratios} (errors {errs}) not ~16"


def test_advance_equals_repeated_rk4_steps():
    P = pack_plant(make_cfg(wind="fresh_breeze"))
    y0 = random_state(np.random.default_rng(13))
    u = np.full(9, 1e-3)
    a, b = y0.copy(), y0.copy()
    t = advance(1.0, a, u, P, H, 7, new_work())
    w = new_work()
    u_va = np.empty(9)  # advance holds u (about the gimbal frames' axes) in the VA frames of its start
    jit.from_python(gimbal_to_va)(b, u, P, u_va)
    assert not np.allclose(u_va, u)  # the random state's VAs have spin phases
    for k in range(7):
        rk4_step(1.0 + k * H, b, u_va, P, H, w)
    assert t == pytest.approx(1.0 + 7 * H)
    np.testing.assert_array_equal(a, b)
    for sl in QUAT_SLICES:
        assert np.linalg.norm(a[sl]) == pytest.approx(1.0, abs=1e-15)


# --- long run on SO(3) ---------------------------------------------------------------------------


def test_rotations_stay_orthonormal_over_210_s():
    """Full loads (gravity, thrust, fresh breeze), random bounded torques, 420 000 RK4 steps."""
    P = pack_plant(make_cfg(wind="fresh_breeze", spin_sign=-1))
    rng = np.random.default_rng(21)
    y = make_state(x=(0.0, 0.0, 10.0))
    work, u, t = new_work(), np.zeros(9), 0.0
    worst, wmax = 0.0, 0.0
    chunk = 50  # 25 ms zero-order hold of the torque law below
    for k in range(420000 // chunk):
        if k % 20 == 0:  # new random targets every 0.5 s
            w_tgt = rng.uniform(-300.0, -30.0, 3)  # dissipative spin sign (E10), bounded spin
            u_rand = rng.uniform(-2e-4, 2e-4, (3, 2))
        s = unpack(y)
        for i in range(3):
            w_rel = s["omega_m"][i] - s["R_bi"][i].T @ s["omega_b"]
            u_va = np.r_[u_rand[i] - 5e-4 * w_rel[:2],  # bounded gimbal torque, damped, in I_i
                         np.clip(2e-4 * (w_tgt[i] - s["omega_m"][i][2]), -0.2, 0.2)]
            u[3 * i:3 * i + 3] = so3.rot_z(gimbal.joint_angles(s["R_bi"][i])[2]) @ u_va  # advance() takes G_i's axes
        t = advance(t, y, u, P, H, chunk, work)
        if k % 40 == 0:
            worst = max(worst, *(so3.orthonormality_error(so3.quat_to_rot(y[sl])) for sl in QUAT_SLICES))
            wmax = max(wmax, float(np.max(np.abs(y[STATE.W.start:]))))
    assert t == pytest.approx(210.0)
    assert np.all(np.isfinite(y))
    worst = max(worst, *(so3.orthonormality_error(so3.quat_to_rot(y[sl])) for sl in QUAT_SLICES))
    assert worst < 1e-9, f"rotation matrices drifted off SO(3): {worst:.2e}"
    assert wmax > 30.0  # the run did exercise the VAs


# --- ground contact ------------------------------------------------------------------------------


def _hold_vas(y, kp=0.1, kd=2e-3):
    """PD gimbal torque holding each VA at Q_i = I (1 kHz, zero-order hold)."""
    s = unpack(y)
    u = np.zeros(9)
    for i in range(3):
        Ri = s["R_bi"][i]
        e = so3.vee(0.5 * (Ri - Ri.T))
        w_rel = s["omega_m"][i] - Ri.T @ s["omega_b"]
        # in the VA frame, turned into the gimbal frame's axes, as advance() takes them
        u[3 * i:3 * i + 3] = so3.rot_z(gimbal.joint_angles(Ri)[2]) @ (-kp * e - kd * w_rel)
    return u


def _run_contact(cfg, y, seconds):
    P = pack_plant(cfg)
    work, t = new_work(), 0.0
    zmin = np.inf
    feet = np.asarray(cfg.contact.feet_b)
    for _ in range(int(seconds * 1000)):
        t = advance(t, y, _hold_vas(y), P, H, 2, work)
        Q = so3.quat_to_rot(y[STATE.Q])
        zmin = min(zmin, float(np.min(y[STATE.X][2] + feet @ Q[2])))
    return y, zmin


def test_ground_contact_holds_resting_vehicle():
    cfg = make_cfg(contact=GroundContact(enabled=True), limits=ActuatorLimits(enabled=True))
    vp = cfg.vehicle
    y = make_state(x=(0.0, 0.0, 0.16))  # feet 1 cm above the ground
    y, zmin = _run_contact(cfg, y, 2.0)
    assert np.all(np.isfinite(y))
    sag = vp.m_total * vp.g / (3 * cfg.contact.stiffness_n_m)  # static penetration ~0.19 mm
    z = y[STATE.X][2]
    assert z == pytest.approx(0.15 - sag, abs=2e-5), f"z = {z:.6f}, expected {0.15 - sag:.6f}"
    assert np.linalg.norm(y[STATE.V]) < 1e-4
    assert zmin > -5e-3, f"a foot sank {-zmin * 1e3:.2f} mm into the ground"
    np.testing.assert_allclose(so3.quat_to_rot(y[STATE.Q]), np.eye(3), atol=1e-6)


def test_ground_contact_drop_tilted_and_sliding():
    # gentle: the gear is narrow (feet in-radius 0.056 m under a CM 0.15 m high, so it tips over an
    # edge beyond ~20 deg), and only the feet touch the ground
    cfg = make_cfg(contact=GroundContact(enabled=True), limits=ActuatorLimits(enabled=True))
    y = make_state(x=(0.0, 0.0, 0.2), R_wb=so3.rot_x(0.06) @ so3.rot_y(-0.04), v=(0.2, -0.1, 0.0),
                   omega_b=(0.2, -0.1, 0.3))
    y, zmin = _run_contact(cfg, y, 3.0)
    assert np.all(np.isfinite(y))
    assert zmin > -0.02, f"a foot sank {-zmin * 1e3:.1f} mm into the ground"
    z = y[STATE.X][2]
    assert 0.148 < z < 0.151, f"did not settle on its feet: z = {z}"
    assert np.linalg.norm(y[STATE.V]) < 1e-3 and np.linalg.norm(y[STATE.W]) < 1e-2
    np.testing.assert_allclose(so3.quat_to_rot(y[STATE.Q])[:, 2], E3, atol=1e-3)  # flat on three feet


def test_without_contact_the_vehicle_falls_through():
    cfg = make_cfg()
    y = make_state(x=(0.0, 0.0, 0.16))
    y, zmin = _run_contact(cfg, y, 0.5)
    assert y[STATE.X][2] < -0.5 and zmin < -0.5


# --- actuator limits -----------------------------------------------------------------------------


def test_saturate_input_clips_torques():
    cfg = make_cfg(limits=ActuatorLimits(enabled=True, gimbal_torque_max_nm=0.5,
                                         spin_torque_max_nm=0.15, rotor_speed_max_rad_s=1100.0))
    P = pack_plant(cfg)
    y = make_state(omega_m=[(0, 0, 100.0), (0, 0, -100.0), (0, 0, 0.0)])
    u = np.array([2.0, -0.3, 1.0, -0.7, 0.4, -5.0, 0.5, -0.5, 0.149])
    out = np.zeros(9)
    saturate_input(u, y, P, out)
    np.testing.assert_array_equal(out, [0.5, -0.3, 0.15, -0.5, 0.4, -0.15, 0.5, -0.5, 0.149])
    # limits off: pass-through
    P_off = pack_plant(make_cfg())
    saturate_input(u, y, P_off, out)
    np.testing.assert_array_equal(out, u)


@pytest.mark.parametrize("w3", [1100.0, 1200.0, -1100.0, -1500.0])
def test_motor_cannot_drive_past_top_speed(w3):
    P = pack_plant(make_cfg(limits=ActuatorLimits(enabled=True, rotor_speed_max_rad_s=1100.0)))
    y = make_state(omega_m=[(0, 0, w3), (0, 0, 0.5 * w3), (0, 0, 0.0)])
    out = np.zeros(9)
    push = math.copysign(0.1, w3)
    saturate_input(np.array([0, 0, push, 0, 0, push, 0, 0, push]), y, P, out)
    assert out[2] == 0.0, "drive torque along the spin above the top speed must be cut"
    assert out[5] == push and out[8] == push
    saturate_input(np.array([0, 0, -push, 0, 0, 0, 0, 0, 0.0]), y, P, out)
    assert out[2] == -push, "braking above the top speed must stay allowed"


def test_advance_limits_the_torques_about_the_gimbal_axes():
    """The motors' limits apply to the command (about the gimbal frames' axes) at the period's
    start; within it, only the top speed cuts the spin torque (docs/model.md 2.8)."""
    lim = ActuatorLimits(enabled=True, gimbal_torque_max_nm=0.5, spin_torque_max_nm=0.15,
                         rotor_speed_max_rad_s=1e6)
    P_lim = pack_plant(make_cfg(limits=lim))
    P_off = pack_plant(make_cfg())
    y = random_state(np.random.default_rng(31), spin=200.0)
    u_big = np.array([3.0, -2.0, 1.0] * 3)
    u_clip = np.zeros(9)
    saturate_input(u_big, y, P_lim, u_clip)
    assert np.max(np.abs(u_clip)) <= 0.5
    a, b, c = y.copy(), y.copy(), y.copy()
    advance(0.0, a, u_big, P_lim, H, 2, new_work())
    advance(0.0, b, u_clip, P_off, H, 2, new_work())
    advance(0.0, c, u_big, P_off, H, 2, new_work())
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3
