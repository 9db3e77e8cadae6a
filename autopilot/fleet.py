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
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from autopilot.inputs import InputQueue
from autopilot.node import AutopilotNode
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.messages import Kind

if TYPE_CHECKING:
    from tricopter_common.runtime import StopFlag


class FleetExchange:
    """States of vehicles ``first`` ... in, commands out, through the vehicles' nodes (in id order)."""

    def __init__(self, first: int, nodes: Sequence[AutopilotNode], publish: Callable[[bytes], None],
                 log: logging.Logger, readings: bool = False) -> None:
        self.first = first
        self.nodes = list(nodes)
        self.publish = publish
        self.drops = msg.DropCounter(log)
        for node in self.nodes:  # a refused STATES message counts in every vehicle's status
            node.fleet_drops = self.drops
        n = len(self.nodes)
        # Preallocated both ways (no allocation per period): the states are decoded in place into
        # ``dec`` and each vehicle's command is written straight into the ACTUATORS buffer.
        # flying on sensors, READINGS come instead of STATES: each node's estimator makes its state
        self.readings = readings
        self.topic = topics.SENSORS if readings else topics.STATES
        self.dec = msg.BatchDecoder(Kind.READINGS if readings else Kind.STATES, first, n)
        self._y = self.dec.field("r" if readings else "y")  # (N, 34) states or (N, 24) readings, in place
        self.enc = msg.BatchEncoder(Kind.ACTUATORS, first, n)
        self._out_u = self.enc.rec["u"]
        self._out_armed = self.enc.rec["armed"]
        self._out_seq = self.enc.rec["state_seq"]
        self.skipped = 0  # stale STATES not answered because a newer one was waiting
        self.answered = 0

    def on_states(self, batch: list[tuple[float, bytes]]) -> None:
        """STATES messages received since the last call, oldest first, with their receive times
        (wall): each is checked (a malformed one counted), only the newest valid one is answered."""
        got = None
        dec = self.dec
        for t_rx, b in batch:
            try:
                seq_t = dec.decode(b)  # a refused message leaves the last valid one in place
            except msg.MessageError as exc:
                self.drops.drop(self.topic.name, exc)
                continue
            if got is not None:
                self.skipped += 1
            got = (t_rx, seq_t)
            if self.readings:  # every period's readings into the estimators, answered or not
                for i, node in enumerate(self.nodes):
                    if dec.ok[i]:
                        node.estimate(seq_t[0], self._y[i])
        if got is None:
            return
        t_rx, (seq, t_ns) = got
        Y, ok = self._y, dec.ok
        out_u, out_armed, out_seq = self._out_u, self._out_armed, self._out_seq
        for i, node in enumerate(self.nodes):
            u = None
            if ok[i]:
                u = node.on_readings(t_rx, seq, t_ns) if self.readings else node.on_state(t_rx, seq, t_ns, Y[i])
            if u is not None:
                out_u[i] = u
                out_armed[i] = node.ap.fm.armed
                out_seq[i] = seq
            elif ok[i]:  # no estimate yet (before the first vision sample): no command, rotors stopped
                out_u[i] = 0.0
                out_armed[i] = False
                out_seq[i] = msg.NO_COMMAND
            else:
                node.on_bad_state(msg.MessageError("non_finite", f"vehicle {node.vid}'s record"))
                out_u[i] = 0.0
                out_armed[i] = False
                out_seq[i] = msg.NO_COMMAND
        self.publish(self.enc.pack(seq, t_ns))
        self.answered += 1
        for i, node in enumerate(self.nodes):  # the rest once the commands are out: the plant is stepping
            if ok[i] and out_seq[i] == seq:
                node.after_state()


EVENT_HANDLERS = {"command": "on_command", "setpoint": "on_setpoint", "mission": "on_mission_item", "link": "on_link",
                  "ext_vision": "on_ext_vision", "manual": "on_manual", "target": "on_target",
                  "battery": "on_battery"}  # AutopilotNode's


def deliver_events(nodes: Sequence[AutopilotNode], events: Sequence[tuple[int, str, bytes]]) -> None:
    """The messages that came since the last period, ``(vehicle index, kind, payload)``, handed over in
    arrival order: a command after the setpoints that came before it, so that OFFBOARD sees the
    setpoint sent just before it (MAVSDK sends one, then starts offboard). A setpoint is only checked
    and kept on arrival; the flight manager flies the newest ones once per period, so a stream of
    them never backs up behind the control loop."""
    for i, kind, payload in events:
        getattr(nodes[i], EVENT_HANDLERS[kind])(payload)


def serve(rx: Any, inputs: InputQueue, fleet: FleetExchange, stop: StopFlag, wait_s: float = 0.02) -> None:
    """The autopilot's loop until ``stop``: each turn, the inputs that came (in arrival order, before
    the next update: deliver_events), then the states (``rx``: tricopter_common/receiver.py; when
    behind, a paced plant or a busy machine, each queued message is checked and the newest answered),
    then each node's tick (its wall-clock work: the link's and the loader's)."""
    nodes, limit = fleet.nodes, 256 * len(fleet.nodes)  # bounded per turn
    while not stop:
        b = rx.recv(wait_s)
        t_rx = time.perf_counter()
        events = inputs.drain(limit)
        if events:
            deliver_events(nodes, events)
        if b is not None:
            batch = [(t_rx, b)]
            for _ in range(1000):
                b = rx.poll()
                if b is None:
                    break
                batch.append((time.perf_counter(), b))
            fleet.on_states(batch)
        for node in nodes:
            node.tick()
