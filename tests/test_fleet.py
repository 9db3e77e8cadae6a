"""A fleet in one plant core and one autopilot exchange, without processes: the vehicles are
independent (vehicle 0 flies bit for bit as it does alone, whatever the others do or suffer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import Autopilot
from autopilot.fleet import FleetExchange
from autopilot.node import AutopilotNode, Outputs
from autopilot.params import ParamStore
from plant.fleet import FleetSim, PlantSim
from plant.process import rest_height
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common import so3
from tricopter_common.messages import Command, FlightMode, Kernels, Result, SetpointMask
from tricopter_common.params import GroundContact, sitl_plant, sitl_vehicle

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
FIRST = 30


class _Log:
    def __getattr__(self, name):
        return lambda *_a, **_k: None

    def getChild(self, _name):  # logging's name
        return self


class FleetRig:
    """n vehicles: a FleetSim, one node each behind a FleetExchange, a wall clock the test moves."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.wall = 100.0
        cfg = sitl_plant()
        z0 = rest_height(cfg.contact)
        self.sim = FleetSim(cfg, np.tile(make_state(x=(0.0, 0.0, z0)), (n, 1)), 1000.0)
        self.acts: list[bytes] = []
        self.sent: list[dict[str, list[bytes]]] = []
        self.nodes = []
        for i in range(n):
            sent = {"status": [], "reply": [], "param": []}
            ap = Autopilot(sitl_vehicle(), ParamStore(None), 1000.0, GroundContact().rest_height_m)
            node = AutopilotNode(FIRST + i, ap, Outputs(sent["status"].append, sent["reply"].append,
                                                        sent["param"].append), lambda: self.wall, _Log())
            node.kernels.loaded = Kernels.HOLD | Kernels.FLIGHT
            self.nodes.append(node)
            self.sent.append(sent)
        self.fleet = FleetExchange(FIRST, self.nodes, self.acts.append, _Log())
        self.enc = msg.BatchEncoder(msg.Kind.STATES, FIRST, n)
        self.rid = 0
        self.traj: list[np.ndarray] = []

    def step(self, periods: int = 1, each=None) -> None:
        for _ in range(periods):
            if each is not None:
                each()
            self.enc.rec["y"] = self.sim.Y
            self.enc.rec["u_applied"] = self.sim.U
            self.fleet.on_states([(self.wall, self.enc.pack(self.sim.k, self.sim.t_ns))])
            for node in self.nodes:
                node.tick()
            h, recs, ok = msg.decode_batch(self.acts[-1], msg.Kind.ACTUATORS)
            assert h.seq == self.sim.k and ok.all()
            stopped = recs["state_seq"] != h.seq
            self.sim.step(recs["u"], stopped if stopped.any() else None)
            self.traj.append(self.sim.Y[0].copy())
            self.wall += 0.001

    def command(self, i: int, cmd: Command, *p: float, name: str = "") -> Result:
        self.rid += 1
        pp = np.full(7, np.nan)
        pp[:len(p)] = p
        self.nodes[i].on_command(msg.encode(msg.Kind.COMMAND, {"request_id": self.rid, "command": int(cmd),
                                                               "params": pp, "name": name}, seq=self.rid, t_ns=0,
                                            vehicle=FIRST + i))
        _, r = msg.decode(self.sent[i]["reply"][-1], msg.Kind.REPLY)
        return Result(int(r["result"]))

    def setpoint(self, i: int, x_w, q_wb) -> None:
        b = msg.encode(msg.Kind.SETPOINT, {"x_w": x_w, "q_wb": q_wb, "mask": int(SetpointMask.POSITION |
                                                                                 SetpointMask.ATTITUDE)},
                       seq=0, t_ns=self.sim.t_ns, vehicle=FIRST + i)
        self.nodes[i].on_setpoint(b)


def _raw_setpoint(x_w, q_wb) -> bytes:
    """A setpoint with possibly non-finite fields (encode() writes them as given)."""
    return msg.encode(msg.Kind.SETPOINT, {"x_w": x_w, "q_wb": q_wb, "mask": 3}, seq=0, t_ns=0)


def test_a_fleets_rows_step_bit_for_bit_as_each_vehicle_alone():
    cfg = sitl_plant(wind=True)
    rng = np.random.default_rng(3)
    y0 = [make_state(x=(0.0, 0.0, 0.3 + 0.1 * i), R_wb=so3.rot_x(0.2 * i)) for i in range(3)]
    fleet = FleetSim(cfg, np.array(y0), 1000.0)
    alone = [PlantSim(cfg, y, 1000.0) for y in y0]
    for k in range(300):
        U = rng.normal(scale=2e-4, size=(3, 9))  # small: the VAs are light, larger ones spin them up
        stopped = np.array([False, k % 50 < 10, False])  # vehicle 1's rotors stop now and then
        fleet.step(U, stopped)
        for i, sim in enumerate(alone):
            sim.step_stopped() if stopped[i] else sim.step(U[i])
    assert np.isfinite(fleet.Y).all()
    for i, sim in enumerate(alone):
        assert np.array_equal(fleet.Y[i], sim.y)
        assert np.array_equal(fleet.U[i], sim.u_applied)
    assert not np.array_equal(fleet.Y[0], fleet.Y[1])


