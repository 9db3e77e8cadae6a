"""Missions: the items in force, their staging during an upload, and flying them (MISSION mode).

Pure objects, driven by :class:`autopilot.modes.FlightManager`: no clock, no transport. The MAVLink
mission protocol (and the conversion of MAVLink items to these) is the bridge's
(`gcs_bridge/mission.py`); what arrives here is already in the paper's world frame (ENU, z up,
origin at home), one :class:`MissionItem` per MAVLink item, with the same sequence numbers.

Semantics (PX4's where it has them, docs/mavlink.md "Missions"):
- WAYPOINT: fly to the position (NaN components keep the current ones) with the given heading (NaN:
  keep), level; reached within the acceptance radius (NAV_ACC_RAD when the item gives none); then
  hold ``hold_s``; then the next item if ``autocontinue``, else stay until MISSION_CURRENT.
- TAKEOFF: climb (or take off) to the item's height at the current x, y.
- LAND: fly to x, y (NaN: here) at the current height, land, disarm; the mission is complete.
- RETURN: the RETURN mode (home, then land); the mission is complete.
- SPEED: the cruise speed for the following items (NaN: no change; <= 0: back to REF_V_MAX).
- Started on the ground (armed), the vehicle first takes off to the first item's height (or
  TKO_HEIGHT), as PX4 does. After the last item it holds there, in MISSION mode, COMPLETE.
- Leaving MISSION mode pauses the mission; coming back resumes the current item.

The runner flies the vehicle through :class:`Vehicle`, the flight manager's public interface; it
does not import autopilot/modes/ (which owns it), so the dependency goes one way.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np
from numpy.typing import NDArray

from tricopter_common.layout import REF, STATE
from tricopter_common.messages import FlightMode, LandedState, MissionAction, MissionState, Result, Severity

if TYPE_CHECKING:
    from autopilot.params import ParamStore

MAX_ITEMS = 1000
MIN_TAKEOFF_M = 0.3  # an implicit takeoff to a lower item height goes to TKO_HEIGHT (its range's floor)
TAKEOFF_DONE_M = 0.15  # the implicit takeoff is over within this of its settled reference (as TAKEOFF mode)


class Vehicle(Protocol):
    """What the runner needs of the flight manager (:class:`autopilot.modes.FlightManager`).

    Everything is at the time and state of the command or update being handled."""

    @property
    def p(self) -> ParamStore: ...
    @property
    def mode(self) -> FlightMode: ...
    @property
    def armed(self) -> bool: ...
    @property
    def landed(self) -> LandedState: ...
    @property
    def rest_z(self) -> float:
        """The base CM's world height when landed at home [m]."""
        ...

    def event(self, msg: str, severity: Severity = Severity.INFO) -> None:
        """Report something that happened (the status text)."""

    def has_reference(self) -> bool:
        """Is there a flight reference (none before a takeoff and after a disarm)?"""
        ...

    def reference(self) -> NDArray[np.float64]:
        """The reference r now (tricopter_common.layout.REF)."""
        ...

    def reached(self, tol_m: float) -> bool:
        """Has the reference settled, with the vehicle within tol_m of it?"""
        ...

    def take_off_to(self, z_w: float, v_max: float | None = None) -> NDArray[np.float64]:
        """Climb (from the vehicle's pose) to world height z_w, level; landed state TAKEOFF. The target."""
        ...

    def mark_in_air(self) -> None:
        """A takeoff is over: landed state IN_AIR."""

    def mission_refusal(self, items: list[MissionItem]) -> str:
        """'' if the vehicle may fly these items (the geofence), else why not."""
        ...

    def go_to(self, x_w: NDArray[np.float64], yaw_rad: float, v_max: float | None) -> str:
        """Fly to x_w, level, heading yaw_rad (NaN: keep); '' or why not (outside the envelope: no move)."""
        ...

    def start_landing(self) -> None:
        """Level, then descend and land here (:meth:`landing_step` each period)."""

    def landing_step(self, ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance a landing (touchdown disarms); the reference this period."""
        ...

    def hold(self) -> tuple[Result, str]:
        """Switch to HOLD, as SET_MODE HOLD does."""
        ...

    def return_home(self) -> tuple[Result, str]:
        """Switch to RETURN, as the RETURN command does."""
        ...


@dataclass(frozen=True)
class MissionItem:
    action: MissionAction | int  # an int as received (item_from_record) until check() validates it
    x_w: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # world [m]; NaN: keep
    yaw_rad: float = math.nan  # heading about E3 (ENU); NaN: keep
    hold_s: float = 0.0
    accept_m: float = math.nan  # NaN or <= 0: NAV_ACC_RAD
    speed_m_s: float = math.nan
    autocontinue: bool = True
    # a fence item's (FENCE_SET lists, autopilot/geofence.py areas_from_items): its polygon's vertex
    # count, its inclusion group, a circle's radius [m]
    vertices: int = 0
    group: int = 0
    radius_m: float = math.nan
    # the item as the ground station sent it (frame, command, autocontinue, (param1..4), x, y, z: MAVLink's
    # MISSION_ITEM_INT fields), kept for its download and persisted; never read here
    raw: tuple = ()

    def check(self) -> str:
        """'' if the item can be flown, else why not."""
        try:
            MissionAction(self.action)
        except ValueError:
            return f"unknown action {self.action}"
        vals = (self.hold_s, self.accept_m, self.speed_m_s, self.yaw_rad, *self.x_w)
        if any(math.isinf(v) for v in vals):
            return "infinite value"
        if not (math.isnan(self.hold_s) or 0.0 <= self.hold_s <= 3600.0):
            return f"hold time {self.hold_s:g} s outside [0, 3600]"
        if self.action == MissionAction.TAKEOFF and not math.isfinite(self.x_w[2]):
            return "takeoff item without an altitude"
        if self.action == MissionAction.RALLY and not all(map(math.isfinite, self.x_w)):
            return "rally point without a position"
        if self.action in FENCE_ACTIONS and self.action != MissionAction.FENCE_RETURN \
                and not all(map(math.isfinite, self.x_w[0:2])):
            return "fence item without a position"
        return ""


FENCE_ACTIONS = frozenset({MissionAction.FENCE_POLYGON_INCLUSION, MissionAction.FENCE_POLYGON_EXCLUSION,
                           MissionAction.FENCE_CIRCLE_INCLUSION, MissionAction.FENCE_CIRCLE_EXCLUSION,
                           MissionAction.FENCE_RETURN})


class MissionStore:
    """The mission in force, plus items staged by an upload until it is committed whole."""

    def __init__(self) -> None:
        self.items: list[MissionItem] = []
        self.mission_id = 0
        self.rally: list[NDArray[np.float64]] = []  # the rally points in force (world ENU [m])
        self.rally_items: list[MissionItem] = []  # and their items
        self.rally_id = 0
        self.fence_items: list[MissionItem] = []  # the geofence list in force (areas_from_items builds its areas)
        self.fence_id = 0
        self._staged: dict[int, dict[int, MissionItem]] = {}
        self._refused: dict[int, str] = {}  # mission id -> why an item of it was refused

    def stage(self, mission_id: int, seq: int, count: int, item: MissionItem) -> str:
        why = item.check() if (0 < count <= MAX_ITEMS and 0 <= seq < count) else "out of range"
        if why:
            why = f"item {seq} of {count}: {why}"
            self._refused[mission_id] = why
            while len(self._refused) > 8:
                self._refused.pop(next(iter(self._refused)))
            return why
        if len(self._staged) > 4 and mission_id not in self._staged:  # abandoned uploads
            self._staged.pop(next(iter(self._staged)))
        self._staged.setdefault(mission_id, {})[seq] = item
        return ""

    def complete(self, mission_id: int, count: int) -> bool:
        """Are all the items of a commit here (or refused)? Items and the commit travel on different
        Zenoh keys, whose relative order is not guaranteed: the process waits a little for them."""
        return mission_id in self._refused or len(self._staged.get(mission_id, {})) >= count

    def _take(self, list_id: int, count: int, what: str) -> tuple[Result, str, list[MissionItem]]:
        """The staged items 0..count-1 of ``list_id`` (ACCEPTED), or why not; the staging is consumed."""
        if not 0 <= count <= MAX_ITEMS:
            return Result.DENIED, f"{what} of {count} items: at most {MAX_ITEMS}", []
        staged = self._staged.pop(list_id, {})
        if list_id in self._refused:
            return Result.DENIED, self._refused.pop(list_id), []
        missing = [s for s in range(count) if s not in staged]
        if missing:
            return Result.FAILED, f"{what} {list_id}: {len(missing)} of {count} items missing (first {missing[0]})", []
        return Result.ACCEPTED, "", [staged[s] for s in range(count)]

    def commit(self, mission_id: int, count: int,
               refusal: Callable[[list[MissionItem]], str] | None = None) -> tuple[Result, str]:
        """Replace the mission by the staged items 0..count-1 of ``mission_id`` (count 0 clears), unless
        ``refusal`` (the vehicle's checks of the whole list: the geofence) says why not."""
        r, why, items = self._take(mission_id, count, "mission")
        if r == Result.ACCEPTED and any(it.action == MissionAction.RALLY or it.action in FENCE_ACTIONS
                                        for it in items):
            r, why = Result.DENIED, "a rally point or a fence item in a mission"
        if r == Result.ACCEPTED and refusal is not None:
            why = refusal(items)
            r = Result.DENIED if why else r
        if r != Result.ACCEPTED:
            return r, why
        self.items = items
        self.mission_id = mission_id if items else 0
        return Result.ACCEPTED, ""

    def take_fence(self, list_id: int, count: int) -> tuple[Result, str, list[MissionItem]]:
        """The staged fence items 0..count-1 of ``list_id`` (consumed), for the caller to check the fence
        they make and :meth:`set_fence` it; or why not."""
        r, why, items = self._take(list_id, count, "fence")
        if r == Result.ACCEPTED and any(it.action not in FENCE_ACTIONS for it in items):
            r, why, items = Result.DENIED, "a geofence list holds only fence items", []
        return r, why, items

    def set_fence(self, list_id: int, items: list[MissionItem]) -> None:
        self.fence_items, self.fence_id = list(items), list_id if items else 0

    def commit_rally(self, list_id: int, count: int) -> tuple[Result, str]:
        """Replace the rally points by the staged items 0..count-1 of ``list_id`` (count 0 clears)."""
        r, why, items = self._take(list_id, count, "rally list")
        if r == Result.ACCEPTED and any(it.action != MissionAction.RALLY for it in items):
            r, why = Result.DENIED, "rally points: only rally items"
        if r != Result.ACCEPTED:
            return r, why
        self.rally = [np.array(it.x_w) for it in items]
        self.rally_items, self.rally_id = items, list_id if items else 0
        return Result.ACCEPTED, ""


class MissionRunner:
    """Flies the mission in force; the state MAVLink's MISSION_CURRENT / MISSION_ITEM_REACHED report."""

    def __init__(self) -> None:
        self.store = MissionStore()
        self.state = MissionState.NO_MISSION
        self.current = 0
        self.reached = -1  # last item reached
        self.reached_n = 0  # reach events so far (a repeat of the same seq is still an event)
        self.speed: float | None = None
        self.last = -1  # the item after which the mission is complete (MISSION_START p2)
        self._phase = "enter"
        self._target: NDArray[np.float64] | None = None
        self._hold_until = math.inf

    @property
    def items(self) -> list[MissionItem]:
        return self.store.items

    # --- commands ----------------------------------------------------------------------------
    def commit(self, fm: Vehicle, mission_id: int, count: int) -> tuple[Result, str]:
        """MISSION_SET: replace the mission by the staged items (count 0 clears)."""
        r, why = self.store.commit(mission_id, count, fm.mission_refusal)
        if r != Result.ACCEPTED:
            return r, why
        self.current, self.reached, self.speed, self.last = 0, -1, None, len(self.items) - 1
        self.state = MissionState.NOT_STARTED if self.items else MissionState.NO_MISSION
        if fm.mode == FlightMode.MISSION:  # the mission changed under the vehicle: stop and hold
            fm.hold()
            fm.event("mission changed: hold")
        else:
            fm.event(f"mission of {count} items" if count else "mission cleared")
        return Result.ACCEPTED, ""

    def set_current(self, fm: Vehicle, seq: int) -> tuple[Result, str]:
        """MISSION_CURRENT: the item to fly next."""
        if not self.items:
            return Result.DENIED, "no mission"
        if not 0 <= seq < len(self.items):
            return Result.DENIED, f"item {seq} outside 0..{len(self.items) - 1}"
        self.current = seq
        if seq > self.last:  # past the end given to MISSION_START: fly on to the end
            self.last = len(self.items) - 1
        if fm.mode == FlightMode.MISSION and fm.landed != LandedState.ON_GROUND:
            self.state = MissionState.ACTIVE
            self._phase = "enter"
        elif self.state == MissionState.COMPLETE:
            self.state = MissionState.PAUSED
        fm.event(f"mission: next item {seq}")
        return Result.ACCEPTED, ""

    def _first(self, first: float) -> int:
        """The item a start begins with: ``first``, else the current one (0 after a completed mission)."""
        if math.isfinite(first):
            return int(first)
        return 0 if self.state == MissionState.COMPLETE else self.current

    def check_start(self, first: float, last: float, refusal: Callable[[list[MissionItem]], str] | None = None) -> str:
        """'' if a start from item ``first`` to item ``last`` (NaN: see :meth:`start`) can be flown,
        else why not (the flight manager checks this before entering MISSION mode; ``refusal``: its
        checks of the whole list, the geofence uploaded since the mission)."""
        n = len(self.items)
        why = refusal(self.items) if refusal is not None else ""
        if why:
            return why
        if math.isfinite(first) and not 0 <= int(first) < n:
            return f"item {int(first)} outside 0..{n - 1}"
        current = self._first(first)
        if math.isfinite(last) and not current <= int(last) < n:  # refused: nothing changes (the current item stays)
            return f"last item {int(last)} outside {current}..{n - 1}"
        return ""

    def start(self, fm: Vehicle, first: float = math.nan, last: float = math.nan) -> None:
        """Fly from item ``first`` (NaN: the current one) to ``last`` (MISSION_START's p2; NaN: the
        end), taking off first from the ground. Checked by :meth:`check_start`; the flight manager
        calls it on entering MISSION mode, with ``fm.mode`` still the old mode."""
        self.current = self._first(first)
        self.last = int(last) if math.isfinite(last) else len(self.items) - 1
        self.state = MissionState.ACTIVE
        # on the ground (or started there and not yet climbing: no reference): take off first, unless
        # the item is a takeoff
        if fm.mode == FlightMode.IDLE or not fm.has_reference():
            item = self.items[self.current]
            self._phase = "enter" if item.action == MissionAction.TAKEOFF else "takeoff"
        else:
            self._phase = "enter"
        fm.event(f"mission: item {self.current} of {len(self.items)}")

    def pause(self) -> None:
        if self.state == MissionState.ACTIVE:
            self.state = MissionState.PAUSED

    # --- flying ------------------------------------------------------------------------------
    def _reach(self, t: float, hold_s: float) -> None:
        self.reached = self.current
        self.reached_n += 1
        self._hold_until = t + (hold_s if math.isfinite(hold_s) else 0.0)
        self._phase = "hold"

    def _advance(self, fm: Vehicle) -> None:
        if self.current + 1 >= len(self.items) or self.current >= self.last:
            self.state = MissionState.COMPLETE
            self._phase = "done"
            fm.event("mission complete: hold")
        else:
            self.current += 1
            self._phase = "enter"

    def update(self, fm: Vehicle, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The reference this period (at time t, plant state y); advances through the items."""
        p = fm.p
        if self._phase == "takeoff":  # implicit takeoff from the ground
            item = self.items[self.current]
            h = item.x_w[2] - fm.rest_z if math.isfinite(item.x_w[2]) else math.nan
            h = h if math.isfinite(h) and h >= MIN_TAKEOFF_M else p["TKO_HEIGHT"]
            self._target = fm.take_off_to(fm.rest_z + h, self.speed)
            self._phase = "climb"
            fm.event(f"mission: takeoff to {h:.2f} m")
        if self._phase == "climb":
            ref = fm.reference()
            if fm.reached(TAKEOFF_DONE_M):
                fm.mark_in_air()
                self._phase = "enter"
            else:
                return ref
        if self.state != MissionState.ACTIVE:
            return fm.reference()
        for _ in range(len(self.items) + 1):  # items that finish at once (SPEED) do not take a period each
            if self._phase != "enter":
                break
            self._enter(fm, t)
        ref = fm.reference()
        item = self.items[self.current] if self.current < len(self.items) else None
        if self._phase == "go" and item is not None:
            acc = item.accept_m if (math.isfinite(item.accept_m) and item.accept_m > 0) else p["NAV_ACC_RAD"]
            assert self._target is not None  # set with the phase "go"
            if (np.linalg.norm(y[STATE.X] - self._target) <= acc
                    and np.linalg.norm(ref[REF.X] - self._target) <= acc):
                if fm.landed == LandedState.TAKEOFF:
                    fm.mark_in_air()
                if item.action == MissionAction.LAND:
                    fm.start_landing()
                    self._phase = "land"
                else:
                    self._reach(t, item.hold_s)
        if self._phase == "land":
            ref = fm.landing_step(ref)
            if not fm.armed:  # touched down and disarmed
                self.reached, self.reached_n = self.current, self.reached_n + 1
                self.state = MissionState.COMPLETE
                self._phase = "done"
        if self._phase == "hold" and t >= self._hold_until and item is not None and item.autocontinue:
            self._advance(fm)
        return ref

    def _enter(self, fm: Vehicle, t: float) -> None:
        item = self.items[self.current]
        a = item.action
        if a == MissionAction.SPEED:
            if math.isfinite(item.speed_m_s):  # NaN: no change; <= 0: back to the default
                self.speed = item.speed_m_s if item.speed_m_s > 0 else None
            if self.speed is not None and self.speed > fm.p["REF_V_MAX"]:
                fm.event(f"mission: speed {self.speed:g} m/s limited to REF_V_MAX", Severity.NOTICE)
                self.speed = fm.p["REF_V_MAX"]
            self._reach(t, 0.0)
            self._advance(fm)
            return
        if a == MissionAction.RETURN:
            self._reach(t, 0.0)
            self.state = MissionState.COMPLETE
            self._phase = "done"
            fm.return_home()
            return
        if a == MissionAction.TAKEOFF and (not fm.has_reference() or fm.landed == LandedState.ON_GROUND):
            self._target = fm.take_off_to(item.x_w[2], self.speed)  # from the ground
            self._phase = "go"
            return
        x = fm.reference()[REF.X]
        tgt = np.array([item.x_w[i] if math.isfinite(item.x_w[i]) else x[i] for i in range(3)])
        if a == MissionAction.TAKEOFF:
            tgt[0:2] = x[0:2]  # straight up
        elif a == MissionAction.LAND:
            tgt[2] = x[2]  # to the landing point at the current height
        why = fm.go_to(tgt, item.yaw_rad, self.speed)
        if why:
            fm.event(f"mission item {self.current}: {why}: hold", Severity.WARNING)
            self.state = MissionState.PAUSED
            fm.hold()
            return
        self._target = tgt
        self._phase = "go"


def item_from_record(rec) -> MissionItem:
    """A MISSION_ITEM message payload (tricopter_common.messages) as a MissionItem."""
    return MissionItem(action=int(rec["action"]),
                       x_w=cast(tuple[float, float, float], tuple(float(v) for v in rec["x_w"])),
                       yaw_rad=float(rec["yaw_rad"]), hold_s=float(rec["hold_s"]), accept_m=float(rec["accept_m"]),
                       speed_m_s=float(rec["speed_m_s"]), autocontinue=bool(rec["autocontinue"]),
                       vertices=int(rec["vertices"]), group=int(rec["group"]), radius_m=float(rec["radius_m"]),
                       raw=(int(rec["mav_frame"]), int(rec["mav_cmd"]), int(rec["mav_autocontinue"]),
                            tuple(float(v) for v in rec["mav_params"]), int(rec["mav_x"]), int(rec["mav_y"]),
                            float(rec["mav_z"])))
