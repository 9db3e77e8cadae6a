"""autopilot.attitude_rates: an attitude reference driven by body rates and rates about world axes.

Checked against exact rotations (scipy.spatial.transform): a constant body rate is
``q0 exp(w t)`` (right), a constant world rate ``exp(w t) q0`` (left); the rate's change is within
wdot_max and the change of that within WDDOT_FACTOR wdot_max^2 / w_max (finite differences); the
quaternion stays unit; with no rate asked the rotation brakes without reversing and stands.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.attitude_rates import WDDOT_FACTOR, RateAttitude
from autopilot.velocity_path import MAX_STEP_S

W_MAX, WDOT_MAX = 1.0, 2.0  # REF_W_MAX, REF_WDOT_MAX defaults (autopilot/params.py)
WDDOT_MAX = WDDOT_FACTOR * WDOT_MAX ** 2 / W_MAX
DT = 0.01
REL = 1.0 + 1e-9
ZERO = (0.0, 0.0, 0.0)


def rot(q) -> Rotation:
    """(w, x, y, z) -> scipy (x, y, z, w)."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def quat(r: Rotation) -> tuple[float, float, float, float]:
    x, y, z, w = r.as_quat()
    return float(w), float(x), float(y), float(z)


def angle(q1, q2) -> float:
    return float((rot(q1).inv() * rot(q2)).magnitude())


def slack(wdot_max: float = WDOT_MAX) -> float:
    """One internal step's overshoot of the rate (the law is evaluated at the step's start)."""
    return 1.01 * wdot_max * MAX_STEP_S


Q0 = quat(Rotation.from_euler("xyz", [0.4, -0.3, 1.2]))  # tilted and turned


def run(ra: RateAttitude, w_b, w_w, duration: float, dt: float = DT, w_max: float = W_MAX,
        wdot_max: float = WDOT_MAX) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = int(round(duration / dt))
    t0 = ra.t
    ts, qs, ws, wds = [], [], [], []
    for k in range(1, n + 1):
        t = t0 + k * dt
        ra.advance(t, w_b, w_w, w_max, wdot_max)
        q, w, wd = ra.sample(t)
        ts.append(t)
        qs.append(q)
        ws.append(w)
        wds.append(wd)
    return np.array(ts), np.array(qs), np.array(ws), np.array(wds)


def assert_rate_limits(w: np.ndarray, wd: np.ndarray, wd0, dt: float, w_bound: float,
                       wdot_max: float = WDOT_MAX, wddot_max: float = WDDOT_MAX) -> None:
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(wd))
    assert np.linalg.norm(wd, axis=1).max() <= wdot_max * REL
    jerk = np.linalg.norm(np.diff(np.vstack([wd0, wd]), axis=0), axis=1) / dt
    assert jerk.max() <= wddot_max * REL + 1e-9
    assert np.linalg.norm(w, axis=1).max() <= w_bound


# --- construction --------------------------------------------------------------------------------


@pytest.mark.parametrize("q", [(1.0, 0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 0.0), (1.0, 0.0)])
def test_rejects_a_non_unit_quaternion(q) -> None:
    with pytest.raises(ValueError):
        RateAttitude(0.0, q)


def test_at_rest_with_nothing_asked_it_stands_still() -> None:
    ra = RateAttitude(0.0, Q0)
    assert ra.standing()
    _, q, w, wd = run(ra, ZERO, ZERO, 1.0)
    assert np.allclose(q, np.array(Q0), atol=1e-15) and not w.any() and not wd.any()
    assert ra.standing()


# --- exact rotations -----------------------------------------------------------------------------


@pytest.mark.parametrize("w", [(0.0, 0.0, 0.7), (0.5, 0.0, 0.0), (0.3, -0.4, 0.5), (-0.1, 0.9, 0.2)])
def test_constant_body_rate_turns_about_the_body_axis(w) -> None:
    """Already turning at w (body): after T the attitude is q0 exp(w T), irregular periods or not."""
    ra = RateAttitude(0.0, Q0, w_b=w)
    t = 0.0
    for k in range(300):
        t += 0.002 + 0.013 * (k % 7) / 7.0
        ra.advance(t, w, ZERO, W_MAX, WDOT_MAX)
    expected = rot(Q0) * Rotation.from_rotvec(np.array(w) * t)
    assert float((expected.inv() * rot(ra.q)).magnitude()) < 1e-9
    assert np.allclose(ra.w, w, atol=1e-12) and np.allclose(ra.wdot, 0.0, atol=1e-12)


