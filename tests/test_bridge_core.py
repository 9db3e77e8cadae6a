"""The bridge core (gcs_bridge.core.Bridge) without sockets or Zenoh.

A Rig builds the Bridge on real Links whose transmit is captured, with fake clocks; the vehicle
side is driven with the real Zenoh messages (tricopter_common.messages), the client side with
real MAVLink frames that go through Link.receive, as the process does.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import core, ned, signing
from gcs_bridge.core import HELD_MAX, NOT_READY_TEXT, Bridge, BridgeConfig
from gcs_bridge.link import PEER_TIMEOUT_S, Link
from tricopter_common import messages as msg
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import BatteryWarning, Command, FlightMode, Kernels, MissionAction, Result, Severity
from tricopter_common.params import HomePosition

A = mavlink
HOME = HomePosition()
VID = 4
SYSID = VID + 1
GCS_DEST = ("127.0.0.1", 14550)
API_DEST = ("127.0.0.1", 14544)
PARAMS = (("POS_KX", 100.0, False), ("COM_OBL_ACT", 0.0, True), ("SP_POS_MAX", 1000.0, False))
KEY = bytes(range(32))


def bits(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Client:
    """A MAVLink client at one address on one of the rig's links."""

    def __init__(self, rig: Rig, link: str, addr: tuple[str, int], sysid: int = 245, compid: int = 190,
                 key: bytes | None = None) -> None:
        self.rig, self.link, self.addr = rig, rig.link(link), addr
        self.mav = mavlink.MAVLink(None, sysid, compid)
        if key is not None:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
            self.mav.signing.timestamp = signing.timestamp_now()

    def send(self, m) -> None:
        self.send_raw(m.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        for m in self.link.receive(data, self.addr):
            self.rig.bridge.handle(self.link, m, self.addr)

    def heartbeat(self, mav_type: int = A.MAV_TYPE_GCS) -> None:
        self.send(self.mav.heartbeat_encode(mav_type, A.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def command(self, cmd: int, *p: float, target: int = SYSID) -> None:
        self.send(self.mav.command_long_encode(target, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))

    def got(self, mtype: str | None = None) -> list:
        return self.rig.got(self.link.name, self.addr, mtype)

    def acks(self, cmd: int | None = None) -> list:
        return [m for m in self.got("COMMAND_ACK") if cmd is None or m.command == cmd]

    def texts(self) -> list[str]:
        """The STATUSTEXTs, a long one's chunks (id, chunk_seq) joined as a ground station shows it."""
        out, parts = [], {}
        for m in self.got("STATUSTEXT"):
            if not m.id:
                out.append(m.text)
                continue
            parts.setdefault(m.id, []).append(m.text)
            if len(m.text.encode()) < 50:
                out.append("".join(parts.pop(m.id)))
        return out


class Rig:
    def __init__(self, key: bytes | None = None, trusted: tuple[str, ...] = (), save_key=None, mirror=None,
                 flight_log_dir=None) -> None:
        self.wall = Clock(1000.0)
        self.sent: list[tuple[str, tuple[str, int], bytes]] = []
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.links = [Link(name, SYSID, dest, (lambda n: lambda data, addr: self.sent.append((n, addr, data)))(name),
                           clock=self.wall, trusted=name in trusted)
                      for name, dest in (("gcs", GCS_DEST), ("api", API_DEST))]
        self.published: list[tuple[str, bytes]] = []
        self.bridge = Bridge(BridgeConfig(VID, self.links, publish=lambda t, b: self.published.append((t.name, b)),
                                          home=HOME, wall=self.wall, unix=lambda: 1.7e9, signing_key=key,
                                          save_key=save_key, mirror=mirror, flight_log_dir=flight_log_dir))
        self.t_sim = 0.0

    def link(self, name: str) -> Link:
        return next(lk for lk in self.links if lk.name == name)

    # --- what went out ----------------------------------------------------------------------
    def got(self, link: str | None = None, addr=None, mtype: str | None = None) -> list:
        out = []
        for n, a, data in self.sent:
            if (link is None or n == link) and (addr is None or a == addr):
                for m in self.parser.parse_buffer(data) or []:
                    if mtype is None or m.get_type() == mtype:
                        out.append(m)
        return out

    def types(self, link: str, addr) -> list[str]:
        return [m.get_type() for m in self.got(link, addr)]

    def commands(self) -> list[tuple[int, Command, np.ndarray, str]]:
        out = []
        for name, b in self.published:
            if name == "command":
                _, r = msg.decode(b, msg.Kind.COMMAND)
                out.append((int(r["request_id"]), Command(int(r["command"])), r["params"].copy(), msg.text(r["name"])))
        return out

    def topic(self, name: str, kind: msg.Kind) -> list:
        return [msg.decode(b, kind) for n, b in self.published if n == name]

    def clear(self) -> None:
        self.sent.clear()
        self.published.clear()

    # --- the vehicle side -------------------------------------------------------------------
    def status(self, **fields) -> None:
        rec = {"mode": int(FlightMode.IDLE), "kernels": int(Kernels.HOLD | Kernels.FLIGHT),
               "severity": int(Severity.INFO), "x_ref": np.full(3, np.nan), "q_ref": np.full(4, np.nan),
               "mission_seq": -1, "mission_reached": -1, "landed": 1, "margin": np.nan,
               "a_max_w": np.full(6, np.nan)}
        rec.update(fields)
        self.bridge.on_zenoh("status", msg.encode(msg.Kind.STATUS, rec, seq=0, t_ns=0, vehicle=VID))

    def state(self, t_s: float | None = None, x_enu=(0.0, 0.0, 0.15), q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        self.t_sim = self.t_sim if t_s is None else t_s
        y = np.zeros(N_STATE)
        y[STATE.X], y[STATE.Q] = x_enu, q_wxyz
        self.bridge.on_zenoh("telemetry", msg.encode(msg.Kind.STATE, {"y": y}, seq=0,
                                                     t_ns=int(round(self.t_sim * 1e9)), vehicle=VID))

    def params(self, specs=PARAMS, only: int | None = None) -> None:
        for i, (name, value, is_int) in enumerate(specs[:only]):
            self.bridge.on_zenoh("param", msg.encode(msg.Kind.PARAM, {
                "index": i, "count": len(specs), "value": value, "ptype": int(is_int), "name": name},
                seq=0, t_ns=0, vehicle=VID))

    def reply(self, rid: int, result: Result, value: float = math.nan, text: str = "") -> None:
        self.bridge.on_zenoh("reply", msg.encode(msg.Kind.REPLY, {"request_id": rid, "result": int(result),
                                                                  "value": value, "text": text},
                                                 seq=0, t_ns=0, vehicle=VID))

    def run(self, sim_s: float, step_s: float = 0.02) -> None:
        """Advance simulated and wall time together, with a state every step, ticking."""
        for _ in range(int(round(sim_s / step_s))):
            self.t_sim += step_s
            self.wall.t += step_s
            self.state()
            self.bridge.tick()

    def make_ready(self) -> None:
        self.status()
        self.state(0.0)
        self.params()
        self.bridge.tick()
        assert self.bridge.ready


@pytest.fixture
def rig() -> Rig:
    return Rig()


@pytest.fixture
def ready(rig) -> Rig:
    rig.make_ready()
    return rig


# --- ready means ready ---------------------------------------------------------------------
def test_no_heartbeat_until_status_with_kernels_state_and_all_parameters():
    mirrored = []
    r = Rig(mirror=mirrored.append)
    qgc = Client(r, "gcs", ("127.0.0.1", 40001))
    qgc.heartbeat()
    steps = [lambda: r.status(kernels=0), lambda: r.state(0.0), lambda: r.params(only=2),
             lambda: r.status(kernels=int(Kernels.FLIGHT)), lambda: r.params(),
             lambda: r.status(state_age_s=1.5)]  # the autopilot has no plant state (yet)
    for step in steps:  # each still leaves something missing
        step()
        for i in range(50):
            r.wall.t += 0.05
            r.bridge.tick()
            if i % 20 == 0:
                qgc.heartbeat()  # 1 Hz, as a GCS does (a peer it stays)
        assert not r.bridge.ready and r.sent == [] and mirrored == []
    r.status(kernels=int(Kernels.HOLD))  # HOLD is what is needed to arm
    r.bridge.tick()
    assert r.bridge.ready
    for link, dest in (("gcs", GCS_DEST), ("api", API_DEST)):
        assert r.types(link, dest)[0] == "HEARTBEAT"
    assert r.types("gcs", qgc.addr)[0] == "HEARTBEAT"  # the GCS that spoke first is a peer
    hb = r.got("gcs", GCS_DEST, "HEARTBEAT")[0]
    assert hb.system_status == A.MAV_STATE_STANDBY and hb.get_srcSystem() == SYSID
    assert len(mirrored) == 1 and mirrored[0].get_type() == "HEARTBEAT"
    # the parameter list was asked for, once a second of wall clock at most
    asks = [c for c in r.commands() if c[1] == Command.PARAM_LIST]
    assert 1 <= len(asks) <= 1 + len(steps) * 50 * 0.05 / core.PARAM_LIST_RETRY_S


def test_requests_before_ready_are_held_and_answered_in_full(rig):
    c = Client(rig, "api", ("127.0.0.1", 40100))  # MAVSDK udpout: it speaks first
    c.heartbeat()
    c.send(c.mav.param_request_list_encode(SYSID, 1))
    c.send(c.mav.mission_request_list_encode(SYSID, 1, 0))
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_HOME_POSITION)
    c.send(c.mav.ping_encode(42, 7, 0, 0))
    rig.status()
    rig.state(0.0)
    rig.bridge.tick()
    assert rig.sent == [] and len(rig.bridge.held) == 5
    rig.params()
    rig.bridge.tick()
    types = rig.types("api", c.addr)
    assert types[0] == "HEARTBEAT"
    pv = c.got("PARAM_VALUE")
    assert [m.param_id for m in pv] == [p[0] for p in PARAMS] and {m.param_count for m in pv} == {len(PARAMS)}
    assert c.got("MISSION_COUNT")[0].count == 0
    assert c.got("AUTOPILOT_VERSION") and c.got("HOME_POSITION")
    assert [a.result for a in c.acks(A.MAV_CMD_REQUEST_MESSAGE)] == [A.MAV_RESULT_ACCEPTED] * 2
    assert (c.got("PING")[0].seq, c.got("PING")[0].time_usec) == (7, 42)
    # answers went to the requester only, not to the link's destination
    assert not rig.got("api", API_DEST, "PARAM_VALUE") and not rig.got("api", API_DEST, "AUTOPILOT_VERSION")
    assert not rig.bridge.held


def test_held_requests_that_would_act_are_refused_not_run():
    stored = []
    rig = Rig(trusted=("api",), save_key=stored.append)
    c = Client(rig, "api", ("127.0.0.1", 40100))
    c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c.send(c.mav.param_set_encode(SYSID, 1, b"POS_KX", 90.0, A.MAV_PARAM_TYPE_REAL32))
    c.send(c.mav.mission_count_encode(SYSID, 1, 3, 0))
    c.send(c.mav.mission_set_current_encode(SYSID, 1, 1))
    c.send(c.mav.setup_signing_encode(SYSID, 1, list(KEY), 0))
    rig.make_ready()
    assert [cmd for _, cmd, _, _ in rig.commands() if cmd != Command.PARAM_LIST] == []  # nothing ran
    assert [a.result for a in c.acks()] == [A.MAV_RESULT_TEMPORARILY_REJECTED]
    assert c.got("PARAM_VALUE")[0].param_value == 100.0  # the value in force
    assert c.got("MISSION_ACK")[0].type == A.MAV_MISSION_DENIED
    assert c.got("MISSION_CURRENT")
    assert c.texts().count(NOT_READY_TEXT) == 5 and stored == []
    assert not any(d[2] & A.MAVLINK_IFLAG_SIGNED for _, _, d in rig.sent)  # the key was not changed
    # once ready, the same requests run
    rig.clear()
    c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert rig.commands()[0][1] == Command.ARM


def test_the_held_queue_is_bounded_and_early_setpoints_are_dropped(rig):
    c = Client(rig, "api", ("127.0.0.1", 40100))
    for i in range(HELD_MAX + 10):
        c.send(c.mav.ping_encode(i, i, 0, 0))
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                      0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    assert rig.bridge.counters["held_dropped"] == 10 and rig.bridge.counters["not_ready"] == 1
    rig.make_ready()
    assert [m.seq for m in c.got("PING")] == list(range(HELD_MAX))
    assert not any(name == "setpoint" for name, _ in rig.published)
    assert rig.bridge.link_status()["errors_comm"] >= 11


def test_status_texts_take_the_severity_field_and_wait_for_ready(rig):
    rig.status(text="flight kernels loading", severity=int(Severity.NOTICE))
    assert rig.sent == []
    rig.make_ready()
    first = rig.got("gcs", GCS_DEST)
    assert first[0].get_type() == "HEARTBEAT"
    assert [(m.severity, m.text) for m in first if m.get_type() == "STATUSTEXT"] == \
        [(A.MAV_SEVERITY_NOTICE, "flight kernels loading")]
    rig.clear()
    for text, sev in (("GCS link lost: return", Severity.CRITICAL), ("armed", Severity.INFO),
                      ("takeoff refused: not armed", Severity.WARNING)):
        rig.status(text=text, severity=int(sev))
        got = [(m.severity, m.text) for m in rig.got("api", API_DEST, "STATUSTEXT")]
        assert got[-1] == (int(sev), text)  # MAV_SEVERITY has the same values
    rig.status(text="odd", severity=99)  # out of range: said as a warning, and counted
    assert rig.got("api", API_DEST, "STATUSTEXT")[-1].severity == A.MAV_SEVERITY_WARNING
    assert rig.bridge.drops.counts == {"status:bad_severity": 1}


# --- commands ------------------------------------------------------------------------------
def test_a_forwarded_command_is_acked_to_the_requester(ready):
    api = Client(ready, "api", ("127.0.0.1", 40100))
    other = Client(ready, "api", ("127.0.0.1", 40101))
    other.heartbeat()
    api.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.ARM and p[0] == 1.0 and np.isnan(p[1:]).all()
    assert api.acks() == []
    ready.reply(rid, Result.ACCEPTED)
    ack = api.acks()[0]
    assert (ack.result, ack.target_system, ack.target_component) == (A.MAV_RESULT_ACCEPTED, 245, 190)
    assert other.acks() == [] and not ready.got("api", API_DEST, "COMMAND_ACK")
    # refused: DENIED, with the reason
    api.command(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 2.0)
    ready.reply(ready.commands()[-1][0], Result.TEMPORARILY_REJECTED, text="takeoff refused: not armed")
    assert api.acks()[-1].result == A.MAV_RESULT_TEMPORARILY_REJECTED
    assert api.texts()[-1] == "takeoff refused: not armed"
    # the autopilot does not answer: FAILED after 3 s of wall clock
    api.command(A.MAV_CMD_NAV_LAND)
    ready.wall.t += core.PENDING_TIMEOUT_S - 0.1
    ready.bridge.tick()
    assert api.acks()[-1].command != A.MAV_CMD_NAV_LAND
    ready.wall.t += 0.2
    ready.bridge.tick()
    assert (api.acks()[-1].command, api.acks()[-1].result) == (A.MAV_CMD_NAV_LAND, A.MAV_RESULT_FAILED)
    assert api.texts()[-1] == "autopilot did not answer"
    # a reply nobody waits for (late, or another client's) changes nothing
    n = len(ready.sent)
    ready.reply(rid, Result.ACCEPTED)
    ready.reply(123456, Result.DENIED)
    assert len(ready.sent) == n


def test_immediate_acks_wrong_target_and_unsupported(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=99)
    c.send(c.mav.command_long_encode(SYSID, 42, A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert c.acks() == [] and ready.bridge.counters["wrong_target"] == 2
    c.command(31999)
    c.command(A.MAV_CMD_DO_SET_MODE, 1, 1, 0)
    c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
    assert [a.result for a in c.acks()] == [A.MAV_RESULT_UNSUPPORTED, A.MAV_RESULT_DENIED, A.MAV_RESULT_DENIED]
    assert "mode 1.0 not supported" in c.texts()
    assert [cmd for _, cmd, _, _ in ready.commands()] == []
    # COMMAND_INT too (target 0 = broadcast is ours)
    c.send(c.mav.command_int_encode(0, 0, 0, A.MAV_CMD_DO_SET_STANDARD_MODE, 0, 0, 5, 0, 0, 0, 0, 0, 0))
    assert ready.commands()[-1][1] == Command.SET_MODE and ready.commands()[-1][2][0] == float(FlightMode.RETURN)


def test_in_progress_is_forwarded_and_keeps_the_request_alive(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    c.command(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 2.0)
    rid = ready.commands()[-1][0]
    ready.reply(rid, Result.IN_PROGRESS, 40.0, "flight kernels loading (first start only)")
    ready.wall.t += 2.5
    ready.bridge.tick()
    ready.reply(rid, Result.IN_PROGRESS, math.nan, "flight kernels loading (first start only)")
    ready.wall.t += 2.9  # 5.4 s after the command, 2.9 s after the last progress: still pending
    ready.bridge.tick()
    ready.reply(rid, Result.ACCEPTED)
    acks = c.acks(A.MAV_CMD_NAV_TAKEOFF)
    assert [(a.result, a.progress) for a in acks] == [(A.MAV_RESULT_IN_PROGRESS, 40), (A.MAV_RESULT_IN_PROGRESS, 255),
                                                      (A.MAV_RESULT_ACCEPTED, 0)]
    assert c.texts() == ["flight kernels loading (first start only)"]  # the reason, once
    # progress, then silence: FAILED 3 s after the last progress
    c.command(A.MAV_CMD_NAV_LAND)
    rid = ready.commands()[-1][0]
    ready.wall.t += 2.0
    ready.reply(rid, Result.IN_PROGRESS, 150.0)  # out of range: unknown
    ready.wall.t += core.PENDING_TIMEOUT_S + 0.1
    ready.bridge.tick()
    assert [(a.result, a.progress) for a in c.acks(A.MAV_CMD_NAV_LAND)] == [(A.MAV_RESULT_IN_PROGRESS, 255),
                                                                            (A.MAV_RESULT_FAILED, 0)]


# --- parameters ----------------------------------------------------------------------------
def test_parameter_list_and_reads(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    c.send(c.mav.param_request_list_encode(SYSID, 1))
    pv = c.got("PARAM_VALUE")
    assert [(m.param_id, m.param_index, m.param_count) for m in pv] == [(n, i, 3) for i, (n, _, _) in enumerate(PARAMS)]
    assert pv[1].param_type == A.MAV_PARAM_TYPE_INT32 and pv[1].param_value == bits(0)
    assert pv[0].param_type == A.MAV_PARAM_TYPE_REAL32 and pv[0].param_value == 100.0
    ready.clear()
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"SP_POS_MAX", -1))
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"", 1))
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"NO_SUCH", -1))
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"", 7))
    assert [m.param_id for m in c.got("PARAM_VALUE")] == ["SP_POS_MAX", "COM_OBL_ACT"]
    assert c.texts() == ["unknown parameter NO_SUCH", "unknown parameter index 7"]
    assert not ready.got("gcs", GCS_DEST, "PARAM_VALUE")  # a read is answered to the reader


