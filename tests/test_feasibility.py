"""What the rotors can hold (autopilot/feasibility.py, docs/feasibility.md): hand-derived hovers
against the spin limit, the allocation's own equation, and the flight manager refusing what
cannot be held (takeoff, reposition, offboard setpoints, mission items), keeping its reference."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from autopilot.allocation import allocation_matrix
from autopilot.feasibility import DIRECTIONS_W, FeasibilityModel
from autopilot.mission import MissionItem
from autopilot.modes import FlightManager
from autopilot.params import ParamStore
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.messages import Command, FlightMode, LandedState, MissionAction, Result, SetpointMask
from tricopter_common.params import sitl_vehicle

V = sitl_vehicle()
MG = V.m_total * V.g  # the weight [N]
R_ARM = 0.224  # every rotor's distance from the base CM (b_p: 0.2240 and 0.22401 m)
F_MAX = V.b_F * 170.0 ** 2  # 9.85 N at the SITL plant's spin limit
LEVEL = np.eye(3)
ROLLED_90 = so3.rot_x(math.pi / 2)  # body y up
UPSIDE_DOWN = np.diag([1.0, -1.0, -1.0])
FM = FeasibilityModel(V, 170.0)


# --- hand-derived hovers ---------------------------------------------------------------------------
def test_a_level_hover_each_rotor_carries_a_third_tilted_against_the_drag_torque():
    """Each rotor carries m g / 3 and a tangential b_T m g / (3 r) whose torques cancel the three
    propellers' drag torque b_T F about the vertical: |F_i| = m g / 3 sqrt(1 + (b_T / r)^2)."""
    F = FM.thrusts(LEVEL)
    hand = MG / 3 * math.sqrt(1 + (V.b_T / R_ARM) ** 2)
    assert np.linalg.norm(F, axis=1) == pytest.approx([hand] * 3, rel=1e-5)
    assert F[:, 2] == pytest.approx([MG / 3] * 3, rel=1e-6)
    c = FM.check(LEVEL)
    assert c.margin == pytest.approx(1 - hand / F_MAX, rel=1e-5) and c.reason() == ""
    assert c.margin == pytest.approx(0.608, abs=1e-3)


def test_an_upside_down_hover_asks_the_same_thrusts_pointing_down_the_body():
    F = FM.thrusts(UPSIDE_DOWN)
    hand = MG / 3 * math.sqrt(1 + (V.b_T / R_ARM) ** 2)
    assert np.linalg.norm(F, axis=1) == pytest.approx([hand] * 3, rel=1e-5)
    assert F[:, 2] == pytest.approx([-MG / 3] * 3, rel=1e-6)  # along body -z: world up
    assert FM.check(UPSIDE_DOWN).margin == pytest.approx(FM.check(LEVEL).margin, abs=1e-9)


def test_a_hover_rolled_90_deg_the_drag_torque_falls_on_the_two_outer_rotors():
    """Body y is up: the drag torque b_T m g about it is cancelled by body-z forces of rotors 0
    and 2, at x = +-0.194 m (rotor 1 at x = 0 cannot): +-b_T m g / (2 * 0.194) each."""
    F = FM.thrusts(ROLLED_90)
    assert F[:, 1] == pytest.approx([MG / 3] * 3, rel=1e-6)
    fz = V.b_T * MG / (2 * 0.194)
    assert abs(F[0, 2]) == pytest.approx(fz, rel=1e-3) and F[2, 2] == pytest.approx(-F[0, 2], rel=1e-9)
    assert abs(F[1, 2]) < 1e-9 and np.linalg.norm(F[1]) == pytest.approx(MG / 3, rel=1e-6)
    n = np.linalg.norm(F, axis=1)
    assert n[0] == pytest.approx(math.hypot(MG / 3, fz), rel=1e-5)
    assert FM.check(ROLLED_90).margin == pytest.approx(1 - math.hypot(MG / 3, fz) / F_MAX, rel=1e-5)


def test_the_largest_climb_of_a_level_hover():
    """(8) scales the acceleration by m_b: each rotor reaches F_max at
    a = (3 F_max / sqrt(1 + (b_T / r)^2) - m g) / m_b, 17.96 m/s^2 up."""
    hand = (3 * F_MAX / math.sqrt(1 + (V.b_T / R_ARM) ** 2) - MG) / V.m_b
    assert FM.max_acceleration(LEVEL, (0, 0, 1)) == pytest.approx(hand, rel=1e-5)
    assert hand == pytest.approx(17.96, abs=0.01)
    # rolled 90 deg the climb is along body y: the outer rotors' drag share grows with it
    fz_per_n = V.b_T / (2 * 0.194)  # rotor 0's body-z force per newton of total thrust
    # rotor 0 binds: (T / 3)^2 + (fz_per_n T)^2 = F_max^2, T = m g + m_b a
    T = F_MAX / math.sqrt(1 / 9 + fz_per_n ** 2)
    assert FM.max_acceleration(ROLLED_90, (0, 0, 1)) == pytest.approx((T - MG) / V.m_b, rel=1e-3)


