"""The geofence in the autopilot (autopilot/modes/manager.py, autopilot/core.py, the failsafe table's
GEOFENCE_ACT), one process (sitl/managed_loop.py): uploads refused with the reason, arming refused
outside, gotos and mission items beyond it refused, and a breach of each GF_ACTION, found on the
stopping point, taking its action once. The MAVLink side (the fence protocol, FENCE_STATUS) is in
test_geofence_mavlink.py; the shapes and the monitor alone in test_geofence.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.mission import MissionItem
from autopilot.params import ParamStore
from sitl.managed_loop import ManagedLoop
from tricopter_common import messages as msg
from tricopter_common.layout import STATE
from tricopter_common.messages import GEOFENCE_FAILSAFE, Command, FlightMode, MissionAction, Result, SetpointMask

MA = MissionAction


def square(half_m: float, act: MissionAction = MA.FENCE_POLYGON_INCLUSION, cx: float = 0.0) -> list[MissionItem]:
    return [MissionItem(act, (cx + sx * half_m, sy * half_m, 0.0), vertices=4)
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def upload(L: ManagedLoop, items: list[MissionItem], list_id: int = 7) -> tuple[Result, str]:
    for seq, it in enumerate(items):
        assert L.ap.fm.mission.store.stage(list_id, seq, len(items), it) == ""
    return L.cmd(Command.FENCE_SET, list_id, len(items))


def loop(**params: float) -> ManagedLoop:
    p = ParamStore(None)
    for k, v in params.items():
        p.set(k, v)
    L = ManagedLoop(params=p)
    L.step(300)
    return L


def hover(L: ManagedLoop, h_m: float = 1.5) -> None:
    assert L.cmd(Command.ARM) == (Result.ACCEPTED, "")
    assert L.cmd(Command.TAKEOFF, h_m)[0] == Result.ACCEPTED
    assert L.run_until(lambda: L.ap.fm.mode == FlightMode.HOLD, 30.0)


def events_since(L: ManagedLoop, n0: int) -> list[str]:
    fm = L.ap.fm
    k = min(fm.n_events - n0, len(fm.events))
    return [t for t, _ in fm.events[len(fm.events) - k:]] if k > 0 else []


def test_an_upload_that_makes_no_fence_or_leaves_home_outside_is_refused_whole_with_the_reason():
    L = loop()
    fm = L.ap.fm
    r, why = upload(L, square(5.0, cx=20.0))  # home is not inside
    assert r == Result.DENIED and "does not contain home" in why, (r, why)
    r, why = upload(L, square(5.0)[:3])  # a polygon of 4 vertices, 3 of them sent
    assert r == Result.DENIED and "not 4 vertices of one polygon" in why, (r, why)
    bowtie = [MissionItem(MA.FENCE_POLYGON_INCLUSION, (x, y, 0.0), vertices=4)
              for x, y in ((-5, -5), (5, 5), (5, -5), (-5, 5))]
    r, why = upload(L, bowtie)
    assert r == Result.DENIED and "fence polygon at item 0" in why, (r, why)
    r, why = upload(L, [MissionItem(MA.FENCE_CIRCLE_EXCLUSION, (0.0, 0.0, 0.0), radius_m=2.0)])
    assert r == Result.DENIED and "exclusion area 0 contains home" in why
    r, why = upload(L, [MissionItem(MA.WAYPOINT, (1.0, 0.0, 2.0))])
    assert r == Result.DENIED and "only fence items" in why
    assert not fm.fence.defined and fm.mission.store.fence_items == []  # nothing taken
    # a good one: an inclusion square, an exclusion circle, the return point (kept, not an area)
    items = [*square(5.0), MissionItem(MA.FENCE_CIRCLE_EXCLUSION, (3.0, 3.0, 0.0), radius_m=1.0),
             MissionItem(MA.FENCE_RETURN, (0.0, 0.0, 0.0))]
    assert upload(L, items) == (Result.ACCEPTED, "")
    assert len(fm.fence.areas) == 2 and fm.mission.store.fence_items == items
    assert upload(L, []) == (Result.ACCEPTED, "") and not fm.fence.defined  # cleared


def test_arming_is_refused_outside_the_fence_unless_gf_action_is_none():
    L = loop(GF_BOX_EN=1, GF_BOX_X_MIN=1.0)  # the box's west wall east of home
    r, why = L.cmd(Command.ARM)
    assert r != Result.ACCEPTED and "outside the geofence" in why and "GF_BOX_X_MIN 1" in why, (r, why)
    L.ap.params.set("GF_ACTION", 0)  # PX4: no check at all
    L.step(2)
    assert L.cmd(Command.ARM) == (Result.ACCEPTED, "")


@pytest.mark.parametrize("action,refused", [(1, False), (2, True), (3, True), (5, True)])
def test_a_goto_beyond_the_fence_is_refused_unless_the_action_only_warns(action, refused):
    """PX4's geofence_allows_position: a reposition outside is refused with hold, return and land."""
    L = loop(GF_MAX_HOR_DIST=4.0, GF_ACTION=action)
    hover(L)
    z = float(L.y[STATE.X][2])
    r, why = L.cmd(Command.REPOSITION, 6.0, 0.0, z, math.nan)
    if refused:
        assert r != Result.ACCEPTED and "6.0 m from home, GF_MAX_HOR_DIST 4" in why, (r, why)
        assert L.cmd(Command.REPOSITION, 3.0, 0.0, z, math.nan)[0] == Result.ACCEPTED  # inside: flown
    else:
        assert r == Result.ACCEPTED, (r, why)


