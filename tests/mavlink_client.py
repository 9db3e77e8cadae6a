"""The MAVLink side of the tests: a raw-socket pymavlink client and the fixture that starts one
vehicle's processes (autopilot, plant, bridge) with clients on its links. Loopback only; every
process started is stopped, by process group, and checked dead.
"""

from __future__ import annotations

import collections
import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common
from pymavlink.dialects.v20 import development as mavlink

from tests.procs import Proc

A = mavlink


class Client:
    """A MAVLink endpoint (like MAVSDK's udpin://127.0.0.1:P): listens, answers the bridge."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # a fast simulation streams a lot
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = common.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        self.remote = None
        self.backlog: list = []
        self.att_ms: int | None = None  # the newest ATTITUDE's time_boot_ms received (see _parse)
        self._chunks: dict[int, dict[int, str]] = {}  # a long STATUSTEXT's chunks so far, by its id

    def _read(self) -> list:
        try:
            data, addr = self.sock.recvfrom(65536)
        except TimeoutError:
            return []
        self.remote = addr
        return self._parse(data)

    def _parse(self, data: bytes) -> list:
        """The messages of one datagram, each stamped with sim_ms: the simulated time [ms] of the newest
        ATTITUDE received before it, in arrival order (its own for an ATTITUDE; None before the first).
        The bridge sends in order and loopback keeps it, so that is when the vehicle sent the message,
        to one ATTITUDE period, however late this client reads it (a backlog in its socket)."""
        out = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        for m in out:
            t = m.get_type()
            if t == "ATTITUDE":
                self.att_ms = m.time_boot_ms
            elif t == "STATUSTEXT" and getattr(m, "id", 0):
                self._join_chunk(m)
            m.sim_ms = self.att_ms
        return out

    def _join_chunk(self, m) -> None:
        """A long STATUSTEXT's chunk (MAVLink's id, chunk_seq): the last one (shorter than 50 bytes)
        carries the whole text, as a ground station shows it; the earlier ones keep their own."""
        parts = self._chunks.setdefault(m.id, {})
        parts[m.chunk_seq] = m.text
        if len(m.text.encode()) < 50:
            del self._chunks[m.id]
            m.text = "".join(parts[k] for k in sorted(parts))
        while len(self._chunks) > 16:  # texts whose last chunk was lost
            self._chunks.pop(next(iter(self._chunks)))

    def recv(self, mtype: str | tuple[str, ...], timeout: float = 5.0, cond=None):
        """The oldest matching message received (the backlog first, even with timeout 0), waiting up
        to timeout [s of wall time]; None if none. Each message is looked at once per call, so a
        long backlog does not slow the reading down (a slow reader loses datagrams to a full socket
        buffer when the simulation runs fast)."""
        types = (mtype,) if isinstance(mtype, str) else mtype
        deadline = time.monotonic() + timeout
        for i, m in enumerate(self.backlog):
            if m.get_type() in types and (cond is None or cond(m)):
                return self.backlog.pop(i)
        for _ in range(1_000_000):  # bounded; the deadline ends it first
            if time.monotonic() >= deadline:
                return None
            new = self._read()
            for i, m in enumerate(new):
                if m.get_type() in types and (cond is None or cond(m)):
                    self.backlog = self.backlog[-2000:] + new[:i] + new[i + 1:]
                    return m
            self.backlog = self.backlog[-2000:] + new
        return None

    def read_available(self, limit: int = 20000) -> list:
        """Every datagram already waiting in the socket (at most limit), parsed, in arrival order;
        nothing waited for."""
        out: list = []
        timeout = self.sock.gettimeout()
        self.sock.setblocking(False)
        try:
            for _ in range(limit):
                try:
                    data, self.remote = self.sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                out += self._parse(data)
        finally:
            self.sock.settimeout(timeout)
        return out

    def recv_next(self, mtype: str, timeout: float = 5.0):
        """The next mtype message the vehicle sends from now on (None if none within timeout): the
        ones of that type read before or waiting in the socket are dropped, the rest kept. What a loop
        paced on a stream needs: recv() returns the oldest first, and after a wait for something else
        that is a second or more old, so the loop would spin through them (and flood the vehicle)."""
        self.backlog = [m for m in self.backlog + self.read_available() if m.get_type() != mtype][-2000:]
        return self.recv(mtype, timeout)

    def drain(self) -> None:
        self.backlog.clear()
        t0 = time.monotonic()
        while self._read() and time.monotonic() - t0 < 2:
            pass

    def send(self, m) -> None:
        self.sock.sendto(m.pack(self.mav), self.remote)

    def send_raw(self, b: bytes) -> None:
        self.sock.sendto(b, self.remote)

    def command(self, target: int, cmd: int, *p: float, timeout: float = 5.0):
        """Send COMMAND_LONG; its final COMMAND_ACK (IN_PROGRESS ones skipped, as a client must, each
        restarting the timeout), or None if none came within the timeout."""
        p = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(target, 1, cmd, 0, *p))
        deadline = time.monotonic() + timeout
        for _ in range(10000):  # bounded; the deadline ends it first
            left = deadline - time.monotonic()
            ack = self.recv("COMMAND_ACK", left, cond=lambda m: m.command == cmd) if left > 0 else None
            if ack is None or ack.result != A.MAV_RESULT_IN_PROGRESS:
                return ack
            deadline = time.monotonic() + timeout  # a progress report restarts the wait, as in MAVSDK
        return None

    def close(self) -> None:
        self.sock.close()


class SimClock:
    """The vehicle's simulated time [s], from the time_boot_ms of its ATTITUDE stream (20 Hz), and
    waits on it: what a test waits for on simulated time it measures on simulated time, bounded
    generously in wall time (the simulation may run slower than real time on a busy machine)."""

    def __init__(self, c: DevClient) -> None:
        self.c = c
        self.t_sim = math.nan
        self.wall0 = time.monotonic()
        self.sim0 = math.nan
        self.attitudes: collections.deque = collections.deque(maxlen=2000)  # the ATTITUDEs poll() took

    def poll(self, timeout: float = 0.05) -> float:
        """Read everything that has arrived (waiting up to timeout for an ATTITUDE); the latest simulated
        time. The socket is read to its end (bounded), whatever comes: a reader that stops at the first
        pause between two ATTITUDEs leaves a backlog behind on a busy machine, and its clock then lags
        the vehicle's (what a test sends "now" reaches the vehicle later than the test thinks)."""
        first = self.c.recv("ATTITUDE", timeout)  # the oldest: the backlog's first
        got = [] if first is None else [first]
        if first is not None:
            rest: list = []
            for m in self.c.backlog + self.c.read_available():  # arrival order
                (got if m.get_type() == "ATTITUDE" else rest).append(m)
            self.c.backlog = rest[-10000:]
        for a in got:
            self.attitudes.append(a)
            self.t_sim = a.time_boot_ms * 1e-3
            if math.isnan(self.sim0):
                self.sim0, self.wall0 = self.t_sim, time.monotonic()
        return self.t_sim

    def ratio(self) -> float:
        return (self.t_sim - self.sim0) / max(time.monotonic() - self.wall0, 1e-9)

    def wall_at(self, t_sim: float) -> float:
        """The wall time (monotonic) at which simulated time t_sim was (about) reached."""
        return self.wall0 + (t_sim - self.sim0) / max(self.ratio(), 1e-9)

    def collect(self, mtype: str, sim_s: float, wall_s: float | None = None, cond=None) -> list:
        """Every mtype message (matching cond) the vehicle sent while sim_s of simulated time passed from
        now, by the messages' arrival stamps (sim_ms), not by when this client read them: a backlog in
        its socket at either end would count messages from outside the window. Bounded by wall_s of
        wall time (default max(30, 30 sim_s)); asserts that the simulated time did pass."""
        t0_ms = round(self.poll() * 1e3)
        t_end = t0_ms * 1e-3 + sim_s
        t_end_ms = t0_ms + sim_s * 1e3
        deadline = time.monotonic() + (wall_s if wall_s is not None else max(30.0, 30.0 * sim_s))

        def inside(m) -> bool:
            return m.sim_ms is not None and t0_ms <= m.sim_ms < t_end_ms and (cond is None or cond(m))

        out = []
        self.attitudes.clear()  # the clock reads (and so takes) the ATTITUDE messages: they count too
        for _ in range(100000):  # bounded; the deadline ends it first
            self.poll(0.05)
            if mtype == "ATTITUDE":
                out += [a for a in self.attitudes if inside(a)]
                self.attitudes.clear()
            keep = []
            for m in self.c.backlog:
                if m.get_type() != mtype:
                    keep.append(m)
                elif inside(m):
                    out.append(m)
                elif m.sim_ms is not None and m.sim_ms >= t_end_ms:
                    keep.append(m)  # after the window: left for whoever reads next
            self.c.backlog = keep
            if self.t_sim >= t_end:
                return out
            assert time.monotonic() < deadline, f"simulated time stalled at {self.t_sim:.2f} s (wanted {t_end:.2f})"
        return out


