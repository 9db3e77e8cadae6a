"""autopilot.velocity_path: the jerk-limited path that velocity and acceleration setpoints fly.

Behaviour, not implementation: a velocity demand is reached within the limits, a position demand is
approached and held, a stop brakes within the jerk-limited braking distance, the NaN levels of a
Demand mean what the module docstring says, sample() is continuous across advance(), and random
demand sequences stay finite and within the limits. Limits are checked numerically on the sampled
path: |a| <= a_max, |da/dt| <= j_max (finite differences over each period), |v| <= v_max.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.velocity_path import MAX_STEP_S, NAN3, Demand, PathLimits, VelocityPath

NAN = math.nan
LIM = PathLimits(v_max=2.0, a_max=2.0, j_max=8.0)  # the REF_* defaults (autopilot/params.py)
# the defaults, a slow jerk, a low acceleration with a fast jerk, the top of the parameter ranges
LIMITS = [LIM, PathLimits(5.0, 3.0, 4.0), PathLimits(1.0, 0.5, 20.0), PathLimits(10.0, 8.0, 50.0)]
DT = 0.01  # a control period [s]
REL = 1.0 + 1e-9  # rounding slack of the exact limits (|a|, jerk)


def v_slack(lim: PathLimits) -> float:
    """How far a velocity law evaluated at the start of each internal step overshoots: one step at a_max."""
    return 1.01 * lim.a_max * MAX_STEP_S


def run(path: VelocityPath, demand: Demand, lim: PathLimits, duration: float,
        dt: float = DT) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Advance by control periods for ``duration`` with one demand; (t, x, v, a) after each period."""
    n = int(round(duration / dt))
    t0 = path.t
    ts, xs, vs, as_ = [], [], [], []
    for k in range(1, n + 1):
        t = t0 + k * dt
        path.advance(t, demand, lim)
        x, v, a = path.sample(t)
        ts.append(t)
        xs.append(x)
        vs.append(v)
        as_.append(a)
    return np.array(ts), np.array(xs), np.array(vs), np.array(as_)


def assert_within(ts: np.ndarray, v: np.ndarray, a: np.ndarray, lim: PathLimits, a0: np.ndarray,
                  v_bound: float | None = None) -> None:
    """|a| <= a_max and |jerk| <= j_max (norm, hence per axis), |v| <= v_bound (default v_max + slack)."""
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(a))
    assert np.linalg.norm(a, axis=1).max() <= lim.a_max * REL
    da = np.diff(np.vstack([a0, a]), axis=0)  # a0: the acceleration one period before ts[0]
    dt = ts[1] - ts[0] if len(ts) > 1 else DT  # run()'s periods are equal
    jerk = np.linalg.norm(da, axis=1) / dt
    assert jerk.max() <= lim.j_max * REL + 1e-9
    bound = lim.v_max + v_slack(lim) if v_bound is None else v_bound
    assert np.linalg.norm(v, axis=1).max() <= bound


def stop_distance(v0: float, a0: float, lim: PathLimits) -> float:
    """The shortest distance in which speed v0 (acceleration a0 >= 0 along it) stops, jerk-limited:
    the acceleration first ramps to 0 at j_max, then the rest-to-rest braking profile from v1."""
    a, j = lim.a_max, lim.j_max
    t1 = a0 / j
    v1 = v0 + a0 * a0 / (2.0 * j)
    d1 = v0 * t1 + a0 * t1 * t1 / 2.0 - j * t1 ** 3 / 6.0
    d2 = v1 * v1 / (2.0 * a) + v1 * a / (2.0 * j) if v1 >= a * a / j else v1 * math.sqrt(v1 / j)
    return d1 + d2


# --- Demand and construction ---------------------------------------------------------------------


def test_demand_check_flags_an_axis_with_nothing_and_infinite_values() -> None:
    assert Demand.stop().check() == ""
    assert Demand(pos_w=(1.0, 2.0, 3.0)).check() == ""
    assert Demand(pos_w=(NAN, NAN, 1.0), vel_w=(1.0, NAN, NAN), acc_w=(NAN, 0.5, NAN)).check() == ""
    assert "axis y" in Demand(pos_w=(0.0, NAN, 0.0)).check()
    assert "axis x" in Demand().check()
    assert "infinite" in Demand(vel_w=(math.inf, 0.0, 0.0)).check()
    assert "infinite" in Demand(pos_w=(0.0, 0.0, 0.0), acc_w=(NAN, -math.inf, NAN)).check()


