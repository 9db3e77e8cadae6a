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
from tricopter_common.layout import REF

LIM = ReferenceLimits()
TOL = 1.01  # limits are checked on samples with 1 % slack
I3 = np.eye(3)
# runs of r's parts (tricopter_common.layout), and the tail of the reference's extended state
XVA = slice(REF.X.start, REF.A.stop)  # x_d, v_d, a_d
V_A = slice(REF.V.start, REF.A.stop)  # v_d, a_d
RATES = slice(REF.W.start, REF.W_DOT.stop)  # w_d, w_d'
JERK = slice(refmod._ST_JERK, refmod._ST_JERK + 3)
W_DDOT = slice(refmod._ST_W_DDOT, refmod._ST_W_DDOT + 3)


# --- helpers -------------------------------------------------------------------------------------


def rot(sample: np.ndarray) -> np.ndarray:
    return so3.quat_to_rot(sample[REF.Q])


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
    assert norms(S[:, REF.V]).max() <= lim.v_max_m_s * TOL
    assert norms(S[:, REF.A]).max() <= lim.a_max_m_s2 * TOL
    assert norms(J).max() <= lim.j_max_m_s3 * TOL
    assert norms(S[:, REF.W]).max() <= lim.w_max_rad_s * TOL
    assert norms(S[:, REF.W_DOT]).max() <= lim.wdot_max_rad_s2 * TOL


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
        np.testing.assert_array_equal(s[REF.X], x0)
        np.testing.assert_array_equal(s[V_A], 0.0)
        np.testing.assert_allclose(rot(s), R0, atol=1e-12)
        assert abs(np.linalg.norm(s[REF.Q]) - 1.0) < 1e-15
        np.testing.assert_array_equal(s[RATES], 0.0)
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
    np.testing.assert_array_equal(s[REF.X], [5.0, 5.0, 5.0])
    np.testing.assert_array_equal(s[V_A], 0.0)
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
    assert norms(S[:, REF.V]).max() >= 0.99 * LIM.v_max_m_s  # and it does use them
    assert norms(S[:, REF.A]).max() >= 0.99 * LIM.a_max_m_s2
    # along the straight line, never backwards
    s = (S[:, REF.X] - x0) @ u
    assert np.all(np.diff(s) >= -1e-12)
    np.testing.assert_allclose(S[:, REF.X] - x0 - np.outer(s, u), 0.0, atol=1e-9)
    # attitude untouched
    np.testing.assert_allclose(S[:, REF.Q], np.tile([1.0, 0.0, 0.0, 0.0], (ts.size, 1)), atol=1e-15)
    # settled exactly when at rest at the target
    moving = ts < T_end - 1e-6
    assert np.all(norms(S[moving, REF.X] - x1) + norms(S[moving, REF.V]) > 0.0)
    assert not any(ref.settled(t) for t in (t0, t0 + 3.0, T_end - 1e-3))
    assert all(ref.settled(t) for t in (T_end, T_end + 1e-3, T_end + 100.0))
    for t in (T_end, T_end + 0.25, T_end + 100.0):
        sm = ref.sample(t)
        np.testing.assert_allclose(sm[REF.X], x1, atol=1e-12)
        np.testing.assert_array_equal(sm[V_A], 0.0)
        np.testing.assert_array_equal(ref.jerk(t), 0.0)
    np.testing.assert_allclose(ref.sample(t0 - 1.0), ref.sample(t0), atol=0.0)  # clamped


