"""The launcher's check of its vehicles' ports before anything starts (sitl/port_check.py): a taken port
is named with the process that holds it (found from /proc) and a free --vehicle-id, and the launcher
exits at once. The sockets here are this test's own, on loopback; vehicle ids 190-196."""

from __future__ import annotations

import os
import re
import socket

import pytest

from sitl import port_check
from sitl.launcher import main
from tricopter_common.transport import BASE_PORT


def _listen_tcp(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port))
    s.listen()
    return s


def test_the_ports_of_a_layout() -> None:
    one = port_check.vehicle_ports({190: [190, 191]}, bridge=True)
    assert [(p.proto, p.port) for p in one] == [("tcp", BASE_PORT + 190), ("udp", 18570 + 190), ("udp", 14580 + 190),
                                               ("udp", 18570 + 191), ("udp", 14580 + 191)]
    per_vehicle = port_check.vehicle_ports({190: [190], 191: [191]}, bridge=False)
    assert [(p.proto, p.port) for p in per_vehicle] == [("tcp", BASE_PORT + 190), ("tcp", BASE_PORT + 191)]


def test_a_taken_router_port_is_named_with_its_holder_and_the_launcher_exits_at_once(
        capsys: pytest.CaptureFixture[str]) -> None:
    with _listen_tcp(BASE_PORT + 196):
        (p, why), = port_check.taken(port_check.vehicle_ports({196: [196]}, bridge=False))
        assert p.port == BASE_PORT + 196 and f"held by pid {os.getpid()} (" in why
        assert main(["--vehicle-id", "196", "--no-bridge"]) == 2
        err = capsys.readouterr().err
        assert f"tcp/127.0.0.1:{BASE_PORT + 196} (vehicle 196's Zenoh router) is taken" in err
        assert f"pid {os.getpid()}" in err and re.search(r"another --vehicle-id \(e\.g\. --vehicle-id \d+\)", err)
    assert port_check.taken(port_check.vehicle_ports({196: [196]}, bridge=False)) == []


def test_a_bridge_s_udp_port_shared_with_so_reuseaddr_is_still_seen_taken() -> None:
    """The bridge binds its links with SO_REUSEADDR; a second bridge would share the port silently, so the
    check binds without it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", 14580 + 195))
    try:
        probs = port_check.taken(port_check.vehicle_ports({195: [195]}, bridge=True))
        assert [(p.proto, p.port, p.what) for p, _ in probs] == [("udp", 14580 + 195, "vehicle 195's API link")]
        assert f"pid {os.getpid()}" in probs[0][1]
    finally:
        s.close()


def test_the_message_without_an_owner_or_a_free_id() -> None:
    msg = port_check.running_vehicle_message([(port_check.Port("tcp", "127.0.0.1", 1, "x"), "in use")], None)
    assert "tcp/127.0.0.1:1 (x) is taken: in use" in msg and "another --vehicle-id\n" not in msg
    assert msg.endswith("another --vehicle-id")
