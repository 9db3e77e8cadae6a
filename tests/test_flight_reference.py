"""autopilot.flight_reference: the planner, the velocity path and the rate attitude behind one reference.

Also SmoothReference.set_target(start=...) and attitude_settled(), which the handovers use. Checked:
not flying, it is the planner; fly() moves the position on the velocity path, turn() the attitude;
every handover (plan -> path, rates -> plan, path -> plan, ...) leaves the reference continuous in
all 19 floats (tricopter_common.layout.REF), and the reference stays finite with a unit quaternion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.flight_reference import AttitudeDemand, AttitudeKind, FlightReference
from autopilot.reference import ReferenceLimits, SmoothReference
from autopilot.velocity_path import MAX_STEP_S, Demand
from tricopter_common import so3
from tricopter_common.layout import REF

LIM = ReferenceLimits()
I3 = np.eye(3)
X0 = (0.0, 0.0, 1.0)
DT = 0.01
NAN = math.nan


def yaw_of(r: np.ndarray) -> float:
    R = so3.quat_to_rot(r[REF.Q])
    return math.atan2(R[1, 0], R[0, 0])


def rot_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(so3.quat_to_rot(q1).T @ so3.quat_to_rot(q2)).as_rotvec()))


def assert_continuous(before: np.ndarray, after: np.ndarray, tol: float = 1e-9) -> None:
    """The same reference at the same time, in every part (the quaternion as a rotation too)."""
    for part in (REF.X, REF.V, REF.A, REF.W, REF.W_DOT):
        assert np.allclose(before[part], after[part], rtol=0.0, atol=tol), part
    assert rot_angle(before[REF.Q], after[REF.Q]) <= tol
    assert np.allclose(before[REF.Q], after[REF.Q], rtol=0.0, atol=tol)  # and the same sign


def advance(fr: FlightReference, t0: float, duration: float, dt: float = DT) -> tuple[float, np.ndarray]:
    """Advance period by period; (the last time, the samples (n, 19) at each period)."""
    n = int(round(duration / dt))
    out = np.empty((n, REF.SIZE))
    t = t0
    for k in range(n):
        t = t0 + (k + 1) * dt
        fr.advance(t)
        out[k] = fr.sample(t)
    return t, out


def assert_sane(samples: np.ndarray, lim: ReferenceLimits = LIM) -> None:
    assert np.all(np.isfinite(samples))
    assert np.allclose(np.linalg.norm(samples[:, REF.Q], axis=1), 1.0, atol=1e-9)
    assert np.linalg.norm(samples[:, REF.A], axis=1).max() <= lim.a_max_m_s2 * (1.0 + 1e-6)
    v_bound = lim.v_max_m_s + 1.01 * lim.a_max_m_s2 * MAX_STEP_S  # the path's one-step overshoot
    assert np.linalg.norm(samples[:, REF.V], axis=1).max() <= v_bound


# --- SmoothReference: set_target(start=...) and attitude_settled() ---------------------------------


def moving_sample() -> np.ndarray:
    """A reference sample in motion in every part (a valid start)."""
    sr = SmoothReference(LIM, 0.0, X0, I3)
    sr.set_target(0.0, (3.0, -1.0, 2.0), so3.rot_z(1.5) @ so3.rot_x(0.3))
    s = sr.sample(0.6)
    assert np.linalg.norm(s[REF.V]) > 0.1 and np.linalg.norm(s[REF.A]) > 0.1 and np.linalg.norm(s[REF.W]) > 0.1
    return s


def test_set_target_from_a_start_sample_starts_there() -> None:
    sr = SmoothReference(LIM, 0.0, (5.0, 5.0, 5.0), so3.rot_y(1.0))
    start = moving_sample()
    sr.set_target(2.0, (0.0, 0.0, 1.0), I3, start=start)
    assert np.allclose(sr.sample(2.0), start, rtol=0.0, atol=1e-12)  # all 19, not the plan's own state
    ts = np.linspace(2.0, 2.0 + 12.0, 1201)
    S = np.array([sr.sample(t) for t in ts])
    assert np.abs(np.diff(S[:, REF.X], axis=0)).max() < 0.03  # no jump after it either
    assert sr.settled(ts[-1])
    assert np.allclose(S[-1, REF.X], (0.0, 0.0, 1.0), atol=1e-9)
    assert rot_angle(S[-1, REF.Q], np.array([1.0, 0.0, 0.0, 0.0])) < 1e-9


def test_set_target_start_replans_even_to_the_same_target() -> None:
    """A re-sent target normally keeps the plan; with a start it starts from that state."""
    sr = SmoothReference(LIM, 0.0, X0, I3)
    sr.set_target(0.0, (1.0, 0.0, 1.0), I3)
    start = moving_sample()
    sr.set_target(0.5, (1.0, 0.0, 1.0), I3, start=start)
    assert np.allclose(sr.sample(0.5), start, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("bad", [np.zeros(18), np.full(19, np.nan), "x", None])
def test_set_target_rejects_a_bad_start_and_changes_nothing(bad) -> None:
    sr = SmoothReference(LIM, 0.0, X0, I3)
    sr.set_target(0.0, (1.0, 0.0, 1.0), so3.rot_z(0.5))
    before = [sr.sample(t) for t in (0.3, 1.0, 5.0)]
    if bad is None:  # a quaternion of norm 1.1
        bad = moving_sample()
        bad[REF.Q] *= 1.1
    with pytest.raises(ValueError):
        sr.set_target(0.3, (2.0, 2.0, 2.0), I3, start=bad)
    assert all(np.array_equal(b, sr.sample(t)) for b, t in zip(before, (0.3, 1.0, 5.0), strict=True))


def test_attitude_settled_is_the_attitude_plan_only() -> None:
    sr = SmoothReference(LIM, 0.0, X0, I3)
    sr.set_target(0.0, (4.0, 0.0, 1.0), I3)  # a position only
    assert sr.attitude_settled(0.0) and not sr.settled(0.0)
    sr = SmoothReference(LIM, 0.0, X0, I3)
    sr.set_target(0.0, (0.05, 0.0, 1.0), so3.rot_z(2.5))  # mostly a turn
    ts = np.linspace(0.0, 10.0, 2001)
    att = np.array([sr.attitude_settled(t) for t in ts])
    done = np.array([sr.settled(t) for t in ts])
    assert not att[0] and att[-1] and done[-1]
    assert np.all(np.diff(att.astype(int)) >= 0)  # once settled, settled
    assert np.all(att[done])  # settled implies attitude settled
    t_att = ts[np.argmax(att)]
    assert rot_angle(sr.sample(t_att)[REF.Q], sr.sample(20.0)[REF.Q]) < 1e-6  # at the target then
    assert np.linalg.norm(sr.sample(t_att)[REF.W]) < 1e-6
    assert not sr.attitude_settled(t_att - 0.05)
    # and a position that takes longer than the turn: the attitude is settled first
    sr.set_target(0.0, (6.0, 0.0, 1.0), so3.rot_z(0.3))
    t = 1.5
    assert sr.attitude_settled(t) and not sr.settled(t)


# --- FlightReference, not flying: the planner ----------------------------------------------------


def test_not_flying_it_is_the_planner() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    sr = SmoothReference(LIM, 0.0, X0, I3)
    calls = [
        (0.0, (2.0, 1.0, 1.5), so3.rot_z(1.0), {}),
        (0.7, (2.0, 1.0, 1.5), so3.rot_z(1.0), {}),  # re-sent: kept
        (1.3, (-1.0, 0.0, 2.0), so3.rot_x(0.4), {"v_ff": (0.2, 0.0, 0.0)}),
        (3.0, (0.0, 0.0, 1.0), I3, {"v_start": (0.5, 0.0, -0.2)}),
    ]
    for t, x, R, kw in calls:
        fr.set_target(t, x, R, **kw)
        sr.set_target(t, x, R, **kw)
        assert not fr.flying and fr.demand is None and fr.rates is None
        for tt in np.linspace(t, t + 4.0, 9):
            assert np.array_equal(fr.sample(tt), sr.sample(tt))
            assert fr.settled(tt) == sr.settled(tt)
        assert all(np.array_equal(a, b) for a, b in zip(fr.target, sr.target, strict=True))
    fr.advance(5.0)  # nothing to advance: still the planner
    assert np.array_equal(fr.sample(5.0), sr.sample(5.0))
    assert fr.limits is LIM
    lim2 = ReferenceLimits(v_max_m_s=1.0)
    fr.limits = lim2
    assert fr.plan.limits is lim2


# --- fly(): the velocity path --------------------------------------------------------------------


def test_fly_a_velocity_moves_the_position_only() -> None:
    fr = FlightReference(LIM, 0.0, X0, so3.rot_z(0.3))
    demand = Demand(vel_w=(1.0, -0.5, 0.0))
    fr.fly(0.0, demand)
    assert fr.flying and fr.demand is demand and fr.rates is None
    t, S = advance(fr, 0.0, 3.0)
    assert_sane(S)
    assert np.allclose(S[-1, REF.V], (1.0, -0.5, 0.0), atol=1e-6)
    assert S[-1, REF.X][0] > 2.0 and S[-1, REF.X][1] < -1.0 and abs(S[-1, REF.X][2] - 1.0) < 1e-12
    assert np.allclose(S[:, REF.Q], S[0, REF.Q], atol=1e-12) and not S[:, REF.W].any()  # attitude held
    x, R = fr.target
    assert np.allclose(x, S[-1, REF.X], atol=1e-12) and np.allclose(R, so3.rot_z(0.3), atol=1e-12)
    assert not fr.settled(t)
    fr.fly(t, Demand.stop())
    t, S = advance(fr, t, 3.0)
    assert_sane(S)
    assert fr.settled(t) and np.allclose(S[-1, REF.V], 0.0, atol=1e-6)


def test_fly_within_its_own_speed_limit_and_the_references() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(vel_w=(5.0, 0.0, 0.0)), v_max=0.5)  # a stick's full deflection, say
    _, S = advance(fr, 0.0, 2.0)
    assert np.linalg.norm(S[:, REF.V], axis=1).max() <= 0.5 + 1.01 * LIM.a_max_m_s2 * MAX_STEP_S
    assert abs(S[-1, REF.V][0] - 0.5) < 1e-6
    fr.fly(2.0, Demand(vel_w=(5.0, 0.0, 0.0)))  # the reference's own limit then
    _, S = advance(fr, 2.0, 3.0)
    assert_sane(S)
    assert abs(S[-1, REF.V][0] - LIM.v_max_m_s) < 1e-6


def test_fly_from_mid_plan_is_continuous() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.set_target(0.0, (4.0, 2.0, 3.0), so3.rot_z(2.0))
    t = 0.8  # moving, accelerating and turning
    before = fr.sample(t)
    assert np.linalg.norm(before[REF.A]) > 0.1 and np.linalg.norm(before[REF.W]) > 0.1
    fr.fly(t, Demand(vel_w=(0.0, 0.0, -0.5)))
    assert_continuous(before, fr.sample(t))
    _, S = advance(fr, t, 4.0)
    steps = np.diff(np.vstack([before, S]), axis=0)
    assert np.linalg.norm(steps[:, REF.V], axis=1).max() <= LIM.a_max_m_s2 * DT * 1.001  # no jump afterwards
    assert np.linalg.norm(steps[:, REF.A], axis=1).max() <= LIM.j_max_m_s3 * DT * 1.001
    assert np.allclose(S[-1, REF.V], (0.0, 0.0, -0.5), atol=1e-6)
    assert rot_angle(S[-1, REF.Q], so3.rot_to_quat(so3.rot_z(2.0))) < 1e-6  # the plan's turn went on (HOLD)


# --- turn(): the attitude ------------------------------------------------------------------------


def test_turn_at_a_world_yaw_rate() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(vel_w=(0.5, 0.0, 0.0)), AttitudeDemand.rates(w_w=(0.0, 0.0, 0.5)))
    assert fr.rates is not None
    t, S = advance(fr, 0.0, 3.0)
    assert_sane(S)
    yaws = np.unwrap([yaw_of(r) for r in S])
    assert 1.1 < yaws[-1] < 1.5  # 0.5 rad/s for 3 s, less the ramp
    assert np.allclose(S[-1, REF.W], (0.0, 0.0, 0.5), atol=1e-6)
    assert np.linalg.norm(S[:, REF.W_DOT], axis=1).max() <= LIM.wdot_max_rad_s2 * (1.0 + 1e-9)
    assert np.allclose(S[-1, REF.V], (0.5, 0.0, 0.0), atol=1e-6)  # the path is not turned with it
    # HOLD: the rates brake to a stop, the attitude stays where it stopped
    fr.turn(t, AttitudeDemand())
    t, S = advance(fr, t, 2.0)
    assert fr.rates is not None and fr.rates.standing()
    q_end = S[-1, REF.Q]
    t, S = advance(fr, t, 1.0)
    assert rot_angle(q_end, S[-1, REF.Q]) < 1e-9


def test_turn_at_rates_while_the_plan_holds_the_position() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.turn(0.0, AttitudeDemand.rates(w_b=(0.0, 0.0, -0.4)))
    assert not fr.flying
    _, S = advance(fr, 0.0, 2.0)
    assert np.allclose(S[:, REF.X], X0, atol=0.0) and not S[:, REF.V].any()
    assert yaw_of(S[-1]) < -0.5


def test_turn_to_a_target_while_flying() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(pos_w=(NAN, NAN, 2.0), vel_w=(0.3, 0.0, NAN)), AttitudeDemand.target(so3.rot_z(-1.0)))
    t, S = advance(fr, 0.0, 6.0)
    assert_sane(S)
    assert rot_angle(S[-1, REF.Q], so3.rot_to_quat(so3.rot_z(-1.0))) < 1e-6
    assert abs(S[-1, REF.X][2] - 2.0) < 1e-3 and abs(S[-1, REF.V][0] - 0.3) < 1e-6
    fr.turn(t, AttitudeDemand.target(so3.rot_z(-1.0)))  # the same target again: nothing replanned
    assert np.array_equal(fr.sample(t), S[-1])


def test_rates_then_a_target_is_continuous() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.turn(0.0, AttitudeDemand.rates(w_b=(0.3, 0.0, 0.6)))
    t, _ = advance(fr, 0.0, 0.4)  # mid-ramp: w and wdot non-zero
    before = fr.sample(t)
    assert np.linalg.norm(before[REF.W_DOT]) > 0.1
    fr.turn(t, AttitudeDemand.target(so3.rot_y(0.5)))
    assert fr.rates is None
    assert_continuous(before, fr.sample(t))
    t, S = advance(fr, t, 6.0)
    assert rot_angle(S[-1, REF.Q], so3.rot_to_quat(so3.rot_y(0.5))) < 1e-6
    assert np.allclose(S[:, REF.X], X0, atol=1e-9)  # the position plan stayed at rest
    assert fr.settled(t)


# --- back to a plan ------------------------------------------------------------------------------


def test_back_to_a_plan_from_the_path_and_the_rates_is_continuous() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(vel_w=(1.5, 0.5, 0.0)), AttitudeDemand.rates(w_w=(0.0, 0.0, 0.8)))
    t, _ = advance(fr, 0.0, 0.3)  # mid-ramp in both: a and wdot non-zero
    before = fr.sample(t)
    assert np.linalg.norm(before[REF.A]) > 0.5 and np.linalg.norm(before[REF.W_DOT]) > 0.5
    fr.set_target(t, (0.0, 0.0, 1.0), I3)
    assert not fr.flying and fr.rates is None and fr.demand is None
    assert_continuous(before, fr.sample(t))
    ts = t + np.linspace(0.0, 0.2, 201)
    S = np.array([fr.sample(tt) for tt in ts])
    assert np.abs(np.diff(S[:, REF.A], axis=0)).max() <= LIM.j_max_m_s3 * 0.001 * 1.01  # smooth after it
    t_end = t + 15.0
    assert fr.settled(t_end)
    end = fr.sample(t_end)
    assert np.allclose(end[REF.X], X0, atol=1e-9) and rot_angle(end[REF.Q], np.array([1.0, 0, 0, 0])) < 1e-9


def test_back_to_a_plan_from_a_standing_path_is_continuous() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(vel_w=(1.0, 0.0, 0.0)))
    t, _ = advance(fr, 0.0, 1.5)
    fr.fly(t, Demand.stop())
    t, _ = advance(fr, t, 2.0)
    assert fr.settled(t)
    x_stop = fr.sample(t)[REF.X]
    before = fr.sample(t)
    fr.set_target(t, x_stop, I3)  # hold where it stopped
    assert_continuous(before, fr.sample(t))
    assert np.allclose(fr.sample(t + 5.0)[REF.X], x_stop, atol=1e-12)


def test_settled_when_the_path_stands_and_the_plan_turned() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand.stop(), AttitudeDemand.target(so3.rot_z(2.0)))
    t, _ = advance(fr, 0.0, 0.5)
    assert fr.path is not None and fr.path.standing() and not fr.settled(t)  # still turning
    while not fr.plan.attitude_settled(t) and t < 10.0:
        t, _ = advance(fr, t, 0.1)
    assert fr.settled(t)


def test_settled_with_rates_ignores_the_replaced_attitude_plan() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.set_target(0.0, (0.2, 0.0, 1.0), so3.rot_z(3.0))  # a 1.05 s move, a 3.94 s turn
    fr.turn(0.1, AttitudeDemand.rates())  # the rates take the attitude over and brake it
    t, _ = advance(fr, 0.1, 1.4)
    assert fr.rates.standing() and np.allclose(fr.sample(t)[REF.V], 0.0, atol=1e-9)
    assert fr.settled(t)


def test_an_invalid_target_changes_nothing() -> None:
    fr = FlightReference(LIM, 0.0, X0, I3)
    fr.fly(0.0, Demand(vel_w=(1.0, 0.0, 0.0)), AttitudeDemand.rates(w_w=(0.0, 0.0, 0.3)))
    t, _ = advance(fr, 0.0, 0.5)
    before = fr.sample(t)
    with pytest.raises(ValueError):
        fr.set_target(t, (0.0, math.nan, 0.0), I3)
    with pytest.raises(ValueError):
        fr.turn(t, AttitudeDemand.target(2.0 * I3))
    assert fr.flying and fr.rates is not None
    assert np.array_equal(before, fr.sample(t))


# --- properties ----------------------------------------------------------------------------------

coord = st.floats(-3.0, 3.0)
angle = st.floats(-math.pi, math.pi)
small_rate = st.floats(-0.3, 0.3)
attitudes = st.one_of(
    st.just(AttitudeDemand()),
    st.builds(lambda y, r: AttitudeDemand.target(so3.rot_z(y) @ so3.rot_x(r)), angle, st.floats(-0.5, 0.5)),
    st.builds(lambda a, b, c: AttitudeDemand.rates(w_b=(a, b, 0.0), w_w=(0.0, 0.0, c)), small_rate, small_rate,
              small_rate),
)
demands = st.one_of(
    st.builds(lambda a, b, c: Demand(vel_w=(a, b, c)), coord, coord, coord),
    st.builds(lambda a, b, c: Demand(pos_w=(a, b, c)), coord, coord, coord),
    st.builds(lambda a, b, c: Demand(pos_w=(NAN, NAN, c), vel_w=(a, b, NAN)), coord, coord, coord),
    st.just(Demand.stop()),
)
ops = st.one_of(
    st.tuples(st.just("set_target"), st.tuples(coord, coord, coord), angle),
    st.tuples(st.just("fly"), demands, attitudes),
    st.tuples(st.just("turn"), attitudes),
)


@settings(max_examples=30)
@given(steps=st.lists(st.tuples(ops, st.floats(0.0, 1.5)), min_size=1, max_size=6))
def test_random_handovers_are_continuous(steps) -> None:
    """Any sequence of set_target / fly / turn, each at a random time: the reference at that time is
    the same before and after the call, and stays finite with a unit quaternion in between."""
    fr = FlightReference(LIM, 0.0, X0, I3)
    t = 0.0
    for op, wait in steps:
        before = fr.sample(t)
        if op[0] == "set_target":
            fr.set_target(t, op[1], so3.rot_z(op[2]))
            assert not fr.flying and fr.rates is None
        elif op[0] == "fly":
            fr.fly(t, op[1], op[2])
            assert fr.flying
        else:
            had_rates = fr.rates is not None
            fr.turn(t, op[1])
            expected = {AttitudeKind.RATES: True, AttitudeKind.TARGET: False, AttitudeKind.HOLD: had_rates}
            assert (fr.rates is not None) == expected[op[1].kind]
        assert_continuous(before, fr.sample(t), tol=1e-9)
        if wait >= DT:
            t, S = advance(fr, t, wait)
            assert np.all(np.isfinite(S))
            assert np.allclose(np.linalg.norm(S[:, REF.Q], axis=1), 1.0, atol=1e-9)
            # a loose bound only: a replan mid-ramp (planner to planner, no handover) can miss the
            # limits by a few per cent (autopilot/reference.py: the search takes the least excess it
            # finds; 5 % seen replanning at 1.25 s from a 0.875 m descent back up to 1 m)
            assert np.linalg.norm(S[:, REF.A], axis=1).max() <= LIM.a_max_m_s2 * 1.25