@pytest.mark.parametrize("bad", [(0.0, 0.0), (0.0, NAN, 0.0), (math.inf, 0.0, 0.0), "abc"])
def test_path_rejects_a_bad_state(bad) -> None:
    with pytest.raises(ValueError):
        VelocityPath(0.0, bad)
    with pytest.raises(ValueError):
        VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=bad)


def test_a_new_path_stands_where_it_starts() -> None:
    p = VelocityPath(3.0, (1.0, -2.0, 0.5))
    assert p.standing()
    x, v, a = p.sample(5.0)
    assert np.array_equal(x, [1.0, -2.0, 0.5]) and not v.any() and not a.any()


# --- velocity demands ----------------------------------------------------------------------------


@pytest.mark.parametrize("lim", LIMITS)
@pytest.mark.parametrize("vel", [(1.5, 0.0, 0.0), (0.0, -0.3, 0.0), (0.0, 0.0, 1.0), (0.4, -0.8, 0.2),
                                 (9.0, 9.0, -9.0)])
def test_velocity_demand_is_reached_within_the_limits(lim: PathLimits, vel: tuple[float, float, float]) -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    target = np.array(vel)
    if np.linalg.norm(target) > lim.v_max:  # the speed asked is limited to v_max (its norm)
        target *= lim.v_max / np.linalg.norm(target)
    speed = float(np.linalg.norm(target))
    # the jerk-limited rest-to-speed time (trapezoidal or triangular acceleration), and some margin
    t_opt = speed / lim.a_max + lim.a_max / lim.j_max if speed >= lim.a_max ** 2 / lim.j_max \
        else 2.0 * math.sqrt(speed / lim.j_max)
    ts, _, v, a = run(p, Demand(vel_w=vel), lim, t_opt + 1.0)
    assert_within(ts, v, a, lim, np.zeros(3))
    assert np.allclose(v[-1], target, atol=1e-6) and np.allclose(a[-1], 0.0, atol=1e-6)
    u = target / speed
    along = v @ u
    assert along.max() <= speed + v_slack(lim)  # no overshoot (beyond one internal step)
    assert np.abs(v - np.outer(along, u)).max() <= 1e-9  # straight: from rest, along the demand only
    reached = ts[np.argmax(along >= 0.99 * speed)]
    assert reached <= t_opt + 0.05  # as fast as the limits allow (within a period or so)


def test_velocity_demand_at_the_speed_limit_never_exceeds_it() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, _, v, _ = run(p, Demand(vel_w=(LIM.v_max, 0.0, 0.0)), LIM, 3.0)
    assert np.linalg.norm(v, axis=1).max() <= LIM.v_max * REL  # got 2.004 (v_max 2, a_max 2)


def test_velocity_ramp_with_acceleration_feed_forward_is_tracked() -> None:
    """A velocity that grows at 1 m/s^2 with that acceleration as feed-forward (as a client streams
    it): the path accelerates with it, with a small lag only, and stops at the last velocity."""
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    acc = 1.0
    lag = []
    t = 0.0
    for _ in range(150):  # 1.5 s at 1 m/s^2: up to 1.5 m/s
        t += DT
        demand = Demand(vel_w=(acc * t, 0.0, 0.0), acc_w=(acc, NAN, NAN))
        p.advance(t, demand, LIM)
        lag.append(acc * t - p.v[0])
    assert max(lag[50:]) < 0.01  # once the jerk ramp (a/j = 0.125 s) is over, within 1 cm/s
    assert abs(p.a[0] - acc) < 0.05
    a_before = np.array(p.a)
    ts, _, v, a = run(p, Demand(vel_w=(acc * t, 0.0, 0.0)), LIM, 2.0)
    assert abs(v[-1, 0] - acc * t) < 1e-6
    assert_within(ts, v, a, LIM, a_before)


# --- position demands ----------------------------------------------------------------------------