def test_short_step_is_limited_too():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.05, -0.02], I3)
    T_end = settle_time(ref, 0.0)
    assert 0.1 < T_end < 1.0
    _, S, J = dense(ref, 0.0, T_end, 2001)
    assert_within_limits(S, J)
    np.testing.assert_allclose(ref.sample(T_end)[REF.X], [0.0, 0.05, -0.02], atol=1e-15)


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
    np.testing.assert_array_equal(S[:, XVA], np.tile(np.r_[x, np.zeros(6)], (ts.size, 1)))
    assert np.all(np.sum(S[1:, REF.Q] * S[:-1, REF.Q], axis=1) > 0.0)  # quaternion sign continuous
    # body rate: dR/dt = R S(w), checked by finite differences of the attitude
    h = 1e-4
    for t in np.linspace(t0 + 2 * h, T_end - 2 * h, 41):
        s = ref.sample(t)
        R, w = rot(s), s[REF.W]
        Rp, Rm = rot(ref.sample(t + h)), rot(ref.sample(t - h))
        assert np.max(np.abs(Rp - R @ so3.expm_so3(w * h))) < 1e-6
        w_fd = Rotation.from_matrix(Rm.T @ Rp).as_rotvec() / (2 * h)
        np.testing.assert_allclose(w_fd, w, atol=1e-6)
        # angular acceleration: finite difference of the body rate
        hw = 1e-5
        wd_fd = (ref.sample(t + hw)[REF.W] - ref.sample(t - hw)[REF.W]) / (2 * hw)
        np.testing.assert_allclose(wd_fd, s[REF.W_DOT], atol=1e-6)


def test_180_deg_roll_duration_and_peaks():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.0, 0.0], so3.rot_x(math.pi))
    T_end = settle_time(ref, 0.0)
    assert T_end == pytest.approx(math.pi + 1.875 * LIM.w_max_rad_s / LIM.wdot_max_rad_s2, rel=1e-4)
    _, S, _ = dense(ref, 0.0, T_end, 4001)
    assert norms(S[:, REF.W]).max() == pytest.approx(LIM.w_max_rad_s, rel=1e-3)
    assert norms(S[:, REF.W_DOT]).max() == pytest.approx(LIM.wdot_max_rad_s2, rel=1e-3)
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
    assert np.linalg.norm(a[REF.A]) > 0.1 or t_r == 3.0  # really mid-motion
    np.testing.assert_allclose(b[XVA], a[XVA], rtol=0, atol=1e-9)  # x, v, a
    np.testing.assert_allclose(rot(b), rot(a), rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[RATES], a[RATES], rtol=0, atol=1e-9)  # w, w'
    np.testing.assert_allclose(new.jerk(t_r), old.jerk(t_r), rtol=0, atol=1e-9)
    # the derivative of w' too: one-sided second-order differences, old from the left, new from the right
    h = 1e-5
    wd = lambda r, t: r.sample(t)[REF.W_DOT]  # noqa: E731
    left = (3 * wd(old, t_r) - 4 * wd(old, t_r - h) + wd(old, t_r - 2 * h)) / (2 * h)
    right = (-3 * wd(new, t_r) + 4 * wd(new, t_r + h) - wd(new, t_r + 2 * h)) / (2 * h)
    np.testing.assert_allclose(right, left, rtol=0, atol=1e-5)
    # and it does go elsewhere, within the limits
    T_end = settle_time(new, t_r)
    np.testing.assert_allclose(new.sample(T_end)[REF.X], [-3.0, 4.0, 1.0], atol=1e-12)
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
    assert np.linalg.norm(np.cross(a[REF.W], a[REF.W_DOT])) > 0.01  # really curved there
    np.testing.assert_allclose(b[XVA], a[XVA], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rot(b), rot(a), rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[RATES], a[RATES], rtol=0, atol=1e-9)
    h = 1e-5
    wd = lambda r, t: r.sample(t)[REF.W_DOT]  # noqa: E731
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
        a_fd = (state(t + h)[0][REF.A] - state(t - h)[0][REF.A]) / (2 * h)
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
            np.testing.assert_allclose(b[XVA], a[XVA], rtol=0, atol=1e-6)
            np.testing.assert_allclose(r.jerk(t + eps), r.jerk(t - eps), rtol=0, atol=1e-6)
            np.testing.assert_allclose(b[RATES], a[RATES], rtol=0, atol=1e-6)


# --- feed-forward --------------------------------------------------------------------------------


