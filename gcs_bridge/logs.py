"""The MAVLink log protocol (https://mavlink.io/en/services/log.html) over the vehicle's ULogs.

What QGroundControl's Log Download page and MAVSDK's log_files plugin use, as PX4's
mavlink_log_handler.cpp serves it:
- LOG_REQUEST_LIST: one LOG_ENTRY per log in [start, end] (ids from 0, oldest first; ``num_logs``
  and ``last_log_num``), or one LOG_ENTRY with ``num_logs`` 0 when there is none. The listing is a
  snapshot: ids and sizes stay those of the requester's last listing until it lists again.
- LOG_REQUEST_DATA(id, ofs, count): LOG_DATA of at most 90 bytes each, from ``ofs`` on, until
  ``count`` bytes or the listed size; a request past the end gets one LOG_DATA with count 0. A new
  request replaces the requester's one in progress (MAVSDK re-requests the pieces it missed).
- LOG_REQUEST_END: the requester's transfer ends. LOG_ERASE: every log nobody is writing is removed.

Each requester (a client's address on its link) has its own listing and transfer, and gets its
LOG_DATA only: two clients download two logs at once. The pieces go out at most ``rate_bytes_s``
(a token bucket on the wall clock, with :meth:`tick`), since a UDP client's receive buffer
overflows from a burst of a whole log. The directory is injected (tricopter_common/storage.py).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

from pymavlink.dialects.v20 import development as mavlink

from tricopter_common import storage

E = mavlink.MAVLink(None)  # an encoder only: the reply target frames and sends
PIECE = 90  # LOG_DATA's data field [bytes]
RATE_BYTES_S = 1_000_000  # the pieces' rate per vehicle (PX4 SITL's UDP links are 4 MB/s; a GCS's buffer is not)
BURST_PIECES = 64  # the token bucket's depth
MAX_REQUESTERS = 8
IDLE_S = 30.0  # a requester silent this long, with nothing left to send, is forgotten (its file closed)


class ReplyTarget(Protocol):
    """Where an answer goes (compared with ==: one client, one target)."""

    def send(self, m: Any) -> None: ...


@dataclass
class Transfer:
    """A requester's listing and its transfer in progress."""

    logs: list[storage.LogFile]
    last_heard: float
    log_id: int = -1
    fd: int | None = None
    ofs: int = 0
    remaining: int = 0
    listing: list[int] = field(default_factory=list)  # LOG_ENTRY ids still to send

    def close_file(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
        self.log_id = -1


class LogServer:
    """One vehicle's log protocol over ``list_logs()`` (its flight-log directory)."""

    def __init__(self, list_logs: Callable[[], list[storage.LogFile]], remove: Callable[[Path], bool],
                 statustext: Callable[[ReplyTarget, int, str], None], log,
                 clock: Callable[[], float] = time.monotonic, rate_bytes_s: float = RATE_BYTES_S) -> None:
        self.list_logs, self.remove, self.statustext, self.log, self.clock = list_logs, remove, statustext, log, clock
        self.rate_pieces_s = rate_bytes_s / PIECE
        self.tokens = float(BURST_PIECES)
        self.refilled = clock()
        self.transfers: dict[Any, Transfer] = {}
        self.counters = {"listings": 0, "pieces": 0, "bytes": 0, "erased": 0, "refused": 0}
        self.handlers = {"LOG_REQUEST_LIST": self.on_request_list, "LOG_REQUEST_DATA": self.on_request_data,
                         "LOG_REQUEST_END": self.on_request_end, "LOG_ERASE": self.on_erase}

    def handle(self, peer: ReplyTarget, m: Any) -> bool:
        """Handle a log-protocol message; False if it is not one."""
        h = self.handlers.get(m.get_type())
        if h is None:
            return False
        h(peer, m)
        return True

    def _transfer(self, peer: ReplyTarget, relist: bool = False) -> Transfer | None:
        tr = self.transfers.get(peer)
        now = self.clock()
        if tr is None:
            if len(self.transfers) >= MAX_REQUESTERS:
                self.counters["refused"] += 1
                self.statustext(peer, mavlink.MAV_SEVERITY_WARNING,
                                f"log download refused: {MAX_REQUESTERS} clients at once")
                return None
            tr = self.transfers[peer] = Transfer(self.list_logs(), now)
        elif relist:  # new ids: an open file may now be another id's
            tr.close_file()
            tr.remaining = 0
            tr.logs = self.list_logs()
        tr.last_heard = now
        return tr

    def on_request_list(self, peer: ReplyTarget, m: Any) -> None:
        tr = self._transfer(peer, relist=True)
        if tr is None:
            return
        self.counters["listings"] += 1
        n = len(tr.logs)
        if n == 0:  # MAVSDK and QGroundControl wait for this entry to know there are none
            return peer.send(E.log_entry_encode(0, 0, 0, 0, 0))
        lo, hi = min(int(m.start), n - 1), min(int(m.end), n - 1)
        tr.listing = list(range(lo, hi + 1))
        self._send_listing(peer, tr)

    def _send_listing(self, peer: ReplyTarget, tr: Transfer) -> None:
        n = len(tr.logs)
        last = tr.listing[-1] if tr.listing else 0
        for i in tr.listing:
            f = tr.logs[i]
            peer.send(E.log_entry_encode(i, n, last, f.time_utc, f.size))
        tr.listing = []

    def on_request_data(self, peer: ReplyTarget, m: Any) -> None:
        tr = self._transfer(peer)
        if tr is None:
            return
        i, ofs, count = int(m.id), int(m.ofs), int(m.count)
        if not 0 <= i < len(tr.logs):
            self.counters["refused"] += 1
            return self.statustext(peer, mavlink.MAV_SEVERITY_WARNING,
                                   f"log {i}: no such log (there are {len(tr.logs)})")
        f = tr.logs[i]
        if tr.log_id != i:
            tr.close_file()
            try:
                tr.fd = os.open(f.path, os.O_RDONLY)
            except OSError as exc:
                self.counters["refused"] += 1
                return self.statustext(peer, mavlink.MAV_SEVERITY_WARNING, f"log {i}: {exc.strerror}")
            tr.log_id = i
        tr.ofs = ofs
        tr.remaining = max(0, min(count, f.size - ofs))
        if tr.remaining == 0:  # past the end: one empty piece says so
            peer.send(E.log_data_encode(i, ofs, 0, bytes(PIECE)))

    def on_request_end(self, peer: ReplyTarget, m: Any) -> None:  # noqa: ARG002
        tr = self.transfers.pop(peer, None)
        if tr is not None:
            tr.close_file()

    def on_erase(self, peer: ReplyTarget, m: Any) -> None:  # noqa: ARG002
        for tr in self.transfers.values():
            tr.close_file()
        self.transfers.clear()
        logs = self.list_logs()
        kept = [f for f in logs if not self.remove(f.path)]
        self.counters["erased"] += len(logs) - len(kept)
        self.log.info("LOG_ERASE: %d logs removed, %d being written kept", len(logs) - len(kept), len(kept))
        if kept:
            self.statustext(peer, mavlink.MAV_SEVERITY_INFO, "logs erased; the one being written is kept")

    def tick(self) -> None:
        """Send the transfers' next pieces, as the rate allows; forget silent requesters."""
        now = self.clock()
        self.tokens = min(float(BURST_PIECES), self.tokens + (now - self.refilled) * self.rate_pieces_s)
        self.refilled = now
        for peer, tr in list(self.transfers.items()):
            if tr.remaining == 0 and now - tr.last_heard > IDLE_S:
                tr.close_file()
                del self.transfers[peer]
        active = [(p, tr) for p, tr in self.transfers.items() if tr.remaining > 0 and tr.fd is not None]
        while active and self.tokens >= 1.0:
            for p, tr in list(active):  # round robin: two downloads share the rate
                n = min(PIECE, tr.remaining)
                data = os.pread(cast(int, tr.fd), n, tr.ofs)  # active: fd is not None
                p.send(E.log_data_encode(tr.log_id, tr.ofs, len(data), data.ljust(PIECE, b"\0")))
                self.tokens -= 1.0
                self.counters["pieces"] += 1
                self.counters["bytes"] += len(data)
                tr.ofs += len(data)
                tr.remaining = 0 if len(data) < n else tr.remaining - len(data)
                if tr.remaining == 0:
                    active.remove((p, tr))
                if self.tokens < 1.0:
                    break

    def close(self) -> None:
        for tr in self.transfers.values():
            tr.close_file()
        self.transfers.clear()
