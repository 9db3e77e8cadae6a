"""One MAVLink link: framing and signing, the peers it serves, the tlog; and the UDP socket under it.

:class:`Link` holds no socket: it parses the datagrams it is given and hands the bytes it sends
to an injected ``transmit(data, addr)``, so the bridge core and its tests run it without a
network. :class:`UdpEndpoint` is the thin socket that ``process.main`` wires under it.

Peers
-----
A link serves a set of peers (:class:`PeerTable`): its configured destination, which never
expires, and every address that sent a frame the link could verify. Verified means pymavlink
checked the frame's CRC, which it can do only for a message id it knows (an ``UNKNOWN_nnn`` has
no CRC extra, a ``BAD_DATA`` failed), and, with signing on, that the signature was good. Streams
go to every peer heard within :data:`PEER_TIMEOUT_S` of wall clock (a network timeout, like the
mission protocol's), at most :data:`MAX_PEERS` of them besides the destination; one address is one
peer, so a client that is also the destination gets each message once. Replies go to the address
that asked (``send(m, to=addr)``). A frame that could not be verified never adds or refreshes a peer.
"""

from __future__ import annotations

import contextlib
import hashlib
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import signing

Addr = tuple[str, int]
# A peer not heard for this long gets no more streams. 10 s is ten 1 Hz heartbeats (every GCS and
# API sends one), well beyond MAVSDK's (3 s) and QGroundControl's (3.5 s) own link-lost timeouts, so
# a client is never dropped before it would call the link lost itself.
PEER_TIMEOUT_S = 10.0
# Peers per link besides the configured destination; every further one is refused and counted. Each
# peer costs a copy of every stream (~120 messages/s), so the bound caps what one link can send.
MAX_PEERS = 16
RX_PER_READ = 256  # datagrams read per call, so one flooded socket cannot starve the loop


