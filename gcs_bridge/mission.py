"""The MAVLink mission microservice (https://mavlink.io/en/services/mission.html), vehicle side.

Upload (MISSION_COUNT, then the vehicle asks for each item with MISSION_REQUEST_INT and the client
answers MISSION_ITEM_INT, or the legacy MISSION_ITEM), download (MISSION_REQUEST_LIST, then
MISSION_REQUEST_INT or the legacy MISSION_REQUEST answered with MISSION_ITEM_INT / MISSION_ITEM),
clear (MISSION_CLEAR_ALL) and set current (MISSION_SET_CURRENT). Each item is checked and
converted to the autopilot's world frame here (the MAVLink edge; frames in gcs_bridge/ned.py), and
the whole mission goes to the autopilot as MISSION_ITEM messages plus one MISSION_SET command; the
client's MISSION_ACK says ACCEPTED only once the autopilot has taken it, so an accepted mission is
the one that flies. The bridge keeps the items as MAVLink sent them, for download.

mission_type MISSION, FENCE and RALLY hold items: a RALLY list MAV_CMD_NAV_RALLY_POINT items only, each a
position, committed with a RALLY_SET command (where RETURN may go); a FENCE list MAV_CMD_NAV_FENCE_*
items (polygon vertices, circles, a return point), committed with FENCE_SET, which the autopilot
refuses with the reason if they make no fence (autopilot/geofence.py). MISSION_CLEAR_ALL of
MAV_MISSION_TYPE_ALL clears the three.
Messages go back to the client that sent the request (a reply target with ``send(m)``: the
bridge gives a link and the client's address). Protocol timeouts are wall clock (a network
property, unlike the flight timers; the clock is injected): an item not
received within 0.5 s is asked for again, 5 times, then the upload is cancelled
(MAV_MISSION_OPERATION_CANCELLED); the client may cancel its upload with a MISSION_ACK. Items are
checked against SP_POS_MAX, so an upload at start-up waits (up to 3 s) for the parameters before
it asks for the first item.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from tricopter_common.messages import Command, ListKind, MissionAction
from tricopter_common.params import HomePosition

A = mavlink
E = mavlink.MAVLink(None)  # an encoder only: builds message objects; the reply target frames and sends them
MAX_ITEMS = 1000
REQUEST_TIMEOUT_S = 0.5
REQUEST_RETRIES = 5
PARAMS_WAIT_S = 3.0  # an upload waits this long for SP_POS_MAX (the autopilot's parameters) at start-up
# MAV_CMD -> what it does here; every other command in a mission is refused (MAV_MISSION_UNSUPPORTED)
ACTIONS = {
    A.MAV_CMD_NAV_WAYPOINT: MissionAction.WAYPOINT,
    A.MAV_CMD_NAV_LOITER_TIME: MissionAction.WAYPOINT,  # a waypoint with a hold time (p1)
    A.MAV_CMD_NAV_TAKEOFF: MissionAction.TAKEOFF,
    A.MAV_CMD_NAV_LAND: MissionAction.LAND,
    A.MAV_CMD_NAV_RETURN_TO_LAUNCH: MissionAction.RETURN,
    A.MAV_CMD_DO_CHANGE_SPEED: MissionAction.SPEED,
}
LISTS = {A.MAV_MISSION_TYPE_MISSION: Command.MISSION_SET, A.MAV_MISSION_TYPE_FENCE: Command.FENCE_SET,
         A.MAV_MISSION_TYPE_RALLY: Command.RALLY_SET}
LIST_NAMES = {A.MAV_MISSION_TYPE_MISSION: "mission", A.MAV_MISSION_TYPE_FENCE: "geofence",
              A.MAV_MISSION_TYPE_RALLY: "rally list"}
ITEM_NAMES = {A.MAV_MISSION_TYPE_MISSION: "mission item", A.MAV_MISSION_TYPE_FENCE: "fence item",
              A.MAV_MISSION_TYPE_RALLY: "rally point"}
# a fence list's commands (MAVLink's fence protocol, as QGroundControl's plan editor writes them)
FENCE_ACTIONS = {
    A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: MissionAction.FENCE_POLYGON_INCLUSION,
    A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: MissionAction.FENCE_POLYGON_EXCLUSION,
    A.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: MissionAction.FENCE_CIRCLE_INCLUSION,
    A.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: MissionAction.FENCE_CIRCLE_EXCLUSION,
    A.MAV_CMD_NAV_FENCE_RETURN_POINT: MissionAction.FENCE_RETURN,
}
# each list's kind in the autopilot (MISSION_ITEM list_kind) and its id's field in STATUS
LIST_KIND = {A.MAV_MISSION_TYPE_MISSION: ListKind.MISSION, A.MAV_MISSION_TYPE_FENCE: ListKind.FENCE,
             A.MAV_MISSION_TYPE_RALLY: ListKind.RALLY}
TYPE_OF_KIND = {int(k): t for t, k in LIST_KIND.items()}
STATUS_ID = {A.MAV_MISSION_TYPE_MISSION: "mission_id", A.MAV_MISSION_TYPE_FENCE: "fence_id",
             A.MAV_MISSION_TYPE_RALLY: "rally_id"}
FENCE_POLYGONS = (MissionAction.FENCE_POLYGON_INCLUSION, MissionAction.FENCE_POLYGON_EXCLUSION)
FENCE_CIRCLES = (MissionAction.FENCE_CIRCLE_INCLUSION, MissionAction.FENCE_CIRCLE_EXCLUSION)
GLOBAL_AMSL = {A.MAV_FRAME_GLOBAL, A.MAV_FRAME_GLOBAL_INT}
GLOBAL_REL = {A.MAV_FRAME_GLOBAL_RELATIVE_ALT, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
LOCAL = {A.MAV_FRAME_LOCAL_NED, A.MAV_FRAME_LOCAL_ENU}
INT_FRAMES = {A.MAV_FRAME_GLOBAL_INT, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
# param1..param4, z (param7): the MAV_MISSION_RESULT naming the bad field
INVALID_CODES = (A.MAV_MISSION_INVALID_PARAM1, A.MAV_MISSION_INVALID_PARAM2, A.MAV_MISSION_INVALID_PARAM3,
                 A.MAV_MISSION_INVALID_PARAM4, A.MAV_MISSION_INVALID_PARAM7)


class ItemError(ValueError):
    """An item this vehicle cannot fly; ``code`` is the MAV_MISSION_RESULT for the MISSION_ACK."""

    def __init__(self, code: int, text: str) -> None:
        super().__init__(text)
        self.code = code


@dataclass(frozen=True)
class RawItem:
    """A mission item as MAVLink carries it in MISSION_ITEM_INT (x, y: degE7 or m x 1e4)."""

    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @classmethod
    def of(cls, m) -> RawItem:
        """From MISSION_ITEM_INT, or from the legacy MISSION_ITEM (float x, y)."""
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:
            scale = 1e7 if m.frame in GLOBAL_AMSL | GLOBAL_REL else 1e4
            if not (math.isfinite(m.x) and math.isfinite(m.y)):
                raise ItemError(A.MAV_MISSION_INVALID_PARAM5_X, "position not finite")
            x, y = int(round(m.x * scale)), int(round(m.y * scale))
        return cls(int(m.frame), int(m.command), int(m.autocontinue),
                   (float(m.param1), float(m.param2), float(m.param3), float(m.param4)), x, y, float(m.z))

    def legacy_xy(self) -> tuple[float, float]:
        scale = 1e-7 if self.frame in GLOBAL_AMSL | GLOBAL_REL else 1e-4
        return self.x * scale, self.y * scale


def to_internal(item: RawItem, home: HomePosition, pos_max_m: float = math.inf,
                mission_type: int = A.MAV_MISSION_TYPE_MISSION) -> dict:
    """The autopilot's MISSION_ITEM fields for one MAVLink item of a list of ``mission_type``; raises ItemError."""
    if mission_type == A.MAV_MISSION_TYPE_FENCE:
        return _fence_item(item, home)
    act = _action_of(item, mission_type)
    p1, p2, _, p4 = item.params
    for i, v in enumerate((*item.params, item.z)):  # the MAV_MISSION_INVALID_PARAMn of the field
        if math.isinf(v):
            raise ItemError(INVALID_CODES[i], f"param{i + 1 if i < 4 else 7} infinite")
    out = _record(act, item)
    if act == MissionAction.SPEED:
        out["speed_m_s"] = _speed_of(p2)
        return out
    if act == MissionAction.RETURN:
        return out
    x = _position_of(item, home)
    _check_position(act, x, pos_max_m)
    out["x_w"] = x
    if act == MissionAction.WAYPOINT:
        out["hold_s"] = _hold_of(p1)
        if item.command == A.MAV_CMD_NAV_WAYPOINT:
            out["accept_m"] = _acceptance_of(p2)
    # p4 is the heading of NAV_WAYPOINT and NAV_TAKEOFF (NAV_LOITER_TIME's p4 is a cross-track flag)
    if item.command in (A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_TAKEOFF) and math.isfinite(p4):
        out["yaw_rad"] = float(ned.yaw_ned_to_enu(math.radians(p4)))
    return out


