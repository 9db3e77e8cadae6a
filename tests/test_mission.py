"""Missions in the autopilot: the store (unit) and MISSION mode flown in one process (closed loop).

The closed loop is the real Autopilot core (flight manager, controllers) and the real plant core
(PlantSim, the SITL preset with ground contact), stepped alternately with no transport.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import Autopilot
from autopilot.mission import MissionItem, MissionStore
from autopilot.params import ParamStore
from plant.fleet import PlantSim
from plant.process import rest_height
from plant.state import make_state
from tricopter_common.layout import STATE
from tricopter_common.messages import Command, FlightMode, LandedState, MissionAction, MissionState, Result
from tricopter_common.params import GroundContact, sitl_plant, sitl_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py: the flying tests need them loaded
WP = MissionAction.WAYPOINT
# The closed loop calls the kernels, which only jit.load provides (tests/conftest.py); without this
# the file passed only after another test had loaded them.
pytestmark = pytest.mark.usefixtures("kernels")


# --- the store -----------------------------------------------------------------------------------
def test_commit_needs_every_item_of_the_mission():
    s = MissionStore()
    for seq in (0, 2):
        assert s.stage(7, seq, 3, MissionItem(WP, (1.0, 0.0, 2.0))) == ""
    r, why = s.commit(7, 3)
    assert r == Result.FAILED and "missing" in why and "first 1" in why
    assert s.items == []  # nothing replaced


def test_refused_item_makes_the_commit_say_why():
    s = MissionStore()
    assert "hold time" in s.stage(3, 0, 1, MissionItem(WP, (1.0, 0.0, 2.0), hold_s=-1.0))
    r, why = s.commit(3, 1)
    assert r == Result.DENIED and "hold time" in why


@pytest.mark.parametrize("bad", [MissionItem(WP, (math.inf, 0.0, 1.0)), MissionItem(MissionAction.TAKEOFF)])
def test_unflyable_items_are_refused(bad):
    assert MissionStore().stage(1, 0, 1, bad) != ""


def test_commit_replaces_and_clear_empties():
    s = MissionStore()
    s.stage(1, 0, 1, MissionItem(WP, (1.0, 0.0, 2.0)))
    assert s.commit(1, 1) == (Result.ACCEPTED, "")
    assert len(s.items) == 1 and s.mission_id == 1
    assert s.commit(2, 0) == (Result.ACCEPTED, "")
    assert s.items == []


# --- the closed loop ------------------------------------------------------------------------------
class Loop:
    """Autopilot and plant cores in one process, 1 kHz."""

    def __init__(self) -> None:
        cfg = sitl_plant(wind=False)
        z0 = rest_height(cfg.contact)
        self.sim = PlantSim(cfg, make_state(x=(0.0, 0.0, z0)), 1000.0)
        contact = GroundContact()
        self.ap = Autopilot(sitl_vehicle(), ParamStore(None), 1000.0,
                            contact.rest_height_m)
        self.z0 = z0
        self.step(10)

    def step(self, n: int) -> None:
        for _ in range(n):
            u = self.ap.on_state(self.sim.t, self.sim.y.copy())
            self.sim.step(u)

    def run_until(self, pred, t_max_s: float) -> bool:
        """Step until pred() (True) or t_max_s of simulated time (False); bounded."""
        for _ in range(int(t_max_s * 10)):
            if pred():
                return True
            self.step(100)
        return pred()

    def cmd(self, c: Command, *p: float) -> tuple[Result, str]:
        params = tuple(p) + (math.nan,) * (7 - len(p))
        r, text, _ = self.ap.command(int(c), params, "")
        return r, text

    def upload(self, items: list[MissionItem], mission_id: int = 1) -> None:
        for seq, it in enumerate(items):
            assert self.ap.fm.mission.store.stage(mission_id, seq, len(items), it) == ""
        assert self.cmd(Command.MISSION_SET, mission_id, len(items)) == (Result.ACCEPTED, "")


def test_mission_from_the_ground_four_waypoints_then_land():
    L = Loop()
    z = L.z0 + 2.0
    pts = [(2.0, 0.0, z), (2.0, 2.0, z), (0.0, 2.0, z + 1.0), (0.0, 0.0, z)]
    items = [MissionItem(MissionAction.SPEED, speed_m_s=1.5)]
    items += [MissionItem(WP, p, yaw_rad=math.pi / 2 if i == 1 else math.nan, hold_s=0.5, accept_m=0.2)
              for i, p in enumerate(pts)]
    items.append(MissionItem(MissionAction.LAND))
    L.upload(items)
    fm = L.ap.fm
    assert fm.mission.state == MissionState.NOT_STARTED
    assert L.cmd(Command.SET_MODE, FlightMode.MISSION)[0] == Result.TEMPORARILY_REJECTED  # not armed
    assert L.cmd(Command.ARM, 0.0)[0] == Result.ACCEPTED
    assert L.cmd(Command.MISSION_START, 0.0)[0] == Result.ACCEPTED
    assert fm.mode == FlightMode.MISSION and fm.mission.state == MissionState.ACTIVE
    reached: list[int] = []
    positions: dict[int, np.ndarray] = {}
    n = 0

    def progress() -> bool:
        nonlocal n
        if fm.mission.reached_n != n:
            n = fm.mission.reached_n
            reached.append(fm.mission.reached)
            positions[fm.mission.reached] = L.sim.y[STATE.X].copy()
        return not fm.armed

    assert L.run_until(progress, 120.0), f"mission did not end; reached {reached}, mode {fm.mode.name}"
    assert reached == list(range(len(items)))
    for i, p in enumerate(pts):
        assert np.linalg.norm(positions[i + 1] - p) <= 0.2 + 1e-9
    assert fm.mission.state == MissionState.COMPLETE
    assert fm.landed == LandedState.ON_GROUND and fm.mode == FlightMode.IDLE
    assert abs(L.sim.y[STATE.X][2] - L.z0) < 0.05 and np.linalg.norm(L.sim.y[STATE.X][:2]) < 0.3
    assert any("mission: takeoff" in e for e, _ in fm.events)


def test_pause_resume_set_current_and_the_heading_item():
    L = Loop()
    z = L.z0 + 1.5
    L.upload([MissionItem(WP, (1.0, 0.0, z), hold_s=0.0, accept_m=0.15),
              MissionItem(WP, (1.0, 1.5, z), yaw_rad=math.pi / 2, hold_s=1.0, accept_m=0.15, autocontinue=False),
              MissionItem(WP, (0.0, 0.0, z), accept_m=0.15)])
    fm = L.ap.fm
    L.cmd(Command.ARM, 0.0)
    L.cmd(Command.TAKEOFF, 1.5)
    assert L.run_until(lambda: fm.mode == FlightMode.HOLD, 30.0)
    assert L.cmd(Command.SET_MODE, FlightMode.MISSION)[0] == Result.ACCEPTED
    assert L.run_until(lambda: fm.mission.reached == 0, 30.0)
    # leave for hold: paused, and the vehicle stops where it is
    L.cmd(Command.SET_MODE, FlightMode.HOLD)
    L.step(100)
    assert fm.mission.state == MissionState.PAUSED
    x_hold = L.sim.y[STATE.X].copy()
    L.step(3000)
    assert np.linalg.norm(L.sim.y[STATE.X] - x_hold) < 0.5
    # resume: item 1 (no autocontinue) is reached and held, with its heading (ENU yaw 90 deg: body x north)
    L.cmd(Command.SET_MODE, FlightMode.MISSION)
    assert L.run_until(lambda: fm.mission.reached == 1, 30.0)
    L.step(5000)
    assert fm.mission.current == 1 and fm.mission.state == MissionState.ACTIVE
    R = L.sim.y[STATE.Q]
    from tricopter_common import so3

    bx = so3.quat_to_rot(R)[:, 0]
    assert bx[1] > 0.99
    # MISSION_CURRENT moves on to item 2, which then completes the mission (hold, still MISSION mode)
    assert L.cmd(Command.MISSION_CURRENT, 2.0)[0] == Result.ACCEPTED
    assert L.run_until(lambda: fm.mission.state == MissionState.COMPLETE, 30.0)
    assert fm.mode == FlightMode.MISSION and fm.armed
    assert np.linalg.norm(L.sim.y[STATE.X] - (0.0, 0.0, z)) < 0.15
    assert L.cmd(Command.MISSION_CURRENT, 5.0)[0] == Result.DENIED


def test_new_mission_while_flying_one_holds():
    L = Loop()
    z = L.z0 + 1.0
    L.upload([MissionItem(WP, (5.0, 0.0, z))])
    fm = L.ap.fm
    L.cmd(Command.ARM, 0.0)
    L.cmd(Command.MISSION_START, math.nan)
    assert L.run_until(lambda: fm.landed == LandedState.IN_AIR, 30.0)
    L.step(500)
    L.upload([MissionItem(WP, (0.0, 3.0, z))], mission_id=2)
    assert fm.mode == FlightMode.HOLD and fm.mission.state == MissionState.NOT_STARTED
    assert any("mission changed" in e for e, _ in fm.events)


def test_return_item_ends_the_mission_in_return_mode():
    L = Loop()
    z = L.z0 + 1.0
    L.upload([MissionItem(MissionAction.TAKEOFF, (math.nan, math.nan, z)),
              MissionItem(WP, (1.5, 0.0, z), accept_m=0.2), MissionItem(MissionAction.RETURN)])
    fm = L.ap.fm
    L.cmd(Command.ARM, 0.0)
    L.cmd(Command.MISSION_START, 0.0)
    assert L.run_until(lambda: fm.mode == FlightMode.RETURN, 60.0)
    assert fm.mission.state == MissionState.COMPLETE and fm.mission.reached == 2
    assert L.run_until(lambda: not fm.armed, 60.0)
    assert np.linalg.norm(L.sim.y[STATE.X][:2]) < 0.3


def test_hold_from_full_speed_brakes_to_a_stop_without_coming_back():
    L = Loop()
    z = L.z0 + 1.0
    L.upload([MissionItem(MissionAction.SPEED, speed_m_s=1.5), MissionItem(WP, (8.0, 0.0, z))])
    L.cmd(Command.ARM, 0.0)
    L.cmd(Command.MISSION_START, 0.0)
    assert L.run_until(lambda: L.sim.y[STATE.V][0] > 1.45, 40.0)  # cruising east at 1.5 m/s
    x_switch = L.sim.y[STATE.X][0]
    assert L.cmd(Command.SET_MODE, FlightMode.HOLD)[0] == Result.ACCEPTED
    xs = []
    for _ in range(60):  # 6 s
        L.step(100)
        xs.append(L.sim.y[STATE.X][0])
    xs = np.array(xs)
    assert xs[-1] > x_switch + 0.3  # it braked ahead, as a vehicle does
    assert xs.max() - xs[-1] < 0.02, (xs.max(), xs[-1])  # and did not overshoot and come back
    assert np.linalg.norm(L.sim.y[STATE.V]) < 0.02


def test_mission_start_with_first_and_last_items():
    L = Loop()
    z = L.z0 + 1.0
    pts = [(1.0, 0.0, z), (1.0, 1.0, z), (0.0, 1.0, z), (0.0, 0.0, z)]
    L.upload([MissionItem(WP, p, accept_m=0.15) for p in pts])
    fm = L.ap.fm
    L.cmd(Command.ARM, 0.0)
    assert L.cmd(Command.MISSION_START, 1.0, 5.0)[0] == Result.DENIED  # last beyond the mission
    assert L.cmd(Command.MISSION_START, 1.0, 2.0) == (Result.ACCEPTED, "")
    reached: list[int] = []
    n = 0

    def progress() -> bool:
        nonlocal n
        if fm.mission.reached_n != n:
            n = fm.mission.reached_n
            reached.append(fm.mission.reached)
        return fm.mission.state == MissionState.COMPLETE

    assert L.run_until(progress, 60.0)
    assert reached == [1, 2]
    L.step(2000)
    assert np.linalg.norm(L.sim.y[STATE.X] - pts[2]) < 0.15 and fm.mode == FlightMode.MISSION


# --- rally points ---------------------------------------------------------------------------------
RALLY = MissionAction.RALLY


def _rally(L: Loop, points, list_id: int = 9) -> tuple[Result, str]:
    for seq, p in enumerate(points):
        assert L.ap.fm.mission.store.stage(list_id, seq, len(points), MissionItem(RALLY, p)) == ""
    return L.cmd(Command.RALLY_SET, list_id, len(points))


def test_rally_points_are_their_own_list_and_only_rally_items():
    s = MissionStore()
    assert MissionItem(RALLY, (1.0, math.nan, 2.0)).check() == "rally point without a position"
    s.stage(3, 0, 1, MissionItem(RALLY, (1.0, 2.0, 3.0)))
    assert s.commit(3, 1) == (Result.DENIED, "a rally point or a fence item in a mission") and s.items == []
    s.stage(4, 0, 1, MissionItem(WP, (1.0, 2.0, 3.0)))
    assert s.commit_rally(4, 1) == (Result.DENIED, "rally points: only rally items") and s.rally == []
    s.stage(5, 0, 2, MissionItem(RALLY, (1.0, 2.0, 3.0)))
    assert s.commit_rally(5, 2)[0] == Result.FAILED  # one of two missing
    s.stage(6, 0, 1, MissionItem(RALLY, (1.0, 2.0, 3.0)))
    s.stage(7, 0, 1, MissionItem(WP, (4.0, 0.0, 2.0)))
    assert s.commit_rally(6, 1) == (Result.ACCEPTED, "") and s.commit(7, 1) == (Result.ACCEPTED, "")
    assert [list(r) for r in s.rally] == [[1.0, 2.0, 3.0]] and len(s.items) == 1  # each its own
    assert s.commit_rally(0, 0) == (Result.ACCEPTED, "") and s.rally == [] and len(s.items) == 1


@pytest.mark.parametrize("rtl_type, where", [(0, "home"), (1, "rally 0")])
def test_return_goes_to_the_nearest_of_home_and_the_rally_points_then_lands_there(rtl_type, where):
    """RTL_TYPE 0: the nearest of home and the rally points (home, from 1 m out); 1: the nearest rally
    point (the one at 4 m, not the one at 9 m). Then it lands there and disarms."""
    L = Loop()
    fm = L.ap.fm
    L.ap.params.set("RTL_TYPE", rtl_type)
    assert _rally(L, [(4.0, 0.0, L.z0 + 1.0), (-9.0, 0.0, L.z0 + 1.0)]) == (Result.ACCEPTED, "")
    assert fm.events[-1][0] == "2 rally points"
    L.cmd(Command.ARM, 0.0)
    L.cmd(Command.TAKEOFF, 1.0)
    assert L.run_until(lambda: fm.mode == FlightMode.HOLD, 30.0)
    L.cmd(Command.REPOSITION, 1.0, 0.0, math.nan, math.nan)
    assert L.run_until(lambda: fm.reached(0.1), 30.0)
    assert L.cmd(Command.RETURN)[0] == Result.ACCEPTED
    assert fm.events[-1][0] == ("returning home" if where == "home" else "returning to rally point 0")
    assert L.run_until(lambda: not fm.armed, 90.0)
    x = L.sim.y[STATE.X]
    want = (0.0, 0.0) if where == "home" else (4.0, 0.0)
    assert np.hypot(x[0] - want[0], x[1] - want[1]) < 0.3 and x[2] == pytest.approx(L.z0, abs=0.05), x
