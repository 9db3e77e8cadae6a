"""autopilot.two_rotor: the wrench two rotors can make, and the edge-on attitude that holds the pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.allocation import VA_FREE, VA_JAMMED, VA_LOST, allocate_faulty, allocation_matrix
from autopilot.two_rotor import A_MAX, TILT_KV, TILT_KX, lost_rotor, null_direction, tilted_reference, torque_first
from tricopter_common import jit
from tricopter_common.params import paper_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
allocate_faulty = jit.from_python(allocate_faulty)
torque_first, null_direction = jit.from_python(torque_first), jit.from_python(null_direction)
tilted_reference, lost_rotor = jit.from_python(tilted_reference), jit.from_python(lost_rotor)

SETTINGS = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**31 - 1)
VP = paper_vehicle()
M_TOT, G = VP.m_b + 3 * VP.m_p, VP.g
t3 = lambda a: tuple(float(c) for c in a)  # noqa: E731
m3 = lambda R: tuple(t3(r) for r in R)  # noqa: E731


def lever_arms(rng):
    """A_i = Q_i p + b_p_i for random VA rotations."""
    Qi = Rotation.from_rotvec(rng.normal(size=(3, 3))).as_matrix()
    return np.array([Qi[i] @ VP.m_p_vec + VP.b_p[i] for i in range(3)])


def test_the_lost_rotor_is_named_only_when_the_two_others_are_free():
    assert lost_rotor(VA_FREE, VA_FREE, VA_FREE) == -1
    assert [lost_rotor(*m) for m in ((VA_LOST, VA_FREE, VA_FREE), (VA_FREE, VA_LOST, VA_FREE),
                                     (VA_FREE, VA_FREE, VA_LOST))] == [0, 1, 2]
    assert lost_rotor(VA_LOST, VA_JAMMED, VA_FREE) == -1  # two faults: not this mode
    assert lost_rotor(VA_LOST, VA_LOST, VA_FREE) == -1


@SETTINGS
@given(seeds, st.integers(0, 2))
def test_torque_first_keeps_the_torque_and_gives_a_wrench_the_two_rotors_make_exactly(seed, lost):
    rng = np.random.default_rng(seed)
    A = lever_arms(rng)
    a, b = A[(lost + 1) % 3], A[(lost + 2) % 3]
    w = rng.normal(size=6) * np.array([5, 5, 15, 0.5, 0.5, 0.5])
    F = np.array(torque_first(t3(a), t3(b), VP.b_T, t3(w[:3]), t3(w[3:])))
    u, nt = (np.array(v) for v in null_direction(t3(a), t3(b), VP.b_T))
    assert abs(nt @ F + u @ w[3:]) < 1e-9 * (1 + np.abs(w).max())  # in the range of the two rotors
    assert np.linalg.norm(np.cross(F - w[:3], nt)) < 1e-9 * (1 + np.abs(w).max())  # moved along n_t only
    # the left null vector: n^T [I, I; B_a, B_b] = 0, with B = b_T I + S(A)
    A2 = allocation_matrix(np.array([a, b, a]), VP.b_T)[:, :6]
    assert np.abs(np.concatenate([nt, u]) @ A2).max() < 1e-12
    modes = [VA_FREE] * 3
    modes[lost] = VA_LOST
    q = (0.0, 0.0, 1.0)
    Fs = allocate_faulty(t3(A[0]), t3(A[1]), t3(A[2]), VP.b_T, t3(F), t3(w[3:]), q, q, q, *modes)
    made = allocation_matrix(A, VP.b_T) @ np.concatenate(Fs)
    assert np.linalg.norm(made - np.concatenate([F, w[3:]])) < 1e-4 * (1 + np.abs(w).max())
    assert np.linalg.norm(Fs[lost]) == 0.0


def _tilted(Q, Qd, a, b, ex, ev, ad, mem):
    return np.array(tilted_reference(m3(Q), m3(Qd), t3(a), t3(b), VP.b_T, t3(ex), t3(ev), t3(ad), M_TOT, G,
                                     mem, 0))


@SETTINGS
@given(seeds)
def test_the_edge_on_reference_turns_about_the_rotors_line_until_the_force_lies_in_their_plane(seed):
    rng = np.random.default_rng(seed)
    A = lever_arms(rng)
    a, b = A[1], A[2]
    Q = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
    Qd = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
    ex, ev, ad = rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3
    mem = np.zeros(3)
    Qd2 = _tilted(Q, Qd, a, b, ex, ev, ad, mem)
    assert np.allclose(Qd2.T @ Qd2, np.eye(3), atol=1e-12)
    u, nt = (np.array(v) for v in null_direction(t3(a), t3(b), VP.b_T))
    R = Qd.T @ Qd2  # a rotation about u, by the angle kept in mem
    assert np.allclose(R @ u, u, atol=1e-12)
    assert Rotation.from_matrix(R).magnitude() == pytest.approx(abs(math.remainder(mem[0], 2 * math.pi)), abs=1e-9)
    acc = ad - TILT_KV * ev - TILT_KX * ex
    acc *= min(1.0, A_MAX / np.linalg.norm(acc))
    f = M_TOT * (acc + [0.0, 0.0, G])
    nh = nt / np.linalg.norm(nt)
    # the force is normal to n_t: the torque it needs about u is none (where any angle can do it)
    g_b = Qd.T @ f / np.linalg.norm(f)
    reachable = abs(u @ nh) * abs(u @ g_b) <= np.linalg.norm(nh - (u @ nh) * u) * np.linalg.norm(g_b - (u @ g_b) * u)
    if reachable:
        assert abs((Qd2 @ nh) @ f) < 1e-9 * np.linalg.norm(f)
    # of the two such angles, the nearer: a small change of the error moves it a little
    th = mem[0]
    _tilted(Q, Qd, a, b, ex + 0.001, ev, ad, mem)
    assert abs(mem[0] - th) < 0.05


def test_the_first_angle_is_the_one_nearest_the_attitude_and_the_lean_turns_it_toward_level():
    A = np.array(VP.b_p, dtype=float)
    a, b = A[1], A[2]
    u = (a - b) / np.linalg.norm(a - b)
    z = np.zeros(3)
    for sign in (1.0, -1.0):  # the base already rolling one way about the line picks that side
        Q = Rotation.from_rotvec(sign * math.radians(20.0) * u).as_matrix()
        mem = np.zeros(3)
        _tilted(Q, np.eye(3), a, b, z, z, z, mem)
        assert math.copysign(1.0, mem[0]) == sign and abs(abs(mem[0]) - math.pi / 2) < math.radians(5.0)
        mem[2] = math.radians(15.0)  # leaning: the angle is held, and turned toward level
        th = mem[0]
        Qd2 = _tilted(Q, np.eye(3), a, b, z + 1.0, z, z, mem)  # an error that would move it
        assert mem[0] == th
        assert Rotation.from_matrix(Qd2).magnitude() == pytest.approx(abs(th) - math.radians(15.0), abs=1e-9)