@pytest.mark.parametrize("d", [0.02, 0.3, 2.0, 10.0])
@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (0.0, 0.0, -1.0)])
def test_position_demand_is_reached_and_held(d: float, direction: tuple[float, float, float]) -> None:
    u = np.array(direction)
    x0 = np.array([1.0, 2.0, 3.0])
    goal = x0 + d * u
    p = VelocityPath(0.0, x0)
    demand = Demand(pos_w=tuple(goal))
    ts, x, v, a = run(p, demand, LIM, d / LIM.v_max + 6.0)
    assert_within(ts, v, a, LIM, np.zeros(3))
    along = (x - x0) @ u
    assert along.max() <= d + 1e-3  # no overshoot
    assert np.abs((x - x0) - np.outer(along, u)).max() <= 1e-9  # along the straight line
    assert np.linalg.norm(x[-1] - goal) < 1e-3
    assert p.standing()
    x_end = p.x
    run(p, demand, LIM, 2.0)  # held: it stays there (the linear law's last fraction of a millimetre closing)
    assert np.linalg.norm(np.subtract(p.x, x_end)) < 1e-3 and p.standing()
    assert np.linalg.norm(np.subtract(p.x, goal)) <= np.linalg.norm(np.subtract(x_end, goal)) + 1e-12


def test_near_position_off_the_axes_is_approached_straight() -> None:
    """Within the linear part of the position law (K_POS e), every axis' speed is proportional to its
    distance: the path goes straight to the position, whatever its direction."""
    u = np.array([0.48, -0.6, 0.64])
    x0 = np.array([1.0, 2.0, 3.0])
    p = VelocityPath(0.0, x0)
    ts, x, v, a = run(p, Demand(pos_w=tuple(x0 + 0.3 * u)), LIM, 5.0)
    assert_within(ts, v, a, LIM, np.zeros(3))
    along = (x - x0) @ u
    assert np.abs((x - x0) - np.outer(along, u)).max() <= 1e-9 and along.max() <= 0.3 + 1e-6
    assert np.linalg.norm(x[-1] - x0 - 0.3 * u) < 1e-3 and p.standing()


def test_far_position_off_the_axes_is_approached_straight() -> None:
    u = np.array([0.48, -0.6, 0.64])
    x0 = np.array([1.0, 2.0, 3.0])
    p = VelocityPath(0.0, x0)
    _, x, v, _ = run(p, Demand(pos_w=tuple(x0 + 10.0 * u)), LIM, 12.0)
    along = (x - x0) @ u
    assert np.abs((x - x0) - np.outer(along, u)).max() <= 0.01
    assert np.linalg.norm(v, axis=1).max() <= LIM.v_max + v_slack(LIM)


@pytest.mark.parametrize("lim, d", [(LIM, 0.5), (LIM, 0.7), (LIM, 1.0), (PathLimits(2.0, 4.0, 8.0), 1.0)])
def test_short_position_step_does_not_overshoot(lim: PathLimits, d: float) -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, x, _, _ = run(p, Demand(pos_w=(d, 0.0, 0.0)), lim, 6.0)
    assert x[:, 0].max() <= d + 0.01


def test_position_demand_settles_with_a_low_jerk_limit() -> None:
    lim = PathLimits(2.0, 3.0, 2.0)
    p = VelocityPath(0.0, (5.0, 0.0, 0.0))
    _, x, _, _ = run(p, Demand(pos_w=(0.0, 0.0, 0.0)), lim, 30.0, dt=0.02)
    assert abs(x[-1, 0]) < 0.01 and p.standing()


def test_position_held_on_one_axis_while_another_flies_a_velocity() -> None:
    """Per axis: z climbs to its position and stays, x flies its velocity, y (zero velocity) stays put."""
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    demand = Demand(pos_w=(NAN, NAN, 1.0), vel_w=(1.0, 0.0, NAN))
    ts, x, v, a = run(p, demand, LIM, 6.0)
    assert_within(ts, v, a, LIM, np.zeros(3))
    assert np.all(x[:, 1] == 0.0) and np.all(v[:, 1] == 0.0)
    assert abs(x[-1, 2] - 1.0) < 1e-3 and x[:, 2].max() <= 1.0 + 0.01  # 1 m
    assert abs(v[-1, 0] - 1.0) < 1e-6
    # a held axis with no error is untouched by the others' motion
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, x, _, _ = run(p, Demand(pos_w=(NAN, 0.0, 0.0), vel_w=(1.5, NAN, NAN)), LIM, 2.0)
    assert np.all(x[:, 1:] == 0.0)


