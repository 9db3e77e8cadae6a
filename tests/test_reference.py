"""autopilot.reference: smooth, limited (C^3) references from pose setpoint steps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot import reference as refmod
from autopilot.reference import ReferenceLimits, SmoothReference
from tricopter_common import so3

LIM = ReferenceLimits()
TOL = 1.01  # limits are checked on samples with 1 % slack
I3 = np.eye(3)


# --- helpers -------------------------------------------------------------------------------------


def rot(sample: np.ndarray) -> np.ndarray:
    return so3.quat_to_rot(sample[9:13])


def psi(R_d: np.ndarray, R: np.ndarray) -> float:
    return float(so3.psi(R_d, R))


def settle_time(ref: SmoothReference, t0: float, t_max: float = 200.0) -> float:
    """First time at which ref.settled() holds (bisection, settled() is monotone in t)."""
    assert ref.settled(t_max)
    lo, hi = t0, t_max
    if ref.settled(lo):
        return lo
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if ref.settled(mid):
            hi = mid
        else:
            lo = mid
    return hi


def dense(ref: SmoothReference, t0: float, t1: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ts = np.linspace(t0, t1, n)
    S = np.array([ref.sample(t) for t in ts])
    J = np.array([ref.jerk(t) for t in ts])
    return ts, S, J


def norms(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a, axis=1)


def assert_within_limits(S: np.ndarray, J: np.ndarray, lim: ReferenceLimits = LIM) -> None:
    assert norms(S[:, 3:6]).max() <= lim.v_max_m_s * TOL
    assert norms(S[:, 6:9]).max() <= lim.a_max_m_s2 * TOL
    assert norms(J).max() <= lim.j_max_m_s3 * TOL
    assert norms(S[:, 13:16]).max() <= lim.w_max_rad_s * TOL
    assert norms(S[:, 16:19]).max() <= lim.wdot_max_rad_s2 * TOL


def rotvec(v) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(v, dtype=float)).as_matrix()


# --- limits --------------------------------------------------------------------------------------


def test_limits_defaults():
    assert (LIM.v_max_m_s, LIM.a_max_m_s2, LIM.j_max_m_s3, LIM.w_max_rad_s, LIM.wdot_max_rad_s2) == (
        2.0, 2.0, 8.0, 1.0, 2.0)


@pytest.mark.parametrize("field", ["v_max_m_s", "a_max_m_s2", "j_max_m_s3", "w_max_rad_s", "wdot_max_rad_s2"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "fast"])
def test_limits_reject_non_positive_or_non_finite(field, bad):
    with pytest.raises(ValueError, match=field):
        ReferenceLimits(**{field: bad})


# --- at rest -------------------------------------------------------------------------------------


def test_at_rest_initially_samples_the_pose_with_zero_derivatives():
    x0 = np.array([1.0, -2.0, 3.0])
    R0 = so3.rot_y(math.pi / 2) @ so3.rot_x(0.3)
    ref = SmoothReference(LIM, 5.0, x0, R0)
    for t in (4.0, 5.0, 6.0, 1000.0):  # 4.0 is before the start: clamped
        s = ref.sample(t)
        assert s.shape == (19,)
        np.testing.assert_array_equal(s[0:3], x0)
        np.testing.assert_array_equal(s[3:9], 0.0)
        np.testing.assert_allclose(rot(s), R0, atol=1e-12)
        assert abs(np.linalg.norm(s[9:13]) - 1.0) < 1e-15
        np.testing.assert_array_equal(s[13:19], 0.0)
        np.testing.assert_array_equal(ref.jerk(t), 0.0)
        assert ref.settled(t)
    x, R = ref.target
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_allclose(R, R0, atol=1e-15)


def test_target_equal_to_the_current_pose_is_no_motion():
    ref = SmoothReference(LIM, 0.0, [1.0, 2.0, 3.0], so3.rot_x(math.pi))
    before = ref.sample(0.0)
    ref.set_target(1.0, [1.0, 2.0, 3.0], so3.rot_x(math.pi))
    assert ref.settled(1.0)
    np.testing.assert_allclose(ref.sample(1.0), before, atol=1e-15)
    np.testing.assert_allclose(ref.sample(50.0), before, atol=1e-15)


def test_reset_jumps_to_the_pose_at_rest():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [10.0, 0.0, 0.0], so3.rot_x(math.pi))
    ref.reset(2.0, [5.0, 5.0, 5.0], so3.rot_z(1.0))
    s = ref.sample(2.0)
    np.testing.assert_array_equal(s[0:3], [5.0, 5.0, 5.0])
    np.testing.assert_array_equal(s[3:9], 0.0)
    np.testing.assert_allclose(rot(s), so3.rot_z(1.0), atol=1e-12)
    assert ref.settled(2.0)


# --- position step -------------------------------------------------------------------------------


def test_10m_step_reaches_target_within_limits_monotonically():
    u = np.array([2.0, -1.0, 2.0]) / 3.0
    x0 = np.array([1.0, 2.0, 3.0])
    x1 = x0 + 10.0 * u
    t0 = 1.0
    ref = SmoothReference(LIM, t0, x0, I3)
    ref.set_target(t0, x1, I3)
    T_end = settle_time(ref, t0)
    # no profile within v, a, j limits does 10 m faster than the (C^2) S-curve: D/v + v/a + a/j
    assert 6.25 <= T_end - t0 <= 7.0
    ts, S, J = dense(ref, t0, T_end + 0.5, 8001)
    assert_within_limits(S, J)
    assert norms(S[:, 3:6]).max() >= 0.99 * LIM.v_max_m_s  # and it does use them
    assert norms(S[:, 6:9]).max() >= 0.99 * LIM.a_max_m_s2
    # along the straight line, never backwards
    s = (S[:, 0:3] - x0) @ u
    assert np.all(np.diff(s) >= -1e-12)
    np.testing.assert_allclose(S[:, 0:3] - x0 - np.outer(s, u), 0.0, atol=1e-9)
    # attitude untouched
    np.testing.assert_allclose(S[:, 9:13], np.tile([1.0, 0.0, 0.0, 0.0], (ts.size, 1)), atol=1e-15)
    # settled exactly when at rest at the target
    moving = ts < T_end - 1e-6
    assert np.all(norms(S[moving, 0:3] - x1) + norms(S[moving, 3:6]) > 0.0)
    assert not any(ref.settled(t) for t in (t0, t0 + 3.0, T_end - 1e-3))
    assert all(ref.settled(t) for t in (T_end, T_end + 1e-3, T_end + 100.0))
    for t in (T_end, T_end + 0.25, T_end + 100.0):
        sm = ref.sample(t)
        np.testing.assert_allclose(sm[0:3], x1, atol=1e-12)
        np.testing.assert_array_equal(sm[3:9], 0.0)
        np.testing.assert_array_equal(ref.jerk(t), 0.0)
    np.testing.assert_allclose(ref.sample(t0 - 1.0), ref.sample(t0), atol=0.0)  # clamped


def test_short_step_is_limited_too():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.05, -0.02], I3)
    T_end = settle_time(ref, 0.0)
    assert 0.1 < T_end < 1.0
    _, S, J = dense(ref, 0.0, T_end, 2001)
    assert_within_limits(S, J)
    np.testing.assert_allclose(ref.sample(T_end)[0:3], [0.0, 0.05, -0.02], atol=1e-15)


# --- attitude step -------------------------------------------------------------------------------

ATT_CASES = {
    "upside down (180 deg roll)": (I3, so3.rot_x(math.pi)),
    "90 deg roll": (I3, so3.rot_x(math.pi / 2)),
    "180 deg about an oblique axis from a yawed start": (
        so3.rot_z(0.4), so3.rot_z(0.4) @ rotvec(math.pi * np.array([1.0, -2.0, 2.0]) / 3.0)),
    "generic": (so3.rot_y(0.3), so3.rot_x(2.5) @ so3.rot_z(1.0)),
}


@pytest.mark.parametrize("case", list(ATT_CASES))
def test_attitude_step_reaches_target_within_limits_with_consistent_rates(case):
    R0, R1 = ATT_CASES[case]
    t0 = 0.5
    x = np.array([0.0, 0.0, 2.0])
    ref = SmoothReference(LIM, t0, x, R0)
    ref.set_target(t0, x, R1)
    T_end = settle_time(ref, t0)
    angle = np.linalg.norm(Rotation.from_matrix(R0.T @ R1).as_rotvec())
    # never faster than rate-limited bang-bang (angle/w + w/wdot), not much slower either
    assert angle / LIM.w_max_rad_s + LIM.w_max_rad_s / LIM.wdot_max_rad_s2 <= T_end - t0 <= angle + 1.0
    assert psi(R1, rot(ref.sample(T_end))) < 1e-9
    assert psi(R1, rot(ref.sample(T_end + 10.0))) < 1e-9
    assert np.linalg.norm(Rotation.from_matrix(R1.T @ rot(ref.sample(T_end - 0.1))).as_rotvec()) > 1e-5
    ts, S, J = dense(ref, t0, T_end, 4001)
    assert_within_limits(S, J)
    np.testing.assert_array_equal(S[:, 0:9], np.tile(np.r_[x, np.zeros(6)], (ts.size, 1)))
    assert np.all(np.sum(S[1:, 9:13] * S[:-1, 9:13], axis=1) > 0.0)  # quaternion sign continuous
    # body rate: dR/dt = R S(w), checked by finite differences of the attitude
    h = 1e-4
    for t in np.linspace(t0 + 2 * h, T_end - 2 * h, 41):
        s = ref.sample(t)
        R, w = rot(s), s[13:16]
        Rp, Rm = rot(ref.sample(t + h)), rot(ref.sample(t - h))
        assert np.max(np.abs(Rp - R @ so3.expm_so3(w * h))) < 1e-6
        w_fd = Rotation.from_matrix(Rm.T @ Rp).as_rotvec() / (2 * h)
        np.testing.assert_allclose(w_fd, w, atol=1e-6)
        # angular acceleration: finite difference of the body rate
        hw = 1e-5
        wd_fd = (ref.sample(t + hw)[13:16] - ref.sample(t - hw)[13:16]) / (2 * hw)
        np.testing.assert_allclose(wd_fd, s[16:19], atol=1e-6)


def test_180_deg_roll_duration_and_peaks():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.0, 0.0], so3.rot_x(math.pi))
    T_end = settle_time(ref, 0.0)
    assert T_end == pytest.approx(math.pi + 1.875 * LIM.w_max_rad_s / LIM.wdot_max_rad_s2, rel=1e-4)
    _, S, _ = dense(ref, 0.0, T_end, 4001)
    assert norms(S[:, 13:16]).max() == pytest.approx(LIM.w_max_rad_s, rel=1e-3)
    assert norms(S[:, 16:19]).max() == pytest.approx(LIM.wdot_max_rad_s2, rel=1e-3)
    np.testing.assert_allclose(S[:, [13, 14, 15]][:, 1:], 0.0, atol=1e-12)  # about x only


# --- replanning ----------------------------------------------------------------------------------


def _replanned(t_r: float):
    """A reference flying a 10 m step with a 180 deg roll, and the same one replanned at t_r."""
    args = (LIM, 0.0, [0.0, 0.0, 0.0], I3)
    old, new = SmoothReference(*args), SmoothReference(*args)
    for r in (old, new):
        r.set_target(0.0, [10.0, 0.0, 0.0], so3.rot_x(math.pi))
    new.set_target(t_r, [-3.0, 4.0, 1.0], rotvec([0.5, -1.2, 2.0]))
    return old, new


@pytest.mark.parametrize("t_r", [0.6, 1.4, 3.0])  # mid-ramp (both), mid-ramp (position), cruise
def test_replanning_mid_motion_is_continuous(t_r):
    old, new = _replanned(t_r)
    a, b = old.sample(t_r), new.sample(t_r)
    assert np.linalg.norm(a[6:9]) > 0.1 or t_r == 3.0  # really mid-motion
    np.testing.assert_allclose(b[0:9], a[0:9], rtol=0, atol=1e-9)  # x, v, a
    np.testing.assert_allclose(rot(b), rot(a), rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[13:19], a[13:19], rtol=0, atol=1e-9)  # w, w'
    np.testing.assert_allclose(new.jerk(t_r), old.jerk(t_r), rtol=0, atol=1e-9)
    # the derivative of w' too: one-sided second-order differences, old from the left, new from the right
    h = 1e-5
    wd = lambda r, t: r.sample(t)[16:19]  # noqa: E731
    left = (3 * wd(old, t_r) - 4 * wd(old, t_r - h) + wd(old, t_r - 2 * h)) / (2 * h)
    right = (-3 * wd(new, t_r) + 4 * wd(new, t_r + h) - wd(new, t_r + 2 * h)) / (2 * h)
    np.testing.assert_allclose(right, left, rtol=0, atol=1e-5)
    # and it does go elsewhere, within the limits
    T_end = settle_time(new, t_r)
    np.testing.assert_allclose(new.sample(T_end)[0:3], [-3.0, 4.0, 1.0], atol=1e-12)
    assert psi(rotvec([0.5, -1.2, 2.0]), rot(new.sample(T_end))) < 1e-9
    _, S, J = dense(new, t_r, T_end, 3001)
    assert_within_limits(S, J)


def test_replanning_on_a_curved_attitude_path_keeps_all_derivatives_continuous():
    # the first replan makes the attitude path curved (w not parallel to w'); replan again on it
    t_r1, t_r2 = 0.6, 1.3
    _, ref = _replanned(t_r1)
    again = _replanned(t_r1)[1]
    again.set_target(t_r2, [2.0, 2.0, 2.0], so3.rot_y(-2.0) @ so3.rot_z(1.0))
    a, b = ref.sample(t_r2), again.sample(t_r2)
    assert np.linalg.norm(np.cross(a[13:16], a[16:19])) > 0.01  # really curved there
    np.testing.assert_allclose(b[0:9], a[0:9], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rot(b), rot(a), rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[13:19], a[13:19], rtol=0, atol=1e-9)
    h = 1e-5
    wd = lambda r, t: r.sample(t)[16:19]  # noqa: E731
    left = (3 * wd(ref, t_r2) - 4 * wd(ref, t_r2 - h) + wd(ref, t_r2 - 2 * h)) / (2 * h)
    right = (-3 * wd(again, t_r2) + 4 * wd(again, t_r2 + h) - wd(again, t_r2 + 2 * h)) / (2 * h)
    np.testing.assert_allclose(right, left, rtol=0, atol=1e-5)


def test_third_derivative_exists_and_is_continuous_across_replanning():
    t_r = 0.6
    old, new = _replanned(t_r)

    def state(t):  # the reference as flown: the old plan before t_r, the new one from t_r on
        r = old if t < t_r else new
        return r.sample(t), r.jerk(t)

    h = 1e-5
    ts = np.r_[np.linspace(0.05, t_r - 3 * h, 60), np.linspace(t_r + 3 * h, 9.0, 240)]
    for t in ts:
        _, j = state(t)
        a_fd = (state(t + h)[0][6:9] - state(t - h)[0][6:9]) / (2 * h)
        np.testing.assert_allclose(a_fd, j, rtol=0, atol=1e-5)
    # bounded snap: no jerk jump larger than 1000 m/s^4 * 1 ms anywhere
    grid = np.linspace(0.0, 9.0, 9001)
    J = np.array([state(t)[1] for t in grid])
    assert np.max(np.abs(np.diff(J, axis=0))) < 1000.0 * (grid[1] - grid[0])
    np.testing.assert_allclose(new.jerk(t_r), old.jerk(t_r), rtol=0, atol=1e-9)
    assert np.linalg.norm(old.jerk(t_r)) > 0.1  # mid-ramp: the jerk is really non-zero there
    # white box: no jump at the joins of the polynomial pieces of either plan
    eps = 1e-9
    for r in (old, new):
        t_plan = 0.0 if r is old else t_r
        for knot in np.r_[r._pos.starts[1:], r._att.starts[1:], r._pos.duration, r._att.duration]:
            t = t_plan + knot
            a, b = r.sample(t - eps), r.sample(t + eps)
            np.testing.assert_allclose(b[0:9], a[0:9], rtol=0, atol=1e-6)
            np.testing.assert_allclose(r.jerk(t + eps), r.jerk(t - eps), rtol=0, atol=1e-6)
            np.testing.assert_allclose(b[13:19], a[13:19], rtol=0, atol=1e-6)


# --- feed-forward --------------------------------------------------------------------------------


def test_feed_forward_target_moves_and_reference_joins_it():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    x1, vff, aff = np.array([5.0, 0.0, 1.0]), np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.1])
    ref.set_target(1.0, x1, I3, v_ff=vff, a_ff=aff)
    s = ref.sample(1.0)
    np.testing.assert_allclose(s[0:9], 0.0, atol=1e-12)  # continuous at the set time
    T_end = settle_time(ref, 1.0)
    for t in (T_end, T_end + 2.0):
        tau = t - 1.0
        s = ref.sample(t)
        np.testing.assert_allclose(s[0:3], x1 + vff * tau + aff * tau**2 / 2, atol=1e-9)
        np.testing.assert_allclose(s[3:6], vff + aff * tau, atol=1e-9)
        np.testing.assert_allclose(s[6:9], aff, atol=1e-9)
    x, _ = ref.target
    np.testing.assert_array_equal(x, x1)


# --- bad input -----------------------------------------------------------------------------------


def _snapshot(ref):
    times = (0.0, 1.0, 1.7, 4.0, 30.0)
    return [ref.sample(t) for t in times], [ref.jerk(t) for t in times], [ref.settled(t) for t in times], ref.target


BAD_CALLS = {
    "NaN target": dict(x_target=[math.nan, 0.0, 0.0]),
    "inf target": dict(x_target=[0.0, math.inf, 0.0]),
    "short target": dict(x_target=[1.0, 2.0]),
    "NaN in R": dict(R_target=np.where(np.eye(3) > 0, math.nan, 0.0)),
    "scaled R": dict(R_target=1.01 * so3.rot_z(0.3)),
    "reflection": dict(R_target=np.diag([1.0, 1.0, -1.0])),
    "R off by 1e-4": dict(R_target=so3.rot_z(0.3) + 1e-4 * np.arange(9.0).reshape(3, 3) / 9),
    "2x2 R": dict(R_target=np.eye(2)),
    "NaN time": dict(t=math.nan),
    "NaN v_ff": dict(v_ff=[0.0, math.nan, 0.0]),
    "inf a_ff": dict(a_ff=[0.0, 0.0, -math.inf]),
    "None target": dict(x_target=None),
}


@pytest.mark.parametrize("case", list(BAD_CALLS))
def test_bad_input_raises_and_leaves_the_reference_unchanged(case):
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.5, [3.0, 0.0, 0.0], so3.rot_x(math.pi / 2))
    before = _snapshot(ref)
    call = dict(t=1.0, x_target=[0.0, 5.0, 0.0], R_target=so3.rot_y(1.0))
    call.update(BAD_CALLS[case])
    with pytest.raises(ValueError):
        ref.set_target(**call)
    after = _snapshot(ref)
    for b, a in zip(before[0] + before[1], after[0] + after[1]):
        np.testing.assert_array_equal(a, b)
    assert before[2] == after[2]
    np.testing.assert_array_equal(before[3][0], after[3][0])
    np.testing.assert_array_equal(before[3][1], after[3][1])


def test_bad_pose_in_constructor_and_reset():
    with pytest.raises(ValueError):
        SmoothReference(LIM, 0.0, [0.0, math.nan, 0.0], I3)
    with pytest.raises(ValueError):
        SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], 2.0 * I3)
    ref = SmoothReference(LIM, 0.0, [1.0, 0.0, 0.0], I3)
    with pytest.raises(ValueError):
        ref.reset(0.0, [0.0, 0.0, 0.0], np.diag([-1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(ref.sample(0.0)[0:3], [1.0, 0.0, 0.0])


def test_nearly_orthonormal_rotation_is_accepted_and_projected():
    R = so3.rot_z(0.3) + 1e-8 * np.arange(9.0).reshape(3, 3)
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.0, 0.0], R)
    _, R_t = ref.target
    assert so3.orthonormality_error(R_t) < 1e-14
    assert psi(R_t, rot(ref.sample(settle_time(ref, 0.0)))) < 1e-9


# --- internal consistency ------------------------------------------------------------------------


def test_vectorised_rates_used_by_the_limit_checks_match_the_sampled_ones():
    rng = np.random.default_rng(3)
    phi, d1, d2, d3 = (rng.normal(size=(20, 3)) * s for s in (1.5, 1.0, 2.0, 4.0))
    w, wd, wdd = refmod._body_rates(phi, d1, d2, d3)
    for i in range(20):
        w1, wd1, wdd1 = refmod._body_rates_one(phi[i], d1[i], d2[i], d3[i])
        np.testing.assert_allclose([w1, wd1, wdd1], [w[i], wd[i], wdd[i]], rtol=1e-12, atol=1e-12)
    # w = J_r(phi) phi' with the closed-form right Jacobian
    for i in range(20):
        th = np.linalg.norm(phi[i])
        S = so3.hat(phi[i])
        Jr = np.eye(3) - (1 - math.cos(th)) / th**2 * S + (th - math.sin(th)) / th**3 * S @ S
        np.testing.assert_allclose(w[i], Jr @ d1[i], rtol=1e-12, atol=1e-12)


# --- properties ----------------------------------------------------------------------------------

seeds = st.integers(0, 2**31 - 1)


@settings(max_examples=25, deadline=None)
@given(seeds, st.floats(0.0, 20.0), seeds, seeds)
def test_random_steps_respect_limits_and_reach_target(dir_seed, length, seed0, seed1):
    d = np.random.default_rng(dir_seed).normal(size=3)
    x0 = np.array([1.0, -1.0, 2.0])
    x1 = x0 + length * d / np.linalg.norm(d)
    R0 = Rotation.random(random_state=seed0).as_matrix()
    R1 = Rotation.random(random_state=seed1).as_matrix()
    ref = SmoothReference(LIM, 0.0, x0, R0)
    ref.set_target(0.0, x1, R1)
    T_end = settle_time(ref, 0.0)
    assert T_end <= 20.0 / LIM.v_max_m_s + 3.0
    _, S, J = dense(ref, 0.0, T_end, 1500)
    assert_within_limits(S, J)
    end = ref.sample(T_end)
    np.testing.assert_allclose(end[0:3], x1, atol=1e-9)
    np.testing.assert_array_equal(end[3:9], 0.0)
    assert psi(R1, rot(end)) < 1e-9


@settings(max_examples=12, deadline=None)
@given(seeds, st.floats(0.0, 6.0), seeds)
def test_random_replans_mid_flight_are_continuous_within_limits(seed, t_r, seed_rot):
    rng = np.random.default_rng(seed)
    x1, x2 = rng.uniform(-10.0, 10.0, 3), rng.uniform(-10.0, 10.0, 3)
    R1 = Rotation.random(random_state=seed_rot).as_matrix()
    R2 = Rotation.random(random_state=seed_rot + 1).as_matrix()
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, x1, R1)
    before, jerk_before = ref.sample(t_r), ref.jerk(t_r)
    ref.set_target(t_r, x2, R2)
    after = ref.sample(t_r)
    np.testing.assert_allclose(after[0:9], before[0:9], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rot(after), rot(before), rtol=0, atol=1e-9)
    np.testing.assert_allclose(after[13:19], before[13:19], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.jerk(t_r), jerk_before, rtol=0, atol=1e-9)
    T_end = settle_time(ref, t_r)
    _, S, J = dense(ref, t_r, T_end, 1500)
    assert_within_limits(S, J)
    np.testing.assert_allclose(ref.sample(T_end)[0:3], x2, atol=1e-9)
    assert psi(R2, rot(ref.sample(T_end))) < 1e-9