def test_parameter_sets_real_int_refused_and_non_finite(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    c.send(c.mav.param_set_encode(SYSID, 1, b"POS_KX", 90.0, A.MAV_PARAM_TYPE_REAL32))
    rid, cmd, p, name = ready.commands()[-1]
    assert (cmd, name, p[0]) == (Command.PARAM_SET, "POS_KX", 90.0)
    ready.reply(rid, Result.ACCEPTED, 90.0, "POS_KX")
    # the parameter protocol: the new value to every client (the destination too), also the setter
    for who in (c.addr, API_DEST):
        assert ready.got("api", who, "PARAM_VALUE")[-1].param_value == 90.0
    assert ready.got("gcs", GCS_DEST, "PARAM_VALUE")[-1].param_value == 90.0
    # an INT32 byte-wise, and the same integer as a REAL32 (MAVProxy's C cast)
    c.send(c.mav.param_set_encode(SYSID, 1, b"COM_OBL_ACT", bits(2), A.MAV_PARAM_TYPE_INT32))
    c.send(c.mav.param_set_encode(SYSID, 1, b"COM_OBL_ACT", 1.0, A.MAV_PARAM_TYPE_REAL32))
    assert [r[2][0] for r in ready.commands()[-2:]] == [2.0, 1.0]
    ready.reply(ready.commands()[-1][0], Result.ACCEPTED, 1.0)
    assert c.got("PARAM_VALUE")[-1].param_value == bits(1)
    # out of range: the autopilot refuses, the unchanged value is echoed with the reason
    c.send(c.mav.param_set_encode(SYSID, 1, b"POS_KX", 1e9, A.MAV_PARAM_TYPE_REAL32))
    ready.reply(ready.commands()[-1][0], Result.DENIED, 90.0, "POS_KX 1e+09 outside 0.1 .. 1000")
    assert c.got("PARAM_VALUE")[-1].param_value == 90.0
    assert c.texts()[-1] == "param POS_KX: POS_KX 1e+09 outside 0.1 .. 1000"
    # non-finite: refused here, counted, the value in force echoed; unknown: said so
    n = len(ready.commands())
    for v in (math.nan, math.inf):
        c.send(c.mav.param_set_encode(SYSID, 1, b"POS_KX", v, A.MAV_PARAM_TYPE_REAL32))
    c.send(c.mav.param_set_encode(SYSID, 1, b"NOPE", 1.0, A.MAV_PARAM_TYPE_REAL32))
    assert len(ready.commands()) == n and ready.bridge.counters["non_finite"] == 2
    assert [m.param_value for m in c.got("PARAM_VALUE")[-2:]] == [90.0, 90.0]
    assert c.texts()[-3:] == ["param POS_KX: not finite"] * 2 + ["unknown parameter NOPE"]
    # the autopilot does not answer: the value in force, and why
    c.send(c.mav.param_set_encode(SYSID, 1, b"POS_KX", 80.0, A.MAV_PARAM_TYPE_REAL32))
    ready.wall.t += core.PENDING_TIMEOUT_S + 0.1
    ready.bridge.tick()
    assert c.got("PARAM_VALUE")[-1].param_value == 90.0 and c.texts()[-1] == "param POS_KX: autopilot did not answer"


# --- streams -------------------------------------------------------------------------------
def count(rig: Rig, link: str, addr, mtype: str) -> int:
    return len(rig.got(link, addr, mtype))


def test_streams_at_their_registry_rates_on_simulated_time(ready):
    ready.clear()
    ready.run(10.0)
    for name, n in (("HEARTBEAT", 10), ("ATTITUDE", 200), ("LOCAL_POSITION_NED", 200), ("GLOBAL_POSITION_INT", 100),
                    ("GPS_RAW_INT", 50), ("VFR_HUD", 40), ("EXTENDED_SYS_STATE", 20), ("HOME_POSITION", 5),
                    ("SYS_STATUS", 10), ("AVAILABLE_MODES_MONITOR", 2), ("SYSTEM_TIME", 10)):
        for link, dest in (("gcs", GCS_DEST), ("api", API_DEST)):
            assert abs(count(ready, link, dest, name) - n) <= 1, (name, link, count(ready, link, dest, name))
    att = ready.got("api", API_DEST, "ATTITUDE")
    assert att[-1].time_boot_ms == pytest.approx(10000, abs=20)  # simulated time


def test_heartbeat_at_least_once_per_wall_second_when_the_simulation_is_slow(ready):
    ready.clear()
    for _ in range(500):  # 10 s of wall time at 0.3x real time: 3 s of simulated time
        ready.t_sim += 0.006
        ready.wall.t += 0.02
        ready.state()
        ready.bridge.tick()
    assert len(ready.got("gcs", GCS_DEST, "HEARTBEAT")) in (9, 10)  # the wall-clock floor: once per wall second
    assert len(ready.got("gcs", GCS_DEST, "SYS_STATUS")) in (2, 3)  # the other streams: simulated time
    ready.clear()
    for _ in range(100):  # 2 s of wall time at 5x real time: 10 s of simulated time
        ready.t_sim += 0.1
        ready.wall.t += 0.02
        ready.state()
        ready.bridge.tick()
    assert len(ready.got("gcs", GCS_DEST, "HEARTBEAT")) in (9, 10, 11)  # 1 Hz of simulated time, no extra ones


def test_set_message_interval_and_request_data_stream_per_link(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_ATTITUDE, 500_000)
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_VFR_HUD, -1)
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_GPS_RAW_INT, 1000)  # 1 kHz: at most 50 Hz
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 1e6)
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1e6)
    assert [a.result for a in c.acks()] == [A.MAV_RESULT_ACCEPTED] * 3 + [A.MAV_RESULT_DENIED] * 2
    ready.clear()
    ready.run(4.0, step_s=0.01)
    for addr in (c.addr, API_DEST):  # one link: every peer of it
        assert abs(count(ready, "api", addr, "ATTITUDE") - 8) <= 1
        assert count(ready, "api", addr, "VFR_HUD") == 0
        assert abs(count(ready, "api", addr, "GPS_RAW_INT") - 200) <= 2
    assert abs(count(ready, "gcs", GCS_DEST, "ATTITUDE") - 80) <= 1  # the other link: unchanged
    c.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_ATTITUDE, 0)  # the default again
    c.send(c.mav.request_data_stream_encode(SYSID, 1, A.MAV_DATA_STREAM_EXTRA2, 8, 1))  # VFR_HUD at 8 Hz
    c.send(c.mav.request_data_stream_encode(SYSID, 1, A.MAV_DATA_STREAM_POSITION, 0, 0))  # stop
    ready.clear()
    ready.run(2.0, step_s=0.01)
    assert abs(count(ready, "api", API_DEST, "ATTITUDE") - 40) <= 1
    assert abs(count(ready, "api", API_DEST, "VFR_HUD") - 16) <= 1
    assert count(ready, "api", API_DEST, "LOCAL_POSITION_NED") == count(ready, "api", API_DEST,
                                                                        "GLOBAL_POSITION_INT") == 0
    assert abs(count(ready, "gcs", GCS_DEST, "LOCAL_POSITION_NED") - 40) <= 1


