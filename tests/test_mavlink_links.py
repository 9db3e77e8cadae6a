"""Links that serve every client, and ready means ready: the bridge against the real processes, with
pymavlink endpoints on UDP loopback.

- Two clients on one GCS link (a QGroundControl-style GCS on the configured port, and a script on
  another port) both get the heartbeats and the telemetry, each message once; a burst of garbage,
  CRC-broken frames and unknown ids from a third address takes none of it from them.
- With signing on, an unsigned sender never becomes a peer.
- A client that asks for everything at the first heartbeat it sees gets complete answers, also when
  the bridge starts long before the autopilot and the plant; requests sent before are held.

Heartbeats are counted against the vehicle's simulated time (ATTITUDE.time_boot_ms, which the bridge
sends in order with them), never against wall time. Vehicle ids 50-59, GCS ports 24750-24759.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import development as mavlink

from autopilot.params import SPECS
from gcs_bridge import signing
from tests.mavlink_client import sitl  # noqa: F401  (the fixture)
from tests.procs import Proc
from tests.test_signing import KEY1, exit_counters, write_key

A = mavlink
LOOPBACK = "127.0.0.1"


class Endpoint:
    """A raw MAVLink UDP endpoint (any port; it may send first): everything it receives, in order."""

    def __init__(self, to_port: int, sysid: int, bind_port: int = 0, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, bind_port))
        self.sock.setblocking(False)
        self.addr = self.sock.getsockname()
        self.to = (LOOPBACK, to_port)
        self.mav = mavlink.MAVLink(None, sysid, 190)
        if key is not None:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
            self.mav.signing.timestamp = signing.timestamp_now()
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.msgs: list = []
        self.datagrams = 0
        self.next_hb = 0.0

    def send(self, m) -> None:
        self.sock.sendto(m.pack(self.mav), self.to)

    def heartbeat_1hz(self) -> None:
        """A GCS heartbeat at 1 Hz of wall clock (what QGroundControl, MAVProxy and MAVSDK send)."""
        if time.monotonic() >= self.next_hb:
            self.next_hb = time.monotonic() + 1.0
            self.send(self.mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def poll(self) -> int:
        """Read what has arrived (bounded); the number of datagrams read."""
        n = 0
        for _ in range(10000):
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            n += 1
            self.msgs += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        self.datagrams += n
        return n

    def of(self, mtype: str) -> list:
        return [m for m in self.msgs if m.get_type() == mtype]

    def close(self) -> None:
        self.sock.close()


def pump(endpoints: list[Endpoint], until, wall_s: float, heartbeats: tuple[Endpoint, ...] = ()) -> bool:
    """Poll the endpoints (heart-beating where asked) until until() or wall_s of wall clock."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        for e in heartbeats:
            e.heartbeat_1hz()
        for e in endpoints:
            e.poll()
        if until():
            return True
        time.sleep(0.002)
    return False


def sim_ms(e: Endpoint) -> int:
    """The newest simulated time this endpoint has seen [ms] (-1: none yet)."""
    att = e.of("ATTITUDE")
    return att[-1].time_boot_ms if att else -1


def heartbeats_between(e: Endpoint, t0_ms: int, t1_ms: int) -> int:
    """HEARTBEATs received after the ATTITUDE of t0 and before the ATTITUDE of t1 (arrival order)."""
    n, inside = 0, False
    for m in e.msgs:
        if m.get_type() == "ATTITUDE":
            if m.time_boot_ms == t0_ms:
                inside = True
            elif m.time_boot_ms == t1_ms:
                return n
        elif inside and m.get_type() == "HEARTBEAT":
            n += 1
    raise AssertionError(f"no ATTITUDE of {t1_ms} ms after one of {t0_ms} ms")


def heartbeat_stamps(e: Endpoint) -> list[int]:
    """For each HEARTBEAT, the simulated time [ms] of the ATTITUDE just before it (arrival order): when
    the bridge sent it, to 20 ms (the ATTITUDE period)."""
    out, t = [], None
    for m in e.msgs:
        if m.get_type() == "ATTITUDE":
            t = m.time_boot_ms
        elif m.get_type() == "HEARTBEAT" and t is not None:
            out.append(t)
    return out