def test_feed_forward_target_moves_and_reference_joins_it():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    x1, vff, aff = np.array([5.0, 0.0, 1.0]), np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.1])
    ref.set_target(1.0, x1, I3, v_ff=vff, a_ff=aff)
    s = ref.sample(1.0)
    np.testing.assert_allclose(s[XVA], 0.0, atol=1e-12)  # continuous at the set time
    T_end = settle_time(ref, 1.0)
    for t in (T_end, T_end + 2.0):
        tau = t - 1.0
        s = ref.sample(t)
        np.testing.assert_allclose(s[REF.X], x1 + vff * tau + aff * tau**2 / 2, atol=1e-9)
        np.testing.assert_allclose(s[REF.V], vff + aff * tau, atol=1e-9)
        np.testing.assert_allclose(s[REF.A], aff, atol=1e-9)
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
    for b, a in zip(before[0] + before[1], after[0] + after[1], strict=True):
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
    np.testing.assert_array_equal(ref.sample(0.0)[REF.X], [1.0, 0.0, 0.0])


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
    np.testing.assert_allclose(end[REF.X], x1, atol=1e-9)
    np.testing.assert_array_equal(end[V_A], 0.0)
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
    np.testing.assert_allclose(after[XVA], before[XVA], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rot(after), rot(before), rtol=0, atol=1e-9)
    np.testing.assert_allclose(after[RATES], before[RATES], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.jerk(t_r), jerk_before, rtol=0, atol=1e-9)
    T_end = settle_time(ref, t_r)
    _, S, J = dense(ref, t_r, T_end, 1500)
    assert_within_limits(S, J)
    np.testing.assert_allclose(ref.sample(T_end)[REF.X], x2, atol=1e-9)
    assert psi(R2, rot(ref.sample(T_end))) < 1e-9


# --- JIT kernels, planner regression, fast paths -------------------------------------------------

# Plan durations (position, attitude) [s] of the previous, numpy implementation of the planner on
# scenarios where the plan is within the limits; the kernels make the same choices (to rounding).
NUMPY_PLANNER_DURATIONS = {
    "step10": (6.875006949122, 0.0),
    "roll180": (0.0, 4.079095582463),
    "replan0.6": (5.648577400070, 3.640266291897),
    "curved": (3.222685438793, 3.390956550213),
    "replan1.4": (7.303939439300, 3.602792049099),
    "replan3.0": (8.567682431194, 4.177406333557),
    "stream0": (2.971830974849, 1.637166930627),
    "stream11": (2.827968868154, 1.526177351682),
    "stream29": (2.572908731363, 1.269096236018),
}


def _durations(ref: SmoothReference) -> tuple[float, float]:
    return ref._pos.duration, ref._att.duration


def _small_move_stream(ref: SmoothReference, n: int, t: float = 0.5, x=(3.0, 1.0, 0.5), yaw=1.2):
    """n replans at 50 Hz, the target moving 2 cm and 0.5 deg each; yields (k, t) after each."""
    x, R = np.array(x), rotvec([0.0, 0.0, yaw])
    d, ax = np.array([0.6, 0.0, 0.8]), np.array([0.0, 0.6, 0.8])
    for k in range(n):
        x = x + 0.02 * d
        R = R @ rotvec(math.radians(0.5) * ax)
        ref.set_target(t, x, R)
        yield k, t, x, R
        t += 0.02


def test_plans_equal_those_of_the_numpy_planner():
    got = {}
    u = np.array([2.0, -1.0, 2.0]) / 3.0
    ref = SmoothReference(LIM, 1.0, [1.0, 2.0, 3.0], I3)
    ref.set_target(1.0, np.array([1.0, 2.0, 3.0]) + 10.0 * u, I3)
    got["step10"] = _durations(ref)
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [0.0, 0.0, 0.0], so3.rot_x(math.pi))
    got["roll180"] = _durations(ref)
    for t_r in (0.6, 1.4, 3.0):
        ref = _replanned(t_r)[1]
        got[f"replan{t_r}"] = _durations(ref)
        if t_r == 0.6:
            ref.set_target(1.3, [2.0, 2.0, 2.0], so3.rot_y(-2.0) @ so3.rot_z(1.0))
            got["curved"] = _durations(ref)
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [3.0, 1.0, 0.5], rotvec([0.0, 0.0, 1.2]))
    for k, *_ in _small_move_stream(ref, 30):
        got[f"stream{k}"] = _durations(ref)
    for name, expected in NUMPY_PLANNER_DURATIONS.items():
        np.testing.assert_allclose(got[name], expected, rtol=1e-9, atol=1e-12, err_msg=name)


