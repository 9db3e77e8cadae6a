"""tricopter_common.layout: the names cover the state y and the reference r exactly once, the int
offsets for the kernels agree with the slices, and make_state / unpack / pack_reference go through
the names."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from autopilot.trajectories import pack_reference
from plant.state import make_state, unpack
from tricopter_common import layout as L
from tricopter_common import so3
from tricopter_common.layout import N_STATE, N_VA, QUAT_SLICES, REF, REF_SIZE, STATE, va_q, va_w


def coverage(parts: list[slice], size: int) -> np.ndarray:
    """How many of the parts hold each index of a vector of this size (1 everywhere: a partition)."""
    hits = np.zeros(size, dtype=int)
    for sl in parts:
        assert sl.step is None and 0 <= sl.start < sl.stop <= size, sl
        hits[sl] += 1
    return hits


STATE_PARTS = {"X": STATE.X, "Q": STATE.Q, "V": STATE.V, "W": STATE.W,
               **{f"va_q({i})": va_q(i) for i in range(N_VA)}, **{f"va_w({i})": va_w(i) for i in range(N_VA)}}
REF_PARTS = {"X": REF.X, "V": REF.V, "A": REF.A, "Q": REF.Q, "W": REF.W, "W_DOT": REF.W_DOT}


def test_state_parts_cover_y_exactly_once():
    np.testing.assert_array_equal(coverage(list(STATE_PARTS.values()), N_STATE), 1)
    assert N_STATE == 34  # the wire format (tricopter_common/messages.py) and the docs say 34
    widths = {name: sl.stop - sl.start for name, sl in STATE_PARTS.items()}
    assert widths == {"X": 3, "Q": 4, "V": 3, "W": 3, **{f"va_q({i})": 4 for i in range(N_VA)},
                      **{f"va_w({i})": 3 for i in range(N_VA)}}


def test_ref_parts_cover_r_exactly_once():
    np.testing.assert_array_equal(coverage(list(REF_PARTS.values()), REF_SIZE), 1)
    assert REF_SIZE == 19
    assert all(sl.stop - sl.start == (4 if name == "Q" else 3) for name, sl in REF_PARTS.items())


def test_kernel_offsets_match_the_slices():
    assert (STATE.X.start, STATE.Q.start, STATE.V.start, STATE.W.start) == (L.Y_X, L.Y_Q, L.Y_V, L.Y_W)
    assert tuple(sl.start for sl in REF_PARTS.values()) == (L.R_X, L.R_V, L.R_A, L.R_Q, L.R_W, L.R_W_DOT)
    for i in range(N_VA):
        o = L.Y_VA0 + L.Y_VA_STRIDE * i  # as the kernels compute it
        assert va_q(i) == slice(o, o + 4) and va_w(i) == slice(o + L.Y_VA_W, o + L.Y_VA_W + 3)
    assert (STATE.Q, *(va_q(i) for i in range(N_VA))) == QUAT_SLICES
    assert tuple(sl.start for sl in QUAT_SLICES) == L.Y_QUATS
    # plain ints: numba compiles module-level ints (and tuples of them) in as constants
    assert all(type(v) is int for v in (L.Y_X, L.Y_Q, L.Y_V, L.Y_W, L.Y_VA0, L.Y_VA_STRIDE, L.Y_VA_W,
                                         L.R_X, L.R_V, L.R_A, L.R_Q, L.R_W, L.R_W_DOT, *L.Y_QUATS))


def test_make_state_and_unpack_round_trip_through_the_names():
    rng = np.random.default_rng(3)
    R = Rotation.random(1 + N_VA, random_state=4).as_matrix()
    x, v, w = rng.normal(size=(3, 3))
    om = rng.normal(size=(N_VA, 3))
    y = make_state(x=x, R_wb=R[0], v=v, omega_b=w, R_bi=R[1:], omega_m=om)
    assert y.shape == (N_STATE,)
    # each quantity sits in its named part
    np.testing.assert_array_equal(y[STATE.X], x)
    np.testing.assert_array_equal(y[STATE.V], v)
    np.testing.assert_array_equal(y[STATE.W], w)
    np.testing.assert_array_equal(y[STATE.Q], so3.rot_to_quat(R[0]))
    for i in range(N_VA):
        np.testing.assert_array_equal(y[va_q(i)], so3.rot_to_quat(R[1 + i]))
        np.testing.assert_array_equal(y[va_w(i)], om[i])
    # and back: y -> quantities -> y
    s = unpack(y)
    np.testing.assert_allclose(s["R_wb"], R[0], atol=1e-14)
    np.testing.assert_allclose(s["R_bi"], R[1:], atol=1e-14)
    y2 = make_state(x=s["x"], R_wb=s["R_wb"], v=s["v"], omega_b=s["omega_b"], R_bi=s["R_bi"], omega_m=s["omega_m"])
    np.testing.assert_allclose(y2, y, rtol=0, atol=1e-14)
    # a stack of states unpacks part by part
    st = unpack(np.stack([y, y2, y]))
    np.testing.assert_array_equal(st["omega_m"][2], om)
    assert st["R_bi"].shape == (3, N_VA, 3, 3)


def test_pack_reference_fills_the_named_parts():
    rng = np.random.default_rng(5)
    x, v, a, w, wd = rng.normal(size=(5, 3))
    R = Rotation.random(random_state=6).as_matrix()
    r = pack_reference(x, v, a, R, w, wd)
    assert r.shape == (1, REF_SIZE)
    r = r[0]
    for sl, want in ((REF.X, x), (REF.V, v), (REF.A, a), (REF.Q, so3.rot_to_quat(R)), (REF.W, w), (REF.W_DOT, wd)):
        np.testing.assert_array_equal(r[sl], want)
