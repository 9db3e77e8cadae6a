"""autopilot.allocation: the pseudoinverse thrust allocation (8) and the VA commands (11)-(12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.allocation import (
    F_MIN_N,
    VA_FREE,
    VA_JAMMED,
    VA_LOST,
    allocate,
    allocate_faulty,
    allocation_matrix,
    va_command,
)
from tricopter_common import jit, so3
from tricopter_common.params import paper_model_errors, paper_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
allocate, va_command = jit.from_python(allocate), jit.from_python(va_command)
allocate_faulty = jit.from_python(allocate_faulty)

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


# --- the allocation on the actuators left (docs/faults.md "Reallocation") ------------------------
def run_faulty(A_i, b_T, w, q, modes):
    t = lambda a: tuple(float(c) for c in a)  # noqa: E731
    F = allocate_faulty(t(A_i[0]), t(A_i[1]), t(A_i[2]), float(b_T), t(w[:3]), t(w[3:]), t(q[0]), t(q[1]),
                        t(q[2]), *map(float, modes))
    return np.array(F)


def faulty_columns(A_i, b_T, q, modes):
    """The wrench map of the actuators left, built independently: a free VA's three columns of
    (8), a jammed one's single column [q_i; (b_T I + S(A_i)) q_i], none for a lost rotor."""
    A = my_A(A_i, b_T)
    cols = []
    for i, m in enumerate(modes):
        if m == VA_FREE:
            cols.append(A[:, 3 * i:3 * i + 3])
        elif m == VA_JAMMED:
            cols.append(A[:, 3 * i:3 * i + 3] @ q[i][:, None])
    return np.hstack(cols)


def _hover_wrench(vp, rng):
    """Near a hover: the weight up the body's z, small accelerations and torques."""
    return np.r_[rng.normal(0.0, 1.0, 3) + (0.0, 0.0, vp.m_total * vp.g), rng.normal(0.0, 0.05, 3)]


@SETTINGS
@given(seeds)
def test_the_faulty_allocation_with_every_va_free_is_the_allocation(seed):
    vp = paper_vehicle()
    rng = np.random.default_rng(seed)
    A_i, w, q = lever_arms(seed, vp, tilt=0.3), _hover_wrench(vp, rng), np.tile((0.0, 0.0, 1.0), (3, 1))
    F = run_faulty(A_i, vp.b_T, w, q, (VA_FREE,) * 3)
    np.testing.assert_allclose(F.ravel(), run_allocate(A_i, vp.b_T, w), rtol=0, atol=1e-5 * np.linalg.norm(w))


@SETTINGS
@given(seeds, st.integers(0, 2))
def test_a_jammed_va_thrusts_along_its_axis_and_the_wrench_is_still_met(seed, j):
    """Seven unknowns for six: still fully actuated. The jammed VA's thrust is s q_j, s >= 0, the
    wrench is met, and the thrusts are the minimum-norm ones of the reduced map."""
    vp = paper_vehicle()
    rng = np.random.default_rng(seed)
    A_i, w = lever_arms(seed, vp, tilt=0.3), _hover_wrench(vp, rng)
    q = np.tile((0.0, 0.0, 1.0), (3, 1))
    q[j] = so3.rot_x(rng.uniform(-0.6, 0.6)) @ so3.rot_y(rng.uniform(-0.6, 0.6)) @ q[j]  # jammed off upright
    modes = [VA_FREE] * 3
    modes[j] = VA_JAMMED
    F = run_faulty(A_i, vp.b_T, w, q, modes)
    s_j = float(F[j] @ q[j])
    assert s_j > 0.0 and np.linalg.norm(np.cross(F[j], q[j])) < 1e-12 * max(1.0, np.linalg.norm(F[j]))
    np.testing.assert_allclose(my_A(A_i, vp.b_T) @ F.ravel(), w, rtol=0, atol=1e-4 * np.linalg.norm(w))
    C = faulty_columns(A_i, vp.b_T, q, modes)
    x = np.linalg.lstsq(C, w, rcond=None)[0]  # min-norm, in column order: F_i (3) or s_j (1) per VA
    k = 0
    for i in range(3):
        if i == j:
            assert s_j == pytest.approx(x[k], rel=1e-4)
            k += 1
        else:
            np.testing.assert_allclose(F[i], x[k:k + 3], rtol=0, atol=1e-4 * np.linalg.norm(x))
            k += 3


@SETTINGS
@given(seeds, st.integers(0, 2))
def test_a_lost_rotor_gets_no_thrust_and_the_others_the_least_squares_wrench(seed, j):
    """The two rotors left have a map of rank 5 (det [I, I; B_a, B_b] = det S(A_b - A_a) = 0): the
    wrench is met but for its component outside that map, as numpy's least squares would."""
    vp = paper_vehicle()
    rng = np.random.default_rng(seed)
    A_i, w = lever_arms(seed, vp, tilt=0.3), _hover_wrench(vp, rng)
    q = np.tile((0.0, 0.0, 1.0), (3, 1))
    modes = [VA_FREE] * 3
    modes[j] = VA_LOST
    F = run_faulty(A_i, vp.b_T, w, q, modes)
    assert np.all(F[j] == 0.0)
    C = faulty_columns(A_i, vp.b_T, q, modes)
    assert np.linalg.matrix_rank(C, tol=1e-9) == 5
    x = np.linalg.lstsq(C, w, rcond=None)[0]
    np.testing.assert_allclose(np.delete(F, j, axis=0).ravel(), x, rtol=0, atol=1e-4 * np.linalg.norm(x))


def test_a_jammed_va_asked_to_pull_is_dropped():
    """A jammed rotor's thrust can only push along its axis: asked for s < 0 it gets none, and the
    others fly as if it were lost."""
    vp = paper_vehicle()
    A_i = lever_arms(3, vp, tilt=0.0)
    q = np.tile((0.0, 0.0, 1.0), (3, 1))
    q[0] = -q[0]  # jammed pointing down: a hover would need it to pull
    w = np.r_[0.0, 0.0, vp.m_total * vp.g, 0.0, 0.0, 0.0]
    F = run_faulty(A_i, vp.b_T, w, q, (VA_JAMMED, VA_FREE, VA_FREE))
    np.testing.assert_array_equal(F[0], 0.0)
    np.testing.assert_allclose(F, run_faulty(A_i, vp.b_T, w, q, (VA_LOST, VA_FREE, VA_FREE)), atol=0)