def test_no_client_can_change_the_heartbeat_rate_for_the_others(ready):
    """PX4's MavlinkReceiver::set_message_interval refuses HEARTBEAT: a second client on the GCS link that
    asks it off (-1), to the default (0) or to 10 Hz, or stops every stream with REQUEST_DATA_STREAM,
    leaves the first client's HEARTBEAT at 1 Hz; each refusal is FAILED with a STATUSTEXT that says why."""
    other = Client(ready, "gcs", ("127.0.0.1", 40222))
    other.heartbeat()
    for interval_us in (-1, 0, 100_000):
        other.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, A.MAVLINK_MSG_ID_HEARTBEAT, interval_us)
    other.send(other.mav.request_data_stream_encode(SYSID, 1, A.MAV_DATA_STREAM_ALL, 0, 0))
    other.send(other.mav.request_data_stream_encode(SYSID, 1, A.MAV_DATA_STREAM_ALL, 50, 1))
    acks = other.acks(A.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert [a.result for a in acks] == [A.MAV_RESULT_FAILED] * 3
    assert sum("HEARTBEAT interval is fixed" in t for t in other.texts()) >= 1
    ready.clear()
    ready.run(10.0)
    for addr in (GCS_DEST, other.addr):
        assert abs(count(ready, "gcs", addr, "HEARTBEAT") - 10) <= 1, addr
    assert abs(count(ready, "api", API_DEST, "HEARTBEAT") - 10) <= 1


def test_request_message_protocol_version_and_available_modes(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    c.command(A.MAV_CMD_REQUEST_MESSAGE, 300)
    raw = [d for n, a, d in ready.sent if a == c.addr and d[7:10] == bytes([300 & 0xFF, 300 >> 8, 0])]
    assert len(raw) == 1 and struct.unpack("<H", raw[0][10:12])[0] == 200
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AVAILABLE_MODES, 3)
    assert [m.mode_index for m in c.got("AVAILABLE_MODES")] == list(range(1, 12)) + [3]  # 11 modes, then one
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_MISSION_CURRENT)
    assert c.got("MISSION_CURRENT")[0].total == 0xFFFF  # no mission
    assert [a.result for a in c.acks()] == [A.MAV_RESULT_ACCEPTED] * 4


