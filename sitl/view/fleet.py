"""The view of a fleet: what the latest messages of each vehicle's topics make, frame by frame. Pure.

:class:`FleetView` takes the Zenoh messages (:meth:`FleetView.on`: the plant's truth, the autopilot's
estimate, STATUS, VIEW, the lists and the parameters) and, asked for a frame (:meth:`tf`, :meth:`scene`, :meth:`plots`),
returns the SDK's messages of the latest data, each with the simulated time it shows (the log time
of its channel). No server, no file, no clock: sitl/view/process.py (the live view) and the flight
logger's recordings log what it returns, at their own rates; a frame built from the latest data
drops what came in between, so nothing here waits for a viewer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from autopilot.geofence import PARAM_NAMES, Fence, FenceError, areas_from_items
from autopilot.mission import item_from_record
from autopilot.params import BY_NAME
from sitl.view import kinematics, scene
from sitl.view import plot as vplot
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.layout import N_STATE, QUAT_SLICES, REF_SIZE

AUX_F, AUX_QD = 0, 12  # autopilot/controller.py's aux layout: f_i,d (9), then w_d (3), then q_i,d (9)

SUBSCRIBED = (topics.TELEMETRY, topics.ESTIMATE, topics.STATUS, topics.VIEW, topics.LISTS, topics.PARAM)
FLOWN = (int(msg.MissionAction.WAYPOINT), int(msg.MissionAction.TAKEOFF), int(msg.MissionAction.LAND))


@dataclass
class VehicleData:
    """The latest of one vehicle's topics, each with its simulated time [s] (NaN: none yet)."""

    y: NDArray[np.float64] | None = None  # the truth (telemetry)
    t_s: float = math.nan
    y_est: NDArray[np.float64] | None = None
    t_est_s: float = math.nan
    r: NDArray[np.float64] | None = None  # the reference sample (VIEW), None without one
    aux: NDArray[np.float64] | None = None  # the controller's aux (VIEW), None when it held on the ground
    t_view_s: float = math.nan
    status: dict[str, Any] = field(default_factory=dict)
    trail: scene.Trail = field(default_factory=scene.Trail)
    rotvec_prev: list[float] | None = None
    # the geofence (its GF_* parameters and uploaded areas) and the mission's waypoints (topics.LISTS)
    gf_params: dict[str, float] = field(default_factory=lambda: {n: float(BY_NAME[n].default) for n in PARAM_NAMES})
    fence_items: list[Any] = field(default_factory=list)
    fence: Fence | None = None
    fence_dirty: bool = True
    waypoints: list[tuple[float, float, float]] = field(default_factory=list)
    lists_heard: bool = False
    params_heard: bool = False
    _incoming: dict[tuple[int, int], dict[int, Any]] = field(default_factory=dict)