@pytest.mark.parametrize("w_w", [(0.0, 0.0, 0.6), (0.0, 0.0, -0.9), (0.3, 0.2, -0.4)])
def test_constant_world_rate_turns_about_the_world_axis(w_w) -> None:
    """Turning at w_w about world axes (a yaw rate): exp(w_w T) q0; the body rate it takes is
    R^T w_w, constant since R^T w_w does not change under a rotation about w_w."""
    w_b0 = tuple(rot(Q0).inv().apply(w_w))
    ra = RateAttitude(0.0, Q0, w_b=w_b0)
    _, q, w, _ = run(ra, ZERO, w_w, 3.0)
    expected = Rotation.from_rotvec(np.array(w_w) * ra.t) * rot(Q0)
    assert float((expected.inv() * rot(ra.q)).magnitude()) < 1e-9
    assert np.allclose(w, np.array(w_b0), atol=1e-9)


def test_world_yaw_rate_precesses_the_body_up_axis_body_yaw_rate_does_not() -> None:
    """Tilted, a yaw rate about world up carries the body's up axis round the world's (same height,
    heading turned by w T); the same rate about body up leaves the body's up axis where it is."""
    rate, duration = 0.5, 2.0
    up0 = rot(Q0).apply([0.0, 0.0, 1.0])
    world = RateAttitude(0.0, Q0, w_b=tuple(rot(Q0).inv().apply([0.0, 0.0, rate])))
    run(world, ZERO, (0.0, 0.0, rate), duration)
    up_w = rot(world.q).apply([0.0, 0.0, 1.0])
    assert abs(up_w[2] - up0[2]) < 1e-9
    turned = math.atan2(up_w[1], up_w[0]) - math.atan2(up0[1], up0[0])
    assert abs(math.remainder(turned - rate * duration, 2.0 * math.pi)) < 1e-9
    body = RateAttitude(0.0, Q0, w_b=(0.0, 0.0, rate))
    run(body, (0.0, 0.0, rate), ZERO, duration)
    assert np.allclose(rot(body.q).apply([0.0, 0.0, 1.0]), up0, atol=1e-9)
    assert angle(world.q, body.q) > 0.1


def test_body_and_world_rates_add() -> None:
    """A body rate and a world rate together: the body rate taken is their sum w_b + R^T w_w (which
    turns as the body rolls: followed with the small lag of a jerk-limited tracker, ~(d/dt)^2 / 2 wddot)."""
    w_b, w_w = (0.2, 0.0, 0.0), (0.0, 0.0, 0.3)
    ra = RateAttitude(0.0, (1.0, 0.0, 0.0, 0.0))
    run(ra, w_b, w_w, 3.0)
    assert np.allclose(ra.w, np.add(w_b, rot(ra.q).inv().apply(w_w)), atol=1e-3)


# --- from rest: the ramp, within the limits -------------------------------------------------------


@pytest.mark.parametrize("target", [(0.0, 0.0, 0.8), (0.6, -0.6, 0.2), (0.0, 0.05, 0.0), (1.0, 0.0, 0.0)])
def test_rate_ramps_up_within_its_limits_and_integrates(target) -> None:
    ra = RateAttitude(0.0, Q0)
    ts, q, w, wd = run(ra, target, ZERO, 3.0, dt=0.001)
    assert_rate_limits(w, wd, np.zeros(3), 0.001, w_bound=np.linalg.norm(target) + slack())
    assert np.allclose(w[-1], target, atol=1e-6)
    n = np.array(target) / np.linalg.norm(target)
    along = w @ n
    assert np.abs(w - np.outer(along, n)).max() <= 1e-12  # about one axis: the target's
    assert along.max() <= np.linalg.norm(target) + slack()  # no overshoot beyond one internal step
    # about a fixed axis the rotation angle is the integral of |w| (trapezoid on the 1 ms samples)
    theta = float(np.sum((along[1:] + along[:-1]) / 2.0 * np.diff(ts)) + along[0] * ts[0] / 2.0)
    expected = rot(Q0) * Rotation.from_rotvec(n * theta)
    assert float((expected.inv() * rot(ra.q)).magnitude()) < 1e-5
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


