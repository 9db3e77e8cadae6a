"""A fleet's inputs other than its states, from Zenoh into one queue, in the order they came.

Each vehicle has one subscriber for all its ground inputs (topics.inbound_key: the commands,
setpoints, mission items, external vision, sticks and follow targets, as the bridge and the tools
send them), so they queue in the order sent: the setpoint before the command that starts offboard
on it, the mission items before the command that commits them. The other topics a node hears
(:data:`OTHER_TOPICS`) have a subscriber each. Zenoh calls the subscribers on its threads; the loop
drains the queue once a period (:meth:`InputQueue.drain`) and hands the events to the nodes
(autopilot/fleet.py deliver_events). A key under the inbound prefix that no topic has is dropped,
logged once per key.
"""

from __future__ import annotations

import queue
from logging import Logger
from typing import Any

from tricopter_common import topics

# the topics besides the inbound ones a node hears, each with its subscriber, and the event kind
# (autopilot/fleet.py EVENT_HANDLERS) it queues as
OTHER_TOPICS = (topics.LINK, topics.BATTERY)

Event = tuple[int, str, bytes]  # (the vehicle's index in the fleet, the event kind, the payload)


class InputQueue:
    """The fleet ``ids``' inputs, subscribed on ``session`` and queued for the loop's thread."""

    def __init__(self, session: Any, ids: list[int], log: Logger) -> None:
        self.ids, self.log = ids, log
        self._q: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self.unknown_keys: set[str] = set()
        self.subs = []
        for i, v in enumerate(ids):
            self.subs.append(session.declare_subscriber(topics.inbound_key(v), self._inbound(i)))
            self.subs += [session.declare_subscriber(t.key(v), self._other(i, t.name)) for t in OTHER_TOPICS]

    def _other(self, i: int, kind: str):
        return lambda s: self._q.put((i, kind, s.payload.to_bytes()))

    def _inbound(self, i: int):
        def put(s: Any) -> None:
            key = str(s.key_expr)
            kind = key.rsplit("/", 1)[-1]
            if kind in topics.INBOUND_TOPICS:
                self._q.put((i, kind, s.payload.to_bytes()))
            elif key not in self.unknown_keys:
                self.unknown_keys.add(key)
                self.log.warning("vehicle %d: dropped a message on %s: no such input topic (%s)", self.ids[i], key,
                                 ", ".join(topics.INBOUND_TOPICS))
        return put

    def put(self, event: Event) -> None:
        """Queue an event as a subscriber would (tests, tools)."""
        self._q.put(event)

    def drain(self, limit: int) -> list[Event]:
        """What came since the last call, in arrival order, at most ``limit`` (the rest waits)."""
        events: list[Event] = []
        if self._q.empty():
            return events
        for _ in range(limit):
            try:
                events.append(self._q.get_nowait())
            except queue.Empty:
                break
        return events

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