def test_streamed_small_moves_stay_continuous_within_limits_and_arrive():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [3.0, 1.0, 0.5], rotvec([0.0, 0.0, 1.2]))  # the stream starts mid-ramp
    prev = None
    for _, t, x, R in _small_move_stream(ref, 60):  # noqa: B007  (x, R: the last target, checked after)
        if prev is not None:  # the state at t of the plan before, and of the one after
            b = ref.sample(t)
            np.testing.assert_allclose(b[XVA], prev[0][XVA], rtol=0, atol=1e-9)
            np.testing.assert_allclose(rot(b), rot(prev[0]), rtol=0, atol=1e-9)
            np.testing.assert_allclose(b[RATES], prev[0][RATES], rtol=0, atol=1e-9)
            np.testing.assert_allclose(ref.jerk(t), prev[1], rtol=0, atol=1e-9)
        _, S, J = dense(ref, t, t + 0.02, 41)
        assert_within_limits(S, J)
        prev = ref.sample(t + 0.02), ref.jerk(t + 0.02)
    T_end = settle_time(ref, t)
    _, S, J = dense(ref, t, T_end, 1500)
    assert_within_limits(S, J)
    np.testing.assert_allclose(ref.sample(T_end)[REF.X], x, atol=1e-9)
    assert psi(R, rot(ref.sample(T_end))) < 1e-9


def test_re_sent_target_keeps_the_plan():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [10.0, 0.0, 0.0], so3.rot_x(math.pi))
    ts = np.linspace(1.0, 12.0, 23)
    before = [ref.sample(t) for t in ts]
    x, R = ref.target
    ref.set_target(1.0, x + 1e-10, so3.rot_x(1e-10) @ R)  # the same target, re-sent mid-flight
    for t, b in zip(ts, before, strict=True):
        np.testing.assert_array_equal(ref.sample(t), b)
    np.testing.assert_array_equal(ref.target[0], x)
    # times before it are clamped to it, as after any set_target
    np.testing.assert_array_equal(ref.sample(0.5), ref.sample(1.0))
    assert not ref.settled(1.0) and ref.settled(12.0)
    # a new target replans (still continuous)
    ref.set_target(2.0, x + 1e-6, R)
    assert not np.array_equal(ref.sample(4.0), before[6])
    np.testing.assert_allclose(ref.sample(2.0)[XVA], before[2][XVA], atol=1e-9)


def test_re_sent_target_with_feed_forward_or_new_limits_replans():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [5.0, 0.0, 0.0], I3, v_ff=[0.2, 0.0, 0.0])
    x, R = ref.target
    end = ref._pos.duration
    ref.set_target(1.0, x, R, v_ff=[0.2, 0.0, 0.0])  # the moving target is elsewhere by now
    assert ref._t0 == 1.0 and ref._pos.duration != end
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.set_target(0.0, [5.0, 0.0, 0.0], I3)
    slow = ReferenceLimits(v_max_m_s=0.5)
    ref.limits = slow
    ref.set_target(0.5, [5.0, 0.0, 0.0], I3)  # same target, new limits: replanned under them
    assert ref._t0 == 0.5
    T_end = settle_time(ref, 0.5)
    _, S, J = dense(ref, 0.5, T_end, 3000)
    assert norms(S[:, REF.V]).max() <= max(0.5, norms(S[:1, REF.V]).max()) * TOL