def raw_v2_frame(link_mav, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """A MAVLink 2 frame for a message pymavlink does not know; signed when the link signs (a
    signature-checking client such as QGroundControl or MAVSDK would drop it unsigned)."""
    p = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zero bytes
    seq = link_mav.seq
    link_mav.seq = (seq + 1) % 256
    sg = link_mav.signing
    signed = bool(sg.sign_outgoing and sg.secret_key)
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(p), mavlink.MAVLINK_IFLAG_SIGNED if signed else 0, 0, seq,
                      link_mav.srcSystem, link_mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink.x25crc(hdr[1:] + p)
    crc.accumulate(bytes([crc_extra]))
    frame = hdr + p + struct.pack("<H", crc.crc)
    if signed:  # link id, 48-bit timestamp, then the first 6 bytes of SHA-256(key + all before)
        frame += struct.pack("<BQ", sg.link_id, sg.timestamp)[:7]
        frame += hashlib.sha256(sg.secret_key + frame).digest()[:6]
        sg.timestamp += 1
    return frame


@dataclass(frozen=True)
class RawMessage:
    """A message in the MAVLink spec but in no pymavlink dialect, framed by hand (:func:`raw_v2_frame`).
    Packs like a pymavlink message, so a link sends (and signs) both the same way."""

    name: str
    msg_id: int
    crc_extra: int
    payload: bytes

    def get_type(self) -> str:
        return self.name

    def pack(self, mav) -> bytes:
        return raw_v2_frame(mav, self.msg_id, self.crc_extra, self.payload)


def extension_floats(m, offset: int, n: int) -> tuple[float, ...] | None:
    """``n`` little-endian floats at byte ``offset`` of a received message's payload: a MAVLink 2
    extension field newer than pymavlink's dialect (which drops it). The payload is zero-padded to
    its full size, as MAVLink 2 trims trailing zeros; None for a MAVLink 1 frame (no extensions) or
    a payload that ends before the field (a sender without it, or all of it zero: the two look
    the same on the wire)."""
    buf = bytes(m.get_msgbuf() or b"")
    if len(buf) < 12 or buf[0] != 0xFD or buf[1] <= offset:
        return None
    payload = buf[10:10 + buf[1]].ljust(offset + 4 * n, b"\0")
    return struct.unpack_from(f"<{n}f", payload, offset)


class Packable(Protocol):
    def get_type(self) -> str: ...

    def pack(self, mav) -> bytes: ...


class Tlog:
    """QGroundControl / mavlogdump .tlog: per packet, a big-endian uint64 of Unix microseconds, then
    the raw MAVLink bytes. Every message in and out of every link."""

    def __init__(self, path: str | None, unix: Callable[[], float] = time.time) -> None:
        self.fh = open(path, "ab") if path else None  # noqa: SIM115  (open as long as the link: close() closes it)
        self.unix = unix

    def write(self, data: bytes) -> None:
        if self.fh:
            self.fh.write(struct.pack(">Q", int(self.unix() * 1e6)) + data)

    def close(self) -> None:
        if self.fh:
            self.fh.close()


class PeerTable:
    """The addresses a link streams to: the configured destination and the verified senders heard
    within ``timeout_s`` (wall clock, injected), at most ``max_peers`` of those."""

    def __init__(self, destination: Addr | None, clock: Callable[[], float], timeout_s: float = PEER_TIMEOUT_S,
                 max_peers: int = MAX_PEERS) -> None:
        self.destination = destination
        self.clock = clock
        self.timeout_s = timeout_s
        self.max_peers = max_peers
        self.last_heard: dict[Addr, float] = {}
        self.refused = 0  # verified senders refused for the bound (each counted once per timeout)
        self._refused_at: dict[Addr, float] = {}

    def _expire(self, now: float) -> None:
        for table in (self.last_heard, self._refused_at):
            for a in [a for a, t in table.items() if now - t > self.timeout_s]:
                del table[a]

    def heard(self, addr: Addr) -> bool:
        """A verified frame came from addr; True if addr is (now) a peer, False if refused (bound)."""
        now = self.clock()
        if addr in self.last_heard or addr == self.destination:
            self.last_heard[addr] = now
            return True
        self._expire(now)
        if len(self.last_heard) - (self.destination in self.last_heard) >= self.max_peers:
            if addr not in self._refused_at:
                self.refused += 1
                if len(self._refused_at) < 64 * self.max_peers:  # bounded memory under a flood of addresses
                    self._refused_at[addr] = now
            return False
        self.last_heard[addr] = now
        return True

    def active(self) -> list[Addr]:
        """Where streams go now: the destination first, then each peer heard within the timeout, once."""
        self._expire(self.clock())
        out = [self.destination] if self.destination is not None else []
        out += [a for a in self.last_heard if a != self.destination]
        return out

    def count(self) -> int:
        """Verified senders heard within the timeout (the destination counts only if it was heard)."""
        self._expire(self.clock())
        return len(self.last_heard)


class Link:
    """One MAVLink endpoint without its socket: pymavlink's encoder and parser (with the signing set-up),
    the peers, the tlog. ``transmit(data, addr)`` sends one datagram."""

    def __init__(self, name: str, sysid: int, destination: Addr | None, transmit: Callable[[bytes, Addr], None],
                 clock: Callable[[], float] = time.monotonic, tlog: Tlog | None = None, trusted: bool = False,
                 peer_timeout_s: float = PEER_TIMEOUT_S, max_peers: int = MAX_PEERS) -> None:
        self.name = name
        self.trusted = trusted  # may change the signing key (SETUP_SIGNING)
        self.transmit = transmit
        self.tlog = tlog or Tlog(None)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.peers = PeerTable(destination, clock, peer_timeout_s, max_peers)
        self.rx_bad = 0  # garbage, truncated frames, bad CRCs
        self.rx_unknown = 0  # frames of a message id pymavlink does not know (CRC not checkable)

    # --- signing -----------------------------------------------------------------------------
    def set_signing(self, key: bytes | None, link_id: int) -> None:
        """Sign with key and drop what is not signed with it (None: signing off)."""
        signing.configure(self.mav, self.parser, key, link_id)

    @property
    def rx_unsigned(self) -> int:
        """Messages dropped for signing (unsigned, badly signed, replayed) since start, over every key."""
        return signing.rejected(self.parser)

    @property
    def rx_refused(self) -> int:
        """Every frame this link dropped before the bridge saw it."""
        return self.rx_bad + self.rx_unknown + self.rx_unsigned

    # --- in and out --------------------------------------------------------------------------
    def receive(self, data: bytes, addr: Addr) -> list:
        """The verified messages of one datagram; their sender becomes (or stays) a peer."""
        self.tlog.write(data)
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises several types on garbage; never let it kill us
            self.rx_bad += 1
            msgs = []
        if self.parser.buf_len():  # a truncated frame: a datagram is whole, so drop the rest
            self.rx_bad += 1       # rather than let it swallow the start of the next datagram
            self.parser.buf, self.parser.buf_index = bytearray(), 0
            self.parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        out = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                if "signature" not in str(getattr(m, "reason", "")):  # those are counted by signing
                    self.rx_bad += 1
            elif isinstance(m, mavlink.MAVLink_unknown):  # parsed before any CRC or signature check
                self.rx_unknown += 1
            else:
                out.append(m)
        if out:
            self.peers.heard(addr)
        return out

    def send(self, m: Packable, to: Addr | None = None) -> None:
        """Pack m once (one sequence number, one signature) and send it to ``to``, or to every peer."""
        if self.mav.signing.sign_outgoing:
            signing.refresh_timestamp(self.mav)
        data = m.pack(self.mav)
        self.tlog.write(data)
        for addr in ([to] if to is not None else self.peers.active()):
            self.transmit(data, addr)


class UdpEndpoint:
    """The non-blocking UDP socket of a link."""

    def __init__(self, bind: Addr) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)

    def sendto(self, data: bytes, addr: Addr) -> None:
        with contextlib.suppress(OSError):  # nobody listening (ICMP unreachable), or a full buffer: UDP, keep going
            self.sock.sendto(data, addr)

    def read(self, limit: int = RX_PER_READ) -> list[tuple[bytes, Addr]]:
        out = []
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(65536)
            except OSError:  # BlockingIOError: nothing more now; anything else: try again next loop
                break
            out.append((data, addr))
        return out

    def close(self) -> None:
        self.sock.close()