def test_moving_position_with_velocity_feed_forward_is_followed() -> None:
    """A target moving at 1 m/s (a followed target), its velocity as feed-forward: the path catches
    up and then follows it within a centimetre at its speed."""
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    vel = np.array([0.6, 0.8, 0.0])
    t = 0.0
    err = []
    a0 = np.zeros(3)
    for _ in range(800):
        t += DT
        target = np.array([0.5, 0.0, 0.2]) + vel * t
        p.advance(t, Demand(pos_w=tuple(target), vel_w=tuple(vel)), LIM)
        x, v, a = p.sample(t)
        assert np.linalg.norm(a) <= LIM.a_max * REL and np.linalg.norm(a - a0) <= LIM.j_max * DT * REL
        # the velocity asked turns as the target moves: the jerk-limited lag's bound (see the properties)
        assert np.linalg.norm(v) <= LIM.v_max + LIM.a_max ** 2 / (2.0 * LIM.j_max) + v_slack(LIM)
        a0 = a
        err.append(float(np.linalg.norm(target - x)))
    assert max(err[-100:]) < 0.01
    assert np.allclose(p.v, vel, atol=1e-3)


# --- acceleration demands (no position, no velocity on an axis) ----------------------------------


def test_acceleration_demand_is_flown_up_to_the_speed_limit() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    ts, _, v, a = run(p, Demand(vel_w=(NAN, 0.0, 0.0), acc_w=(1.0, NAN, NAN)), LIM, 4.0)
    assert_within(ts, v, a, LIM, np.zeros(3))
    i = np.searchsorted(ts, 1.0)
    assert abs(a[i, 0] - 1.0) < 1e-9  # flown as asked while under v_max
    assert abs(v[-1, 0] - LIM.v_max) <= v_slack(LIM) and abs(a[-1, 0]) < 1e-6  # then cut at the limit
    assert np.all(v[:, 1:] == 0.0)


def test_zero_acceleration_demand_coasts() -> None:
    """An acceleration axis asked for 0 keeps its velocity (it is not a stop)."""
    p = VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=(1.0, 0.0, 0.0))
    _, x, v, a = run(p, Demand(vel_w=(NAN, 0.0, 0.0), acc_w=(0.0, NAN, NAN)), LIM, 2.0)
    assert np.allclose(v[:, 0], 1.0) and not a.any()
    assert abs(x[-1, 0] - 2.0) < 1e-9
    assert not p.standing()


def test_negative_acceleration_goes_through_zero_to_the_other_limit() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=(1.0, 0.0, 0.0))
    ts, _, v, a = run(p, Demand(acc_w=(-2.0, 0.0, 0.0)), LIM, 4.0)
    assert_within(ts, v, a, LIM, np.zeros(3))
    assert abs(v[-1, 0] + LIM.v_max) <= v_slack(LIM)


def test_acceleration_axis_beside_a_velocity_axis_keeps_the_speed_limit() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, _, v, _ = run(p, Demand(vel_w=(NAN, LIM.v_max, 0.0), acc_w=(2.0, NAN, NAN)), LIM, 10.0, dt=0.05)
    # the velocity axis reaches v_max on its own while the free one is cut: a transient within the
    # jerk ramp's a_max^2 / 2 j_max, then the speed limit
    assert np.linalg.norm(v, axis=1).max() <= LIM.v_max + LIM.a_max ** 2 / (2 * LIM.j_max)
    assert np.linalg.norm(v[-1]) <= LIM.v_max + 1e-3


def test_acceleration_axes_beside_a_climbing_position_axis_keep_the_speed_limit() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, _, v, _ = run(p, Demand(pos_w=(NAN, NAN, 5.0), acc_w=(2.0, 0.0, NAN)), LIM, 10.0, dt=0.05)
    assert abs(v[-1, 0]) <= LIM.v_max + 0.05


def test_turning_acceleration_at_the_speed_limit_keeps_it() -> None:
    lim = PathLimits(1.175, 2.2, 2.6)
    p = VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=(lim.v_max, 0.0, 0.0))
    _, _, v, _ = run(p, Demand(acc_w=(0.0, 2.0, 0.0)), lim, 10.0, dt=0.05)
    assert np.linalg.norm(v, axis=1).max() <= lim.v_max + 0.05