def test_on_change_messages_go_to_every_peer(ready):
    qgc = Client(ready, "gcs", ("127.0.0.1", 40001))
    qgc.heartbeat()
    ready.clear()
    ready.status(mode=int(FlightMode.TAKEOFF), landed=3, armed=1)
    for link, addr in (("gcs", GCS_DEST), ("gcs", qgc.addr), ("api", API_DEST)):
        assert ready.types(link, addr) == ["EXTENDED_SYS_STATE", "CURRENT_MODE", "HEARTBEAT"]
    hb = ready.got("gcs", qgc.addr, "HEARTBEAT")[0]
    assert hb.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == A.MAV_STATE_ACTIVE


# --- peers, as the core uses them ------------------------------------------------------------
def test_streams_reach_every_verified_peer_once_and_unverified_senders_never(ready):
    qgc = Client(ready, "gcs", ("127.0.0.1", 40001))
    script = Client(ready, "gcs", ("127.0.0.1", 40002), sysid=246)
    dest_client = Client(ready, "gcs", GCS_DEST, sysid=255)  # a GCS listening on the destination, talking too
    noise = Client(ready, "gcs", ("127.0.0.1", 40003))
    for c in (qgc, script, dest_client):
        c.heartbeat()
    good = noise.mav.heartbeat_encode(A.MAV_TYPE_GCS, 0, 0, 0, 0).pack(noise.mav)
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x55
    unknown = bytearray(good)
    unknown[7:10] = (40000).to_bytes(3, "little")
    for data in (bytes(bad_crc), bytes(unknown), b"\xfd\x09garbage", good[:7]):
        noise.send_raw(data)
    ready.clear()
    ready.run(3.0)
    for c in (qgc, script, dest_client):
        assert abs(len(c.got("HEARTBEAT")) - 3) <= 1
        t = [m.time_boot_ms for m in c.got("ATTITUDE")]
        assert len(t) >= 55 and len(set(t)) == len(t)  # each once
    assert ready.got("gcs", noise.addr) == []
    assert ready.bridge.link_status()["peers"] == 3
    # a reply goes to the one that asked
    script.send(script.mav.ping_encode(5, 9, 0, 0))
    assert len(script.got("PING")) == 1 and not qgc.got("PING") and not dest_client.got("PING")
    # silence: a peer expires on the wall clock (simulated time can run at any speed)
    ready.clear()
    qgc.heartbeat()
    ready.wall.t += PEER_TIMEOUT_S + 0.5
    qgc.heartbeat()
    ready.run(1.0)
    assert qgc.got("HEARTBEAT") and not script.got("HEARTBEAT")
    assert dest_client.got("HEARTBEAT")  # the destination never expires


