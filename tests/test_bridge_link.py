"""gcs_bridge.link without sockets: which senders become peers, how long they stay, how many there
may be, and where a message goes (every peer once, or the one that asked)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import signing
from gcs_bridge.link import MAX_PEERS, PEER_TIMEOUT_S, Link, PeerTable, RawMessage

A = mavlink
DEST = ("127.0.0.1", 14550)
QGC = ("127.0.0.1", 40001)
SCRIPT = ("127.0.0.1", 40002)
KEY = bytes(range(32))


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Wire:
    """What a link transmits: (address, bytes)."""

    def __init__(self) -> None:
        self.sent: list[tuple[tuple[str, int], bytes]] = []

    def __call__(self, data: bytes, addr) -> None:
        self.sent.append((addr, data))

    def to(self, addr) -> list[bytes]:
        return [d for a, d in self.sent if a == addr]


def make_link(key: bytes | None = None, **kw) -> tuple[Link, Wire, Clock]:
    wire, clock = Wire(), Clock()
    link = Link("gcs", 1, DEST, wire, clock=clock, **kw)
    if key is not None:
        link.set_signing(key, link_id=0)
    return link, wire, clock


def frame(m, sysid: int = 255, key: bytes | None = None) -> bytes:
    mav = mavlink.MAVLink(None, sysid, 190)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = signing.timestamp_now()
    return m.pack(mav)


GCS_HB = mavlink.MAVLink(None).heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def test_only_a_verified_frame_makes_a_peer():
    link, wire, _ = make_link()
    good = frame(GCS_HB)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)  # a message id pymavlink does not know: its CRC cannot be checked
    unknown[7:10] = (40000).to_bytes(3, "little")
    for data in (b"\x00\x01garbage\xfd\x09", bytes(bad_crc), bytes(unknown), good[:8], b""):
        assert link.receive(data, SCRIPT) == []
    assert link.peers.count() == 0 and link.peers.active() == [DEST]
    # garbage (its junk, then the truncated frame it ends with), bad CRC, truncated; the unknown id
    assert (link.rx_bad, link.rx_unknown) == (4, 1)
    got = link.receive(good, QGC)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.peers.active() == [DEST, QGC]
    # garbage from a peer neither removes nor refreshes it; nothing moves the destination
    link.receive(bytes(bad_crc), QGC)
    assert link.peers.active() == [DEST, QGC]


def test_with_signing_only_a_good_signature_makes_a_peer():
    link, _, _ = make_link(key=KEY)
    assert link.receive(frame(GCS_HB), SCRIPT) == []  # unsigned
    assert link.receive(frame(GCS_HB, key=bytes(32 * [7])), SCRIPT) == []  # another key
    assert link.peers.count() == 0 and link.rx_unsigned == 2
    assert [m.get_type() for m in link.receive(frame(GCS_HB, key=KEY), QGC)] == ["HEARTBEAT"]
    assert link.peers.active() == [DEST, QGC]


def test_peers_expire_on_the_wall_clock_and_the_destination_never():
    link, wire, clock = make_link()
    link.receive(frame(GCS_HB), QGC)
    clock.t += PEER_TIMEOUT_S - 0.1
    link.receive(frame(GCS_HB), SCRIPT)
    assert link.peers.active() == [DEST, QGC, SCRIPT]
    clock.t += 0.2  # QGC silent for just over the timeout, SCRIPT heard 0.2 s ago
    assert link.peers.active() == [DEST, SCRIPT]
    clock.t += 1000.0
    assert link.peers.active() == [DEST] and link.peers.count() == 0
    link.send(GCS_HB)
    assert [a for a, _ in wire.sent] == [DEST]


def test_the_number_of_peers_is_bounded_and_refusals_are_counted():
    link, wire, clock = make_link()
    addrs = [("127.0.0.1", 41000 + i) for i in range(MAX_PEERS + 3)]
    for a in addrs:
        link.receive(frame(GCS_HB), a)
    assert link.peers.active() == [DEST] + addrs[:MAX_PEERS]
    assert link.peers.refused == 3
    for a in addrs[MAX_PEERS:]:  # the same refused senders again: not counted again
        assert link.receive(frame(GCS_HB), a)  # still verified (their requests are answered)
    assert link.peers.refused == 3
    clock.t += PEER_TIMEOUT_S + 1  # the first ones went quiet: room again
    link.receive(frame(GCS_HB), addrs[-1])
    assert link.peers.active() == [DEST, addrs[-1]]


def test_a_message_goes_to_each_peer_once_or_to_the_one_that_asked():
    link, wire, _ = make_link()
    link.receive(frame(GCS_HB), DEST)  # a client that is also the configured destination
    link.receive(frame(GCS_HB), QGC)
    link.send(GCS_HB)
    assert sorted(a for a, _ in wire.sent) == sorted([DEST, QGC])
    assert len({d for _, d in wire.sent}) == 1  # packed once: one sequence number
    wire.sent.clear()
    link.send(GCS_HB, to=QGC)
    assert [a for a, _ in wire.sent] == [QGC]


def test_signed_link_signs_what_it_sends_and_raw_frames_alike():
    link, wire, _ = make_link(key=KEY)
    link.send(GCS_HB)
    link.send(RawMessage("PROTOCOL_VERSION", 300, 217, bytes([200, 0, 100, 0, 200, 0])))
    checker = mavlink.MAVLink(None)
    signing.configure(mavlink.MAVLink(None), checker, KEY, link_id=0)
    for _, data in wire.sent:
        assert data[2] & A.MAVLINK_IFLAG_SIGNED
        assert checker.check_signature(bytearray(data), 1, 1)


def test_peer_table_without_destination():
    clock = Clock()
    t = PeerTable(None, clock, timeout_s=1.0, max_peers=1)
    assert t.active() == [] and t.heard(QGC) and not t.heard(SCRIPT)
    assert t.active() == [QGC] and t.refused == 1
    clock.t += 1.5
    assert t.active() == [] and t.heard(SCRIPT)


@pytest.mark.parametrize("n", [1, 5])
def test_a_datagram_of_several_frames_is_one_sender(n):
    link, _, _ = make_link()
    got = link.receive(b"".join(frame(GCS_HB) for _ in range(n)), QGC)
    assert len(got) == n and link.peers.count() == 1