def test_rate_is_limited_to_w_max() -> None:
    ra = RateAttitude(0.0, Q0)
    _, _, w, _ = run(ra, (0.0, 0.0, 3.0), ZERO, 5.0)
    assert np.linalg.norm(w, axis=1).max() <= W_MAX + slack()


def test_summed_rates_are_limited_to_w_max() -> None:
    ra = RateAttitude(0.0, (1.0, 0.0, 0.0, 0.0))
    _, _, w, _ = run(ra, (0.0, 0.0, 0.8), (0.0, 0.0, 0.8), 3.0)
    assert np.linalg.norm(w, axis=1).max() <= W_MAX + slack()


# --- braking and standing ------------------------------------------------------------------------


def brake_angle(w0: float, wdot_max: float, wddot_max: float) -> float:
    """The smallest angle in which a rate w0 (no angular acceleration) stops within the limits."""
    if w0 >= wdot_max ** 2 / wddot_max:
        return w0 * w0 / (2.0 * wdot_max) + w0 * wdot_max / (2.0 * wddot_max)
    return w0 * math.sqrt(w0 / wddot_max)


@pytest.mark.parametrize("w0", [(0.0, 0.0, 1.0), (0.3, 0.0, 0.0), (0.02, -0.02, 0.01), (0.5, 0.5, -0.5)])
def test_no_rate_asked_brakes_to_a_stop_and_stands(w0) -> None:
    ra = RateAttitude(0.0, Q0, w_b=w0)
    ts, q, w, wd = run(ra, ZERO, ZERO, 3.0)
    s0 = float(np.linalg.norm(w0))
    n = np.array(w0) / s0
    assert_rate_limits(w, wd, np.zeros(3), DT, w_bound=s0 * REL)
    along = w @ n
    assert along.min() >= -slack()  # it does not turn back (beyond one internal step)
    assert np.abs(w - np.outer(along, n)).max() <= 1e-12
    assert ra.standing()
    turned = angle(Q0, ra.q)
    least = brake_angle(s0, WDOT_MAX, WDDOT_MAX)
    assert least * 0.9 <= turned <= least * 1.002 + 1e-4  # as hard as the limits allow, no harder
    q_end = ra.q
    run(ra, ZERO, ZERO, 1.0)
    assert angle(q_end, ra.q) < 1e-9  # and stays where it stopped


def test_standing_needs_no_rate_asked() -> None:
    ra = RateAttitude(0.0, Q0)
    ra.advance(0.0, (0.0, 0.0, 0.1), ZERO, W_MAX, WDOT_MAX)
    assert not ra.standing()  # at rest, but a rate asked
    ra.advance(0.0, ZERO, (0.1, 0.0, 0.0), W_MAX, WDOT_MAX)
    assert not ra.standing()
    ra.advance(0.0, ZERO, ZERO, W_MAX, WDOT_MAX)
    assert ra.standing()
    ra = RateAttitude(0.0, Q0, w_b=(0.0, 0.0, 0.5))
    ra.advance(0.01, ZERO, ZERO, W_MAX, WDOT_MAX)
    assert not ra.standing()  # braking


# --- time ----------------------------------------------------------------------------------------


def test_sample_between_steps_extrapolates_and_does_not_rewind() -> None:
    ra = RateAttitude(0.0, Q0)
    run(ra, (0.3, 0.0, 0.6), ZERO, 0.2)  # mid-ramp
    q0, w0, wd0 = np.array(ra.q), np.array(ra.w), np.array(ra.wdot)
    assert np.linalg.norm(wd0) > 0.5
    tau = 0.004
    q, w, wd = ra.sample(ra.t + tau)
    expected = rot(q0) * Rotation.from_rotvec(w0 * tau + 0.5 * wd0 * tau * tau)
    assert float((expected.inv() * rot(q)).magnitude()) < 1e-12
    assert np.allclose(w, w0 + wd0 * tau, atol=1e-15) and np.array_equal(wd, wd0)
    q, w, wd = ra.sample(ra.t - 1.0)
    assert np.allclose(q, q0, atol=1e-15) and np.array_equal(w, w0) and np.array_equal(wd, wd0)