def test_at_a_low_spin_limit_no_hover_can_be_held():
    """100 rad/s: F_max = b_F 100^2 = 3.41 N < the 3.86 N a hover asks of each rotor."""
    low = FeasibilityModel(V, 100.0)
    for R in (LEVEL, ROLLED_90, UPSIDE_DOWN):
        c = low.check(R)
        assert c.margin < 0 and c.f_max_n == pytest.approx(3.409, abs=1e-3)
        assert c.reason().endswith("needs 3.86 N > 3.41 N")
        assert low.max_acceleration(R, (0, 0, 1)) == 0.0


# --- properties ------------------------------------------------------------------------------------
unit4 = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: np.linalg.norm(q) > 0.2)
acc = st.tuples(*[st.floats(-8.0, 8.0)] * 3)


@settings(max_examples=60, deadline=None)
@given(q=unit4, a=acc)
def test_the_thrusts_solve_the_allocation_of_the_static_wrench(q, a):
    R = so3.quat_to_rot(np.asarray(q) / np.linalg.norm(q))
    F = FM.thrusts(R, a)
    A_i = np.array([V.b_p[i] + V.d * F[i] / np.linalg.norm(F[i]) for i in range(3)])
    w = np.concatenate([R.T @ (V.m_b * np.asarray(a) + MG * np.array([0, 0, 1.0])), np.zeros(3)])
    assert allocation_matrix(A_i, V.b_T) @ F.ravel() == pytest.approx(w, abs=1e-3)  # (8), the d q_i of 2 passes


@settings(max_examples=40, deadline=None)
@given(q=unit4, k=st.integers(0, 5))
def test_at_the_largest_acceleration_one_rotor_is_at_its_limit(q, k):
    R = so3.quat_to_rot(np.asarray(q) / np.linalg.norm(q))
    s = FM.max_acceleration(R, DIRECTIONS_W[k])
    assert 0.0 < s < 100.0
    worst = lambda a: float(np.linalg.norm(FM.thrusts(R, a * DIRECTIONS_W[k]), axis=1).max())  # noqa: E731
    assert worst(s) == pytest.approx(F_MAX, rel=2e-3)  # (the VAs' offsets: two passes)
    assert worst(0.9 * s) < F_MAX


@settings(max_examples=60, deadline=None)
@given(q=unit4, k=st.integers(0, 5), w_max=st.floats(105.0, 250.0))
@example(q=(0.0, 0.0, 0.0, 1.0), k=2, w_max=107.0)  # a hover at 106 rad/s: 0.8 m/s^2 one pass, none refined
def test_the_one_pass_check_of_a_move_is_never_far_above_the_refined_one(q, k, w_max):
    """The setpoint check's one pass (the hover's VA offsets) may be low (30 % horizontally near
    the spin limit) but never above 1.5x the refined largest acceleration: so a move the refined
    value refuses always gets the refined look (autopilot/modes/manager.py)."""
    fm = FeasibilityModel(V, w_max)
    R = so3.quat_to_rot(np.asarray(q) / np.linalg.norm(q))
    d = DIRECTIONS_W[k]
    both = min(fm.max_acceleration(R, d), fm.max_acceleration(R, -d))
    assert fm.max_acceleration_both_ways(R, d) <= 1.5 * both + 1e-9


# --- the flight manager refuses what cannot be held ---------------------------------------------------
REST = 0.15
GROUND = make_state(x=(0.0, 0.0, REST))
AIR = make_state(x=(1.0, 2.0, 3.0))


def p7(*p: float) -> tuple[float, ...]:
    return tuple(float(v) for v in p) + (math.nan,) * (7 - len(p))


@pytest.fixture
def fm(kernels) -> FlightManager:  # noqa: ARG001  (requested for its side effect: the kernels loaded)
    return FlightManager(ParamStore(None), -1, REST, model=V)


def flying(fm: FlightManager) -> FlightManager:
    fm.command(Command.ARM, p7(1), 0.0, AIR)
    assert fm.command(Command.TAKEOFF, p7(2.0), 0.0, AIR) == (Result.ACCEPTED, "")
    fm.mode, fm.landed = FlightMode.HOLD, LandedState.IN_AIR
    return fm


def test_a_takeoff_past_the_spin_limit_is_denied_with_the_reason(fm):
    fm.p.set("MOT_W_MAX", 100.0)
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    r, text = fm.command(Command.TAKEOFF, p7(2.0), 0.0, GROUND)
    assert r == Result.DENIED and re.fullmatch(r"takeoff refused: rotor [012] needs 3\.86 N > 3\.41 N", text), text
    assert len(text) <= 50  # a STATUSTEXT's
    assert fm.mode == FlightMode.IDLE and fm.ref is None
    fm.p.set("MOT_W_MAX", 170.0)
    assert fm.command(Command.TAKEOFF, p7(2.0), 0.0, GROUND) == (Result.ACCEPTED, "")