class DevClient(Client):
    """The test client, in the development dialect (the bridge's). Keeps the last raw datagrams."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190) -> None:
        super().__init__(port, sysid, compid)
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        self.raw: collections.deque[bytes] = collections.deque(maxlen=200)
        self.reached: list[int] = []  # every MISSION_ITEM_REACHED seq seen (the backlog is bounded)

    def _parse(self, data: bytes) -> list:
        self.raw.append(data)
        out = super()._parse(data)
        self.reached += [m.seq for m in out if m.get_type() == "MISSION_ITEM_REACHED"]
        return out

    def upload(self, target: int, items: list, mission_type: int = 0, timeout: float = 20.0):
        """Answer the vehicle's requests with `items` (MISSION_ITEM_INT messages); the final MISSION_ACK."""
        self.send(self.mav.mission_count_encode(target, 1, len(items), mission_type))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 5.0)
            if m is None or m.get_type() == "MISSION_ACK":
                return m
            self.send(items[m.seq])
        return None

    def download(self, target: int, legacy: bool = False, mission_type: int = 0):
        self.send(self.mav.mission_request_list_encode(target, 1, mission_type))
        cnt = self.recv("MISSION_COUNT", 3.0)
        assert cnt is not None
        assert cnt.mission_type == mission_type
        out = []
        for seq in range(cnt.count):
            enc = self.mav.mission_request_encode if legacy else self.mav.mission_request_int_encode
            self.send(enc(target, 1, seq, mission_type))
            it = self.recv("MISSION_ITEM" if legacy else "MISSION_ITEM_INT", 3.0, cond=lambda m, s=seq: m.seq == s)
            assert it is not None, f"no item {seq}"
            out.append(it)
        self.send(self.mav.mission_ack_encode(target, 1, A.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def text(self, needle: str, timeout: float = 3.0):
        """The next STATUSTEXT containing needle (None if none came)."""
        return self.recv("STATUSTEXT", timeout, cond=lambda m: needle in m.text)

    def texts(self) -> list[str]:
        return [m.text for m in self.backlog if m.get_type() == "STATUSTEXT"]


@pytest.fixture
def sitl(tmp_path):
    """make(vid, speed, bridge_args, gcs_port, sensors): the three processes and a client on the API link
    (and, with gcs_port, a second one on the GCS link: the bridge started with --gcs-port); sensors:
    the plant's and the autopilot's --sensors (default: the processes' own, the truth)."""
    started = []

    def make(vid: int, speed: str = "0", bridge_args=(), gcs_port: int | None = None, sensors: str | None = None):
        extra = ["--gcs-port", str(gcs_port)] if gcs_port else []
        sense = ["--sensors", sensors] if sensors else []
        ps = [Proc(f"ap{vid}", "autopilot.process", ["--vehicle-id", str(vid), *sense], tmp_path),
              Proc(f"pl{vid}", "plant.process", ["--vehicle-id", str(vid), "--speed", speed, *sense], tmp_path),
              Proc(f"br{vid}", "gcs_bridge.process", ["--vehicle-id", str(vid), *extra, *bridge_args], tmp_path)]
        started.extend(ps)
        c = DevClient(14540 + vid)
        started.append(c)
        hb = c.recv("HEARTBEAT", 120, cond=lambda m: m.system_status != A.MAV_STATE_BOOT)
        assert hb is not None, "\n".join(p.log()[-2000:] for p in ps)
        c.backlog.clear()
        if gcs_port is None:
            return c, ps
        g = DevClient(gcs_port, sysid=255, compid=190)
        started.append(g)
        assert g.recv("HEARTBEAT", 10) is not None, "no heartbeat on the GCS link"
        return c, ps, g

    yield make
    for x in started:
        if isinstance(x, DevClient):
            x.close()
    for x in started:
        if isinstance(x, Proc):
            x.stop()
            assert not x.alive()