def test_limits_apply_from_the_next_plan():
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    assert ref.limits is LIM
    ref.set_target(0.0, [4.0, 0.0, 0.0], so3.rot_z(2.0))
    t_fast = settle_time(ref, 0.0)
    slow = ReferenceLimits(v_max_m_s=1.0, a_max_m_s2=1.0, j_max_m_s3=2.0, w_max_rad_s=0.5, wdot_max_rad_s2=0.5)
    before = ref.sample(1.0)
    ref.limits = slow  # the current plan is kept
    np.testing.assert_array_equal(ref.sample(1.0), before)
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    ref.limits = slow
    ref.set_target(0.0, [4.0, 0.0, 0.0], so3.rot_z(2.0))
    t_slow = settle_time(ref, 0.0)
    assert t_slow > t_fast + 1.0
    _, S, J = dense(ref, 0.0, t_slow, 4000)
    assert_within_limits(S, J, slow)
    with pytest.raises(TypeError):
        ref.limits = {"v_max_m_s": 1.0}
    assert ref.limits is slow


def _block(dcs: dict[tuple[int, int], np.ndarray], durations=(1.0,)) -> np.ndarray:
    """A plan block with the given time-derivative coefficients dc[(piece, k)] (8, 3)."""
    B = np.zeros(refmod._BLOCK)
    B[refmod._B_N] = len(durations)
    B[refmod._B_DUR] = sum(durations)
    B[refmod._B_ST:refmod._B_ST + len(durations)] = np.r_[0.0, np.cumsum(durations)[:-1]]
    B[refmod._B_DU:refmod._B_DU + len(durations)] = durations
    dc = B[refmod._B_DC:].reshape(refmod._PMAX, 4, refmod._NC, 3)
    for (p, k), c in dcs.items():
        dc[p, k, : len(c)] = c
    return B


def _dense_peak(c: np.ndarray, n: int = 200001) -> float:
    s = np.linspace(0.0, 1.0, n)
    return float(np.max(np.linalg.norm(np.polynomial.polynomial.polyval(s, c), axis=0)))