def _fly_vehicle0(rig: FleetRig, others=None) -> np.ndarray:
    """Vehicle 0: arm, take off, a rolled setpoint; ``others(rig)`` each period does the rest."""
    rig.step(100, each=lambda: others and others(rig))
    assert rig.command(0, Command.ARM, 0.0) == Result.ACCEPTED
    assert rig.command(0, Command.TAKEOFF, 1.0) == Result.ACCEPTED
    rig.step(3000, each=lambda: others and others(rig))
    assert rig.nodes[0].ap.fm.mode == FlightMode.HOLD
    return np.array(rig.traj)


def test_vehicle0_flies_the_same_bit_for_bit_alone_and_in_a_fleet_whatever_the_others_do():
    alone = _fly_vehicle0(FleetRig(1))
    rig = FleetRig(3)
    said = {}

    def others(r: FleetRig) -> None:
        k = r.sim.k
        if k == 50:  # vehicle 1 flies too, and gets a NaN setpoint in offboard
            assert r.command(1, Command.ARM, 0.0) == Result.ACCEPTED
            assert r.command(1, Command.TAKEOFF, 1.5) == Result.ACCEPTED
        if k == 60:  # vehicle 2: a refused parameter, an arming refused
            said["param"] = r.command(2, Command.PARAM_SET, 1e9, name="POS_KX")
        if k == 1500:
            r.nodes[1].on_setpoint(_raw_setpoint((math.nan, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)))
            said["rejected"] = r.nodes[1].ap.fm.rejected_setpoints
            said["age"] = r.nodes[1].ap.fm.setpoint_age(r.nodes[1].ap.t)  # a refused one is not the last valid

    flown = _fly_vehicle0(rig, others)
    assert said["param"] == Result.DENIED and said["rejected"] == 1 and said["age"] is None
    assert rig.nodes[1].ap.fm.mode == FlightMode.HOLD and rig.sim.Y[1, 2] > 1.3  # vehicle 1 took off
    assert not rig.nodes[2].ap.fm.armed
    assert np.array_equal(flown, alone)


def test_a_failsafe_and_a_refused_state_on_one_vehicle_change_nothing_for_the_others():
    alone = _fly_vehicle0(FleetRig(1))
    rig = FleetRig(3)
    targets = {}

    def others(r: FleetRig) -> None:
        k = r.sim.k
        fm1 = r.nodes[1].ap.fm
        if k == 50:
            r.nodes[1].ap.params.set("COM_OF_LOSS_T", 0.5)
            r.nodes[1].ap.params.set("COM_OBL_RC_ACT", 4)  # land (PX4's value)
            for i in (1, 2):
                assert r.command(i, Command.ARM, 0.0) == Result.ACCEPTED
                assert r.command(i, Command.TAKEOFF, 1.0) == Result.ACCEPTED
        if 1500 <= k < 2300 and k % 50 == 0:  # a setpoint stream at 20 Hz
            r.setpoint(1, (0.0, 0.0, 1.15), (1.0, 0.0, 0.0, 0.0))
        if k == 2300:  # the last one 0.05 s old: offboard is available (within COM_OF_LOSS_T)
            assert r.command(1, Command.SET_MODE, float(FlightMode.OFFBOARD)) == Result.ACCEPTED
        if k == 2350:  # one more setpoint, then it stops: offboard loss
            r.setpoint(1, (0.2, 0.0, 1.15), (1.0, 0.0, 0.0, 0.0))
            targets["at once"] = fm1.ref.target[0].copy()  # taken, not flown yet
        if k == 2351:
            targets["next period"] = fm1.ref.target[0].copy()  # flown from the next period on

    flown = _fly_vehicle0(rig, others)
    assert targets["at once"] == pytest.approx((0.0, 0.0, 1.15)), targets
    assert targets["next period"] == pytest.approx((0.2, 0.0, 1.15)), targets
    texts = [msg.text(msg.decode(b, msg.Kind.STATUS)[1]["text"]) for b in rig.sent[1]["status"]]
    assert any("offboard lost" in t for t in texts), texts[-5:]
    assert rig.nodes[1].ap.fm.mode in (FlightMode.LAND, FlightMode.IDLE)
    assert not rig.nodes[0].ap.failsafes.active and not rig.nodes[2].ap.failsafes.active
    assert rig.nodes[2].ap.fm.mode == FlightMode.HOLD
    assert np.array_equal(flown, alone)
    # a non-finite state of vehicle 2: it gets no command this period (rotors stopped), the others do
    n_acts = len(rig.acts)
    rig.sim.Y[2, 5] = math.nan
    rig.enc.rec["y"] = rig.sim.Y
    rig.fleet.on_states([(rig.wall, rig.enc.pack(rig.sim.k, rig.sim.t_ns))])
    assert len(rig.acts) == n_acts + 1
    _, recs, ok = msg.decode_batch(rig.acts[-1], msg.Kind.ACTUATORS)
    assert list(recs["state_seq"] == rig.sim.k) == [True, True, False] and ok.all()
    assert rig.nodes[2].drops.total == 1 and rig.nodes[0].drops.total == 0
