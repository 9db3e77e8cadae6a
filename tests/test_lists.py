"""The lists the autopilot owns (autopilot/lists.py, the node's commit path, the bridge's copy):
kept field for field in their file across a restart, restored through the upload's checks, a bad
file refused whole with the reason and left as it is, and given to a bridge that did not upload them
(gcs_bridge/mission.py on_list_record, want). The processes and MAVSDK: test_geofence_mavlink.py."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from autopilot.core import Autopilot
from autopilot.lists import ListFile, ListFileError, lists_of
from autopilot.mission import MissionItem
from autopilot.node import AutopilotNode, KernelState, Outputs
from autopilot.params import ParamStore
from gcs_bridge.mission import MissionServer, RawItem
from tricopter_common import messages as msg
from tricopter_common.messages import Command, Kernels, ListKind, MissionAction, Result
from tricopter_common.params import GroundContact, HomePosition, sitl_vehicle

A = mavlink
MA = MissionAction
VID = 5


class _Log:
    def __getattr__(self, _name):
        return lambda *_a, **_k: None


class NodeRig:
    """A node (no plant: the lists need no state), its replies and its LISTS records."""

    def __init__(self, path: Path | None) -> None:
        self.sent: dict[str, list[bytes]] = {"status": [], "reply": [], "param": [], "lists": []}
        contact = GroundContact()
        self.ap = Autopilot(sitl_vehicle(), ParamStore(None), 1000.0, contact.rest_height_m)
        out = Outputs(*(self.sent[k].append for k in ("status", "reply", "param")), lists=self.sent["lists"].append)
        self.node = AutopilotNode(VID, self.ap, out, lambda: 100.0, _Log(), lists_file=ListFile(path),
                                  kernels=KernelState(loaded=Kernels.HOLD | Kernels.FLIGHT))
        self.rid = 0

    def upload(self, kind: ListKind, list_id: int, items: list[MissionItem]) -> tuple[Result, str]:
        """As the bridge does it: the items on the mission topic, then the commit command."""
        for seq, it in enumerate(items):
            rec = {"mission_id": list_id, "seq": seq, "count": len(items), "list_kind": int(kind),
                   "action": int(it.action), "autocontinue": int(it.autocontinue), "x_w": np.array(it.x_w),
                   "yaw_rad": it.yaw_rad, "hold_s": it.hold_s, "accept_m": it.accept_m, "speed_m_s": it.speed_m_s,
                   "vertices": it.vertices, "group": it.group, "radius_m": it.radius_m}
            frame, cmd, auto, params, x, y, z = it.raw
            rec.update(mav_frame=frame, mav_cmd=cmd, mav_autocontinue=auto, mav_params=np.array(params),
                       mav_x=x, mav_y=y, mav_z=z)
            self.node.on_mission_item(msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=VID))
        cmd = {ListKind.MISSION: Command.MISSION_SET, ListKind.FENCE: Command.FENCE_SET,
               ListKind.RALLY: Command.RALLY_SET}[kind]
        return self.command(cmd, list_id, len(items))

    def command(self, cmd: Command, *p: float) -> tuple[Result, str]:
        self.rid += 1
        pp = np.full(7, np.nan)
        pp[:len(p)] = p
        self.node.on_command(msg.encode(msg.Kind.COMMAND, {"request_id": self.rid, "command": int(cmd), "params": pp,
                                                           "name": ""}, seq=self.rid, t_ns=0, vehicle=VID))
        _, r = msg.decode(self.sent["reply"][-1], msg.Kind.REPLY)
        assert int(r["request_id"]) == self.rid
        return Result(int(r["result"])), msg.text(r["text"])


def raw(cmd: int, p=(0.0, 0.0, 0.0, math.nan), x: int = 0, y: int = 0, z: float = 2.5,
        frame: int = A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> tuple:
    return (frame, cmd, 1, tuple(float(np.float32(v)) for v in p), x, y, float(np.float32(z)))


def mission() -> list[MissionItem]:
    return [MissionItem(MA.TAKEOFF, (math.nan, math.nan, 2.5), raw=raw(A.MAV_CMD_NAV_TAKEOFF)),
            MissionItem(MA.WAYPOINT, (3.0, 1.0, 2.5), hold_s=1.5, raw=raw(A.MAV_CMD_NAV_WAYPOINT, (1.5, 0, 0, math.nan),
                                                                           474000000, 85450000)),
            MissionItem(MA.LAND, (math.nan, math.nan, math.nan), raw=raw(A.MAV_CMD_NAV_LAND, z=0.0))]


def fence() -> list[MissionItem]:
    sq = [(-8.0, -8.0), (8.0, -8.0), (8.0, 8.0), (-8.0, 8.0)]
    return [MissionItem(MA.FENCE_POLYGON_INCLUSION, (x, y, 0.0), vertices=4,
                        raw=raw(A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, (4, 0, 0, 0), i, -i, 0.0,
                                A.MAV_FRAME_GLOBAL_INT)) for i, (x, y) in enumerate(sq)] + \
        [MissionItem(MA.FENCE_CIRCLE_EXCLUSION, (5.0, 5.0, 0.0), radius_m=1.25,
                     raw=raw(A.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, (1.25, 0, 0, 0), 9, 9, 0.0, A.MAV_FRAME_GLOBAL_INT))]


def rally() -> list[MissionItem]:
    return [MissionItem(MA.RALLY, (6.0, 0.0, 3.0), raw=raw(A.MAV_CMD_NAV_RALLY_POINT, (0, 0, 0, 0), 7, 8, 3.0))]


def same(a: list[MissionItem], b: list[MissionItem]) -> bool:
    """Field for field, NaN equal to NaN."""
    def key(it: MissionItem) -> str:
        return json.dumps([it.action, list(it.x_w), it.yaw_rad, it.hold_s, it.accept_m, it.speed_m_s, it.autocontinue,
                           it.vertices, it.group, it.radius_m, repr(it.raw)])
    return [key(x) for x in a] == [key(x) for x in b]


def uploaded(rig: NodeRig) -> None:
    assert rig.upload(ListKind.MISSION, 11, mission()) == (Result.ACCEPTED, "")
    assert rig.upload(ListKind.FENCE, 22, fence()) == (Result.ACCEPTED, "")
    assert rig.upload(ListKind.RALLY, 33, rally()) == (Result.ACCEPTED, "")


def test_every_accepted_list_is_kept_and_a_restart_restores_them_field_for_field(tmp_path):
    path = tmp_path / "vehicle-5" / "lists.json"
    rig = NodeRig(path)
    uploaded(rig)
    saved = json.loads(path.read_text())
    assert saved["version"] == 1 and [saved["lists"][k]["id"] for k in ("mission", "fence", "rally")] == [11, 22, 33]
    again = NodeRig(path)  # the autopilot restarted
    assert again.node.restore_lists() == []
    lists = lists_of(again.ap.fm.mission.store)
    assert [lists[k][0] for k in ListKind] == [11, 22, 33]
    for k, items in ((ListKind.MISSION, mission()), (ListKind.FENCE, fence()), (ListKind.RALLY, rally())):
        assert same(lists[k][1], items), k
    fm = again.ap.fm
    assert len(fm.fence.areas) == 2 and len(fm.mission.store.rally) == 1 and len(fm.mission.items) == 3
    # published at start, each item's raw fields as uploaded
    recs = [msg.decode(b, msg.Kind.MISSION_ITEM)[1] for b in again.sent["lists"]]
    fence_recs = [r for r in recs if int(r["list_kind"]) == ListKind.FENCE]
    assert [int(r["mav_cmd"]) for r in fence_recs] == [A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + \
        [A.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert float(fence_recs[4]["mav_params"][0]) == 1.25 and int(fence_recs[1]["mav_y"]) == -1
    # a clear is kept too: the next restart has no mission
    assert again.upload(ListKind.MISSION, 0, []) == (Result.ACCEPTED, "")
    third = NodeRig(path)
    assert third.node.restore_lists() == [] and third.ap.fm.mission.items == [] and len(third.ap.fm.fence.areas) == 2


def test_a_mission_the_fence_excludes_comes_back_and_its_start_is_still_refused(tmp_path):
    path = tmp_path / "lists.json"
    rig = NodeRig(path)
    far = [MissionItem(MA.WAYPOINT, (12.0, 0.0, 2.5), raw=raw(A.MAV_CMD_NAV_WAYPOINT))]
    assert rig.upload(ListKind.MISSION, 11, far) == (Result.ACCEPTED, "")
    assert rig.upload(ListKind.FENCE, 22, fence()) == (Result.ACCEPTED, "")  # PX4: the fence is not refused
    again = NodeRig(path)
    assert again.node.restore_lists() == []  # the mission first, then the fence: both, as they were
    assert len(again.ap.fm.mission.items) == 1 and again.ap.fm.fence.defined
    assert "item 0: outside the geofence" in again.ap.fm.mission_refusal(again.ap.fm.mission.items)


@pytest.mark.parametrize("text,why", [
    ("{not json", "lists file"),
    ('{"version": 9, "lists": {}}', "expected {'version': 1"),
    ('{"version": 1, "lists": {"mission": {"id": 3, "items": [{"action": 99}]}}}', "mission item 0"),
    ('{"version": 1, "lists": {"rally": {"id": -1, "items": []}}}', "rally: id -1"),
])
def test_a_bad_file_is_refused_whole_with_its_path_and_left_as_it_is(tmp_path, text, why):
    path = tmp_path / "lists.json"
    path.write_text(text)
    with pytest.raises(ListFileError, match="nothing loaded") as e:
        ListFile(path).load()
    assert why in str(e.value) and str(path) in str(e.value)
    rig = NodeRig(path)
    problems = rig.node.restore_lists()
    assert len(problems) == 1 and why in problems[0]
    assert any(why in t for t, _ in rig.ap.fm.events)  # told, as a warning
    assert rig.ap.fm.mission.items == [] and not rig.ap.fm.fence.defined
    assert path.read_text() == text  # kept for the user to look at (the next change overwrites it)


def test_a_list_the_autopilot_now_refuses_is_reported_and_the_others_come_back(tmp_path):
    path = tmp_path / "lists.json"
    rig = NodeRig(path)
    uploaded(rig)
    doc = json.loads(path.read_text())
    doc["lists"]["fence"]["items"] = doc["lists"]["fence"]["items"][:3]  # a polygon of 4 with 3 vertices
    path.write_text(json.dumps(doc))
    again = NodeRig(path)
    problems = again.node.restore_lists()
    assert len(problems) == 1 and problems[0].startswith("the saved fence (3 items) was refused: fence items 0..3")
    assert len(again.ap.fm.mission.items) == 3 and len(again.ap.fm.mission.store.rally) == 1


def test_list_get_publishes_what_is_asked_and_refuses_an_unknown_list():
    rig = NodeRig(None)
    uploaded(rig)
    rig.sent["lists"].clear()
    assert rig.command(Command.LIST_GET, float(ListKind.RALLY)) == (Result.ACCEPTED, "")
    recs = [msg.decode(b, msg.Kind.MISSION_ITEM)[1] for b in rig.sent["lists"]]
    assert [(int(r["list_kind"]), int(r["mission_id"]), int(r["count"])) for r in recs] == [(ListKind.RALLY, 33, 1)]
    assert rig.command(Command.LIST_GET, 7.0)[0] == Result.DENIED
    rig.sent["lists"].clear()
    assert rig.command(Command.LIST_GET) == (Result.ACCEPTED, "")
    assert len(rig.sent["lists"]) == 3 + 5 + 1


class _Peer:
    def __init__(self) -> None:
        self.sent: list = []

    def send(self, m) -> None:
        self.sent.append(m)


def test_a_bridge_takes_the_autopilot_s_lists_and_asks_for_those_it_does_not_hold():
    """A bridge started after the upload: STATUS's ids differ from its own, so it wants those lists;
    the autopilot's records make them, downloadable field for field; then it wants nothing."""
    rig = NodeRig(None)
    uploaded(rig)
    server = MissionServer(HomePosition(), lambda _rec: None, lambda *_a: None, lambda *_a: None, _Log())
    st = {"mission_id": 11, "fence_id": 22, "rally_id": 33}
    assert server.want(st) == [A.MAV_MISSION_TYPE_MISSION, A.MAV_MISSION_TYPE_FENCE, A.MAV_MISSION_TYPE_RALLY]
    for b in rig.sent["lists"]:
        server.on_list_record(msg.decode(b, msg.Kind.MISSION_ITEM)[1])
    assert server.want(st) == []
    peer = _Peer()
    for seq, it in enumerate(fence()):
        server.handle(peer, A.MAVLink_mission_request_int_message(1, 1, seq, A.MAV_MISSION_TYPE_FENCE))
        m = peer.sent[-1]
        frame, cmd, auto, params, x, y, z = it.raw
        assert RawItem.of(m) == RawItem(frame, cmd, auto, params, x, y, z)
    # during an upload nothing is asked (its commit changes the id on purpose)
    server.handle(peer, A.MAVLink_mission_count_message(1, 1, 2, A.MAV_MISSION_TYPE_MISSION))
    assert server.want({**st, "mission_id": 99}) == []