def test_exact_peak_check_never_misses_the_peak():
    rng = np.random.default_rng(7)
    big = 1e30  # only the velocity polynomial is limited
    cases = [rng.normal(size=(deg + 1, 3)) for deg in (1, 2, 3, 5, 6, 6, 6)]
    cases += [np.c_[np.polynomial.polynomial.polyfromroots([0.3, 0.3, 0.7]), np.zeros(4), np.zeros(4)],
              np.c_[[0.1, -0.6, 3.0, -2.0], [0.2, 0.0, -1.0, 0.5], [1.0, 1.0, 1.0, 1.0]],  # interior peaks
              np.c_[[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]],     # at the end
              np.c_[[1.0, -3.0, 3.0, -1.0], [0.0] * 4, [0.0] * 4]]                          # (1 - s)^3
    for c in cases:
        peak = _dense_peak(c)
        r = refmod._exact_ratio(_block({(0, 1): c}), 1.0, big, big, True, 0.0)
        assert peak - 1e-12 <= r <= peak * (1.0 + 1e-9) + 1e-12
    # a flat maximum (a 7-fold root of d/ds |f|^2) and a sharp one between the samples
    c = np.c_[np.polynomial.polynomial.polyfromroots([0.41] * 4) * -1.0 + [1.0, 0, 0, 0, 0], [0.0] * 5, [0.0] * 5]
    assert refmod._exact_ratio(_block({(0, 1): c}), 1.0, big, big, True, 0.0) == pytest.approx(1.0, abs=1e-12)
    s0 = 0.5 / 32.0
    c = np.c_[np.polynomial.polynomial.polyfromroots([s0, s0]) * -50.0 + [1.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3]
    assert refmod._exact_ratio(_block({(0, 1): c}), 1.0, big, big, True, 0.0) >= 1.0 - 1e-12
    # and every checked derivative of every piece counts
    z = np.zeros((1, 3))
    B = _block({(0, 1): z, (1, 1): z, (1, 3): np.array([[0.0, 0.0, 2.0]])}, durations=(1.0, 2.0))
    assert refmod._exact_ratio(B, 1.0, 1.0, 1.0, True, 0.0) == pytest.approx(2.0)
    B = _block({(0, 2): np.array([[0.0, 3.0, 0.0]])})
    assert refmod._exact_ratio(B, 1.0, 1.0, 1.0, True, 0.0) == pytest.approx(3.0)
    assert refmod._exact_ratio(B, 1.0, 1.0, 1.0, False, 0.0) == 0.0  # |y''| unchecked (curved attitude)


def test_angular_acceleration_check_on_a_curved_path_finds_the_peak():
    ref = _replanned(0.6)[1]
    ref.set_target(1.3, [2.0, 2.0, 2.0], so3.rot_y(-2.0) @ so3.rot_z(1.0))
    block = ref._att.block.copy()
    ts = np.linspace(1.3, 1.3 + ref._att.duration, 20001)
    peak = norms(np.array([ref.sample(t)[REF.W_DOT] for t in ts])).max()  # |w'| as sample() computes it
    big = 1e30
    r = refmod._exact_ratio(block, big, big, big, False, 1.0)
    assert peak * (1.0 - 1e-6) <= r <= peak * (1.0 + 1e-6)
    # the numpy twin of the kernels gives the same |w'| on the plan's polynomials
    tau = ts[::100] - 1.3
    i = np.clip(np.searchsorted(ref._att.starts, tau, side="right") - 1, 0, ref._att.n - 1)
    sv = np.clip((tau - ref._att.starts[i]) / ref._att.durations[i], 0.0, 1.0)
    vals = [np.einsum("nm,nmc->nc", sv[:, None] ** np.arange(8.0), ref._att.dc[i, k]) for k in range(3)]
    wd = norms(refmod._body_rates(*vals)[1])
    np.testing.assert_allclose(wd, norms(np.array([ref.sample(t)[REF.W_DOT] for t in ts[::100]])),
                               rtol=1e-9, atol=1e-12)


def test_start_state_kernel_matches_numpy_and_scipy():
    rng = np.random.default_rng(5)
    quats = [so3.rot_to_quat(Rotation.random(random_state=i).as_matrix()) for i in range(30)]
    quats += [np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0, 0.0]),
              np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, -0.6, 0.0, 0.8]), np.array([-0.5, 0.5, -0.5, 0.5])]
    for i, q1 in enumerate(quats):
        q_now = quats[(i * 7 + 3) % len(quats)]
        state = rng.normal(size=refmod._STATE_SIZE)
        state[REF.Q] = q_now
        x1, vff, aff = rng.normal(size=(3, 3))
        rel, att, phi = np.empty((4, 3)), np.empty((4, 3)), np.empty(3)
        refmod._start_states(state, x1, vff, aff, q1, rel, att, phi)
        np.testing.assert_array_equal(rel, np.stack([state[REF.X] - x1, state[REF.V] - vff, state[REF.A] - aff,
                                                     state[JERK]]))
        w, wd, wdd = state[REF.W], state[REF.W_DOT], state[W_DDOT]
        np.testing.assert_allclose(att, np.stack([np.zeros(3), w, wd, wdd + 0.5 * np.cross(w, wd)]),
                                   rtol=1e-15, atol=1e-15)
        rel_q = so3.to_scipy(np.r_[q_now[0] * q1[0] + q_now[1:] @ q1[1:],
                                   q_now[0] * q1[1:] - q1[0] * q_now[1:] - np.cross(q_now[1:], q1[1:])])
        np.testing.assert_allclose(phi, Rotation.from_quat(rel_q).as_rotvec(), rtol=0, atol=2e-15)


def test_geomspace_kernel_matches_numpy():
    for a, b, n in ((1e-3, 53.0, 160), (0.02, 200.0, 100), (1e-3, 10.0, 50), (2.0, 2.000001, 25)):
        out = np.empty(n)
        refmod._geomspace(a, b, n, out)
        np.testing.assert_allclose(out, np.geomspace(a, b, n), rtol=4e-15)
        assert out[0] == a and out[-1] == b and np.all(np.diff(out) > 0)


def test_warm_up_compiles_everything_and_leaves_no_state():
    refmod.warm_up()
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], I3)
    np.testing.assert_array_equal(ref.sample(0.0)[XVA], 0.0)
