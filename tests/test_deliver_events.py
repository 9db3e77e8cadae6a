"""The autopilot's messages between two periods, delivered in arrival order (autopilot.fleet.deliver_events):
a command comes after the setpoints sent before it (MAVSDK sends one, then starts offboard), and every
kind reaches its handler."""

from __future__ import annotations

from autopilot.fleet import EVENT_HANDLERS, deliver_events


class FakeNode:
    def __init__(self) -> None:
        self.calls: list[tuple[str, bytes]] = []

    def __getattr__(self, name: str):
        if name in EVENT_HANDLERS.values():
            return lambda payload: self.calls.append((name, payload))
        raise AttributeError(name)


def test_every_message_in_arrival_order_per_vehicle():
    a, b = FakeNode(), FakeNode()
    deliver_events([a, b], [(0, "setpoint", b"s1"), (1, "setpoint", b"x1"), (0, "setpoint", b"s2"),
                            (0, "command", b"offboard"), (0, "manual", b"m"), (1, "mission", b"m0"),
                            (1, "command", b"commit"), (1, "target", b"t"), (0, "setpoint", b"s3")])
    assert a.calls == [("on_setpoint", b"s1"), ("on_setpoint", b"s2"), ("on_command", b"offboard"),
                       ("on_manual", b"m"), ("on_setpoint", b"s3")]
    assert b.calls == [("on_setpoint", b"x1"), ("on_mission_item", b"m0"), ("on_command", b"commit"),
                       ("on_target", b"t")]


def test_nothing_to_deliver():
    a = FakeNode()
    deliver_events([a], [])
    assert a.calls == []
