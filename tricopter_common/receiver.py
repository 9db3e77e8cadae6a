"""The 1 kHz exchange's receive side: a Zenoh subscriber read on the loop's own thread.

Before, a subscriber callback put every message into a ``queue.SimpleQueue`` that the loop read:
each message then woke two Python threads (Zenoh's callback thread, which must take the GIL, then
the loop), which cost more per period than the rest of the round trip's Python
(bench/zenoh_exchange.py, bench/lockstep_rtf.py). Here the loop blocks in the handler's own
``recv()``, with the GIL released, and Zenoh's network thread wakes it directly.

The handler is a ``RingChannel``: when the loop falls behind, the oldest messages are dropped
(the loops answer only the newest anyway), and Zenoh's network thread never blocks on a full
channel, as it does on a full ``FifoChannel`` (holding up every other key of the session).

zenoh-python 1.10's ``recv()`` has no timeout, so a watchdog thread bounds the wait: when a wait
outlives its deadline, it puts a DELETE sample on the key, session-local, which wakes ``recv()``.
The loops' deadlines only move forward (each wait is for a later period or a later poll), so the
watchdog sleeps to the deadline it saw and wakes about once per timeout, not once per period, and
a wait costs the loop no signalling at all. A wake that arrives after the message it was meant to
replace is read as "nothing yet" and skipped. DELETE samples on the exchange keys are therefore
the watchdog's: the exchange only ever puts.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time

CAPACITY = 1024  # messages kept while the loop is busy (1 s at 1 kHz); older ones are dropped


class LoopReceiver:
    """Payloads of one key, read on the calling thread with :meth:`recv` (timeout) and
    :meth:`poll` (no wait)."""

    def __init__(self, session, key: str, capacity: int = CAPACITY) -> None:
        import zenoh

        self._session, self._key = session, key
        self._local = zenoh.Locality.SESSION_LOCAL
        self._delete = zenoh.SampleKind.DELETE
        self.sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._try_recv, self._recv = self.sub.try_recv, self.sub.recv
        self._deadline = math.inf  # perf_counter time the current wait ends (written by the loop only)
        self._watched = math.inf  # the deadline the watchdog sleeps to (inf: none, it is told of any)
        self._cv = threading.Condition()
        self._closed = False
        self.wakes = 0  # how often the watchdog had to wake a wait
        self._thread = threading.Thread(target=self._watch, name=f"wake {key}", daemon=True)
        self._thread.start()

    def poll(self) -> bytes | None:
        """The next payload if one is waiting, else None."""
        while True:
            s = self._try_recv()
            if s is None:
                return None
            if s.kind != self._delete:
                return s.payload.to_bytes()

    def recv(self, timeout_s: float) -> bytes | None:
        """The next payload, waiting up to ``timeout_s`` (wall); None if none came by then."""
        s = self._try_recv()
        if s is not None and s.kind != self._delete:
            return s.payload.to_bytes()
        if timeout_s <= 0:
            return self.poll()
        deadline = time.perf_counter() + timeout_s
        self._deadline = deadline
        if deadline < self._watched:  # the watchdog sleeps to a later time (or to none): tell it
            with self._cv:
                self._cv.notify()
        while True:
            s = self._recv()
            if s.kind != self._delete:
                return s.payload.to_bytes()
            if time.perf_counter() >= deadline:  # the watchdog's wake, and the wait is over
                return None

    def _watch(self) -> None:
        fired = None  # the deadline last woken
        with self._cv:
            while not self._closed:
                # _watched = inf first: a wait the loop starts from here on notifies (it takes the
                # lock, so the notification comes once this thread waits)
                self._watched = math.inf
                d = self._deadline
                if d == fired:  # nothing new to watch: until the next wait
                    self._cv.wait(3600.0)
                    continue
                left = d - time.perf_counter()
                if left > 0:
                    self._watched = d  # a later wait does not notify: it is seen when this one ends
                    self._cv.wait(min(left, 3600.0))
                    continue
                fired = d
                self.wakes += 1
                self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(Exception):  # the session is closing: the loop is ending too
            self._session.delete(self._key, allowed_destination=self._local)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(2.0)
        self.sub.undeclare()