def test_feed_forward_beyond_a_max_does_not_run_away() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    _, _, v, _ = run(p, Demand(vel_w=(0.0, 0.0, 0.0), acc_w=(3.0, NAN, NAN)), LIM, 10.0, dt=0.05)
    assert np.linalg.norm(v, axis=1).max() <= LIM.v_max + 0.05


# --- braking (Demand.stop(), what a stale setpoint is flown as) and standing() -------------------


@pytest.mark.parametrize("lim", LIMITS)
@pytest.mark.parametrize("speed_share", [0.03, 0.3, 1.0])
@pytest.mark.parametrize("acc_share", [0.0, 1.0])
def test_stop_brakes_within_the_braking_distance_and_never_reverses(lim: PathLimits, speed_share: float,
                                                                    acc_share: float) -> None:
    u = np.array([0.6, 0.0, -0.8])
    s0, a0 = speed_share * lim.v_max, acc_share * lim.a_max  # moving, even still accelerating, along u
    x0 = np.array([-1.0, 4.0, 2.0])
    p = VelocityPath(0.0, x0, v_w=s0 * u, a_w=a0 * u)
    v1 = s0 + a0 * a0 / (2.0 * lim.j_max)
    ts, x, v, a = run(p, Demand.stop(), lim, v1 / lim.a_max + (lim.a_max + a0) / lim.j_max + 0.6)
    assert_within(ts, v, a, lim, a0 * u, v_bound=v1 + v_slack(lim))  # v1: the unavoidable rise
    along = (x - x0) @ u
    assert np.abs((x - x0) - np.outer(along, u)).max() <= 1e-9  # straight
    d_min = stop_distance(s0, a0, lim)
    assert along.max() <= d_min * 1.002 + 1e-4  # within the jerk-limited braking distance
    assert along.max() >= d_min * 0.9  # and not timidly: it brakes as hard as the limits allow
    assert (v @ u).min() >= -v_slack(lim)  # no reversal (beyond one internal step's overshoot)
    assert p.standing()
    x_end = p.x
    run(p, Demand.stop(), lim, 2.0)
    assert np.linalg.norm(np.subtract(p.x, x_end)) < 1e-6  # no drift once standing


def test_standing_says_at_rest_with_nothing_moving_asked() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=(1.0, 0.0, 0.0))
    p.advance(0.01, Demand.stop(), LIM)
    assert not p.standing()  # still moving
    run(p, Demand.stop(), LIM, 2.0)
    assert p.standing()
    at_rest = VelocityPath(0.0, (0.0, 0.0, 0.0))
    at_rest.advance(0.0, Demand(vel_w=(0.5, 0.0, 0.0)), LIM)  # at rest, but a velocity asked
    assert not at_rest.standing()
    at_rest.advance(0.0, Demand(pos_w=(1.0, 0.0, 0.0)), LIM)  # at rest away from the position asked
    assert not at_rest.standing()
    at_rest.advance(0.0, Demand(pos_w=(0.0, 0.0, 0.0), vel_w=(0.3, NAN, NAN)), LIM)  # at it, but moving on
    assert not at_rest.standing()
    at_rest.advance(0.0, Demand(vel_w=(NAN, 0.0, 0.0), acc_w=(0.2, NAN, NAN)), LIM)  # an acceleration asked
    assert not at_rest.standing()
    at_rest.advance(0.0, Demand(pos_w=(0.0, NAN, NAN), vel_w=(NAN, 0.0, NAN), acc_w=(NAN, NAN, 0.0)), LIM)
    assert at_rest.standing()  # at the position, zero velocity, zero acceleration


# --- time: sampling between steps, continuity, determinism ---------------------------------------