def garbage(rng: random.Random, mav: mavlink.MAVLink, i: int) -> bytes:
    """One hostile datagram: random bytes, a known message with a broken CRC, or an unknown id."""
    kind = i % 3
    if kind == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 80)))
    hb = mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
    cmd = mav.command_long_encode(51, 1, A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0).pack(mav)
    frame = bytearray(hb if i % 2 else cmd)
    if kind == 1:
        frame[-1] ^= 0x5A  # the CRC of a known id: checked, fails
    else:
        frame[7:10] = (42000 + i % 1000).to_bytes(3, "little")  # an id pymavlink does not know
    return bytes(frame)


def test_two_clients_on_one_gcs_link_and_a_burst_of_garbage_from_a_third(sitl):
    vid, gcs_port = 50, 24750
    c, ps = sitl(vid, speed="1", bridge_args=["--gcs-port", str(gcs_port)])
    bridge_gcs = 18570 + vid
    qgc = Endpoint(bridge_gcs, sysid=255, bind_port=gcs_port)  # listens on the configured GCS port
    script = Endpoint(bridge_gcs, sysid=246)  # another port: a peer only once it has spoken
    noise = Endpoint(bridge_gcs, sysid=247)
    both = [qgc, script]
    try:
        # a) both get heartbeats and telemetry (3 s of simulated time), each message once
        assert pump(both + [noise], lambda: script.of("HEARTBEAT"), 20, heartbeats=(qgc, script)), \
            "the script never became a peer"
        t_start = sim_ms(script)
        assert pump(both, lambda: min(sim_ms(e) for e in both) > t_start + 3000, 30, heartbeats=both)
        for e in both:
            for t in ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "SYSTEM_TIME"):
                assert e.of(t), (e.addr, t)
            stamps = [m.time_boot_ms for m in e.of("ATTITUDE")]
            assert len(set(stamps)) == len(stamps), "a message came twice to one address"
            assert e.of("HEARTBEAT")[-1].system_status == A.MAV_STATE_STANDBY
        # b) 10^4 hostile datagrams from a third address, while both keep listening
        e0 = script.of("SYS_STATUS")[-1].errors_comm
        t0 = min(sim_ms(e) for e in both)
        rng = random.Random(1)
        n_sent, wall0 = 0, time.monotonic()
        for batch in range(100):
            for i in range(100):
                noise.sock.sendto(garbage(rng, noise.mav, batch * 100 + i), noise.to)
                n_sent += 1
            pump(both, lambda: False, 0.01, heartbeats=both)
        burst_s = time.monotonic() - wall0
        # then 3 more seconds of simulated time, and the last errors_comm
        t_end = max(sim_ms(e) for e in both) + 3000
        assert pump(both, lambda: min(sim_ms(e) for e in both) > t_end, 30, heartbeats=both)
        t1 = min(sim_ms(e) for e in both)
        expected = (t1 - t0) / 1000.0  # HEARTBEAT at 1 Hz of simulated time
        got = [heartbeats_between(e, t0, t1) for e in both]
        print(f"burst: {n_sent} datagrams in {burst_s:.2f} s wall; heartbeats expected {expected:.2f} "
              f"(simulated {t0}..{t1} ms), received {got}; errors_comm +{script.of('SYS_STATUS')[-1].errors_comm - e0}")
        for e, n in zip(both, got, strict=True):
            # none missing: one per second of simulated time at least, and no longer gap (the bridge adds
            # one where a second of wall time passed without: the simulation may run slower than that)
            assert n >= math.floor(expected), (got, expected)
            stamps = [t for t in heartbeat_stamps(e) if t0 - 1100 <= t <= t1]
            gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
            assert gaps and all(g <= 1100 for g in gaps), (e.addr, gaps)
        assert noise.poll() == 0 and noise.datagrams == 0, "the bridge sent something to the noise source"
        refused = script.of("SYS_STATUS")[-1].errors_comm - e0
        assert refused >= n_sent // 5, (refused, n_sent)  # the burst did reach the bridge
        assert all(p.alive() for p in ps)
    finally:
        for e in (qgc, script, noise):
            e.close()


