"""The view's pure core (sitl/view/fleet.py): the latest of each vehicle's topics makes its frames; a
message that does not decode is counted and changes nothing. The processes: test_view_processes.py."""

from __future__ import annotations

import math

import numpy as np

from autopilot.controller import AUX_F, AUX_QD, AUX_SIZE
from plant.state import make_state
from sitl.view import fleet as vf
from sitl.view import scene
from tricopter_common import messages as msg
from tricopter_common import so3, topics
from tricopter_common.layout import QUAT_SLICES, REF, REF_SIZE
from tricopter_common.messages import FlightMode
from tricopter_common.params import sitl_vehicle


def telemetry(vid: int, t_s: float, y: np.ndarray) -> bytes:
    return msg.encode(msg.Kind.STATE, {"y": y}, seq=0, t_ns=round(t_s * 1e9), vehicle=vid)


def test_the_frames_are_the_latest_truth_reference_and_thrusts_and_bad_input_is_counted():
    assert (vf.AUX_F, vf.AUX_QD) == (AUX_F, AUX_QD) and AUX_SIZE == msg.VIEW_AUX_SIZE
    view = vf.FleetView([3, 4], scene.VehicleGeometry.from_params(sitl_vehicle()))
    assert view.scene() is None and view.tf() == [] and math.isnan(view.latest_t_s())
    R = so3.rot_x(math.pi)  # upside down
    y = make_state(x=(1.0, 2.0, 3.0), R_wb=R)
    view.on(3, topics.TELEMETRY.name, telemetry(3, 1.00, make_state(x=(0.0, 0.0, 1.0))))
    view.on(3, topics.TELEMETRY.name, telemetry(3, 1.02, y))  # the latest wins
    r = np.full(REF_SIZE, 0.0)
    r[REF.X], r[REF.Q] = (1.0, 2.0, 3.5), (0.0, 1.0, 0.0, 0.0)
    aux = np.zeros(AUX_SIZE)
    aux[AUX_F:AUX_F + 9] = [0, 0, 3.0, 0, 0, 4.0, 0, 0, 5.0]
    aux[AUX_QD:AUX_QD + 9] = [0, 0, 1.0] * 3
    view.on(3, topics.VIEW.name, msg.encode(msg.Kind.VIEW, {"r": r, "aux": aux, "flew": 1}, seq=0,
                                            t_ns=1_020_000_000, vehicle=3))
    st = msg.new(msg.Kind.STATUS)
    st["mode"], st["margin"] = int(FlightMode.OFFBOARD), 0.4
    view.on(3, topics.STATUS.name, msg.encode(msg.Kind.STATUS, st, seq=0, t_ns=0, vehicle=3))
    bad = bytearray(telemetry(3, 2.0, y))
    bad[40:48] = b"\xff" * 8  # a NaN in the state
    view.on(3, topics.TELEMETRY.name, bytes(bad))
    view.on(3, topics.VIEW.name, b"short")
    assert view.drops == 2 and view.latest_t_s() == 1.02
    (t_tf, tf), = view.tf()  # vehicle 3 only: 4 has sent nothing
    t_all, tf_all = view.tf_all()  # the live view's one message for the fleet
    assert t_all == 1.02 and [t.child_frame_id for t in _transforms(tf_all)] == \
        [t.child_frame_id for t in _transforms(tf)]
    assert view.tf_all(est=True) is None  # no estimate yet
    assert t_tf == 1.02 and "ref_3" in [t.child_frame_id for t in _transforms(tf)]
    t_sc, sc = view.scene()
    assert t_sc == 1.02
    (vid, t_p, p), = view.plots()
    assert vid == 3 and t_p == 1.02 and p["thrust_n"] == [3.0, 4.0, 5.0] and p["mode"] == "OFFBOARD"
    assert p["margin"] == 0.4 and p["e_x_m"] == [0.0, 0.0, -0.5]
    assert math.degrees(np.linalg.norm(p["rotvec_rad"])) == 180.0
    # a period held on the ground (flew 0): no desired thrusts, the plant's are drawn
    view.on(3, topics.VIEW.name, msg.encode(msg.Kind.VIEW, {"r": r, "aux": aux, "flew": 0}, seq=0, t_ns=0,
                                            vehicle=3))
    assert view.plots()[0][2]["thrust_n"] != [3.0, 4.0, 5.0]
    view.on(99, topics.TELEMETRY.name, telemetry(99, 5.0, y))  # not a vehicle of this view
    assert view.latest_t_s() == 1.02