def test_sample_between_steps_extrapolates_and_does_not_rewind() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    run(p, Demand(vel_w=(1.0, -0.5, 0.2)), LIM, 0.3)  # mid-ramp: v and a non-zero
    x0, v0, a0 = (np.array(c) for c in (p.x, p.v, p.a))
    assert np.linalg.norm(a0) > 0.5
    tau = 0.004
    x, v, a = p.sample(p.t + tau)
    assert np.allclose(x, x0 + v0 * tau + 0.5 * a0 * tau ** 2, rtol=0.0, atol=1e-15)
    assert np.allclose(v, v0 + a0 * tau, rtol=0.0, atol=1e-15) and np.array_equal(a, a0)
    x, v, a = p.sample(p.t - 0.1)  # before the last step: the last step's state
    assert np.array_equal(x, x0) and np.array_equal(v, v0) and np.array_equal(a, a0)


def test_advance_to_the_same_or_an_earlier_time_only_takes_the_demand() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    run(p, Demand(vel_w=(1.0, 0.0, 0.0)), LIM, 0.5)
    state = (p.t, p.x, p.v, p.a)
    d = Demand(vel_w=(0.0, 2.0, 0.0))
    p.advance(p.t, d, LIM)
    p.advance(p.t - 1.0, d, LIM)
    assert (p.t, p.x, p.v, p.a) == state and p.demand is d


def test_period_subdivision_does_not_change_the_path() -> None:
    """advance() integrates in internal steps of at most MAX_STEP_S: one call over 10 steps and ten
    calls of one step each give the same path (rounding apart)."""
    demand = Demand(pos_w=(2.0, NAN, 1.0), vel_w=(NAN, -1.0, NAN))
    one, many = VelocityPath(0.0, (0.0, 0.0, 0.0)), VelocityPath(0.0, (0.0, 0.0, 0.0))
    for k in range(1, 101):
        one.advance(k * 10 * MAX_STEP_S, demand, LIM)
    for k in range(1, 1001):
        many.advance(k * MAX_STEP_S, demand, LIM)
    for a, b in ((one.x, many.x), (one.v, many.v), (one.a, many.a)):
        assert np.allclose(a, b, rtol=0.0, atol=1e-9)


def test_deterministic() -> None:
    def fly() -> list[tuple]:
        p = VelocityPath(0.0, (0.1, 0.2, 0.3))
        out = []
        t = 0.0
        for k, d in enumerate([Demand(vel_w=(1.0, 0.5, 0.0)), Demand(pos_w=(0.0, 3.0, 1.0)), Demand.stop()]):
            for i in range(70):
                t += 0.003 + 0.011 * ((i * 7 + k) % 5) / 5.0  # irregular periods
                p.advance(t, d, LIM)
                out.append((p.x, p.v, p.a))
        return out

    assert fly() == fly()


# --- properties ----------------------------------------------------------------------------------

finite = st.floats(-6.0, 6.0, allow_nan=False)
limits = st.builds(PathLimits, st.floats(0.5, 5.0), st.floats(0.5, 5.0), st.floats(1.0, 20.0))


@st.composite
def tracked_demand(draw, lim: PathLimits) -> Demand:
    """A valid demand with a position or a velocity on every axis (feed-forward allowed, the
    acceleration feed-forward small: within a quarter of a_max in norm)."""
    pos, vel, acc = list(NAN3), list(NAN3), list(NAN3)
    for c in range(3):
        kind = draw(st.sampled_from(["pos", "vel", "pos+vel"]))
        if "pos" in kind:
            pos[c] = draw(st.floats(-4.0, 4.0))
        if kind == "vel":
            vel[c] = draw(finite)
        if kind == "pos+vel":
            vel[c] = draw(st.floats(-1.0, 1.0))
        if draw(st.booleans()):
            acc[c] = draw(st.floats(-1.0, 1.0)) * 0.25 * lim.a_max / math.sqrt(3.0)
    return Demand(tuple(pos), tuple(vel), tuple(acc))


@st.composite
def any_demand(draw) -> Demand:
    """A valid demand, every level allowed on every axis (acceleration-only axes too)."""
    pos, vel, acc = list(NAN3), list(NAN3), list(NAN3)
    for c in range(3):
        kind = draw(st.sampled_from(["pos", "vel", "acc", "pos+vel+acc", "vel+acc"]))
        if "pos" in kind:
            pos[c] = draw(st.floats(-4.0, 4.0))
        if "vel" in kind:
            vel[c] = draw(finite)
        if "acc" in kind:
            acc[c] = draw(finite)
    return Demand(tuple(pos), tuple(vel), tuple(acc))