def test_with_signing_an_unsigned_sender_never_becomes_a_peer(sitl, tmp_path):
    """The exact check: from its first datagram until a signed client on the same link has received
    three heartbeats after that moment (each sent to every peer), the unsigned sender receives
    nothing, although it keeps sending (a GCS heartbeat and a request every 0.2 s)."""
    vid, gcs_port = 51, 24751
    key_file = write_key(tmp_path / "vehicle.key", KEY1)
    c, ps = sitl(vid, bridge_args=["--signing-key-file", str(key_file), "--gcs-port", str(gcs_port)])
    bridge_gcs = 18570 + vid
    qgc = Endpoint(bridge_gcs, sysid=255, bind_port=gcs_port, key=KEY1)
    signed = Endpoint(bridge_gcs, sysid=246, key=KEY1)
    unsigned = Endpoint(bridge_gcs, sysid=247)
    n_unsigned = 0
    try:
        assert pump([qgc, signed], lambda: signed.of("HEARTBEAT"), 20, heartbeats=(qgc, signed))
        signed.msgs.clear()
        t_next = 0.0
        deadline = time.monotonic() + 30
        while len(signed.of("HEARTBEAT")) < 3 and time.monotonic() < deadline:
            if time.monotonic() >= t_next:
                t_next = time.monotonic() + 0.2
                unsigned.send(unsigned.mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                unsigned.send(unsigned.mav.command_long_encode(vid + 1, 1, A.MAV_CMD_REQUEST_MESSAGE, 0,
                                                               A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
                n_unsigned += 2
            pump([qgc, signed, unsigned], lambda: False, 0.01, heartbeats=(qgc, signed))
        assert len(signed.of("HEARTBEAT")) >= 3 and signed.of("ATTITUDE")
        assert unsigned.datagrams == 0, f"the unsigned sender got {unsigned.datagrams} datagrams"
        assert ps[2].stop() == 0
        _, dropped = exit_counters(ps[2])
        assert dropped["gcs"] >= n_unsigned, (dropped, n_unsigned)
    finally:
        for e in (qgc, signed, unsigned):
            e.close()


def udp_bound(port: int) -> bool:
    """Is a UDP socket bound to this local port (/proc/net/udp; nothing sent, nothing bound here)?"""
    for path in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(path) as fh:
                if any(int(line.split()[1].rsplit(":", 1)[1], 16) == port for line in list(fh)[1:]):
                    return True
        except OSError:
            continue
    return False


def wait_until(pred, wall_s: float, proc: Proc) -> bool:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        if pred():
            return True
        assert proc.alive(), proc.log()[-2000:]
        time.sleep(0.05)
    return False


def wait_log(p: Proc, needle: str, wall_s: float) -> bool:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        if needle in p.log():
            return True
        assert p.alive(), p.log()[-2000:]
        time.sleep(0.05)
    return False


def ask_everything(e: Endpoint, target: int) -> None:
    e.send(e.mav.param_request_list_encode(target, 1))
    e.send(e.mav.mission_request_list_encode(target, 1, A.MAV_MISSION_TYPE_MISSION))
    for mid in (A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, A.MAVLINK_MSG_ID_HOME_POSITION):
        e.send(e.mav.command_long_encode(target, 1, A.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0))


def complete(e: Endpoint) -> bool:
    names = {m.param_id for m in e.of("PARAM_VALUE")}
    acks = [m for m in e.of("COMMAND_ACK") if m.command == A.MAV_CMD_REQUEST_MESSAGE]
    return (len(names) == len(SPECS) and len(acks) >= 2 and bool(e.of("MISSION_COUNT"))
            and bool(e.of("AUTOPILOT_VERSION")) and bool(e.of("HOME_POSITION")))


def test_everything_asked_at_the_first_heartbeat_is_answered_in_full(tmp_path: Path):
    """The bridge starts first, then the autopilot, then (once the autopilot is up and the bridge has
    had its status and parameters for a while) the plant. No heartbeat before the plant state; the
    first one is STANDBY; a client asking at once gets every parameter (by count), the mission list,
    AUTOPILOT_VERSION and HOME_POSITION; a client that asked before anything was up is answered too."""
    vid = 52
    target = vid + 1
    procs: list[Proc] = []
    first = Endpoint(14580 + vid, sysid=245, bind_port=14540 + vid)  # the API link's destination
    early = Endpoint(14580 + vid, sysid=246)  # MAVSDK udpout style: speaks first
    try:
        procs.append(Proc("br", "gcs_bridge.process", ["--vehicle-id", str(vid)], tmp_path))
        # its sockets are bound before it waits for its Zenoh router (the autopilot, not started yet)
        assert wait_until(lambda: udp_bound(14580 + vid), 30, procs[0])
        early.send(early.mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        ask_everything(early, target)
        procs.append(Proc("ap", "autopilot.process", ["--vehicle-id", str(vid)], tmp_path))
        assert wait_log(procs[1], "waiting for states", 60)
        assert wait_log(procs[0], f"vehicle {vid} = MAVLink system", 30)  # the bridge is on Zenoh
        # the autopilot is up (status, parameters on request); without a plant state: nothing
        pump([first, early], lambda: False, 2.0)
        assert first.datagrams == early.datagrams == 0, (first.msgs[:3], early.msgs[:3])
        procs.append(Proc("pl", "plant.process", ["--vehicle-id", str(vid), "--speed", "1"], tmp_path))
        assert pump([first, early], lambda: first.msgs, 60), "\n".join(p.log()[-1500:] for p in procs)
        hb = first.msgs[0]
        assert hb.get_type() == "HEARTBEAT" and hb.system_status == A.MAV_STATE_STANDBY, hb
        ask_everything(first, target)
        assert pump([first, early], lambda: complete(first) and complete(early), 10), \
            (sorted({m.get_type() for m in first.msgs}), sorted({m.get_type() for m in early.msgs}))
        for e in (first, early):
            pv = e.of("PARAM_VALUE")
            assert {m.param_count for m in pv} == {len(SPECS)}
            assert {m.param_index for m in pv} == set(range(len(SPECS)))
            assert all(a.result == A.MAV_RESULT_ACCEPTED for a in e.of("COMMAND_ACK"))
            assert e.of("MISSION_COUNT")[0].count == 0
        assert early.msgs[0].get_type() == "HEARTBEAT", "a held request was answered before the first heartbeat"
        av = first.of("AUTOPILOT_VERSION")[0]
        assert av.uid & 0xFFFF == target
        assert struct.unpack("<i", struct.pack("<f", next(m for m in first.of("PARAM_VALUE")
                                                          if m.param_id == "COM_OBL_RC_ACT").param_value))[0] == 0
    finally:
        first.close()
        early.close()
        for p in reversed(procs):
            p.stop()
        assert not any(p.alive() for p in procs)



def test_the_test_client_waits_past_in_progress_for_the_final_ack():
    """tests/mavlink_client.Client.command() as a correct client: IN_PROGRESS acks are skipped, the
    final one is returned; only progress within the timeout gives None. (Loopback, no processes:
    the 'vehicle' queues its acks before the command is read.)"""
    from tests.mavlink_client import Client

    c = Client(0)
    vehicle = Endpoint(c.sock.getsockname()[1], sysid=61)
    c.remote = vehicle.addr
    cmd = A.MAV_CMD_NAV_TAKEOFF
    try:
        for result, progress in ((A.MAV_RESULT_IN_PROGRESS, 10), (A.MAV_RESULT_IN_PROGRESS, 255),
                                 (A.MAV_RESULT_ACCEPTED, 0)):
            vehicle.send(vehicle.mav.command_ack_encode(cmd, result, progress, 0, 245, 190))
        ack = c.command(61, cmd, timeout=2.0)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
        assert vehicle.poll() == 1 and vehicle.of("COMMAND_LONG")[0].command == cmd  # sent once
        vehicle.send(vehicle.mav.command_ack_encode(cmd, A.MAV_RESULT_IN_PROGRESS, 50, 0, 245, 190))
        t0 = time.monotonic()
        assert c.command(61, cmd, timeout=1.0) is None
        assert 0.9 < time.monotonic() - t0 < 3.0
    finally:
        c.close()
        vehicle.close()