def test_a_mission_with_an_item_beyond_the_fence_is_refused_whatever_the_action():
    L = loop(GF_ACTION=1)
    assert upload(L, square(5.0)) == (Result.ACCEPTED, "")
    store = L.ap.fm.mission.store
    items = [MissionItem(MA.TAKEOFF, (math.nan, math.nan, 1.5)), MissionItem(MA.WAYPOINT, (3.0, 0.0, 1.5)),
             MissionItem(MA.WAYPOINT, (8.0, 0.0, 1.5))]
    for seq, it in enumerate(items):
        store.stage(11, seq, 3, it)
    r, why = L.cmd(Command.MISSION_SET, 11, 3)
    assert r == Result.DENIED and why.startswith("item 2: outside the geofence: 3.0 m outside"), (r, why)
    for seq, it in enumerate(items[:2]):
        store.stage(12, seq, 2, it)
    assert L.cmd(Command.MISSION_SET, 12, 2) == (Result.ACCEPTED, "")
    # a fence uploaded since that leaves item 1 outside: the start is refused
    assert upload(L, square(2.0), list_id=8) == (Result.ACCEPTED, "")
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED
    r, why = L.cmd(Command.MISSION_START)
    assert r != Result.ACCEPTED and "item 1: outside the geofence" in why, (r, why)


GF_EXPECT = {1: None, 2: FlightMode.HOLD, 3: FlightMode.RETURN, 5: FlightMode.LAND}


@pytest.mark.parametrize("action", [1, 2, 3, 5])
def test_a_breach_takes_gf_action_once_at_the_stopping_point(action):
    """Hovering at home, offboard velocity east at 1 m/s toward GF_MAX_HOR_DIST 4 m: the breach fires
    when the stopping point (braking at REF_A_MAX, its jerk ramp) reaches 4 m, before the vehicle
    does; GF_ACTION's action once; a warning flies on through."""
    L = loop(GF_MAX_HOR_DIST=4.0, GF_ACTION=action)
    hover(L)
    fm, n0 = L.ap.fm, L.ap.fm.n_events
    east = msg.encode(msg.Kind.SETPOINT, {"v_w": (1.0, 0.0, 0.0), "mask": int(SetpointMask.VELOCITY)},
                      seq=1, t_ns=0, vehicle=0)
    breach_x = None
    for _ in range(1200):  # <= 12 s
        L.node.on_setpoint(east)
        if fm.mode != FlightMode.OFFBOARD and fm.mode in (FlightMode.HOLD, FlightMode.IDLE) and breach_x is None:
            L.cmd(Command.SET_MODE, int(FlightMode.OFFBOARD))
        L.step(10)
        if breach_x is None and L.ap.fence_mon.count:
            breach_x = float(L.y[STATE.X][0])
        if breach_x is not None and (fm.mode != FlightMode.OFFBOARD or L.y[STATE.X][0] > 5.0):
            break
    texts = events_since(L, n0)
    breaches = [t for t in texts if "geofence breached" in t]
    print(f"GF_ACTION {action}: breach at x {breach_x} m (t {L.ap.fence_t_s:.2f} s), {breaches}")
    assert len(breaches) == 1, texts
    a, j = L.ap.params["REF_A_MAX"], L.ap.params["REF_J_MAX"]
    stop = 1.0 / (2 * a) + a / (2 * j)  # from 1 m/s
    assert breach_x is not None and 4.0 - stop - 0.1 < breach_x < 4.0 - stop + 0.1, (breach_x, stop)
    want = GF_EXPECT[action]
    if want is None:
        assert fm.mode == FlightMode.OFFBOARD and not L.ap.failsafes.active & GEOFENCE_FAILSAFE
        assert breaches[0].startswith("geofence breached (predicted stop beyond the geofence")
        return
    assert breaches[0].startswith("failsafe: geofence breached") and breaches[0].endswith(want.name.lower())
    assert fm.mode == want and L.ap.failsafes.active & GEOFENCE_FAILSAFE
    if want == FlightMode.HOLD:  # it stops at the fence
        L.step(4000)
        x = L.y[STATE.X]
        assert np.linalg.norm(L.y[STATE.V]) < 0.05 and 3.6 < math.hypot(x[0], x[1]) < 4.2, x
    else:  # home, or down here; and disarmed on the ground
        assert L.run_until(lambda: not fm.armed, 60.0)
        assert not L.ap.failsafes.active & GEOFENCE_FAILSAFE
    assert sum("geofence breached" in t for t in events_since(L, n0)) == 1
