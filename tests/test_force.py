"""Force + attitude offboard setpoints (docs/mavlink.md "Force + attitude"): the flight manager's
rules (the position loop off while force setpoints are fresh, their pairing with position
setpoints and both timeouts), and in the closed loop of one process a commanded body force
accelerating the plant by f / m - g."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from autopilot.modes import FORCE_FRESH_S, FlightManager, OutputKind
from autopilot.params import ParamStore
from plant.state import make_state
from tests.test_mission import Loop
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.layout import REF, STATE
from tricopter_common.messages import Command, FlightMode, LandedState, Result, SetpointMask
from tricopter_common.params import sitl_plant, sitl_vehicle

V = sitl_vehicle()
FULL = 3 * V.b_F * 170.0 ** 2  # a force setpoint's 1 [N] at MOT_W_MAX 170 rad/s: 29.56 N
AIR = make_state(x=(1.0, 2.0, 3.0))
Q_LEVEL = (1.0, 0.0, 0.0, 0.0)
FORCE = SetpointMask.FORCE | SetpointMask.ATTITUDE
POSE = SetpointMask.POSITION | SetpointMask.ATTITUDE  # a Zenoh client's full pose: a translation and a rotation


def p7(*p: float) -> tuple[float, ...]:
    return tuple(float(v) for v in p) + (math.nan,) * (7 - len(p))


@pytest.fixture
def fm(kernels) -> FlightManager:  # noqa: ARG001  (requested for its side effect: the kernels loaded)
    f = FlightManager(ParamStore(None), -1, 0.15, model=V)
    f.command(Command.ARM, p7(1), 0.0, AIR)
    assert f.command(Command.TAKEOFF, p7(2.0), 0.0, AIR) == (Result.ACCEPTED, "")
    f.mode, f.landed = FlightMode.OFFBOARD, LandedState.IN_AIR
    return f


def force_sp(f_b, q=Q_LEVEL) -> np.ndarray:
    """A force + attitude SETPOINT record: body force f_b [N] at attitude q."""
    return msg.setpoint(FORCE, q_wb=q, f_b=np.asarray(f_b, float) / FULL)


def pose_sp(x_w, mask=SetpointMask.POSITION) -> np.ndarray:
    """A position setpoint: a translation only (SET_POSITION_TARGET), unless ``mask`` says more."""
    return msg.setpoint(mask, x_w=x_w, q_wb=Q_LEVEL)


def force(fm: FlightManager, f_b, t: float, q=Q_LEVEL, y=AIR) -> str:
    """Send a force setpoint (kept; flown from the next update)."""
    return fm.setpoint(force_sp(f_b, q), t, y)


def test_1_is_the_three_rotors_limits_together():
    assert FULL == pytest.approx(29.556, abs=1e-3)  # noqa: SIM300  (pytest explains a failed approx on the right only)


def test_a_fresh_force_turns_the_position_loop_off(fm):
    f_up = V.m_total * (V.g + 1.0)  # 1 m/s^2 up, level
    assert force(fm, (0.0, 0.0, f_up), 0.1) == ""
    assert not fm.force_fresh()  # a setpoint is only checked and kept: the next update flies it
    out = fm.update(0.2, AIR)
    assert out.kind is OutputKind.FLY and fm.force_fresh()
    assert out.ref[REF.X] == pytest.approx(AIR[STATE.X]) and out.ref[REF.V] == pytest.approx(AIR[STATE.V])
    # (8) then asks for the force: m_b a + m g E3 = R f_b
    assert V.m_b * out.ref[REF.A] + V.m_total * V.g * np.array([0, 0, 1.0]) == pytest.approx((0.0, 0.0, f_up))
    # a position setpoint meanwhile is taken but waits: the force has precedence
    assert fm.setpoint(pose_sp((5.0, 2.0, 3.0)), 0.3, AIR) == ""
    assert fm.update(0.35, AIR).ref[REF.X] == pytest.approx(AIR[STATE.X]) and fm.force_fresh()
    # the force is in the body frame: rolled 90 deg to the right, it turns with the vehicle
    rolled = make_state(x=(1.0, 2.0, 3.0), R_wb=so3.rot_x(math.pi / 2))
    assert force(fm, (0.0, f_up, 0.0), 0.4, q=so3.rot_to_quat(so3.rot_x(math.pi / 2)), y=rolled) == ""
    a = fm.update(0.45, rolled).ref[REF.A]
    assert V.m_b * a + V.m_total * V.g * np.array([0, 0, 1.0]) == pytest.approx((0.0, 0.0, f_up), abs=1e-9)
    # a full pose (position and attitude) is the newest rotation setpoint too: it replaces the force
    assert fm.setpoint(pose_sp((5.0, 2.0, 3.0), POSE), 0.5, rolled) == ""
    fm.update(0.55, rolled)
    assert not fm.force_fresh() and fm.events[-1][0] == "force setpoints stopped: to the setpoints"
    assert fm.ref.target[0] == pytest.approx((5.0, 2.0, 3.0))


def test_when_the_force_stops_the_position_setpoint_takes_over(fm):
    assert force(fm, (0.0, 0.0, V.m_total * V.g), 0.1) == ""
    assert fm.setpoint(pose_sp((4.0, 2.0, 3.0)), 0.3, AIR) == ""
    fm.update(0.1 + FORCE_FRESH_S, AIR)
    assert fm.force_fresh()
    assert fm.setpoint(pose_sp((4.0, 2.0, 3.0)), 0.5, AIR) == ""
    out = fm.update(0.1 + FORCE_FRESH_S + 0.01, AIR)  # the force is stale: the position loop again
    # (the text names the fresh translation setpoints, of any kind now: position, velocity, acceleration)
    assert not fm.force_fresh() and fm.events[-1][0] == "force setpoints stopped: to the setpoints"
    assert fm.ref.target[0] == pytest.approx((4.0, 2.0, 3.0))
    assert out.ref[REF.X] == pytest.approx(AIR[STATE.X], abs=1e-6)  # the reference starts at the vehicle


def test_the_position_loop_takes_over_at_the_vehicles_velocity(fm):
    """A vehicle climbing at 1.3 m/s when the force stops: the reference starts there, at that
    velocity, and brakes within REF_A_MAX (not the position loop's k_v v = 26 m/s^2 at once)."""
    climbing = make_state(x=(1.0, 2.0, 3.0), v=(0.0, 0.0, 1.3))
    assert force(fm, (0.0, 0.0, V.m_total * V.g), 0.1, y=climbing) == ""
    fm.update(0.2, climbing)  # flown while fresh
    assert fm.force_fresh()
    out = fm.update(0.1 + FORCE_FRESH_S + 0.01, climbing)
    assert fm.events[-1][0] == "force setpoints stopped: holding here"
    assert out.ref[REF.X] == pytest.approx(climbing[STATE.X], abs=1e-6)
    assert out.ref[REF.V] == pytest.approx((0.0, 0.0, 1.3), abs=1e-6)
    a_max = fm.p["REF_A_MAX"]
    t = 0.61
    for _ in range(60):  # a velocity path: it moves in the updates (the vehicle on it), 3 s
        t += 0.05
        r = fm.ref.sample(t)
        r = fm.update(t, make_state(x=tuple(r[REF.X]), v=tuple(r[REF.V]))).ref
        assert np.linalg.norm(r[REF.A]) <= a_max * (1 + 1e-6)
    assert fm.ref.settled(t) and fm.ref.sample(t)[REF.X][2] > 3.0  # it stops above, not back at 3 m


def test_when_both_stop_the_vehicle_holds_where_it_is(fm):
    assert force(fm, (0.0, 0.0, V.m_total * V.g), 0.1) == ""
    fm.update(0.2, AIR)  # flown while fresh
    assert fm.force_fresh()
    fm.update(0.7, AIR)
    assert not fm.force_fresh() and fm.events[-1][0] == "force setpoints stopped: holding here"
    assert fm.ref.target[0] == pytest.approx(AIR[STATE.X])
    assert fm.setpoint_age(0.7) == pytest.approx(0.6)  # the offboard-loss failsafe counts from the last one


@pytest.mark.parametrize(("mask", "f_b", "why"), [
    (SetpointMask.FORCE, (0.0, 0.0, 0.4), r"force setpoint without an attitude"),
    (FORCE, (0.0, 0.0, 1.2), r"force outside \[-1, 1\]"),
    (FORCE, (0.0, 0.0, math.nan), r"non-finite setpoint"),
    # 1: each rotor's limit straight up, and the drag torque's tangential share on top
    (FORCE, (0.0, 0.0, 1.0), r"rotor [012] needs 9\.86 N > 9\.85 N"),
    (FORCE, (0.0, 0.0, 0.95), r"margin 0\.05 < FEAS_MARGIN"),  # 28 N: 0.049 left
])
def test_refused_force_setpoints_say_why_and_keep_the_reference(fm, mask, f_b, why):
    target = fm.ref.target[0].copy()
    got = fm.setpoint(msg.setpoint(mask, q_wb=Q_LEVEL, f_b=f_b), 0.1, AIR)
    assert re.fullmatch(why, got), got
    assert fm.events[-1][0] == "setpoint rejected: " + got and fm.rejected_setpoints == 1
    fm.update(0.2, AIR)  # nothing was kept to fly
    assert not fm.force_fresh() and fm.setpoint_age(0.2) is None
    assert fm.ref.target[0] == pytest.approx(target)


def test_the_margin_of_a_force_setpoint(fm):
    assert force(fm, (0.0, 0.0, V.m_total * V.g), 0.1) == ""
    fm.update(0.15, AIR)  # flown (and its margin reported) from the next update
    hover, _ = fm.margins()
    assert force(fm, (0.0, 0.0, 2.0 * V.m_total * V.g), 0.2) == ""
    fm.update(0.25, AIR)
    assert fm.margins()[0] < hover - 0.3


# --- the closed loop (plant and autopilot cores, one process) --------------------------------------
@pytest.mark.usefixtures("kernels")
def test_a_body_force_accelerates_the_plant_by_f_over_m_minus_g():
    """Hover, then a level body force m (g + 1.5) up for 1 s: the plant's base accelerates at
    1.5 m/s^2 up (its mass is the plant's, m_b + 3 m_p); then the force stops and no position
    setpoint comes: the vehicle holds where it is, and after COM_OF_LOSS_T the offboard-loss
    failsafe fires: COM_OBL_RC_ACT 0 (PX4's default, position mode) with no sticks is a hold, as PX4's."""
    L = Loop()
    ap = L.ap
    assert L.cmd(Command.ARM) == (Result.ACCEPTED, "")
    assert L.cmd(Command.TAKEOFF, 1.0) == (Result.ACCEPTED, "")
    assert L.run_until(lambda: ap.fm.mode == FlightMode.HOLD, 20.0)
    sp = force_sp((0.0, 0.0, V.m_total * (V.g + 1.5)))
    # PX4's offboard availability: one valid setpoint within COM_OF_LOSS_T (no stream rule any more)
    assert ap.fm.setpoint(sp, L.sim.t, L.sim.y.copy()) == ""
    assert L.cmd(Command.SET_MODE, float(FlightMode.OFFBOARD)) == (Result.ACCEPTED, "")
    assert ap.fm.mode == FlightMode.OFFBOARD
    v = []
    for _ in range(10):  # a stream at 10 Hz for 1 s
        assert ap.fm.setpoint(sp, L.sim.t, L.sim.y.copy()) == ""
        L.step(100)
        v.append((L.sim.t, L.sim.y[STATE.V].copy()))
    # after the VAs' transient (0.3 s), the mean acceleration over the rest of the second
    (t1, v1), (t2, v2) = v[3], v[9]
    a = (v2 - v1) / (t2 - t1)
    # less the plant's air drag on the climbing base (0.5 rho CdA_z v^2: 0.015 m/s^2 here)
    wind = sitl_plant().wind
    drag = np.mean([0.5 * V.rho * wind.cda_m2[2] * vk[2] ** 2 for _, vk in v[3:10]]) / V.m_total
    assert a[2] == pytest.approx(1.5 - drag, abs=0.03) and np.abs(a[:2]).max() < 0.01, a  # 1.466 seen
    L.step(int(FORCE_FRESH_S * 1000) + 20)
    assert ap.fm.events[-1][0] == "force setpoints stopped: holding here" or any(
        e[0] == "force setpoints stopped: holding here" for e in ap.fm.events)
    assert L.run_until(lambda: ap.fm.mode == FlightMode.HOLD, 3.0)
    assert any(e[0].startswith("failsafe: offboard") for e in ap.fm.events), ap.fm.events[-5:]
    assert ap.fm.p["COM_OBL_RC_ACT"] == 0 and ap.fm.sticks_age(L.sim.t) is None  # position mode, no sticks
