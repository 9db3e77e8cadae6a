"""autopilot.allocation: the pseudoinverse thrust allocation (8) and the VA commands (11)-(12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.allocation import F_MIN_N, allocate, allocation_matrix, va_command
from tricopter_common import jit, so3
from tricopter_common.params import paper_model_errors, paper_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
allocate, va_command = jit.from_python(allocate), jit.from_python(va_command)

SETTINGS = settings(max_examples=30, deadline=None)
seeds = st.integers(0, 2**31 - 1)


def lever_arms(seed, vp=None, tilt=math.pi):
    """A_i = Q_i p + b_p_i for random VA rotations (rotation angle up to ``tilt``)."""
    vp = vp or paper_vehicle()
    rng = np.random.default_rng(seed)
    rv = rng.normal(size=(3, 3))
    rv *= (rng.uniform(0, tilt, 3) / np.linalg.norm(rv, axis=1))[:, None]
    Qi = Rotation.from_rotvec(rv).as_matrix()
    return np.array([Qi[i] @ vp.m_p_vec + vp.b_p[i] for i in range(3)])


def my_A(A_i, b_T):
    """Independent construction of A in (8): top rows sum the forces, bottom rows the moments
    A_i x F_i + b_T F_i about the base CM."""
    A = np.zeros((6, 9))
    for i in range(3):
        A[0:3, 3 * i:3 * i + 3] = np.eye(3)
        A[3:6, 3 * i:3 * i + 3] = b_T * np.eye(3) + so3.hat(A_i[i])
    return A


def run_allocate(A_i, b_T, w):
    t = lambda a: tuple(float(c) for c in a)  # noqa: E731
    F = allocate(t(A_i[0]), t(A_i[1]), t(A_i[2]), float(b_T), t(w[:3]), t(w[3:]))
    return np.concatenate(F)


@SETTINGS
@given(seeds)
def test_allocation_matrix_is_force_and_moment_map(seed):
    vp = paper_vehicle()
    A_i = lever_arms(seed)
    A = allocation_matrix(A_i, vp.b_T)
    np.testing.assert_allclose(A, my_A(A_i, vp.b_T), atol=0)
    # physical meaning: for arbitrary thrust vectors, A F = [sum F; sum (A_i x F_i + b_T F_i)]
    F = np.random.default_rng(seed).normal(size=(3, 3))
    wrench = A @ F.ravel()
    np.testing.assert_allclose(wrench[:3], F.sum(0), atol=1e-14)
    np.testing.assert_allclose(wrench[3:], sum(np.cross(A_i[i], F[i]) + vp.b_T * F[i] for i in range(3)), atol=1e-14)


@SETTINGS
@given(seeds, st.floats(0.1, 50.0), st.sampled_from(["truth", "model"]))
def test_allocate_meets_the_wrench_and_is_minimum_norm(seed, scale, which):
    vp = paper_vehicle() if which == "truth" else paper_vehicle().with_errors(paper_model_errors())
    A_i = lever_arms(seed, vp)
    w = np.random.default_rng(seed + 1).normal(size=6) * np.r_[scale, scale, scale,
                                                               0.1 * scale, 0.1 * scale, 0.1 * scale]
    F = run_allocate(A_i, vp.b_T, w)
    A = my_A(A_i, vp.b_T)
    np.testing.assert_allclose(A @ F, w, rtol=0, atol=1e-10 * np.linalg.norm(w), err_msg="A F != w")
    np.testing.assert_allclose(F, np.linalg.pinv(A) @ w, rtol=0, atol=1e-9 * np.linalg.norm(F),
                               err_msg="not the minimum-norm (pseudoinverse) solution")
    # minimum norm: F lies in the row space of A (orthogonal to its null space)
    null = np.linalg.svd(A)[2][6:]
    assert np.max(np.abs(null @ F)) < 1e-9 * np.linalg.norm(F)


def test_allocate_hover_level_base():
    """Level hover, VAs upright: thrust shares the weight with no net moment."""
    vp = paper_vehicle()
    A_i = np.array([vp.b_p[i] + vp.m_p_vec for i in range(3)])
    W = vp.m_total * vp.g
    F = run_allocate(A_i, vp.b_T, np.r_[0.0, 0.0, W, 0.0, 0.0, 0.0]).reshape(3, 3)
    np.testing.assert_allclose(F.sum(0), [0.0, 0.0, W], atol=1e-12)
    # the b_T yaw moments cancel with a small tilt; every thrust is nearly vertical and ~W/3
    for Fi in F:
        assert Fi[2] == pytest.approx(W / 3, rel=2e-2)
        assert math.degrees(math.acos(Fi[2] / np.linalg.norm(Fi))) < 5.0
    wrench = my_A(A_i, vp.b_T) @ F.ravel()
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-12)


@pytest.mark.parametrize("b_T", [0.0, 7.444e-3, 7.444e-3 * 1.033, 0.05])
def test_allocate_various_b_T(b_T):
    A_i = lever_arms(3)
    w = np.array([1.0, -2.0, 11.0, 0.3, -0.2, 0.1])
    F = run_allocate(A_i, b_T, w)
    A = my_A(A_i, b_T)
    np.testing.assert_allclose(F, np.linalg.pinv(A) @ w, atol=1e-11)


def test_allocate_zero_wrench_is_zero():
    np.testing.assert_array_equal(run_allocate(lever_arms(0), 7.444e-3, np.zeros(6)), 0.0)


def test_va_command():
    F = (0.3, -0.4, 12.0)
    n = math.sqrt(0.09 + 0.16 + 144.0)
    for sign in (1.0, -1.0):
        q, w = va_command(F, 3.409e-4, sign, (1.0, 0.0, 0.0))
        np.testing.assert_allclose(q, np.array(F) / n, atol=1e-15)
        assert w == pytest.approx(sign * math.sqrt(n / 3.409e-4), rel=1e-14)
        # the thrust magnitude is reproduced: b_F w^2 = |F|
        assert 3.409e-4 * w * w == pytest.approx(n, rel=1e-13)
    q, w = va_command((0.0, 0.0, 0.1 * F_MIN_N), 3.409e-4, 1.0, (0.0, 1.0, 0.0))
    assert q == (0.0, 1.0, 0.0) and w == 0.0