def _transforms(tf) -> list:
    """The SDK's FrameTransforms as its protobuf, to read it back."""
    from tests.foxglove_ws_client import protobuf_class

    schema = tf.get_schema()
    return protobuf_class(schema.name, schema.data).FromString(tf.encode()).transforms


def test_the_scene_draws_each_vehicle_s_fence_and_mission_from_its_lists_and_parameters():
    from autopilot.lists import records
    from autopilot.mission import MissionItem
    from tricopter_common.messages import ListKind, MissionAction

    view = vf.FleetView([3], scene.VehicleGeometry.from_params(sitl_vehicle()))
    view.on(3, topics.TELEMETRY.name, telemetry(3, 1.0, make_state(x=(0.0, 0.0, 1.0))))
    sq = [(-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)]
    fence = [MissionItem(MissionAction.FENCE_POLYGON_INCLUSION, (x, y, 0.0), vertices=4, raw=(0, 0, 0, (0.0,) * 4, 0, 0,
                                                                                                   0.0)) for x, y in sq]
    mission = [MissionItem(MissionAction.TAKEOFF, (math.nan, math.nan, 2.0), raw=(0, 0, 0, (0.0,) * 4, 0, 0, 0.0)),
               MissionItem(MissionAction.WAYPOINT, (3.0, 1.0, 2.0), raw=(0, 0, 0, (0.0,) * 4, 0, 0, 0.0))]
    for kind, lid, items in ((ListKind.FENCE, 5, fence), (ListKind.MISSION, 6, mission)):
        for rec in records(kind, lid, items):
            view.on(3, topics.LISTS.name, msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=3))
    p = msg.new(msg.Kind.PARAM)
    p["name"], p["value"] = b"GF_MAX_HOR_DIST", 20.0
    view.on(3, topics.PARAM.name, msg.encode(msg.Kind.PARAM, p, seq=0, t_ns=0, vehicle=3))
    d = view.v[3]
    assert d.lists_heard and d.params_heard and len(view.fence_of(d).areas) == 1
    assert view.fence_of(d).max_hor_dist_m == 20.0
    _, sc = view.scene()
    from tests.foxglove_ws_client import protobuf_class

    schema = sc.get_schema()
    ents = {e.id: e for e in protobuf_class(schema.name, schema.data).FromString(sc.encode()).entities}
    assert "fence_3" in ents and len(ents["fence_3"].lines) > 0
    assert "mission_3" in ents and len(ents["mission_3"].spheres) == 1  # the waypoint (the takeoff keeps x, y)
    # a cleared fence: nothing drawn
    for rec in records(ListKind.FENCE, 0, []):
        view.on(3, topics.LISTS.name, msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=3))
    p["value"] = 0.0
    view.on(3, topics.PARAM.name, msg.encode(msg.Kind.PARAM, p, seq=0, t_ns=0, vehicle=3))
    assert view.fence_of(d) is None or not view.fence_of(d).defined


def test_the_plots_take_turns_in_a_large_fleet_so_their_rate_is_bounded():
    ids = list(range(10, 20))
    assert vf.round_robin(ids[:3], 7, 3) == ids[:3]  # a small fleet: every vehicle every frame
    sent = [v for f in range(100) for v in vf.round_robin(ids, f, 3)]
    assert len(sent) == 300 and {v: sent.count(v) for v in ids} == {v: 30 for v in ids}  # 3 a frame, fair
    assert all(len(set(vf.round_robin(ids, f, 3))) == 3 for f in range(20))


def _scene(sc) -> tuple[dict, list[str]]:
    """A SceneUpdate read back: {entity id: entity}, the ids it deletes."""
    from tests.foxglove_ws_client import protobuf_class

    schema = sc.get_schema()
    m = protobuf_class(schema.name, schema.data).FromString(sc.encode())
    return {e.id: e for e in m.entities}, [d.id for d in m.deletions]