def test_signing_on_an_unsigned_sender_never_becomes_a_peer():
    r = Rig(key=KEY)
    r.make_ready()
    stranger = Client(r, "gcs", ("127.0.0.1", 40009))
    signed = Client(r, "gcs", ("127.0.0.1", 40010), key=KEY)
    stranger.heartbeat()
    stranger.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    signed.heartbeat()
    r.run(2.0)
    assert r.got("gcs", stranger.addr) == []
    assert signed.got("HEARTBEAT") and r.bridge.gcs_hb_t is not None
    assert r.link("gcs").rx_unsigned == 2


# --- the link status (the autopilot's data-link failsafe reads it) --------------------------------
def link_statuses(rig: Rig) -> list[tuple[int, dict]]:
    out = []
    for h, rec in rig.topic("link", msg.Kind.LINK_STATUS):
        out.append((h.t_ns, {n: rec[n].item() for n in ("ready", "gcs_heard", "gcs_hb_age_s", "peers",
                                                         "peers_dropped", "errors_comm")}))
    return out


def test_link_status_every_tenth_of_a_simulated_second_with_the_gcs_heartbeat_age(rig):
    rig.status()
    rig.state(0.0)
    rig.bridge.tick()
    first = link_statuses(rig)
    assert first and first[0][1]["ready"] == 0 and first[0][1]["gcs_heard"] == 0
    assert math.isinf(first[0][1]["gcs_hb_age_s"])
    rig.params()
    rig.bridge.tick()
    qgc = Client(rig, "gcs", ("127.0.0.1", 40001))
    api = Client(rig, "api", ("127.0.0.1", 40100))
    api.heartbeat(A.MAV_TYPE_QUADROTOR)  # not a GCS: does not count
    rig.run(1.0)
    assert link_statuses(rig)[-1][1]["gcs_heard"] == 0
    qgc.heartbeat()  # at t = 1.0
    bad = bytearray(qgc.mav.heartbeat_encode(A.MAV_TYPE_GCS, 0, 0, 0, 0).pack(qgc.mav))
    bad[-1] ^= 1
    rig.published.clear()
    rig.run(2.0)
    qgc.send_raw(bytes(bad))  # a corrupted GCS heartbeat at t = 3.0 does not count
    rig.run(0.5)
    ls = link_statuses(rig)
    assert abs(len(ls) - 25) <= 1
    t_ns = [t for t, _ in ls]
    assert np.diff(t_ns) == pytest.approx(1e8, abs=2e7)  # 0.1 s of simulated time
    t, last = ls[-1]
    assert last["ready"] == 1 and last["gcs_heard"] == 1
    assert last["gcs_hb_age_s"] == pytest.approx(t * 1e-9 - 1.0, abs=1e-6)
    assert last["peers"] == 2 and last["peers_dropped"] == 0
    assert last["errors_comm"] == rig.bridge.errors_comm() >= 1


def test_link_status_goes_on_when_the_simulation_stalls_and_after_a_plant_restart(ready):
    ready.run(5.0)
    ready.published.clear()
    ready.clear()
    for _ in range(100):  # no plant for 5 s of wall clock: the clock falls back to wall time
        ready.wall.t += 0.05
        ready.bridge.tick()
    ls = link_statuses(ready)
    assert 35 <= len(ls) <= 41  # none in the first second, then 10 Hz of wall time
    assert ready.got("api", API_DEST, "HEARTBEAT")  # still heart-beating, to report the failure
    ready.published.clear()
    ready.clear()
    ready.t_sim = 0.0  # the plant restarts from 0: schedules start afresh
    ready.run(2.0)
    assert abs(len(link_statuses(ready)) - 20) <= 1
    assert abs(count(ready, "api", API_DEST, "ATTITUDE") - 40) <= 1
    assert abs(count(ready, "api", API_DEST, "HEARTBEAT") - 2) <= 1


# --- setpoints (gcs_bridge/setpoints.py) -------------------------------------------------------
def setpoints(rig: Rig) -> list:
    return [rec for _, rec in rig.topic("setpoint", msg.Kind.SETPOINT)]


def test_position_and_attitude_setpoints_each_become_one_setpoint_by_themselves(ready):
    """No pairing in the bridge (the autopilot pairs them): a position target is a translation
    record, an attitude target a rotation record (tests/test_bridge_setpoints.py: every rule)."""
    c = Client(ready, "api", ("127.0.0.1", 40100))
    yaw_ned = math.radians(30.0)
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000,
                                                      1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, yaw_ned, 0))
    sp = setpoints(ready)[-1]
    assert sp["mask"] == msg.SetpointMask.POSITION | msg.SetpointMask.YAW
    assert sp["x_w"] == pytest.approx(ned.ned_to_enu([1.0, 2.0, -3.0]))
    assert sp["yaw_rad"] == pytest.approx(math.radians(60.0))  # ENU: from east, counter-clockwise
    assert list(sp["q_wb"]) == [1.0, 0.0, 0.0, 0.0]
    q_ned = ned.quat_enu_flu_to_ned_frd(np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]))
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 0b0000_0111, list(q_ned), 0, 0, 0, 0.5))
    sp = setpoints(ready)[-1]
    assert sp["mask"] == msg.SetpointMask.ATTITUDE | msg.SetpointMask.THRUST
    assert np.abs(np.dot(sp["q_wb"], ned.quat_ned_frd_to_enu_flu(q_ned))) == pytest.approx(1.0)
    assert list(sp["x_w"]) == [0.0, 0.0, 0.0] and list(sp["f_b"]) == [0.0, 0.0, 0.5]  # no position kept
    # bad input: refused with a reason, counted, nothing published
    n = len(setpoints(ready))
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, A.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                      math.nan, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 0b0000_0111, [0.5, 0.0, 0.0, 0.0], 0, 0, 0, 0.5))
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, A.MAV_FRAME_GLOBAL, 0b0000_1111_1111_1000,
                                                      1, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    assert len(setpoints(ready)) == n
    assert c.texts() == ["setpoint rejected: pos not finite", "attitude setpoint rejected: bad quaternion",
                         "setpoint rejected: frame 0 unsupported"]
    counted = {k: v for k, v in ready.bridge.counters.items() if k.startswith("setpoint_")}
    assert counted == {"setpoint_non_finite": 1, "setpoint_quaternion": 1, "setpoint_unsupported_frame": 1}