def test_advance_to_the_same_or_an_earlier_time_only_takes_the_rates() -> None:
    ra = RateAttitude(0.0, Q0)
    run(ra, (0.0, 0.0, 0.5), ZERO, 0.5)
    state = (ra.t, ra.q, ra.w, ra.wdot)
    ra.advance(ra.t - 0.3, (0.1, 0.0, 0.0), (0.0, 0.2, 0.0), W_MAX, WDOT_MAX)
    assert (ra.t, ra.q, ra.w, ra.wdot) == state
    assert ra.w_b_sp == (0.1, 0.0, 0.0) and ra.w_w_sp == (0.0, 0.2, 0.0)


def test_period_subdivision_does_not_change_the_attitude_and_is_deterministic() -> None:
    def turn(step: float, n: int) -> RateAttitude:
        ra = RateAttitude(0.0, Q0)
        for k in range(1, n + 1):
            ra.advance(k * step, (0.2, 0.0, 0.4), (0.0, 0.0, -0.3), W_MAX, WDOT_MAX)
        return ra

    one, many = turn(10 * MAX_STEP_S, 100), turn(MAX_STEP_S, 1000)
    assert angle(one.q, many.q) < 1e-9 and np.allclose(one.w, many.w, atol=1e-9)
    again = turn(10 * MAX_STEP_S, 100)
    assert (one.q, one.w, one.wdot) == (again.q, again.w, again.wdot)


# --- properties ----------------------------------------------------------------------------------

rate = st.floats(-W_MAX / (2.0 * math.sqrt(3.0)), W_MAX / (2.0 * math.sqrt(3.0)))  # |w_b| + |w_w| <= w_max
rates3 = st.tuples(rate, rate, rate)


@settings(max_examples=40)
@given(q0=st.integers(0, 2 ** 32 - 1),
       segments=st.lists(st.tuples(rates3, rates3, st.floats(0.05, 1.0), st.floats(0.001, 0.03)),
                         min_size=1, max_size=5))
def test_random_rate_sequences_stay_unit_finite_and_within_the_limits(q0: int, segments) -> None:
    """Rates switched at random (within w_max together): the quaternion stays unit, the rate's change
    within wdot_max and the change of that within wddot_max; the rate exceeds w_max only by what a
    switch mid-ramp makes unavoidable (wdot_max^2 / (2 wddot_max) = w_max / 8); and each advance lands
    within the wddot bound of what sample() extrapolated before it."""
    ra = RateAttitude(0.0, quat(Rotation.random(random_state=q0)))
    for w_b, w_w, duration, period in segments:
        for _ in range(max(1, int(duration / period))):
            t = ra.t + period
            q_pred, w_pred, wd_pred = ra.sample(t)
            ra.advance(t, w_b, w_w, W_MAX, WDOT_MAX)
            q, w, wd = ra.sample(t)
            assert np.all(np.isfinite(q)) and abs(float(np.linalg.norm(ra.q)) - 1.0) < 1e-12
            assert abs(float(np.linalg.norm(q)) - 1.0) < 1e-12
            assert np.linalg.norm(wd) <= WDOT_MAX * REL
            assert np.linalg.norm(w) <= W_MAX + WDOT_MAX ** 2 / (2.0 * WDDOT_MAX) + slack()
            j = WDDOT_MAX * REL
            assert np.linalg.norm(wd - wd_pred) <= j * period + 1e-12
            assert np.linalg.norm(w - w_pred) <= j * period ** 2 / 2.0 + 1e-12
            assert angle(q_pred, q) <= 1.05 * j * period ** 3 / 6.0 + 1e-12


@settings(max_examples=25)
@given(w0=rates3, wd0=rates3)
def test_any_rotation_brakes_to_standing(w0, wd0) -> None:
    """From any rate and angular acceleration (within the limits), no rate asked: it stands."""
    wd_start = np.array(wd0) * WDOT_MAX / W_MAX
    ra = RateAttitude(0.0, Q0, w_b=w0, wdot_b=wd_start)
    _, _, w, wd = run(ra, ZERO, ZERO, 4.0, dt=0.02)
    s0, a0 = float(np.linalg.norm(w0)), float(np.linalg.norm(wd_start))
    assert_rate_limits(w, wd, wd_start, 0.02, w_bound=s0 + a0 * a0 / (2.0 * WDDOT_MAX) + slack())
    assert ra.standing()