class FleetView:
    """The vehicles ``ids``' latest data, and the frames made of it."""

    def __init__(self, ids: list[int], geom: scene.VehicleGeometry) -> None:
        self.geom = geom
        self.v: dict[int, VehicleData] = {i: VehicleData() for i in ids}
        self.drops = 0  # messages refused (counted, never raised)
        # the ids of the entities the last scene of each tier had (the static ones of
        # scene.vehicle_entities, the fast ones, the slow ones): a viewer keeps an entity until it is
        # replaced or deleted, so the next scene of a tier deletes what went from it
        self._shown: dict[str, set[str]] = {"fast": set(), "static": set(), "slow": set()}

    # --- input -------------------------------------------------------------------------------------
    def on(self, vid: int, topic: str, b: bytes) -> None:
        """One message of vehicle ``vid``'s ``topic`` (a name of :data:`SUBSCRIBED`)."""
        d = self.v.get(vid)
        if d is None:
            return
        try:
            if topic in (topics.TELEMETRY.name, topics.ESTIMATE.name):
                h = msg.decode_header(b, msg.Kind.STATE)
                y = np.array(msg.floats(b, msg.Kind.STATE)[:N_STATE])  # checked finite (MessageError)
                if not _unit_quaternions(y):
                    raise msg.MessageError("bad_value", "state: a quaternion of zero norm")
                if topic == topics.TELEMETRY.name:
                    d.y, d.t_s = y, h.t_ns * 1e-9
                    d.trail.update(d.t_s, y[0:3])
                else:
                    d.y_est, d.t_est_s = y, h.t_ns * 1e-9
            elif topic == topics.VIEW.name:
                h, r = msg.decode(b, msg.Kind.VIEW)
                ref = np.array(r["r"], dtype=float)
                d.r = ref if np.all(np.isfinite(ref)) and ref.size == REF_SIZE else None
                d.aux = np.array(r["aux"], dtype=float) if int(r["flew"]) else None
                d.t_view_s = h.t_ns * 1e-9
            elif topic == topics.STATUS.name:
                _, r = msg.decode(b, msg.Kind.STATUS)
                d.status = {"mode": int(r["mode"]), "margin": float(r["margin"]), "bat_v": float(r["bat_v"]),
                            "bat_rem": float(r["bat_rem"]), "mission_seq": int(r["mission_seq"])}
            elif topic == topics.PARAM.name:
                _, r = msg.decode(b, msg.Kind.PARAM)
                name = msg.text(r["name"])
                d.params_heard = True
                if name in d.gf_params:
                    d.gf_params[name], d.fence_dirty = float(r["value"]), True
            elif topic == topics.LISTS.name:
                _, r = msg.decode(b, msg.Kind.MISSION_ITEM)
                self._on_list_item(d, r)
        except msg.MessageError:
            self.drops += 1

    @staticmethod
    def _on_list_item(d: VehicleData, r) -> None:
        """One item of a list the autopilot holds: a whole list replaces what the view had of it."""
        kind, lid, seq, count = int(r["list_kind"]), int(r["mission_id"]), int(r["seq"]), int(r["count"])
        d.lists_heard = True
        if kind not in (msg.ListKind.MISSION, msg.ListKind.FENCE):
            return
        if count == 0:
            items: list[Any] = []
        else:
            parts = d._incoming.setdefault((kind, lid), {})
            parts[seq] = item_from_record(r)
            if len(parts) < count:
                return
            del d._incoming[(kind, lid)]
            items = [parts[k] for k in range(count)]
        if kind == msg.ListKind.MISSION:
            # every item (its seq the index MISSION_CURRENT names), those not flown to as NaN (not drawn)
            nan = (math.nan, math.nan, math.nan)
            d.waypoints = [cast("tuple[float, float, float]", tuple(float(c) for c in it.x_w))  # x_w: 3 floats
                           if int(it.action) in FLOWN else nan for it in items]
        else:
            d.fence_items, d.fence_dirty = items, True
        while len(d._incoming) > 4:
            d._incoming.pop(next(iter(d._incoming)))

    def fence_of(self, d: VehicleData) -> Fence | None:
        """The vehicle's fence (rebuilt when its parameters or its areas changed), None if it has none
        or its items make none (the autopilot refuses such a list: it cannot be in force)."""
        if d.fence_dirty:
            d.fence_dirty = False
            try:
                d.fence = Fence.from_params(d.gf_params, areas_from_items(d.fence_items))
            except FenceError:
                d.fence = None
        return d.fence

    # --- the frames ------------------------------------------------------------------------------------
    def latest_t_s(self) -> float:
        """The newest simulated time of any vehicle's truth (NaN before the first)."""
        ts = [d.t_s for d in self.v.values() if math.isfinite(d.t_s)]
        return max(ts) if ts else math.nan

    def _thrusts(self, d: VehicleData) -> NDArray[np.float64] | None:
        """The desired rotor thrusts |f_i,d| [N] (VIEW's aux), None without a flown period."""
        if d.aux is None:
            return None
        f = d.aux[AUX_F:AUX_F + 9].reshape(3, 3)
        return np.linalg.norm(f, axis=1)

    def tf(self, vids: list[int] | None = None) -> list[tuple[float, Any]]:
        """(simulated time, FrameTransforms) of each vehicle (``vids``, None: all) with a truth: its
        truth's tree and the reference's frame (the /tf channel)."""
        out = []
        for vid, d in self.v.items():
            if d.y is not None and (vids is None or vid in vids):
                tr = scene.vehicle_transforms(vid, d.t_s, d.y, self.geom, r=d.r)
                out.append((d.t_s, scene.frame_transforms(tr)))
        return out

    def tf_all(self, est: bool = False) -> tuple[float, Any] | None:
        """One FrameTransforms of every vehicle's tree (the truth's, or ``est``: the estimate's) at the
        newest of their times: the live view's /tf and /tf_est, one message per frame whatever the fleet."""
        trees, ts = [], []
        ys = [d.y_est if est else d.y for d in self.v.values()]
        kinematics.prime_kinematics([y for y in ys if y is not None])  # the fleet's VAs in one batch
        for vid, d in self.v.items():
            y, t = (d.y_est, d.t_est_s) if est else (d.y, d.t_s)
            if y is not None:
                trees += scene.vehicle_transforms(vid, t, y, self.geom, est=est, r=None if est else d.r)
                ts.append(t)
        return (max(ts), scene.frame_transforms(trees)) if trees else None

    def tf_est(self, vids: list[int] | None = None) -> list[tuple[float, Any]]:
        """(simulated time, FrameTransforms) of each vehicle's estimate (the /tf_est channel: a channel
        of its own, so each channel's log times stay in order)."""
        out = []
        for vid, d in self.v.items():
            if d.y_est is not None and (vids is None or vid in vids):
                tr = scene.vehicle_transforms(vid, d.t_est_s, d.y_est, self.geom, est=True)
                out.append((d.t_est_s, scene.frame_transforms(tr)))
        return out

    def scene(self, slow: bool = True, static: bool = True) -> tuple[float, Any] | None:
        """(simulated time, SceneUpdate) of every vehicle with a truth (one message), None before any.
        A viewer keeps an entity until one of its id replaces it, so the live view sends each tier at its
        own rate (a recording has every tier in each scene): the thrust arrows always; ``static`` the
        entities constant in their frames (scene.vehicle_entities: the base, the VAs, the rings, the
        ghost), and whenever a vehicle's set of them changes (a reference appears or goes); ``slow`` the
        ones that change slowly and weigh most (the trail, the fence, the waypoints)."""
        t = self.latest_t_s()
        if not math.isfinite(t):
            return None
        ids: dict[str, set[str]] = {"fast": set(), "static": set(), "slow": set()}
        flying = [(vid, d) for vid, d in self.v.items() if d.y is not None]
        for vid, d in flying:
            ids["fast"].update(scene.vehicle_entity_ids(vid, d.r, trail=False, static=False))
            ids["static"].update(scene.vehicle_entity_ids(vid, d.r, trail=False))
        ids["static"] -= ids["fast"]
        static = static or ids["static"] != self._shown["static"]
        entities: list[Any] = []
        for vid, d in flying:
            assert d.y is not None  # flying: those with a state
            entities += scene.vehicle_entities(vid, d.t_s, d.y, self.geom, thrust_n=self._thrusts(d), r=d.r,
                                               static=static)
            if not slow:
                continue
            fence = self.fence_of(d)
            more = [scene.trail_entity(vid, d.t_s, d.trail),
                    scene.fence_entity(d.t_s, fence, entity_id=f"fence_{vid}") if fence is not None else None,
                    scene.mission_entity(vid, d.t_s, d.waypoints, d.status.get("mission_seq")) if d.waypoints else None]
            for eid, e in zip((f"trail_{vid}", f"fence_{vid}", f"mission_{vid}"), more, strict=True):
                if e is not None:
                    entities.append(e)
                    ids["slow"].add(eid)
        gone: set[str] = set()
        for tier, sent in (("fast", True), ("static", static), ("slow", slow)):
            if sent:
                gone |= self._shown[tier] - ids[tier]
                self._shown[tier] = ids[tier]
        return t, scene.scene_update(entities, deleted_ids=sorted(gone), t_s=t)

    def plots(self, vids: list[int] | None = None) -> list[tuple[int, float, dict[str, Any]]]:
        """(vehicle, simulated time, the plot values) of each vehicle (``vids``, None: all) with a truth."""
        out = []
        for vid, d in self.v.items():
            if d.y is None or (vids is not None and vid not in vids):
                continue
            qd = d.aux[AUX_QD:AUX_QD + 9].reshape(3, 3) if d.aux is not None else None
            st = d.status
            values = vplot.plot_values(vid, d.t_s, d.y, self.geom, r=d.r, thrust_n=self._thrusts(d),
                                       va_axis_ref_b=qd, rotvec_prev_rad=d.rotvec_prev,
                                       margin=st.get("margin", math.nan), battery_v=st.get("bat_v", math.nan),
                                       battery_remaining=st.get("bat_rem", math.nan), mode=st.get("mode"))
            d.rotvec_prev = values["rotvec_rad"] if all(v is not None for v in values["rotvec_rad"]) else None
            out.append((vid, d.t_s, values))
        return out


_Q_IDX = np.concatenate([np.arange(s.start, s.stop) for s in QUAT_SLICES])


def _unit_quaternions(y: NDArray[np.float64]) -> bool:
    """The state's attitude and VA quaternions are not degenerate (they are unit ones in a plant's state;
    a zero one cannot be drawn)."""
    q = y[_Q_IDX].reshape(len(QUAT_SLICES), 4)
    return bool(((q * q).sum(axis=1) > 1e-6).all())


def round_robin(ids: list[int], frame: int, per_frame: int) -> list[int]:
    """The vehicles whose plots go out in frame number ``frame``: all of them for a fleet of at most
    ``per_frame``, else ``per_frame`` of them in turn, so the plots' total rate stays bounded whatever
    the fleet (each vehicle's rate falls to per_frame / len(ids) of the frame rate)."""
    n = len(ids)
    if n <= per_frame:
        return list(ids)
    start = (frame * per_frame) % n
    return [ids[(start + k) % n] for k in range(per_frame)]