def test_the_tiers_come_at_their_turns_and_what_went_is_deleted():
    """The live view sends the thrust arrows in every scene; the entities constant in their frames (static)
    and the trail, the fence and the waypoints (slow) in some scenes only (static=False, slow=False leave
    them out: a viewer keeps an entity until one of its id replaces it), and the static ones at once
    when a vehicle's set of them changes. An entity that is no longer drawn (the ghost without a
    reference, a cleared fence) is deleted in the next scene that would carry it, never in a scene that
    only leaves it out."""
    from autopilot.lists import records
    from autopilot.mission import MissionItem
    from tricopter_common.messages import ListKind, MissionAction

    view = vf.FleetView([3], scene.VehicleGeometry.from_params(sitl_vehicle()))
    for k in range(5):
        view.on(3, topics.TELEMETRY.name, telemetry(3, 1.0 + 0.02 * k, make_state(x=(0.1 * k, 0.0, 1.0))))
    r = np.zeros(REF_SIZE)
    r[REF.X], r[REF.Q] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)
    view.on(3, topics.VIEW.name, msg.encode(msg.Kind.VIEW, {"r": r, "aux": np.zeros(AUX_SIZE), "flew": 0}, seq=0,
                                            t_ns=1_000_000_000, vehicle=3))
    sq = [(-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)]
    fence = [MissionItem(MissionAction.FENCE_POLYGON_INCLUSION, (x, y, 0.0), vertices=4,
                         raw=(0, 0, 0, (0.0,) * 4, 0, 0, 0.0)) for x, y in sq]
    for rec in records(ListKind.FENCE, 5, fence):
        view.on(3, topics.LISTS.name, msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=3))
    thrust = [f"thrust_3_{i}" for i in range(3)]
    static = ["base_3", *(f"{k}_3_{i}" for i in range(3) for k in ("va", "outer")), "ref_3"]
    ents, gone = _scene(view.scene()[1])
    assert list(ents) == [*static, *thrust, "trail_3", "fence_3"] and gone == []
    assert scene.vehicle_entity_ids(3, r, trail=True) == [*static, *thrust, "trail_3"]
    assert scene.vehicle_entity_ids(3, r, trail=False, static=False) == thrust
    assert len(ents["trail_3"].lines[0].points) == 5
    ents, gone = _scene(view.scene(slow=False, static=False)[1])
    assert list(ents) == thrust and gone == []  # the others left out, not deleted
    ents, gone = _scene(view.scene(slow=False)[1])
    assert list(ents) == [*static, *thrust] and gone == []
    # the reference goes (a NaN one: none): the static set changed, so the next scene carries it
    view.on(3, topics.VIEW.name, msg.encode(msg.Kind.VIEW, {"r": np.full(REF_SIZE, math.nan), "aux": np.zeros(AUX_SIZE),
                                                            "flew": 0}, seq=0, t_ns=1_100_000_000, vehicle=3))
    ents, gone = _scene(view.scene(slow=False, static=False)[1])
    assert list(ents) == [*static[:-1], *thrust] and gone == ["ref_3"]
    assert _scene(view.scene(slow=False, static=False)[1]) == ({k: ents[k] for k in thrust}, [])  # once
    # the fence is cleared: deleted in the next slow scene, not before
    for rec in records(ListKind.FENCE, 0, []):
        view.on(3, topics.LISTS.name, msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=3))
    ents, gone = _scene(view.scene(slow=False, static=False)[1])
    assert list(ents) == thrust and gone == []  # the fence's turn has not come
    ents, gone = _scene(view.scene(slow=True, static=False)[1])
    assert list(ents) == [*thrust, "trail_3"] and gone == ["fence_3"]
    assert _scene(view.scene(slow=True)[1])[1] == []  # deleted once


def test_a_state_with_a_zero_quaternion_is_refused():
    view = vf.FleetView([3], scene.VehicleGeometry.from_params(sitl_vehicle()))
    y = make_state(x=(0.0, 0.0, 1.0))
    view.on(3, topics.TELEMETRY.name, telemetry(3, 1.0, y))
    for s in QUAT_SLICES[:2]:  # the body's, VA 0's
        bad = y.copy()
        bad[s] = 0.0
        view.on(3, topics.TELEMETRY.name, telemetry(3, 2.0, bad))
    assert view.drops == 2 and view.latest_t_s() == 1.0
    r = np.zeros(REF_SIZE)  # a reference with a zero quaternion: no ghost, no error
    view.on(3, topics.VIEW.name, msg.encode(msg.Kind.VIEW, {"r": r, "aux": np.zeros(AUX_SIZE), "flew": 0}, seq=0,
                                            t_ns=0, vehicle=3))
    assert "ref_3" not in _scene(view.scene()[1])[0]