def test_the_least_margin_and_the_climb_at_ref_a_max(fm):
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    fm.p.set("FEAS_MARGIN", 0.7)  # a hover leaves 0.61
    assert fm.command(Command.TAKEOFF, p7(2.0), 0.0, GROUND) == (
        Result.DENIED, "takeoff refused: margin 0.61 < FEAS_MARGIN")
    fm.p.set("FEAS_MARGIN", 0.05)
    # 110 rad/s: a hover holds (margin 0.06) but not a climb at REF_A_MAX 2 m/s^2:
    # (3 b_F 110^2 / sqrt(1 + (b_T / r)^2) - m g) / m_b = 0.79 m/s^2 at most
    fm.p.set("MOT_W_MAX", 110.0)
    hand = (3 * V.b_F * 110.0 ** 2 / math.sqrt(1 + (V.b_T / R_ARM) ** 2) - MG) / V.m_b
    assert hand == pytest.approx(0.79, abs=0.01)
    r, text = fm.command(Command.TAKEOFF, p7(2.0), 0.0, GROUND)
    assert (r, text) == (Result.DENIED, "takeoff refused: accel 0.8 m/s^2 < REF_A_MAX")
    fm.p.set("REF_A_MAX", 0.5)  # a gentler climb is feasible
    assert fm.command(Command.TAKEOFF, p7(2.0), 0.0, GROUND) == (Result.ACCEPTED, "")


@pytest.mark.parametrize("mask", [
    SetpointMask.POSITION | SetpointMask.YAW,
    SetpointMask.POSITION | SetpointMask.ATTITUDE,
], ids=["yaw", "attitude"])
def test_an_infeasible_offboard_setpoint_is_refused_and_the_reference_kept(fm, mask):
    flying(fm)
    fm.mode = FlightMode.OFFBOARD
    q = (1.0, 0.0, 0.0, 0.0)
    ok = fm.setpoint(msg.setpoint(mask, x_w=(1.0, 2.0, 3.5), q_wb=q), 0.1, AIR)
    assert ok == ""
    fm.update(0.12, AIR)  # a setpoint is checked and kept; the next update flies it
    assert fm.ref.target[0] == pytest.approx((1.0, 2.0, 3.5))
    # 25 m/s^2 up (with a position: feed-forward): more than the 17.96 the rotors can give
    why = fm.setpoint(msg.setpoint(mask | SetpointMask.ACCELERATION, x_w=(1.0, 2.0, 4.0), q_wb=q,
                                   a_w=(0.0, 0.0, 25.0)), 0.15, AIR)
    assert re.fullmatch(r"rotor [012] needs \d+\.\d\d N > 9\.85 N", why), why
    assert fm.events[-1][0] == "setpoint rejected: " + why and fm.rejected_setpoints == 1
    fm.update(0.17, AIR)
    assert fm.ref.target[0] == pytest.approx((1.0, 2.0, 3.5))  # the last feasible one
    # upside down, at rest: held
    assert fm.setpoint(msg.setpoint(SetpointMask.ATTITUDE, q_wb=(0.0, 1.0, 0.0, 0.0)), 0.2, AIR) == ""


def test_a_reposition_and_a_mission_item_past_the_limit_are_refused(fm):
    flying(fm)
    fm.p.set("MOT_W_MAX", 100.0)
    r, text = fm.command(Command.REPOSITION, p7(1.0, 2.0, 4.0), 0.1, AIR)
    assert r == Result.DENIED and text.startswith("reposition refused: rotor ") and len(text) <= 50
    assert fm.go_to(np.array([1.0, 2.0, 4.0]), math.nan, None).startswith("rotor ")
    fm.p.set("MOT_W_MAX", 170.0)
    assert fm.go_to(np.array([1.0, 2.0, 4.0]), math.nan, None) == ""


def test_a_mission_start_past_the_limit_is_refused(fm):
    fm.mission.store.stage(7, 0, 1, MissionItem(MissionAction.WAYPOINT, np.array([0.0, 0.0, 2.0])))
    assert fm.mission.commit(fm, 7, 1)[0] == Result.ACCEPTED
    fm.command(Command.ARM, p7(0), 0.0, GROUND)
    fm.p.set("MOT_W_MAX", 100.0)
    r, text = fm.command(Command.MISSION_START, p7(0, 0), 0.0, GROUND)
    assert r == Result.DENIED and text.startswith("mission refused: rotor "), text


def test_the_margins_of_the_reference(fm):
    assert math.isnan(fm.margins()[0])  # no reference
    flying(fm)
    margin, a_max = fm.margins()
    assert margin == pytest.approx(FM.check(LEVEL).margin, abs=0.02)  # the takeoff's reference accelerates
    assert a_max[0] == pytest.approx(17.96, abs=0.01) and a_max.shape == (6,)
    fm.p.set("MOT_W_MAX", 120.0)
    assert fm.margins()[0] < margin - 0.3  # the limit came nearer
