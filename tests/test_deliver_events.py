"""The autopilot's messages between two periods, delivered in arrival order (autopilot.fleet.deliver_events):
a command comes after the setpoints sent before it, and of a run of setpoints the newest is applied."""

from __future__ import annotations

from autopilot.fleet import deliver_events


class FakeNode:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def on_setpoint(self, payload: bytes, apply: bool = True) -> None:
        self.calls.append(("setpoint", payload, apply))

    def on_command(self, payload: bytes) -> None:
        self.calls.append(("command", payload))

    def on_mission_item(self, payload: bytes) -> None:
        self.calls.append(("mission", payload))

    def on_link(self, payload: bytes) -> None:
        self.calls.append(("link", payload))


def test_a_command_sees_the_setpoints_sent_before_it_and_runs_of_setpoints_apply_the_newest():
    a, b = FakeNode(), FakeNode()
    deliver_events([a, b], [(0, "setpoint", b"s1"), (1, "setpoint", b"x1"), (0, "setpoint", b"s2"),
                            (0, "command", b"offboard"), (0, "setpoint", b"s3"), (1, "mission", b"m0"),
                            (1, "command", b"commit"), (1, "setpoint", b"x2"), (1, "setpoint", b"x3")])
    assert a.calls == [("setpoint", b"s1", False), ("setpoint", b"s2", True), ("command", b"offboard"),
                       ("setpoint", b"s3", True)]
    assert b.calls == [("setpoint", b"x1", True), ("mission", b"m0"), ("command", b"commit"),
                       ("setpoint", b"x2", False), ("setpoint", b"x3", True)]


def test_nothing_to_deliver():
    a = FakeNode()
    deliver_events([a], [])
    assert a.calls == []
