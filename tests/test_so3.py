"""tricopter_common.so3 (numpy SO(3) helpers) and the matching tuple kernels of vec3."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tricopter_common import jit, so3, vec3

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
v3 = jit.FromPython(vec3)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)
seeds = st.integers(0, 2**31 - 1)
SETTINGS = settings(max_examples=30, deadline=None)


def random_rot(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


def unit_quat(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return q / np.linalg.norm(q)


# --- hat / vee -----------------------------------------------------------------------------------


@SETTINGS
@given(vec, vec)
def test_hat_is_cross_product(a, b):
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), rtol=0, atol=1e-12)


@SETTINGS
@given(vec)
def test_hat_is_skew_and_vee_inverts_it(a):
    S = so3.hat(a)
    np.testing.assert_array_equal(S, -S.T)
    np.testing.assert_allclose(so3.vee(S), a, rtol=0, atol=1e-15)


@SETTINGS
@given(vec, vec)
def test_vee_of_general_matrix_takes_skew_part(a, b):
    # M = hat(a) + symmetric part: vee recovers a.
    Sym = np.outer(b, b) + np.diag(b)
    np.testing.assert_allclose(so3.vee(so3.hat(a) + Sym), a, rtol=0, atol=1e-12)


@SETTINGS
@given(vec, vec)
def test_vec3_tuple_kernels_match_numpy(a, b):
    at, bt = tuple(map(float, a)), tuple(map(float, b))
    np.testing.assert_allclose(v3.cross(at, bt), np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(np.array(v3.hat(at)), so3.hat(a), atol=0)
    M = np.outer(a, b) + np.eye(3)
    Mt = v3.m3(M)
    np.testing.assert_allclose(v3.mv(Mt, bt), M @ b, atol=1e-10)
    np.testing.assert_allclose(v3.mtv(Mt, bt), M.T @ b, atol=1e-10)
    np.testing.assert_allclose(np.array(v3.mm(Mt, v3.hat(at))), M @ so3.hat(a), atol=1e-10)


# --- rotations and Q_r (A4) ----------------------------------------------------------------------


@pytest.mark.parametrize("g", [0.3, -1.1, math.radians(179.0), 2.5])
def test_q_r_is_passive(g):
    # Paper-notes Conventions: Q_r(0, g, 0) = R_y(-g), every factor is a transpose.
    np.testing.assert_allclose(so3.q_r(0.0, g, 0.0), so3.rot_y(-g), atol=1e-15)
    np.testing.assert_allclose(so3.q_r(g, 0.0, 0.0), so3.rot_x(-g), atol=1e-15)
    np.testing.assert_allclose(so3.q_r(0.0, 0.0, g), so3.rot_z(-g), atol=1e-15)
    # and it is NOT the active rotation
    diff = np.max(np.abs(so3.q_r(0.0, g, 0.0) - so3.rot_y(g)))
    assert diff == pytest.approx(2 * abs(math.sin(g)), rel=1e-12), "q_r must not be the active R_y(g)"


def test_q_r_order_of_factors():
    g1, g2, g3 = 0.2, -0.7, 1.3
    expect = so3.rot_x(-g1) @ so3.rot_y(-g2) @ so3.rot_z(-g3)
    np.testing.assert_allclose(so3.q_r(g1, g2, g3), expect, atol=1e-15)


def test_q_r_desired_trajectory_turns_about_minus_e2():
    # Q_d(t) = Q_r(0, pi t / 105, 0): body rate vee(Q^T Q') = (0, -pi/105, 0).
    t, h = 10.0, 1e-5
    Qd = lambda s: so3.q_r(0.0, math.pi * s / 105.0, 0.0)  # noqa: E731
    dQ = (Qd(t + h) - Qd(t - h)) / (2 * h)
    np.testing.assert_allclose(so3.vee(Qd(t).T @ dQ), [0.0, -math.pi / 105.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("f, axis", [(so3.rot_x, 0), (so3.rot_y, 1), (so3.rot_z, 2)])
def test_elementary_rotations_are_active(f, axis):
    a = 0.4
    e = np.zeros(3)
    e[axis] = 1.0
    np.testing.assert_allclose(f(a), Rotation.from_rotvec(a * e).as_matrix(), atol=1e-15)


# --- Psi (A1) ------------------------------------------------------------------------------------


@SETTINGS
@given(st.floats(0.0, math.pi), seeds)
def test_psi_of_rotation_by_theta(theta, seed):
    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)
    Qd = random_rot(seed + 1)
    Q = Qd @ Rotation.from_rotvec(theta * axis).as_matrix()
    expect = 2.0 - 2.0 * math.cos(theta / 2.0)
    # Psi = 2 - sqrt(1 + tr): near the antipode sqrt amplifies the trace's round-off (~4e-16)
    # by 1 / (2 sqrt(1 + tr)), i.e. to ~1e-8 at theta = pi; elsewhere 1e-12 holds.
    tol = 1e-12 if math.cos(theta / 2.0) > 1e-3 else 1e-7
    assert so3.psi(Qd, Q) == pytest.approx(expect, abs=tol)
    assert so3.psi(Q, Qd) == pytest.approx(expect, abs=tol)


def test_psi_limits_and_broadcast():
    R = random_rot(3)
    assert so3.psi(R, R) == pytest.approx(0.0, abs=1e-12)
    assert so3.psi(np.eye(3), so3.rot_x(math.pi)) == pytest.approx(2.0, abs=1e-12)
    # E6: Psi = 1e-4 is about 1.15 deg
    theta = 2.0 * math.acos(1.0 - 0.5e-4)
    assert math.degrees(theta) == pytest.approx(1.146, abs=1e-3)
    stack = np.stack([so3.rot_z(a) for a in (0.0, 0.5, 1.0)])
    out = so3.psi(np.eye(3), stack)
    np.testing.assert_allclose(out, [2 - 2 * math.cos(a / 2) for a in (0.0, 0.5, 1.0)], atol=1e-12)


# --- quaternions ---------------------------------------------------------------------------------


@SETTINGS
@given(seeds)
def test_quat_to_rot_matches_scipy(seed):
    q = unit_quat(seed)  # (w, x, y, z)
    R_scipy = Rotation.from_quat(so3.to_scipy(q)).as_matrix()
    np.testing.assert_allclose(so3.quat_to_rot(q), R_scipy, atol=1e-14)
    np.testing.assert_allclose(np.array(v3.quat_to_rot(tuple(q))), R_scipy, atol=1e-14)


def test_quat_order_is_wxyz():
    # rotation by a about z: (cos a/2, 0, 0, sin a/2)
    a = 0.9
    q = np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])
    np.testing.assert_allclose(so3.quat_to_rot(q), so3.rot_z(a), atol=1e-15)
    np.testing.assert_allclose(so3.to_scipy(q), [0.0, 0.0, math.sin(a / 2), math.cos(a / 2)])
    np.testing.assert_allclose(so3.from_scipy(so3.to_scipy(q)), q)


@SETTINGS
@given(seeds)
def test_rot_quat_round_trips(seed):
    R = random_rot(seed)
    q = so3.rot_to_quat(R)
    assert q[0] >= 0.0
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(so3.quat_to_rot(q), R, atol=1e-14)
    q2 = unit_quat(seed)
    q2b = so3.rot_to_quat(so3.quat_to_rot(q2))
    np.testing.assert_allclose(q2b, q2 if q2[0] >= 0 else -q2, atol=1e-13)


def test_rot_quat_stack():
    Rs = Rotation.random(5, random_state=11).as_matrix()
    qs = so3.rot_to_quat(Rs)
    assert qs.shape == (5, 4)
    assert np.all(qs[:, 0] >= 0)
    np.testing.assert_allclose(so3.quat_to_rot(qs), Rs, atol=1e-14)


@SETTINGS
@given(seeds, seeds)
def test_quat_mul_composes_rotations(s1, s2):
    p, q = unit_quat(s1), unit_quat(s2)
    pq = np.array(v3.quat_mul(tuple(p), tuple(q)))
    np.testing.assert_allclose(so3.quat_to_rot(pq), so3.quat_to_rot(p) @ so3.quat_to_rot(q), atol=1e-13)


@SETTINGS
@given(seeds, vec)
def test_quat_rates_match_matrix_kinematics(seed, w):
    q = unit_quat(seed)
    R = so3.quat_to_rot(q)
    eps = 1e-6
    for rate, expect in ((v3.quat_rate_right, R @ so3.hat(w)), (v3.quat_rate_left, so3.hat(w) @ R)):
        dq = np.array(rate(tuple(q), tuple(map(float, w))))
        dR = (so3.quat_to_rot(q + eps * dq) - so3.quat_to_rot(q - eps * dq)) / (2 * eps)
        np.testing.assert_allclose(dR, expect, atol=1e-7)


# --- misc ----------------------------------------------------------------------------------------


@SETTINGS
@given(vec)
def test_expm_so3_is_exp_of_hat(w):
    from scipy.linalg import expm

    np.testing.assert_allclose(so3.expm_so3(w), expm(so3.hat(w)), atol=1e-9)


def test_orthonormality_error():
    assert so3.orthonormality_error(random_rot(5)) < 1e-14
    assert so3.orthonormality_error(1.001 * np.eye(3)) == pytest.approx(1.001**2 - 1, rel=1e-9)


def test_chol_solve6():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    K = A @ A.T + 6 * np.eye(6)
    b = rng.normal(size=6)
    x = b.copy()
    v3.chol_solve6(K.copy(), x)
    np.testing.assert_allclose(K @ x, b, atol=1e-12)