def fly_sequence(p: VelocityPath, lim: PathLimits, segments, v_bound: float | None) -> None:
    """Fly (demand, duration, period) segments; check every period: finite, |a|, jerk, speed, and
    that the advance lands within the jerk bound of what sample() extrapolated before it."""
    for demand, duration, period in segments:
        assert demand.check() == ""
        n = max(1, int(duration / period))
        for _ in range(n):
            t = p.t + period
            x_pred, v_pred, a_pred = p.sample(t)
            p.advance(t, demand, lim)
            x, v, a = p.sample(t)
            assert np.all(np.isfinite(x)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))
            assert np.linalg.norm(a) <= lim.a_max * REL
            # over the period the jerk is at most j_max: the path leaves the constant-acceleration
            # extrapolation by at most j_max tau^3 / 6, j_max tau^2 / 2, j_max tau
            j = lim.j_max * REL
            assert np.linalg.norm(a - a_pred) <= j * period + 1e-12
            assert np.linalg.norm(v - v_pred) <= j * period ** 2 / 2.0 + 1e-12
            assert np.linalg.norm(x - x_pred) <= j * period ** 3 / 6.0 + 1e-12
            if v_bound is not None:
                assert np.linalg.norm(v) <= v_bound


@settings(max_examples=30)
@given(lim=limits, x0=st.tuples(finite, finite, finite), data=st.data())
def test_random_position_and_velocity_demands_stay_within_the_limits(lim: PathLimits, x0, data) -> None:
    """Demands switched at random mid-motion: a switch while accelerating can carry the speed over
    v_max by at most what the jerk limit makes unavoidable, a_max^2 / (2 j_max)."""
    segments = data.draw(st.lists(st.tuples(tracked_demand(lim), st.floats(0.05, 1.5), st.floats(0.001, 0.02)),
                                  min_size=1, max_size=5))
    p = VelocityPath(0.0, x0)
    fly_sequence(p, lim, segments, v_bound=lim.v_max + lim.a_max ** 2 / (2.0 * lim.j_max) + v_slack(lim))


@settings(max_examples=30)
@given(lim=limits, x0=st.tuples(finite, finite, finite), data=st.data())
def test_random_demands_of_any_level_stay_finite_within_a_and_jerk(lim: PathLimits, x0, data) -> None:
    """Acceleration-only axes too: finite, |a| and jerk bounded."""
    segments = data.draw(st.lists(st.tuples(any_demand(), st.floats(0.05, 1.5), st.floats(0.001, 0.02)),
                                  min_size=1, max_size=5))
    fly_sequence(VelocityPath(0.0, x0), lim, segments, v_bound=None)


@settings(max_examples=20)
@given(lim=limits, vel=st.tuples(finite, finite, finite), hold=st.floats(0.0, 2.0))
def test_stop_after_any_velocity_brakes_to_standing(lim: PathLimits, vel, hold: float) -> None:
    """Whatever the velocity flown (and however far into its ramp), a stop ends standing, no faster
    than the limits let it and with the speed never growing by more than the jerk makes unavoidable."""
    p = VelocityPath(0.0, (0.0, 0.0, 0.0))
    if hold >= 0.02:
        run(p, Demand(vel_w=vel), lim, hold, dt=0.02)
    s0, a0 = float(np.linalg.norm(p.v)), np.array(p.a)
    duration = 2.0 * lim.v_max / lim.a_max + 2.0 * lim.a_max / lim.j_max + 1.0
    ts, _, v, a = run(p, Demand.stop(), lim, duration, dt=0.02)
    a_n = float(np.linalg.norm(a0))
    assert_within(ts, v, a, lim, a0, v_bound=s0 + a_n * a_n / (2.0 * lim.j_max) + v_slack(lim))
    assert p.standing()


def test_an_axis_with_nothing_commanded_brakes_and_stands_instead_of_going_nan() -> None:
    p = VelocityPath(0.0, (0.0, 0.0, 0.0), v_w=(1.0, 0.0, 0.5))
    run(p, Demand(vel_w=(1.0, 0.0, NAN)), LIM, 3.0)
    assert all(math.isfinite(c) for c in p.x + p.v + p.a)
    assert p.v[0] == pytest.approx(1.0, abs=1e-3) and abs(p.v[2]) < 1e-3