def _action_of(item: RawItem, mission_type: int) -> MissionAction:
    """What a mission's or a rally list's item does; raises ItemError for a command not taken there."""
    if mission_type == A.MAV_MISSION_TYPE_RALLY:
        if item.command != A.MAV_CMD_NAV_RALLY_POINT:
            raise ItemError(A.MAV_MISSION_UNSUPPORTED, f"command {item.command} in a rally list")
        act = MissionAction.RALLY
    else:
        act = ACTIONS.get(item.command)
    if act is None:
        raise ItemError(A.MAV_MISSION_UNSUPPORTED, f"command {item.command} not supported in missions")
    return act


def _speed_of(p2: float) -> float:
    """DO_CHANGE_SPEED's p2 as the record's speed_m_s: -1 (or NaN) no change (NaN), -2 (or 0) back to
    the default (0), else the speed [m/s]; raises ItemError for another negative one."""
    if p2 == -1 or math.isnan(p2):
        return math.nan
    if p2 == -2 or p2 == 0:
        return 0.0
    if p2 > 0:
        return p2
    raise ItemError(A.MAV_MISSION_INVALID_PARAM2, f"speed {p2:g} m/s")


def _position_of(item: RawItem, home: HomePosition) -> np.ndarray:
    """An item's position in the world frame (ENU [m]); NaN (or 0, 0 in a global frame, as many
    planners send for "here") keeps the current one, per axis; raises ItemError for a bad one."""
    if item.frame in GLOBAL_AMSL | GLOBAL_REL:
        given = not (item.x == 0 and item.y == 0)
        lat, lon = (item.x * 1e-7, item.y * 1e-7) if given else (math.nan, math.nan)
        if given and not -90.0 <= lat <= 90.0:
            raise ItemError(A.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat:.7f}")
        if given and not -180.0 <= lon <= 180.0:
            raise ItemError(A.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon:.7f}")
        alt_amsl = item.z if item.frame in GLOBAL_AMSL else home.alt_m + item.z
        x = ned.global_to_local_enu(lat if given else home.lat_deg, lon if given else home.lon_deg,
                                    alt_amsl if math.isfinite(item.z) else home.alt_m, home)
        if not given:
            x[0:2] = np.nan
        if not math.isfinite(item.z):
            x[2] = np.nan
    elif item.frame in LOCAL:
        v = np.array([item.x * 1e-4, item.y * 1e-4, item.z])
        x = ned.ned_to_enu(v) if item.frame == A.MAV_FRAME_LOCAL_NED else v
    else:
        raise ItemError(A.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported")
    return x


def _check_position(act: MissionAction, x: np.ndarray, pos_max_m: float) -> None:
    """Raises ItemError if the item cannot go to x: a rally point needs all of it, a takeoff its
    altitude, and a waypoint, landing or rally point is at most pos_max_m from home."""
    if act == MissionAction.RALLY and not np.all(np.isfinite(x)):
        raise ItemError(A.MAV_MISSION_INVALID_PARAM5_X, "a rally point needs its position and altitude")
    if act in (MissionAction.WAYPOINT, MissionAction.LAND, MissionAction.RALLY) and np.all(np.isfinite(x[0:2])) \
            and float(np.linalg.norm(x[0:2])) > pos_max_m:
        raise ItemError(A.MAV_MISSION_INVALID_PARAM5_X, f"{float(np.linalg.norm(x[0:2])):.0f} m from home > SP_POS_MAX")
    if act == MissionAction.TAKEOFF and not math.isfinite(x[2]):
        raise ItemError(A.MAV_MISSION_INVALID_PARAM7, "takeoff without an altitude")


def _hold_of(p1: float) -> float:
    """A waypoint's hold time [s] from its p1 (NaN: none); raises ItemError for a bad one."""
    if not (math.isnan(p1) or 0 <= p1 <= 3600):
        raise ItemError(A.MAV_MISSION_INVALID_PARAM1, f"hold time {p1:g} s")
    return 0.0 if math.isnan(p1) else p1


def _acceptance_of(p2: float) -> float:
    """NAV_WAYPOINT's acceptance radius [m] from its p2 (NaN: the default); raises ItemError for a bad one."""
    if not (math.isnan(p2) or p2 >= 0):
        raise ItemError(A.MAV_MISSION_INVALID_PARAM2, f"acceptance radius {p2:g} m")
    return p2


def _record(act: MissionAction, item: RawItem) -> dict:
    return {"action": int(act), "autocontinue": int(bool(item.autocontinue)), "x_w": np.full(3, np.nan),
            "yaw_rad": math.nan, "hold_s": 0.0, "accept_m": math.nan, "speed_m_s": math.nan,
            "vertices": 0, "group": 0, "radius_m": math.nan}


def _fence_item(item: RawItem, home: HomePosition) -> dict:
    """A fence item (MAV_CMD_NAV_FENCE_*): a polygon vertex (param1 the polygon's vertex count, param2
    an inclusion polygon's group), a circle (param1 its radius [m], param2 an inclusion circle's group)
    or the return point; its x, y in the world frame (the altitude of a vertex or circle is unused, as
    in PX4). The polygons' layout (consecutive vertices, the same count) is the autopilot's check."""
    act = FENCE_ACTIONS.get(item.command)
    if act is None:
        raise ItemError(A.MAV_MISSION_UNSUPPORTED, f"command {item.command} in a geofence")
    p1, p2 = item.params[0], item.params[1]
    out = _record(act, item)
    inclusion = act in (MissionAction.FENCE_POLYGON_INCLUSION, MissionAction.FENCE_CIRCLE_INCLUSION)
    if act in FENCE_POLYGONS:
        if not (math.isfinite(p1) and p1 == int(p1) and 3 <= p1 <= MAX_ITEMS):
            raise ItemError(A.MAV_MISSION_INVALID_PARAM1, f"polygon of {p1:g} vertices")
        out["vertices"] = int(p1)
    elif act in FENCE_CIRCLES:
        if not (math.isfinite(p1) and p1 > 0):
            raise ItemError(A.MAV_MISSION_INVALID_PARAM1, f"circle radius {p1:g} m")
        out["radius_m"] = p1
    if inclusion:
        g = 0.0 if math.isnan(p2) else p2
        if not (g == int(g) and 0 <= g <= 255):
            raise ItemError(A.MAV_MISSION_INVALID_PARAM2, f"inclusion group {p2:g}")
        out["group"] = int(g)
    if item.frame in GLOBAL_AMSL | GLOBAL_REL:
        lat, lon = item.x * 1e-7, item.y * 1e-7
        if not -90.0 <= lat <= 90.0:
            raise ItemError(A.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat:.7f}")
        if not -180.0 <= lon <= 180.0:
            raise ItemError(A.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon:.7f}")
        z = item.z if math.isfinite(item.z) else 0.0
        x = ned.global_to_local_enu(lat, lon, z if item.frame in GLOBAL_AMSL else home.alt_m + z, home)
    elif item.frame in LOCAL:
        v = np.array([item.x * 1e-4, item.y * 1e-4, item.z if math.isfinite(item.z) else 0.0])
        x = ned.ned_to_enu(v) if item.frame == A.MAV_FRAME_LOCAL_NED else v
    else:
        raise ItemError(A.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported")
    out["x_w"] = x
    return out


def mission_id_of(items: list[RawItem], mission_type: int = A.MAV_MISSION_TYPE_MISSION) -> int:
    """A 32-bit id of the list's content (MAVLink's opaque-id idea), never 0 for a non-empty one."""
    h = zlib.crc32(repr((mission_type, items)).encode())
    return h or 1


@dataclass
class Upload:
    partner: tuple[int, int]
    count: int
    mtype: int = A.MAV_MISSION_TYPE_MISSION
    items: list[RawItem] = field(default_factory=list)
    next_request_at: float = 0.0
    retries: int = 0
    committing: bool = False
    waiting: bool = False  # for the parameters: no item asked for yet
    started: float = 0.0  # wall clock


class ReplyTarget(Protocol):
    """Where an answer goes: the client that asked (compared with ==: one client, one target)."""

    def send(self, m) -> None: ...


class MissionServer:
    """One vehicle's mission microservice. The bridge gives it the clients' reply targets, a way to
    publish items, to send the MISSION_SET command (its reply comes back to the ``done`` callback)
    and STATUSTEXTs, and the wall clock."""

    def __init__(self, home: HomePosition, publish_item: Callable[[dict], None],
                 commit: Callable[[Command, int, int, Callable[[int, str], None]], object],
                 statustext: Callable[[ReplyTarget, int, str], None], log,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.home = home
        self.publish_item = publish_item
        self.commit = commit
        self.statustext = statustext
        self.log = log
        # the lists in force, as uploaded (mission_type -> items), and their ids: the autopilot's (it owns
        # them: topics.LISTS gives them to a bridge that started after their upload, on_list_record)
        self.lists: dict[int, list[RawItem]] = {t: [] for t in LISTS}
        self.ids: dict[int, int] = {t: 0 for t in LISTS}
        self._incoming: dict[tuple[int, int], dict[int, RawItem]] = {}  # (type, id) -> the items so far
        self.committing = 0  # commits sent and not yet answered
        self.current = 0
        self.upload: Upload | None = None
        self.last_ack: tuple | None = None  # (partner, count, MISSION_ACK code, wall time) of the last upload
        self.upload_peer: ReplyTarget | None = None
        self.pos_max_m = math.inf
        self.counters = {"uploads": 0, "downloads": 0, "refused_items": 0, "cancelled": 0}

    @property
    def items(self) -> list[RawItem]:
        """The mission in force."""
        return self.lists[A.MAV_MISSION_TYPE_MISSION]

    # --- helpers ------------------------------------------------------------------------------
    @staticmethod
    def _ack(peer, partner: tuple[int, int], code: int, mission_type: int = 0) -> None:
        peer.send(E.mission_ack_encode(partner[0], partner[1], code, mission_type))

    def _request(self, peer, up: Upload) -> None:
        peer.send(E.mission_request_int_encode(up.partner[0], up.partner[1], len(up.items), up.mtype))
        up.next_request_at = self.clock() + REQUEST_TIMEOUT_S

    def _end_upload(self) -> None:
        self.upload, self.upload_peer = None, None

    # --- messages -----------------------------------------------------------------------------
    def handle(self, peer, m) -> bool:
        """Handle a mission-protocol message; False if it is not one."""
        t = m.get_type()
        partner = (m.get_srcSystem(), m.get_srcComponent())
        mtype = getattr(m, "mission_type", A.MAV_MISSION_TYPE_MISSION)
        if t == "MISSION_COUNT":
            self.on_count(peer, m, partner, mtype)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self.on_item(peer, m, partner)
        elif t == "MISSION_REQUEST_LIST":
            n = len(self.lists.get(mtype, []))
            peer.send(E.mission_count_encode(partner[0], partner[1], n, mtype))
            self.counters["downloads"] += 1
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self.on_request(peer, m, partner, mtype, legacy=t == "MISSION_REQUEST")
        elif t == "MISSION_CLEAR_ALL":
            if mtype not in (*LISTS, A.MAV_MISSION_TYPE_ALL):
                self._ack(peer, partner, A.MAV_MISSION_UNSUPPORTED, mtype)
            elif self.upload is not None:
                self._ack(peer, partner, A.MAV_MISSION_DENIED, mtype)
            elif mtype == A.MAV_MISSION_TYPE_ALL:  # the mission, the fence, the rally points; one ACK for all
                self._clear_all(peer, partner, list(LISTS))
            else:
                self._start_commit(peer, partner, [], mtype)
        elif t == "MISSION_ACK":
            # the end of a download (nothing to release), or the client's own cancel of its upload
            up = self.upload
            if up is not None and up.partner == partner and not up.committing and peer == self.upload_peer \
                    and mtype == up.mtype:
                self.counters["cancelled"] += 1
                self.log.info("mission upload cancelled by %d/%d (MISSION_ACK %d)", *partner, m.type)
                self._end_upload()
        else:
            return False
        return True

    def _clear_all(self, peer, partner, types: list[int]) -> None:
        """MISSION_CLEAR_ALL of ALL: each list cleared in turn, one MISSION_ACK (of ALL) at the end."""
        first, rest = types[0], types[1:]
        self._start_commit(peer, partner, [], first, ack_type=A.MAV_MISSION_TYPE_ALL,
                           then=(lambda: self._clear_all(peer, partner, rest)) if rest else None)

    def on_count(self, peer, m, partner, mtype) -> None:
        n = int(m.count)
        if mtype not in LISTS:
            return self._ack(peer, partner, A.MAV_MISSION_UNSUPPORTED, mtype)
        up = self.upload
        # another client's upload: another system/component, or the same ids from another address
        # (two MAVSDK instances are both 245/190); a repeated COUNT from the uploader restarts
        if up is not None and (up.partner != partner or peer != self.upload_peer or up.committing):
            self.statustext(peer, A.MAV_SEVERITY_WARNING, "mission upload refused: another one is in progress")
            return self._ack(peer, partner, A.MAV_MISSION_DENIED, mtype)
        if n > MAX_ITEMS:
            self.statustext(peer, A.MAV_SEVERITY_WARNING, f"mission of {n} items: at most {MAX_ITEMS}")
            return self._ack(peer, partner, A.MAV_MISSION_NO_SPACE, mtype)
        if n == 0:
            self._end_upload()
            return self._start_commit(peer, partner, [], mtype)
        # a repeated COUNT restarts
        self.upload, self.upload_peer = Upload(partner, n, mtype, started=self.clock()), peer
        if math.isfinite(self.pos_max_m):
            self._request(peer, self.upload)
        else:  # SP_POS_MAX not known yet (start-up): items could not be checked; tick() asks once it is
            self.upload.waiting = True
            self.log.info("mission upload of %d items waits for the vehicle parameters (SP_POS_MAX)", n)

    def on_item(self, peer, m, partner) -> None:
        up = self.upload
        last = self.last_ack
        if up is None and last is not None and last[0] == partner and m.seq == last[1] - 1 \
                and self.clock() - last[3] < 5.0:
            # the last item again, after the end: the client missed the final MISSION_ACK (spec: resend it)
            return self._ack(peer, partner, last[2], getattr(m, "mission_type", 0))
        if up is None or up.partner != partner or up.committing or up.waiting or peer != self.upload_peer:
            return  # not ours, not asked for yet, or a late resend after the end (the ACK answered it already)
        if getattr(m, "mission_type", 0) != up.mtype:
            return
        if m.seq != len(up.items):
            if m.seq < len(up.items):
                return  # a duplicate: ignore it (the request for the next one is on its way)
            return self._request(peer, up)  # out of order: ask again for the one we need
        try:
            raw = RawItem.of(m)
            to_internal(raw, self.home, self.pos_max_m, up.mtype)
        except ItemError as exc:
            self.counters["refused_items"] += 1
            self.statustext(peer, A.MAV_SEVERITY_WARNING, f"{ITEM_NAMES[up.mtype]} {m.seq}: {exc}")
            self._end_upload()
            return self._ack(peer, partner, exc.code, up.mtype)
        up.items.append(raw)
        up.retries = 0
        if len(up.items) < up.count:
            return self._request(peer, up)
        self._start_commit(peer, partner, up.items, up.mtype)

    def _start_commit(self, peer, partner, items: list[RawItem], mission_type: int = A.MAV_MISSION_TYPE_MISSION,
                      ack_type: int | None = None, then: Callable[[], None] | None = None) -> None:
        """Send the list to the autopilot and commit it; the MISSION_ACK (of ``ack_type``, default the
        list's type) once it has answered, or ``then`` instead when it accepted (a clear of ALL)."""
        ack_type = mission_type if ack_type is None else ack_type
        mid = mission_id_of(items, mission_type) if items else 0
        up = self.upload  # None for a clear; the commit ends this upload only, never a later one
        if up is not None:
            up.committing = True
        try:
            recs = [to_internal(raw, self.home, self.pos_max_m, mission_type) for raw in items]
        except ItemError as exc:  # checked on arrival, but SP_POS_MAX may have changed since
            self.counters["refused_items"] += 1
            self.statustext(peer, A.MAV_SEVERITY_WARNING, f"{LIST_NAMES[mission_type]} refused: {exc}")
            if self.upload is up:
                self._end_upload()
            return self._ack(peer, partner, exc.code, ack_type)
        for seq, (rec, raw) in enumerate(zip(recs, items, strict=True)):
            rec.update(mission_id=mid, seq=seq, count=len(items), list_kind=int(LIST_KIND[mission_type]),
                       mav_frame=raw.frame, mav_cmd=raw.command, mav_autocontinue=raw.autocontinue,
                       mav_params=np.array(raw.params), mav_x=raw.x, mav_y=raw.y, mav_z=raw.z)
            self.publish_item(rec)
        self.committing += 1

        def done(result: int, text: str) -> None:
            self.committing = max(self.committing - 1, 0)
            if self.upload is up:
                self._end_upload()
            code = A.MAV_MISSION_ACCEPTED if result == 0 else A.MAV_MISSION_ERROR
            if result == 0:
                self.lists[mission_type] = list(items)
                self.ids[mission_type] = mid
                if mission_type == A.MAV_MISSION_TYPE_MISSION:
                    self.current = 0
                self.counters["uploads"] += 1
                self.log.info("%s of %d items accepted (id %08x)", LIST_NAMES[mission_type], len(items), mid)
                if then is not None:
                    return then()
            else:
                self.statustext(peer, A.MAV_SEVERITY_WARNING, f"{LIST_NAMES[mission_type]} refused: {text}")
            self._ack(peer, partner, code, ack_type)
            self.last_ack = (partner, len(items), code, self.clock()) if items else None

        self.commit(LISTS[mission_type], mid, len(items), done)

    def on_request(self, peer, m, partner, mtype, legacy: bool) -> None:
        items = self.lists.get(mtype, [])
        if not 0 <= m.seq < len(items):
            return self._ack(peer, partner, A.MAV_MISSION_INVALID_SEQUENCE, mtype)
        it = cast(RawItem, items[m.seq])  # m.seq is an int (pymavlink); pyright sees a slice could be
        current = m.seq == self.current and mtype == A.MAV_MISSION_TYPE_MISSION
        args = (partner[0], partner[1], m.seq, it.frame, it.command, int(current), it.autocontinue,
                *it.params)
        if legacy:
            peer.send(E.mission_item_encode(*args, *it.legacy_xy(), it.z, mtype))
        else:
            peer.send(E.mission_item_int_encode(*args, it.x, it.y, it.z, mtype))

    # --- the autopilot's lists -----------------------------------------------------------------------
    def want(self, st: dict) -> list[int]:
        """The lists whose id in the autopilot's STATUS is not this bridge's (none during an upload or a
        commit, which change it on purpose): those to ask the autopilot for."""
        if self.upload is not None or self.committing:
            return []
        return [t for t in LISTS if int(st.get(STATUS_ID[t], 0)) != self.ids[t]]

    def on_list_record(self, r) -> None:
        """One item of a list in force, from the autopilot (topics.LISTS): the list is taken once all its
        items are here (an empty list: its one record of count 0)."""
        mtype = TYPE_OF_KIND.get(int(r["list_kind"]))
        if mtype is None:
            return
        lid, seq, count = int(r["mission_id"]), int(r["seq"]), int(r["count"])
        if count == 0:
            self.lists[mtype], self.ids[mtype] = [], lid
            return
        if not 0 <= seq < count <= MAX_ITEMS:
            return
        parts = self._incoming.setdefault((mtype, lid), {})
        parts[seq] = RawItem(int(r["mav_frame"]), int(r["mav_cmd"]), int(r["mav_autocontinue"]),
                             cast(tuple[float, float, float, float], tuple(float(v) for v in r["mav_params"])),
                             int(r["mav_x"]), int(r["mav_y"]),
                             float(r["mav_z"]))
        if len(parts) == count:
            del self._incoming[(mtype, lid)]
            self.lists[mtype], self.ids[mtype] = [parts[k] for k in range(count)], lid
        while len(self._incoming) > 8:  # lists whose last items never came
            self._incoming.pop(next(iter(self._incoming)))

    # --- periodic -----------------------------------------------------------------------------
    def tick(self) -> None:
        """Resend the pending item request; cancel the upload after the retries."""
        up = self.upload
        peer = cast(ReplyTarget, self.upload_peer)  # set and cleared with self.upload
        if up is not None and up.waiting:
            if math.isfinite(self.pos_max_m):
                up.waiting = False
                return self._request(peer, up)
            if self.clock() - up.started > PARAMS_WAIT_S:
                self.counters["cancelled"] += 1
                self.statustext(peer, A.MAV_SEVERITY_WARNING, "mission upload refused: no vehicle parameters")
                self._ack(peer, up.partner, A.MAV_MISSION_DENIED, up.mtype)
                self._end_upload()
            return
        if up is None or up.committing or self.clock() < up.next_request_at:
            return
        if up.retries >= REQUEST_RETRIES:
            self.counters["cancelled"] += 1
            self.statustext(peer, A.MAV_SEVERITY_WARNING, f"mission upload timed out at item {len(up.items)}")
            self._ack(peer, up.partner, A.MAV_MISSION_OPERATION_CANCELLED, up.mtype)
            return self._end_upload()
        up.retries += 1
        self._request(peer, up)
