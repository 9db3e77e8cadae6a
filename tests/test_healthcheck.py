"""The container health check's pure parts (sitl/healthcheck.py): which SITL process runs in a container,
found from its command line, and what makes each one healthy, on a given socket table.

The bridge's HEARTBEAT check is tested over UDP in tests/test_mavlink.py; these are the roles that look at
/proc/net/tcp: the autopilot (its Zenoh router port listening), the plant and the flight logger (connected
to it) and the live view (connected, and its WebSocket port listening)."""

from __future__ import annotations

import pytest

from sitl import healthcheck

LISTEN, ESTABLISHED = 0x0A, 0x01


@pytest.mark.parametrize(("argv", "role", "args"), [
    (["/opt/venv/bin/python", "/opt/venv/bin/tricopter-bridge", "--vehicle-id", "0"], "bridge", ["--vehicle-id", "0"]),
    (["python", "-m", "autopilot.process", "--vehicle-id", "2"], "autopilot", ["--vehicle-id", "2"]),
    (["/opt/venv/bin/python", "/opt/venv/bin/tricopter-plant"], "plant", []),
    (["/opt/venv/bin/python", "/opt/venv/bin/tricopter-view", "--view-port", "9000"], "view", ["--view-port", "9000"]),
    (["python", "-m", "sitl.view.process"], "view", []),
    (["/opt/venv/bin/python", "/opt/venv/bin/tricopter-logger"], "logger", []),
    (["python", "-m", "sitl.logger", "--vehicle-id", "1"], "logger", ["--vehicle-id", "1"]),
])
def test_the_role_is_found_from_the_command_line(argv: list[str], role: str, args: list[str]) -> None:
    assert healthcheck.find_role([["/sbin/catatonit", "--"], argv]) == (role, args)


def test_the_bridge_is_found_first_in_the_one_container_image() -> None:
    """The image's default command runs every process (the launcher): the bridge's check is the one that
    says whether the vehicle is on the wire."""
    procs = [["python", "-m", "sitl.view.process"], ["python", "-m", "sitl.logger"],
             ["python", "-m", "plant.process"], ["python", "-m", "gcs_bridge.process", "--heartbeat-mirror", "x"]]
    assert healthcheck.find_role(procs)[0] == "bridge"
    assert healthcheck.find_role([["bash"], ["sleep", "1"]]) is None


def _socks(monkeypatch: pytest.MonkeyPatch, rows: list[tuple[int, int, int]]) -> None:
    monkeypatch.setattr(healthcheck, "tcp_sockets", lambda: rows)


def test_the_logger_is_healthy_when_connected_to_its_router(monkeypatch: pytest.MonkeyPatch) -> None:
    args = ["--vehicle-id", "3", "--zenoh-connect", "tcp/autopilot:7450"]
    _socks(monkeypatch, [(40000, 7450, ESTABLISHED)])
    ok, text = healthcheck.check_zenoh("logger", args)
    assert ok and text.startswith("logger 3: connected")
    _socks(monkeypatch, [(40000, 7451, ESTABLISHED), (40001, 7450, 0x06)])  # another port; TIME_WAIT
    ok, text = healthcheck.check_zenoh("logger", args)
    assert not ok and "no connection" in text and "[7450]" in text
    # without --zenoh-connect: the native default, the router of vehicle N on 7450 + N
    _socks(monkeypatch, [(40000, 7453, ESTABLISHED)])
    assert healthcheck.check_zenoh("logger", ["--vehicle-id", "3"])[0]


def test_the_view_needs_its_websocket_port_listening(monkeypatch: pytest.MonkeyPatch) -> None:
    args = ["--vehicle-id", "0", "--view-host", "0.0.0.0", "--zenoh-connect", "tcp/autopilot:7450"]
    _socks(monkeypatch, [(40000, 7450, ESTABLISHED)])
    ok, text = healthcheck.check_zenoh("view", args)
    assert not ok and "WebSocket port 8765" in text
    _socks(monkeypatch, [(40000, 7450, ESTABLISHED), (8765, 0, LISTEN)])
    ok, text = healthcheck.check_zenoh("view", args)
    assert ok and "WebSocket listening on port 8765" in text
    # its own --view-port; the router connection still needed
    _socks(monkeypatch, [(40000, 7450, ESTABLISHED), (8765, 0, LISTEN)])
    assert not healthcheck.check_zenoh("view", [*args, "--view-port", "9001"])[0]
    _socks(monkeypatch, [(9001, 0, LISTEN)])
    assert not healthcheck.check_zenoh("view", [*args, "--view-port=9001"])[0]
    _socks(monkeypatch, [(40000, 7450, ESTABLISHED), (9001, 0, LISTEN)])
    assert healthcheck.check_zenoh("view", [*args, "--view-port=9001"])[0]


def test_the_autopilot_is_healthy_when_its_router_port_listens(monkeypatch: pytest.MonkeyPatch) -> None:
    _socks(monkeypatch, [(7450, 0, LISTEN)])
    assert healthcheck.check_zenoh("autopilot", ["--zenoh-listen", "tcp/0.0.0.0:7450"])[0]
    _socks(monkeypatch, [(7450, 0, ESTABLISHED)])
    assert not healthcheck.check_zenoh("autopilot", ["--zenoh-listen", "tcp/0.0.0.0:7450"])[0]
