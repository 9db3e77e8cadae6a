"""A fleet's 1 kHz exchange on the autopilot's side: one message of states in, one of commands out.

The plant of a fleet publishes the states of all its vehicles in one STATES message per period;
each vehicle's :class:`autopilot.node.AutopilotNode` computes its command, and one ACTUATORS
message answers them all (same sequence number), so the plant can run in lockstep with one round
trip per period whatever the fleet's size. A vehicle whose record is refused (a non-finite state)
gets no command (``NO_COMMAND``: the plant stops its rotors) and the others are not affected.
The publisher and the wall clock are injected; :mod:`autopilot.process` wires them to Zenoh.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np

from autopilot.node import AutopilotNode
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.messages import Kind


class FleetExchange:
    """States of vehicles ``first`` ... in, commands out, through the vehicles' nodes (in id order)."""

    def __init__(self, first: int, nodes: Sequence[AutopilotNode], publish: Callable[[bytes], None],
                 log: logging.Logger) -> None:
        self.first = first
        self.nodes = list(nodes)
        self.publish = publish
        self.drops = msg.DropCounter(log)
        for node in self.nodes:  # a refused STATES message counts in every vehicle's status
            node.fleet_drops = self.drops
        self.enc = msg.BatchEncoder(Kind.ACTUATORS, first, len(self.nodes))
        self._u = np.zeros((len(self.nodes), 9))
        self._armed = np.zeros(len(self.nodes), dtype=np.uint8)
        self.skipped = 0  # stale STATES not answered because a newer one was waiting
        self.answered = 0

    def on_states(self, batch: list[tuple[float, bytes]]) -> None:
        """STATES messages received since the last call, oldest first, with their receive times
        (wall): each is checked (a malformed one counted), only the newest valid one is answered."""
        got = None
        n = len(self.nodes)
        for t_rx, b in batch:
            try:
                h, recs, ok = msg.decode_batch(b, Kind.STATES)
                if h.vehicle != self.first or h.count != n:
                    raise msg.MessageError("wrong_fleet", f"vehicles {h.vehicle}+{h.count}, this autopilot has "
                                                          f"{self.first}+{n}")
            except msg.MessageError as exc:
                self.drops.drop(topics.STATES.name, exc)
                continue
            if got is not None:
                self.skipped += 1
            got = (t_rx, h, recs, ok)
        if got is None:
            return
        t_rx, h, recs, ok = got
        Y = recs["y"]  # (N, 34) views of the message
        out = self.enc.rec
        U, armed = self._u, self._armed
        for i, node in enumerate(self.nodes):
            if ok[i]:
                U[i] = node.on_state(t_rx, h.seq, h.t_ns, Y[i])
                armed[i] = node.ap.fm.armed
            else:
                node.on_bad_state(msg.MessageError("non_finite", f"vehicle {node.vid}'s state"))
                U[i] = 0.0
                armed[i] = False
        out["u"] = U  # one copy each into the message, not one per vehicle
        out["armed"] = armed
        out["state_seq"] = np.where(ok, h.seq & 0xFFFFFFFF, msg.NO_COMMAND)
        self.publish(self.enc.pack(h.seq, h.t_ns))
        self.answered += 1
