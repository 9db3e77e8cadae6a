"""The autopilot's node (autopilot/node.py) without processes: messages in, messages out, an injected
wall clock, and the plant's stepping core for the states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import Autopilot
from autopilot.failsafe import Failsafe
from autopilot.fleet import FleetExchange
from autopilot.node import FLIGHT_WAIT_S, MISSION_ITEMS_WAIT_S, PROGRESS_EVERY_S, AutopilotNode, Outputs
from autopilot.params import ParamStore
from plant.fleet import PlantSim
from plant.process import rest_height
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common.messages import Command, FlightMode, Kernels, MissionAction, Result, SetpointMask
from tricopter_common.params import GroundContact, sitl_plant, sitl_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
VID = 7


class Rig:
    """A node with recording outputs, a wall clock the test moves, and a plant core for states."""

    def __init__(self, flight_kernels: bool = True) -> None:
        self.wall = 100.0
        self.sent: dict[str, list[bytes]] = {"actuator": [], "status": [], "reply": [], "param": []}
        cfg = sitl_plant()
        contact = GroundContact()
        self.params = ParamStore(None)
        self.ap = Autopilot(sitl_vehicle(), self.params, 1000.0, contact.rest_height_m)
        out = Outputs(*(self.sent[k].append for k in ("status", "reply", "param")))
        self.node = AutopilotNode(VID, self.ap, out, lambda: self.wall, _Log())
        self.fleet = FleetExchange(VID, [self.node], self.sent["actuator"].append, _Log())
        self.node.kernels.loaded = Kernels.HOLD | (Kernels.FLIGHT if flight_kernels else Kernels(0))
        self.sim = PlantSim(cfg, make_state(x=(0.0, 0.0, rest_height(cfg.contact))), 1000.0)
        self.enc = msg.BatchEncoder(msg.Kind.STATES, VID, 1)
        self.rid = 1000

    def state(self) -> bytes:
        self.enc.rec["y"] = self.sim.y
        self.enc.rec["u_applied"] = self.sim.u_applied
        return self.enc.pack(self.sim.k, self.sim.t_ns)

    def answer(self, i: int = -1) -> tuple[int, np.ndarray, int]:
        """The i-th command sent: (the period it answers, u, the vehicle's record's state_seq)."""
        h, recs, ok = msg.decode_batch(self.sent["actuator"][i], msg.Kind.ACTUATORS)
        assert ok.all() and h.vehicle == VID and h.count == 1
        return h.seq, np.array(recs[0]["u"]), int(recs[0]["state_seq"])

    def step(self, n: int = 1, each=None) -> None:
        """n control periods: state -> node -> actuator -> plant; 1 ms of wall clock each."""
        for _ in range(n):
            if each is not None:
                each()
            self.fleet.on_states([(self.wall, self.state())])
            self.node.tick()
            self.sim.step(self.answer()[1])
            self.wall += 0.001

    def command(self, cmd: Command, *p: float, name: str = "", rid: int | None = None) -> int:
        self.rid += 1
        rid = self.rid if rid is None else rid
        pp = np.full(7, np.nan)
        pp[:len(p)] = p
        self.node.on_command(msg.encode(msg.Kind.COMMAND, {"request_id": rid, "command": int(cmd), "params": pp,
                                                           "name": name}, seq=rid, t_ns=0, vehicle=VID))
        return rid

    def replies(self, rid: int) -> list[tuple[Result, str, float]]:
        out = []
        for b in self.sent["reply"]:
            _, r = msg.decode(b, msg.Kind.REPLY)
            if int(r["request_id"]) == rid:
                out.append((Result(int(r["result"])), msg.text(r["text"]), float(r["value"])))
        return out

    def last_status(self) -> dict:
        _, r = msg.decode(self.sent["status"][-1], msg.Kind.STATUS)
        return {n: r[n] for n in r.dtype.names}

    def texts(self) -> list[str]:
        return [msg.text(msg.decode(b, msg.Kind.STATUS)[1]["text"]) for b in self.sent["status"]]

    def take_off(self, h: float = 1.5) -> None:
        self.step(200)
        assert self.replies(self.command(Command.ARM, 0.0))[-1][0] == Result.ACCEPTED
        assert self.replies(self.command(Command.TAKEOFF, h))[-1][0] == Result.ACCEPTED
        for _ in range(20):
            self.step(500)
            if self.ap.fm.mode == FlightMode.HOLD:
                return
        raise AssertionError(f"no hold after takeoff: {self.ap.fm.mode}")


class _Log:
    def __getattr__(self, name):
        return lambda *_a, **_k: None


def test_every_state_gets_one_command_with_its_sequence_and_bad_states_are_counted():
    rig = Rig()
    rig.step(5)
    assert [rig.answer(i)[0] for i in range(5)] == [0, 1, 2, 3, 4]
    assert [rig.answer(i)[2] for i in range(5)] == [0, 1, 2, 3, 4]
    n = len(rig.sent["actuator"])
    rig.fleet.on_states([(rig.wall, b"garbage")])
    assert len(rig.sent["actuator"]) == n  # nothing answered
    assert rig.fleet.drops.total == 1
    bad = bytearray(rig.state())
    bad[24 + 8 * 5:24 + 8 * 6] = np.float64(np.nan).tobytes()  # a NaN in y[5] (after the 24-byte header)
    rig.fleet.on_states([(rig.wall, bytes(bad))])
    # answered, with no command for the vehicle whose state was refused (the plant stops its rotors)
    h, recs, ok = msg.decode_batch(rig.sent["actuator"][-1], msg.Kind.ACTUATORS)
    assert h.seq == rig.sim.k and int(recs[0]["state_seq"]) == msg.NO_COMMAND and ok.all()
    assert rig.node.drops.total == 1
    rig.node.publish_status()
    assert rig.last_status()["dropped"] == 2  # the status counts both
    # behind: three queued states, only the newest is answered, the older ones counted as skipped
    states = []
    for _ in range(3):
        states.append((rig.wall, rig.state()))
        rig.sim.step(np.zeros(9))
    rig.fleet.on_states(states)
    assert rig.answer()[0] == rig.sim.k - 1
    assert rig.fleet.skipped == 2


def test_a_resent_command_is_answered_from_the_cache_and_runs_once():
    rig = Rig()
    rig.step(100)
    rid = rig.command(Command.ARM, 0.0)
    rig.command(Command.ARM, 0.0, rid=rid)
    assert [r[0] for r in rig.replies(rid)] == [Result.ACCEPTED, Result.ACCEPTED]
    assert sum(1 for e, _ in rig.ap.fm.events if e.startswith("armed")) == 1


def test_parameter_commands_publish_the_parameters():
    rig = Rig()
    rig.command(Command.PARAM_LIST)
    assert len(rig.sent["param"]) == len(rig.params.values)
    rid = rig.command(Command.PARAM_SET, 1e9, name="POS_KX")
    r = rig.replies(rid)[-1]
    assert r[0] == Result.DENIED and "outside" in r[1] and r[2] == 100.0


def test_a_flight_command_waits_for_the_flight_kernels_with_progress_then_runs():
    rig = Rig(flight_kernels=False)
    k = rig.node.kernels
    k.done, k.total = 10, 40
    rig.step(200)
    assert rig.replies(rig.command(Command.ARM, 0.0))[-1][0] == Result.ACCEPTED  # arming needs no flight kernels
    rid = rig.command(Command.TAKEOFF, 1.5)
    first = rig.replies(rid)
    assert first == [(Result.IN_PROGRESS, "flight kernels loading (first start only)", 25.0)]
    rig.command(Command.TAKEOFF, 1.5, rid=rid)  # a resend while it waits: not queued twice
    rig.step(int(PROGRESS_EVERY_S * 1000) + 10)
    assert [r[0] for r in rig.replies(rid)] == [Result.IN_PROGRESS, Result.IN_PROGRESS]
    assert rig.ap.fm.mode == FlightMode.IDLE  # not flying yet
    rig.step(12000)  # longer than the auto-disarm after arming (10 s): a takeoff waits, armed
    assert rig.ap.fm.armed
    k.loaded |= Kernels.FLIGHT
    rig.step(1)
    assert rig.replies(rid)[-1][0] == Result.ACCEPTED and rig.ap.fm.mode == FlightMode.TAKEOFF
    n = len(rig.replies(rid))
    rig.command(Command.TAKEOFF, 1.5, rid=rid)  # a resend after: the final reply again
    assert len(rig.replies(rid)) == n + 1 and rig.replies(rid)[-1][0] == Result.ACCEPTED
    assert sum(1 for e, _ in rig.ap.fm.events if e.startswith("takeoff to")) == 1


def test_offboard_held_for_the_flight_kernels_is_judged_on_the_setpoint_as_old_as_it_was_on_arrival():
    """MAVSDK's examples' flow from a script without MAVSDK's resending: ONE setpoint, DO_SET_MODE OFFBOARD, and
    the next setpoint only after the answer. On a first start the command waits for the flight kernels (longer
    than COM_OF_LOSS_T); that wait is not offboard silence: accepted, and not lost the period after."""
    rig = Rig(flight_kernels=False)
    rig.step(200)
    assert rig.replies(rig.command(Command.ARM, 0.0))[-1][0] == Result.ACCEPTED
    zeros = msg.encode(msg.Kind.SETPOINT, {"v_w": (0.0, 0.0, 0.0), "mask": int(SetpointMask.VELOCITY)},
                       seq=1, t_ns=0, vehicle=VID)
    rig.node.on_setpoint(zeros)
    rid = rig.command(Command.SET_MODE, float(FlightMode.OFFBOARD))
    assert rig.replies(rid)[-1][0] == Result.IN_PROGRESS
    loss_ms = int(rig.params["COM_OF_LOSS_T"] * 1000)
    rig.step(2 * loss_ms)  # twice COM_OF_LOSS_T of simulated time waiting
    rig.node.kernels.loaded |= Kernels.FLIGHT
    rig.step(1)
    assert rig.replies(rid)[-1][0] == Result.ACCEPTED and rig.ap.fm.mode == FlightMode.OFFBOARD
    rig.step(loss_ms // 2)  # then the stream resumes, within COM_OF_LOSS_T of the answer
    rig.node.on_setpoint(zeros)
    rig.step(loss_ms)
    assert rig.ap.fm.mode == FlightMode.OFFBOARD and not rig.ap.failsafes.active
    # without the stream the loss comes, COM_OF_LOSS_T after the last setpoint
    rig.step(loss_ms + 100)
    assert rig.ap.fm.mode != FlightMode.OFFBOARD


def test_offboard_held_for_the_flight_kernels_while_the_client_stops_its_stream_is_accepted():
    """MAVSDK 4's flow on a first start, as measured: its setpoints stream at 20 Hz before and during the
    held DO_SET_MODE, then stop about 3 s into the wait (its synchronous start() blocks them) until the
    answer. The wait is not silence: accepted, and the loss timer runs from the answer."""
    rig = Rig(flight_kernels=False)
    rig.step(200)
    assert rig.replies(rig.command(Command.ARM, 0.0))[-1][0] == Result.ACCEPTED
    sp = msg.encode(msg.Kind.SETPOINT, {"v_w": (0.0, 0.0, 0.0), "yaw_rad": 1.0,
                                        "mask": int(SetpointMask.VELOCITY | SetpointMask.YAW)},
                    seq=1, t_ns=0, vehicle=VID)
    rig.node.on_setpoint(sp)
    rid = rig.command(Command.SET_MODE, float(FlightMode.OFFBOARD))
    for _ in range(60):  # 3 s of the stream, then 5 s of silence, while the command waits
        rig.step(50)
        rig.node.on_setpoint(sp)
    loss_ms = int(rig.params["COM_OF_LOSS_T"] * 1000)
    rig.step(5000)
    rig.node.kernels.loaded |= Kernels.FLIGHT
    rig.step(1)
    assert rig.replies(rid)[-1][0] == Result.ACCEPTED and rig.ap.fm.mode == FlightMode.OFFBOARD
    rig.step(loss_ms - 100)
    assert rig.ap.fm.mode == FlightMode.OFFBOARD  # the loss timer runs from the answer
    rig.step(200)
    assert rig.ap.fm.mode != FlightMode.OFFBOARD  # and the loss comes when the stream does not resume


def test_offboard_without_a_setpoint_is_refused_after_the_wait_as_on_arrival():
    rig = Rig(flight_kernels=False)
    rig.step(200)
    assert rig.replies(rig.command(Command.ARM, 0.0))[-1][0] == Result.ACCEPTED
    rid = rig.command(Command.SET_MODE, float(FlightMode.OFFBOARD))
    rig.step(500)
    rig.node.kernels.loaded |= Kernels.FLIGHT
    rig.step(1)
    r = rig.replies(rid)[-1]
    assert r[0] == Result.TEMPORARILY_REJECTED and "COM_OF_LOSS_T" in r[1]


def test_a_flight_command_fails_when_the_flight_kernels_cannot_load():
    rig = Rig(flight_kernels=False)
    rig.step(100)
    rid = rig.command(Command.TAKEOFF, 1.5)
    rig.node.kernels.failed = "the kernel compiler exited with 1"
    rig.step(1)
    r = rig.replies(rid)[-1]
    assert r[0] == Result.FAILED and "exited with 1" in r[1]
    rid = rig.command(Command.TAKEOFF, 1.5)
    assert rig.replies(rid)[-1][0] == Result.FAILED
    rig2 = Rig(flight_kernels=False)
    rid = rig2.command(Command.TAKEOFF, 1.5)
    rig2.wall += FLIGHT_WAIT_S + 1
    rig2.node.tick()
    assert rig2.replies(rid)[-1][0] == Result.FAILED


def test_a_mission_commit_waits_for_its_items_bounded():
    rig = Rig()
    rid = rig.command(Command.MISSION_SET, 77.0, 1.0)
    assert rig.replies(rid) == []  # held: the item is on another key
    item = {"mission_id": 77, "seq": 0, "count": 1, "action": int(MissionAction.WAYPOINT), "autocontinue": 1,
            "x_w": np.array([1.0, 0.0, 2.0]), "yaw_rad": math.nan, "hold_s": 0.0, "accept_m": math.nan,
            "speed_m_s": math.nan}
    rig.node.on_mission_item(msg.encode(msg.Kind.MISSION_ITEM, item, seq=0, t_ns=0, vehicle=VID))
    rig.node.tick()
    assert rig.replies(rid)[-1][0] == Result.ACCEPTED and len(rig.ap.fm.mission.items) == 1
    rid = rig.command(Command.MISSION_SET, 78.0, 1.0)  # its item never comes
    rig.wall += MISSION_ITEMS_WAIT_S + 0.01
    rig.node.tick()
    assert rig.replies(rid)[-1][0] != Result.ACCEPTED and len(rig.ap.fm.mission.items) == 1


def test_the_datalink_failsafe_comes_from_the_bridges_link_status_on_simulated_time():
    rig = Rig()
    rig.params.set("COM_DL_LOSS_T", 2.0)
    rig.take_off()

    sent_at = []

    def link(age: float = 0.0) -> None:
        rec = {"ready": 1, "gcs_heard": 1, "gcs_hb_age_s": age}
        rig.node.on_link(msg.encode(msg.Kind.LINK_STATUS, rec, seq=0, t_ns=rig.sim.t_ns, vehicle=VID))
        sent_at.append(rig.sim.t)

    t0 = rig.sim.t
    rig.step(3000, each=lambda: link() if rig.sim.k % 100 == 0 else None)  # a GCS heard, 10 Hz
    assert rig.ap.fm.mode == FlightMode.HOLD and not rig.ap.failsafes.active
    t_last = sent_at[-1]
    rig.step(1800)  # the bridge's link status stops (a dead bridge, or nothing from the GCS)
    assert rig.ap.fm.mode == FlightMode.HOLD
    for _ in range(300):
        rig.step(1)
        if rig.ap.fm.mode == FlightMode.RETURN:
            break
    assert rig.ap.fm.mode == FlightMode.RETURN  # COM_DL_ACT default 2
    assert rig.sim.t - t_last == pytest.approx(2.0, abs=0.01) and rig.sim.t > t0
    assert rig.last_status()["failsafe"] & Failsafe.DATALINK_LOSS
    said = [r for r in (msg.decode(b, msg.Kind.STATUS)[1] for b in rig.sent["status"]) if b"GCS link lost" in r["text"]]
    assert said and said[0]["severity"] == msg.Severity.CRITICAL
    link()  # the GCS is back: the failsafe clears; the vehicle keeps returning (it is not undone)
    rig.step(10)
    assert not rig.ap.failsafes.active and rig.ap.fm.mode in (FlightMode.RETURN, FlightMode.LAND)


def test_no_gcs_ever_heard_means_no_datalink_failsafe():
    rig = Rig()
    rig.params.set("COM_DL_LOSS_T", 1.0)
    rig.take_off()
    rig.node.on_link(msg.encode(msg.Kind.LINK_STATUS, {"ready": 1, "gcs_heard": 0, "gcs_hb_age_s": math.inf},
                                seq=0, t_ns=rig.sim.t_ns, vehicle=VID))
    rig.step(3000)
    assert rig.ap.fm.mode == FlightMode.HOLD and not rig.ap.failsafes.active


def test_state_loss_on_the_wall_clock_disarms_and_clears_when_states_return():
    rig = Rig()
    rig.step(200)
    rig.command(Command.ARM, 0.0)
    assert rig.ap.fm.armed
    rig.wall += rig.params["COM_STATE_TO"] * 0.9
    rig.node.tick()
    assert rig.ap.fm.armed
    rig.wall += rig.params["COM_STATE_TO"] * 0.2
    rig.node.tick()
    assert not rig.ap.fm.armed and rig.last_status()["failsafe"] == Failsafe.STATE_LOSS
    assert any("plant state lost" in t for t in rig.texts())
    rig.step(1)
    assert not rig.ap.failsafes.active and rig.last_status()["failsafe"] == 0
