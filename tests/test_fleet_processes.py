"""A fleet through the launcher: `tricopter-sitl --count 3` runs one plant, one autopilot and one
bridge process for three vehicles, and each keeps what a user relies on (its system id, its API
port, its parameters file, its mission, its tlog). Vehicle ids 104-106, in lockstep (--speed 0).
Its own fleet fixture, shared by the tests of this module."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import development as mavlink

from tests.mavlink_client import DevClient
from tests.test_mavlink_mission import wp
from tricopter_common import storage

A = mavlink
ROOT = Path(__file__).resolve().parents[1]
FIRST, N = 104, 3
IDS = list(range(FIRST, FIRST + N))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    out = open(d / "launcher.out", "wb")  # noqa: SIM115  (the launcher's output until teardown closes it)
    p = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(FIRST), "--count", str(N),
                          "--speed", "0", "--log-dir", str(d / "logs"), "--params-dir", str(d / "params"),
                          "--ready-timeout", "300"],
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=out, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True)
    clients = {}
    try:
        for v in IDS:
            c = DevClient(14540 + v)
            clients[v] = c
            hb = c.recv("HEARTBEAT", 300, cond=lambda m, v=v: m.get_srcSystem() == v + 1 and
                        m.system_status != A.MAV_STATE_BOOT)
            assert hb is not None, (d / "launcher.out").read_text()[-3000:]
        for _ in range(600):  # its last line at the start (the flight logger after ready); bounded: 60 s
            if "flight logs:" in (d / "launcher.out").read_text():
                break
            time.sleep(0.1)
        assert "flight logs:" in (d / "launcher.out").read_text(), (d / "launcher.out").read_text()[-3000:]
        yield d, clients, p
    finally:
        for c in clients.values():
            c.close()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        out.close()


def test_a_fleet_is_one_process_each_and_every_vehicle_keeps_its_ids_and_parameters(fleet):
    d, clients, p = fleet
    logs = sorted(f.name for f in (d / "logs").glob("*.log"))
    assert logs == ["autopilot.log", "bridge.log", "logger.log", "plant.log"], logs
    # one flight logger for the fleet, a ULog per flight (read back in tests/test_mavsdk.py): none yet
    assert all(storage.list_logs(storage.flight_log_dir(d / "logs", v)) == [] for v in IDS)
    for v, c in clients.items():  # each on its own API port, as its own system
        c.backlog.clear()
        hb = c.recv("HEARTBEAT", 10)
        assert hb is not None and hb.get_srcSystem() == v + 1
        # pymavlink gives a message it has no definition of (ESC_INFO, ESC_STATUS: UNKNOWN_29x) no
        # header: its system id is the frame's byte 5
        assert all((bytes(m.data)[5] if m.get_type().startswith("UNKNOWN_") else m.get_srcSystem()) == v + 1
                   for m in c.backlog if m.get_type() != "BAD_DATA")
    # a parameter set on vehicle 105 is its own: persisted in its file only, the others keep theirs (a
    # failsafe timeout, which changes nothing for the flights of the next test)
    c = clients[105]
    c.send(c.mav.param_set_encode(106, 1, b"COM_OF_LOSS_T", 3.0, A.MAV_PARAM_TYPE_REAL32))
    m = c.recv("PARAM_VALUE", 10, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert m is not None and m.param_value == pytest.approx(3.0)
    c.send(c.mav.param_set_encode(106, 1, b"COM_OF_LOSS_T", 1e9, A.MAV_PARAM_TYPE_REAL32))  # refused: out of range
    m = c.recv("PARAM_VALUE", 10, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert m is not None and m.param_value == pytest.approx(3.0)
    saved = json.loads((d / "params" / "params-105.json").read_text())
    assert saved["COM_OF_LOSS_T"] == pytest.approx(3.0)
    for v in (104, 106):
        o = clients[v]
        o.send(o.mav.param_request_read_encode(v + 1, 1, b"COM_OF_LOSS_T", -1))
        m = o.recv("PARAM_VALUE", 10, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
        assert m is not None and m.param_value == pytest.approx(1.0)  # the default
        f = d / "params" / f"params-{v}.json"
        assert not f.exists() or "COM_OF_LOSS_T" not in json.loads(f.read_text())


def test_three_vehicles_fly_three_different_missions_at_once(fleet):
    d, clients, p = fleet
    plans = {}
    for i, (v, c) in enumerate(clients.items()):  # vehicle i: its own height and waypoints
        s, h = v + 1, 1.5 + 0.5 * i
        e, n = 2.0 + i, -1.0 * i
        plans[v] = (e, n, h)
        items = [wp(c, s, 0, 0.0, 0.0, h, command=A.MAV_CMD_NAV_TAKEOFF), wp(c, s, 1, e, 0.0, h),
                 wp(c, s, 2, e, n, h, hold_s=0.5), wp(c, s, 3, e, n, h, command=A.MAV_CMD_NAV_LAND)]
        ack = c.upload(s, items)
        assert ack is not None and ack.type == A.MAV_MISSION_ACCEPTED, (v, ack)
    for v, c in clients.items():
        # unread meanwhile (a mission start waits IN_PROGRESS while a first start compiles its flight
        # kernels): a full socket buffer would drop the answer
        c.drain()
        assert c.command(v + 1, A.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A.MAV_RESULT_ACCEPTED
        assert c.command(v + 1, A.MAV_CMD_MISSION_START, 0, 3).result == A.MAV_RESULT_ACCEPTED
    reached = {v: [] for v in clients}
    deadline = time.monotonic() + 600  # ~20 s of simulated time each: generous for a slow machine
    for _ in range(100000):  # only the reached items are read here: nothing piles up unread
        if time.monotonic() > deadline or all(len(r) == 4 for r in reached.values()):
            break
        for v, c in clients.items():
            m = c.recv("MISSION_ITEM_REACHED", 0.05)
            if m is not None and m.seq not in reached[v]:
                reached[v].append(m.seq)
    assert all(r == [0, 1, 2, 3] for r in reached.values()), reached
    for v, (e, n, _h) in plans.items():  # each landed where its own mission ended, and disarmed
        c = clients[v]
        c.drain()
        hb = c.recv("HEARTBEAT", 30, cond=lambda m: not m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, f"vehicle {v} not disarmed after its landing item"
        m = c.recv("LOCAL_POSITION_NED", 10)
        assert m is not None
        assert abs(m.y - e) < 0.3 and abs(m.x - n) < 0.3 and abs(-m.z - 0.15) < 0.05, (v, m)
    for v in IDS:  # each flight is its vehicle's log, closed at the disarm
        logs = storage.list_logs(storage.flight_log_dir(d / "logs", v))
        assert len(logs) == 1 and logs[0].size > 0, (v, logs)
        writing = [storage.is_being_written(f.path) for f in logs]
        for _ in range(50):  # bounded: the logger is a STATUS (0.1 s) behind the disarm
            if writing == [False]:
                break
            time.sleep(0.1)
            writing = [storage.is_being_written(f.path) for f in logs]
        assert writing == [False], v
    assert p.poll() is None