# --- missions, FTP, signing, PING / TIMESYNC --------------------------------------------------
def test_mission_upload_is_wired_to_the_autopilot_and_answered_to_the_uploader(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    c.send(c.mav.mission_count_encode(SYSID, 1, 1, 0))
    assert c.got("MISSION_REQUEST_INT")[-1].seq == 0
    ready.wall.t += 0.6  # no item within 0.5 s (wall clock): asked again
    ready.bridge.tick()
    assert len(c.got("MISSION_REQUEST_INT")) == 2
    c.send(c.mav.mission_item_int_encode(SYSID, 1, 0, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, A.MAV_CMD_NAV_TAKEOFF,
                                         0, 1, 0, 0, 0, math.nan, 0, 0, 2.0))
    items = [rec for _, rec in ready.topic("mission", msg.Kind.MISSION_ITEM)]
    assert len(items) == 1 and items[0]["x_w"][2] == pytest.approx(2.0)
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.MISSION_SET and p[1] == 1.0 and p[0] == items[0]["mission_id"]
    assert not c.got("MISSION_ACK")  # only once the autopilot holds it
    ready.reply(rid, Result.ACCEPTED)
    assert c.got("MISSION_ACK")[-1].type == A.MAV_MISSION_ACCEPTED
    assert not ready.got("gcs", GCS_DEST, "MISSION_ACK")
    c.send(c.mav.mission_request_list_encode(SYSID, 1, 0))
    assert c.got("MISSION_COUNT")[-1].count == 1


def _upload(ready: Rig, c: Client, n: int) -> None:
    c.send(c.mav.mission_count_encode(SYSID, 1, n, 0))
    for seq in range(n):
        c.send(c.mav.mission_item_int_encode(SYSID, 1, seq, A.MAV_FRAME_LOCAL_ENU, A.MAV_CMD_NAV_WAYPOINT,
                                             0, 1, 0, 0, 0, math.nan, seq, 0, 2.0))
    ready.reply(ready.commands()[-1][0], Result.ACCEPTED)
    assert c.got("MISSION_ACK")[-1].type == A.MAV_MISSION_ACCEPTED


def _current_in_download(c: Client) -> list[int]:
    c.send(c.mav.mission_request_list_encode(SYSID, 1, 0))
    out = []
    for seq in range(c.got("MISSION_COUNT")[-1].count):
        c.send(c.mav.mission_request_int_encode(SYSID, 1, seq, 0))
        out.append(c.got("MISSION_ITEM_INT")[-1].current)
    c.send(c.mav.mission_ack_encode(SYSID, 1, A.MAV_MISSION_ACCEPTED, 0))
    return out


@pytest.mark.parametrize("how", ["message", "command"])
def test_a_download_right_after_an_accepted_set_current_marks_the_new_item(ready, how):
    """Before the vehicle's next status says so (a race the process test met under load)."""
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    _upload(ready, c, 4)
    if how == "message":
        c.send(c.mav.mission_set_current_encode(SYSID, 1, 2))
    else:
        c.command(A.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.MISSION_CURRENT and p[0] == 2.0
    ready.reply(rid, Result.ACCEPTED)
    assert c.got("MISSION_CURRENT")[-1].seq == 2
    assert _current_in_download(c) == [0, 0, 1, 0]
    c.send(c.mav.mission_set_current_encode(SYSID, 1, 9))  # refused: what is current stays
    ready.reply(ready.commands()[-1][0], Result.DENIED, text="item 9 outside 0..3")
    assert _current_in_download(c) == [0, 0, 1, 0]


def test_a_second_client_with_the_same_ids_cannot_take_over_an_upload(ready):
    a = Client(ready, "api", ("127.0.0.1", 40100))
    b = Client(ready, "gcs", ("127.0.0.1", 40001))  # also 245/190, as two MAVSDK instances are
    a.send(a.mav.mission_count_encode(SYSID, 1, 2, 0))
    b.send(b.mav.mission_count_encode(SYSID, 1, 1, 0))
    assert b.got("MISSION_ACK")[-1].type == A.MAV_MISSION_DENIED and not b.got("MISSION_REQUEST_INT")
    a.send(a.mav.mission_count_encode(SYSID, 1, 2, 0))  # the uploader's own repeat restarts it
    assert [m.seq for m in a.got("MISSION_REQUEST_INT")] == [0, 0] and not a.got("MISSION_ACK")


def test_ftp_is_naked_at_once(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    req = struct.pack("<HBBBBBBI", 7, 3, 5, 0, 0, 0, 0, 0) + b"@PARAM/param.pck"
    c.send(c.mav.file_transfer_protocol_encode(0, SYSID, 1, list(req.ljust(251, b"\0"))))
    nak = bytes(c.got("FILE_TRANSFER_PROTOCOL")[0].payload)
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", nak)
    assert (seq, session, opcode, size, req_opcode, nak[12]) == (8, 3, core.FTP_OP_NAK, 1, 5,
                                                                  core.FTP_ERR_UNKNOWN_COMMAND)
    ack_reply = struct.pack("<HBBBBBBI", 8, 3, core.FTP_OP_ACK, 0, 0, 0, 0, 0)  # a reply, not a request
    c.send(c.mav.file_transfer_protocol_encode(0, SYSID, 1, list(ack_reply.ljust(251, b"\0"))))
    assert len(c.got("FILE_TRANSFER_PROTOCOL")) == 1


def test_ping_and_timesync_answer_the_sender(ready):
    c = Client(ready, "api", ("127.0.0.1", 40100))
    c.send(c.mav.ping_encode(1, 2, 0, 0))
    c.send(c.mav.ping_encode(1, 3, SYSID, 1))  # an answer to someone's ping: not answered
    c.send(c.mav.timesync_encode(0, 123))
    c.send(c.mav.timesync_encode(5, 123))  # an answer
    assert [m.seq for m in c.got("PING")] == [2]
    ts = c.got("TIMESYNC")
    assert len(ts) == 1 and ts[0].ts1 == 123 and ts[0].tc1 == int(ready.bridge.now() * 1e9)


def test_setup_signing_only_on_a_trusted_link_and_only_once_stored():
    stored = []
    r = Rig(trusted=("api",), save_key=stored.append)
    r.make_ready()
    g = Client(r, "gcs", ("127.0.0.1", 40001))
    g.send(g.mav.setup_signing_encode(SYSID, 1, list(KEY), 0))
    assert g.texts() == ["SETUP_SIGNING refused: link not trusted"]
    assert r.bridge.counters["setup_signing_refused"] == 1 and stored == []
    a = Client(r, "api", ("127.0.0.1", 40100))
    a.send(a.mav.setup_signing_encode(SYSID, 1, list(KEY), 0))
    assert stored == [KEY]
    r.clear()
    r.run(1.0)
    assert r.sent and all(d[2] & A.MAVLINK_IFLAG_SIGNED for _, _, d in r.sent)  # every link signs now
    a.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # unsigned now: dropped
    assert not a.acks()

    def fail(_key):
        raise OSError("read-only")

    r2 = Rig(trusted=("api",), save_key=fail)
    r2.make_ready()
    a2 = Client(r2, "api", ("127.0.0.1", 40100))
    a2.send(a2.mav.setup_signing_encode(SYSID, 1, list(KEY), 0))
    assert a2.texts() == ["SETUP_SIGNING failed: key file not written"]
    r2.clear()
    r2.run(1.0)
    assert not any(d[2] & A.MAVLINK_IFLAG_SIGNED for _, _, d in r2.sent)  # the key was not taken


def test_errors_comm_counts_every_refused_frame(ready):
    c = Client(ready, "gcs", ("127.0.0.1", 40001))
    good = c.mav.heartbeat_encode(A.MAV_TYPE_GCS, 0, 0, 0, 0).pack(c.mav)
    c.send_raw(good[:8])  # truncated
    c.send_raw(b"\x01\x02\x03")  # garbage
    c.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=77)  # wrong target
    c.send(c.mav.system_time_encode(0, 0))  # a message the vehicle does not take
    ready.bridge.on_zenoh("status", b"\x00" * 10)  # a malformed Zenoh message
    ready.clear()
    ready.run(1.0)
    assert ready.got("gcs", GCS_DEST, "SYS_STATUS")[-1].errors_comm == ready.bridge.errors_comm() >= 5


def test_a_message_that_breaks_a_handler_is_counted_and_the_bridge_goes_on(ready, monkeypatch):
    c = Client(ready, "api", ("127.0.0.1", 40100))

    def boom(_to, _m):
        raise RuntimeError("bug")

    monkeypatch.setitem(ready.bridge.handlers, "PING", boom)
    c.send(c.mav.ping_encode(1, 2, 0, 0))
    assert ready.bridge.counters["unsupported_msg"] == 1
    c.command(A.MAV_CMD_REQUEST_MESSAGE, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert c.acks()[-1].result == A.MAV_RESULT_ACCEPTED


def test_bridge_config_defaults_are_usable():
    sent = []
    link = Link("gcs", 1, GCS_DEST, lambda _d, a: sent.append(a))
    b = Bridge(BridgeConfig(0, [link], publish=lambda _t, _data: None))
    b.tick()
    assert not b.ready and sent == []


def test_the_log_protocol_answers_the_requester_and_its_pieces_go_out_on_tick(tmp_path):
    """LOG_* reach the log server (gcs_bridge/logs.py, tested in tests/test_logs.py) through the core,
    and its pieces go out on tick(), to the requester only."""
    import datetime as dt

    from tricopter_common import storage

    rig = Rig(flight_log_dir=tmp_path / "log")
    rig.make_ready()
    p = storage.new_log_path(tmp_path / "log", dt.datetime(2026, 12, 25, 1, 2, 3, tzinfo=dt.UTC))
    p.parent.mkdir(parents=True)
    p.write_bytes(b"u" * 200)
    c, other = Client(rig, "api", ("127.0.0.1", 40003)), Client(rig, "api", ("127.0.0.1", 40004))
    other.heartbeat()
    c.send(c.mav.log_request_list_encode(SYSID, 1, 0, 0xFFFF))
    assert [(e.id, e.num_logs, e.size) for e in c.got("LOG_ENTRY")] == [(0, 1, 200)]
    c.send(c.mav.log_request_data_encode(SYSID, 1, 0, 0, 0xFFFFFFFF))
    rig.wall.t += 0.01
    rig.bridge.tick()
    assert [(m.ofs, m.count) for m in c.got("LOG_DATA")] == [(0, 90), (90, 90), (180, 20)]
    assert other.got("LOG_DATA") == [] and other.got("LOG_ENTRY") == []


def test_rally_points_upload_to_the_autopilot_and_download_field_for_field(ready):
    """MISSION_TYPE_RALLY: MAV_CMD_NAV_RALLY_POINT items only, committed with RALLY_SET; the mission
    stays as it was; CLEAR_ALL of ALL clears the three lists with one ACK."""
    RALLY = A.MAV_MISSION_TYPE_RALLY
    c = Client(ready, "api", ("127.0.0.1", 40005))
    _upload(ready, c, 2)  # a mission of two waypoints
    lat, lon = int(HOME.lat_deg * 1e7) + 100, int(HOME.lon_deg * 1e7) - 200
    c.send(c.mav.mission_count_encode(SYSID, 1, 1, RALLY))
    assert c.got("MISSION_REQUEST_INT")[-1].mission_type == RALLY
    c.send(c.mav.mission_item_int_encode(SYSID, 1, 0, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, A.MAV_CMD_NAV_RALLY_POINT,
                                         0, 1, 0, 0, 0, 0, lat, lon, 5.0, RALLY))
    rid, cmd, p, _ = ready.commands()[-1]
    item = [rec for _, rec in ready.topic("mission", msg.Kind.MISSION_ITEM)][-1]
    assert cmd == Command.RALLY_SET and p[1] == 1.0 and p[0] == item["mission_id"]
    assert item["action"] == MissionAction.RALLY and item["x_w"][2] == pytest.approx(5.0)
    assert item["x_w"][1] == pytest.approx(100 * 1e-7 * math.pi / 180 * 6378137, rel=0.01)  # 1.1 m north
    ready.reply(rid, Result.ACCEPTED)
    ack = c.got("MISSION_ACK")[-1]
    assert (ack.type, ack.mission_type) == (A.MAV_MISSION_ACCEPTED, RALLY)
    for mtype, n in ((RALLY, 1), (A.MAV_MISSION_TYPE_MISSION, 2), (A.MAV_MISSION_TYPE_FENCE, 0)):
        c.send(c.mav.mission_request_list_encode(SYSID, 1, mtype))
        assert c.got("MISSION_COUNT")[-1].count == n, mtype
    c.send(c.mav.mission_request_int_encode(SYSID, 1, 0, RALLY))
    it = c.got("MISSION_ITEM_INT")[-1]
    assert (it.command, it.frame, it.x, it.y, it.z, it.mission_type, it.current) == (
        A.MAV_CMD_NAV_RALLY_POINT, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lat, lon, 5.0, RALLY, 0)
    # a waypoint in a rally list: refused, with the reason
    c.send(c.mav.mission_count_encode(SYSID, 1, 1, RALLY))
    c.send(c.mav.mission_item_int_encode(SYSID, 1, 0, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, A.MAV_CMD_NAV_WAYPOINT,
                                         0, 1, 0, 0, 0, 0, lat, lon, 5.0, RALLY))
    assert c.got("MISSION_ACK")[-1].type == A.MAV_MISSION_UNSUPPORTED and "rally point 0" in c.texts()[-1]
    # clear all: the mission, the fence, then the rally points, one ACK
    c.send(c.mav.mission_clear_all_encode(SYSID, 1, A.MAV_MISSION_TYPE_ALL))
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.MISSION_SET and p[1] == 0
    ready.reply(rid, Result.ACCEPTED)
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.FENCE_SET and p[1] == 0
    ready.reply(rid, Result.ACCEPTED)
    rid, cmd, p, _ = ready.commands()[-1]
    assert cmd == Command.RALLY_SET and p[1] == 0
    n_acks = len(c.got("MISSION_ACK"))
    ready.reply(rid, Result.ACCEPTED)
    acks = c.got("MISSION_ACK")
    assert len(acks) == n_acks + 1 and (acks[-1].type, acks[-1].mission_type) == (A.MAV_MISSION_ACCEPTED,
                                                                                  A.MAV_MISSION_TYPE_ALL)
    for mtype in (RALLY, A.MAV_MISSION_TYPE_MISSION):
        c.send(c.mav.mission_request_list_encode(SYSID, 1, mtype))
        assert c.got("MISSION_COUNT")[-1].count == 0


def test_a_geofence_uploads_as_qgroundcontrol_writes_it_and_downloads_field_for_field(ready):
    """MISSION_TYPE_FENCE: an inclusion polygon (param1 its vertex count on every vertex, param2 its
    group) and an exclusion circle (param1 the radius), in the world frame, committed with FENCE_SET;
    the autopilot's refusal comes back as the ACK's error with its reason; a bad field is named."""
    FENCE = A.MAV_MISSION_TYPE_FENCE
    c = Client(ready, "api", ("127.0.0.1", 40006))
    lat0, lon0 = int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7)
    d = 900  # ~10 m in latitude
    verts = [(lat0 - d, lon0 - d), (lat0 - d, lon0 + d), (lat0 + d, lon0 + d), (lat0 + d, lon0 - d)]
    sent = [(A.MAV_FRAME_GLOBAL_INT, A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, (4.0, 0.0, 0.0, 0.0), la, lo, 0.0)
            for la, lo in verts]
    sent.append((A.MAV_FRAME_GLOBAL_INT, A.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, (2.5, 0.0, 0.0, 0.0),
                 lat0 + 450, lon0, 0.0))
    c.send(c.mav.mission_count_encode(SYSID, 1, len(sent), FENCE))
    for seq, (frame, cmd, prm, x, y, z) in enumerate(sent):
        assert c.got("MISSION_REQUEST_INT")[-1].seq == seq
        c.send(c.mav.mission_item_int_encode(SYSID, 1, seq, frame, cmd, 0, 1, *prm, x, y, z, FENCE))
    rid, cmd, p, _ = ready.commands()[-1]
    items = [rec for _, rec in ready.topic("mission", msg.Kind.MISSION_ITEM)][-len(sent):]
    assert cmd == Command.FENCE_SET and p[1] == len(sent)
    assert [int(r["action"]) for r in items] == [MissionAction.FENCE_POLYGON_INCLUSION] * 4 + \
        [MissionAction.FENCE_CIRCLE_EXCLUSION]
    assert [int(r["vertices"]) for r in items] == [4, 4, 4, 4, 0] and items[4]["radius_m"] == 2.5
    north = d * 1e-7 * math.pi / 180 * 6378137  # ~10 m
    assert items[2]["x_w"][1] == pytest.approx(north, rel=0.01)
    assert items[0]["x_w"][1] == pytest.approx(-north, rel=0.01)
    ready.reply(rid, Result.ACCEPTED)
    ack = c.got("MISSION_ACK")[-1]
    assert (ack.type, ack.mission_type) == (A.MAV_MISSION_ACCEPTED, FENCE)
    c.send(c.mav.mission_request_list_encode(SYSID, 1, FENCE))
    assert c.got("MISSION_COUNT")[-1].count == len(sent)
    for seq, (frame, cmd, prm, x, y, z) in enumerate(sent):
        c.send(c.mav.mission_request_int_encode(SYSID, 1, seq, FENCE))
        it = c.got("MISSION_ITEM_INT")[-1]
        assert (it.frame, it.command, (it.param1, it.param2, it.param3, it.param4), it.x, it.y, it.z,
                it.mission_type) == (frame, cmd, prm, x, y, z, FENCE)
    # the autopilot refuses (home outside, say): the client gets the error and the reason
    c.send(c.mav.mission_count_encode(SYSID, 1, 1, FENCE))
    c.send(c.mav.mission_item_int_encode(SYSID, 1, 0, A.MAV_FRAME_GLOBAL_INT, A.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                                         0, 1, 5.0, 0, 0, 0, lat0, lon0, 0.0, FENCE))
    rid, cmd, p, _ = ready.commands()[-1]
    ready.reply(rid, Result.DENIED, text="geofence exclusion area 0 contains home")
    assert c.got("MISSION_ACK")[-1].type == A.MAV_MISSION_ERROR
    assert c.texts()[-1].startswith("geofence refused: geofence exclusion area 0")
    c.send(c.mav.mission_request_list_encode(SYSID, 1, FENCE))
    assert c.got("MISSION_COUNT")[-1].count == len(sent)  # the fence in force is kept
    # bad fields: a polygon of 2 vertices, a circle without a radius, a waypoint in a fence
    for cmd, prm, code in ((A.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, (2.0, 0, 0, 0), A.MAV_MISSION_INVALID_PARAM1),
                           (A.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, (0.0, 0, 0, 0), A.MAV_MISSION_INVALID_PARAM1),
                           (A.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, (5.0, 1.5, 0, 0), A.MAV_MISSION_INVALID_PARAM2),
                           (A.MAV_CMD_NAV_WAYPOINT, (0.0, 0, 0, 0), A.MAV_MISSION_UNSUPPORTED)):
        c.send(c.mav.mission_count_encode(SYSID, 1, 1, FENCE))
        c.send(c.mav.mission_item_int_encode(SYSID, 1, 0, A.MAV_FRAME_GLOBAL_INT, cmd, 0, 1, *prm, lat0, lon0, 0.0,
                                             FENCE))
        assert c.got("MISSION_ACK")[-1].type == code, cmd
        assert c.texts()[-1].startswith("fence item 0: "), c.texts()[-1]


def test_fence_status_and_sys_status_carry_the_geofence(rig):
    """FENCE_STATUS only with a fence (STATUS fence_on), its fields the autopilot's; SYS_STATUS's
    GEOFENCE bit present with one, unhealthy while breached."""
    rig.make_ready()
    rig.run(1.1)
    assert rig.got("gcs", GCS_DEST, "FENCE_STATUS") == []
    ss = rig.got("gcs", GCS_DEST, "SYS_STATUS")[-1]
    assert not ss.onboard_control_sensors_present & A.MAV_SYS_STATUS_GEOFENCE
    rig.status(fence_on=1, fence_breached=1, fence_count=2, fence_type=3, fence_t_ms=12345)
    rig.clear()
    rig.run(1.1)
    fs = rig.got("gcs", GCS_DEST, "FENCE_STATUS")[-1]
    assert (fs.breach_status, fs.breach_count, fs.breach_type, fs.breach_time) == (1, 2, A.FENCE_BREACH_BOUNDARY, 12345)
    ss = rig.got("gcs", GCS_DEST, "SYS_STATUS")[-1]
    assert ss.onboard_control_sensors_present & A.MAV_SYS_STATUS_GEOFENCE
    assert not ss.onboard_control_sensors_health & A.MAV_SYS_STATUS_GEOFENCE


def test_battery_status_and_sys_status_carry_the_autopilot_s_battery(rig):
    """BATTERY_STATUS and SYS_STATUS from the STATUS battery fields (autopilot/battery.py), in MAVLink's
    units; without a reading (an ideal pack: no battery model) MAVLink's unknowns."""
    rig.make_ready()
    rig.run(1.1)
    bs, ss = rig.got("gcs", GCS_DEST, "BATTERY_STATUS")[-1], rig.got("gcs", GCS_DEST, "SYS_STATUS")[-1]
    assert list(bs.voltages) == [0xFFFF] * 10 and bs.battery_remaining == -1 and bs.current_battery == -1
    assert ss.voltage_battery == 0xFFFF and ss.battery_remaining == -1
    assert not ss.onboard_control_sensors_present & A.MAV_SYS_STATUS_SENSOR_BATTERY
    for warn, state, healthy in ((BatteryWarning.LOW, A.MAV_BATTERY_CHARGE_STATE_LOW, True),
                                 (BatteryWarning.CRITICAL, A.MAV_BATTERY_CHARGE_STATE_CRITICAL, False)):
        rig.status(bat_v=11.4, bat_a=3.25, bat_mah=420.0, bat_rem=0.62, bat_time_s=1500.0, bat_warn=int(warn),
                   bat_cells=3)
        rig.clear()
        rig.run(1.1)
        bs, ss = rig.got("gcs", GCS_DEST, "BATTERY_STATUS")[-1], rig.got("gcs", GCS_DEST, "SYS_STATUS")[-1]
        assert list(bs.voltages) == [3800] * 3 + [0xFFFF] * 7
        assert (bs.current_battery, bs.current_consumed, bs.battery_remaining, bs.time_remaining) == \
            (325, 420, 62, 1500)
        assert bs.charge_state == state and bs.temperature == 32767
        assert (ss.voltage_battery, ss.current_battery, ss.battery_remaining) == (11400, 325, 62)
        assert ss.onboard_control_sensors_present & A.MAV_SYS_STATUS_SENSOR_BATTERY
        assert bool(ss.onboard_control_sensors_health & A.MAV_SYS_STATUS_SENSOR_BATTERY) == healthy
