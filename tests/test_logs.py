"""Flight logs: their directory (tricopter_common/storage.py), the logger's one log per flight
(sitl/logger.py FleetLogger) and the MAVLink log protocol over them (gcs_bridge/logs.py), without
processes. The real clients' downloads are in tests/test_mavsdk.py."""

from __future__ import annotations

import datetime as dt
import logging
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink
from pyulog import ULog

from gcs_bridge.logs import BURST_PIECES, IDLE_S, MAX_REQUESTERS, PIECE, LogServer
from sitl.logger import FleetLogger, LogMode
from tricopter_common import messages as msg
from tricopter_common import storage, topics
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition

LOG = logging.getLogger("test")
T0 = dt.datetime(2026, 12, 25, 3, 4, 5, tzinfo=dt.UTC)


# --- the directory -------------------------------------------------------------------------------


def test_the_data_directory_follows_the_environment_then_xdg_then_home():
    assert storage.data_dir({storage.DATA_DIR_ENV: "/d", "XDG_DATA_HOME": "/x", "HOME": "/h"}) == storage.Path("/d")
    assert storage.data_dir({"XDG_DATA_HOME": "/x", "HOME": "/h"}) == storage.Path("/x/tricopter-sitl")
    assert storage.data_dir({"HOME": "/h"}) == storage.Path("/h/.local/share/tricopter-sitl")
    assert storage.flight_log_dir(storage.Path("/r"), 7) == storage.Path("/r/vehicle-7/log")


def test_logs_are_named_by_their_utc_start_and_listed_oldest_first(tmp_path):
    later = T0 + dt.timedelta(days=1, seconds=3)
    paths = [storage.new_log_path(tmp_path, w) for w in (later, T0)]
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x" * 10)
    same_second = storage.new_log_path(tmp_path, T0)  # a second log begun in the same second
    assert same_second.name == "03_04_05_1.ulg" and paths[1].as_posix().endswith("2026-12-25/03_04_05.ulg")
    same_second.write_bytes(b"yy")
    logs = storage.list_logs(tmp_path)
    assert [f.path for f in logs] == [paths[1], same_second, paths[0]]
    assert [f.time_utc for f in logs] == [int(T0.timestamp())] * 2 + [int(later.timestamp())]
    assert [f.size for f in logs] == [10, 2, 10]
    assert storage.list_logs(tmp_path / "none") == []


def test_a_log_being_written_is_never_removed_and_the_bound_removes_the_oldest(tmp_path):
    paths = []
    for k in range(4):
        p = storage.new_log_path(tmp_path, T0 + dt.timedelta(minutes=k))
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"z" * 100)
        paths.append(p)
    fh = storage.open_locked(storage.new_log_path(tmp_path, T0 - dt.timedelta(hours=1)))  # the oldest, open
    try:
        assert storage.is_being_written(storage.Path(fh.name)) and not storage.is_being_written(paths[0])
        # in another process too (the bridge's LOG_ERASE): flock is per open file, across processes
        probe = ("import sys; from tricopter_common import storage; "
                 "sys.exit(storage.is_being_written(storage.Path(sys.argv[1])))")
        assert subprocess.run([sys.executable, "-c", probe, fh.name], timeout=60).returncode == 1
        assert storage.bound_logs(tmp_path, max_files=2, max_bytes=10**6) == paths[:3]  # 5 -> 2, the open one kept
        assert [f.path for f in storage.list_logs(tmp_path)] == [storage.Path(fh.name), paths[3]]
        assert not storage.remove_log(storage.Path(fh.name))
    finally:
        fh.close()
    assert not storage.is_being_written(storage.Path(fh.name))  # closed: the lock went with it
    assert storage.bound_logs(tmp_path, max_files=10, max_bytes=50) == [storage.Path(fh.name), paths[3]]
    assert list(tmp_path.iterdir()) == []  # the empty date directories went too


# --- the logger: one log per flight --------------------------------------------------------------


def _status(t_s: float, armed: bool, mode=FlightMode.HOLD, text: str = "") -> bytes:
    rec = np.zeros((), msg.PAYLOADS[msg.Kind.STATUS])
    rec["mode"], rec["armed"], rec["x_ref"], rec["q_ref"] = int(mode), int(armed), (0, 0, 1), (1, 0, 0, 0)
    rec["text"] = text.encode()
    return msg.encode(msg.Kind.STATUS, rec, seq=0, t_ns=int(t_s * 1e9), vehicle=3)


def _state(t_s: float, z: float) -> bytes:
    y = np.zeros(N_STATE)
    y[STATE.X], y[STATE.Q] = (0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0)
    return msg.encode(msg.Kind.STATE, {"y": y}, seq=0, t_ns=int(t_s * 1e9), vehicle=3)


def _param(name: str, value: float) -> bytes:
    rec = np.zeros((), msg.PAYLOADS[msg.Kind.PARAM])
    rec["name"], rec["value"], rec["ptype"] = name.encode(), value, int(msg.ParamType.REAL)
    return msg.encode(msg.Kind.PARAM, rec, seq=0, t_ns=0, vehicle=3)


def _fly(fl: FleetLogger, t0: float, n: int = 20) -> None:
    """A flight of vehicle 3 at 50 Hz: armed from t0 for n states, then disarmed."""
    fl.on(3, topics.STATUS.name, _status(t0, True, FlightMode.TAKEOFF, "armed"))
    for k in range(n):
        fl.on(3, topics.TELEMETRY.name, _state(t0 + 0.02 * (k + 1), 0.1 * k))
    fl.on(3, topics.STATUS.name, _status(t0 + 0.02 * (n + 1), False, FlightMode.IDLE, "disarmed"))


def test_each_flight_is_its_own_log_with_the_vehicles_parameters(tmp_path):
    clock = iter([T0, T0 + dt.timedelta(seconds=70)])
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: next(clock))
    for k in range(10):  # on the ground, disarmed: nothing logged
        fl.on(3, topics.TELEMETRY.name, _state(0.02 * k, 0.0))
        fl.on(3, topics.STATUS.name, _status(0.02 * k, False))
    fl.on(3, topics.PARAM.name, _param("POS_KX", 80.0))  # the vehicle's value before the first flight
    assert storage.list_logs(storage.flight_log_dir(tmp_path, 3)) == [] and fl.params_heard[3]
    _fly(fl, 1.0)
    fl.on(3, topics.PARAM.name, _param("POS_KX", 70.0))  # between the flights
    _fly(fl, 5.0, n=30)
    fl.on(3, topics.TELEMETRY.name, _state(9.0, 0.0))  # after the second: nothing
    logs = storage.list_logs(storage.flight_log_dir(tmp_path, 3))
    assert [f.path for f in logs] == fl.closed and len(logs) == 2 and not fl.files
    assert logs[1].time_utc - logs[0].time_utc == 70
    for f, (t0, n, kx) in zip(logs, ((1.0, 20, 80.0), (5.0, 30, 70.0)), strict=True):
        u = ULog(str(f.path))
        gt = next(d for d in u.data_list if d.name == "vehicle_local_position_groundtruth").data
        assert len(gt["timestamp"]) == n and gt["timestamp"][0] == int((t0 + 0.02) * 1e6)
        vs = next(d for d in u.data_list if d.name == "vehicle_status").data
        assert list(vs["arming_state"]) == [2, 1]  # armed, then the disarm that closed it
        assert u.initial_parameters["POS_KX"] == kx and u.start_timestamp == int(t0 * 1e6)


def test_boot_mode_is_one_log_from_the_first_state_to_the_stop(tmp_path):
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, mode=LogMode.BOOT, utc_now=lambda: T0)
    fl.on(3, topics.STATUS.name, _status(0.0, False))  # before the first state: nothing yet
    fl.on(3, topics.TELEMETRY.name, _state(0.5, 0.0))
    _fly(fl, 1.0)
    _fly(fl, 3.0)
    fl.close()
    (f,) = storage.list_logs(storage.flight_log_dir(tmp_path, 3))
    gt = next(d for d in ULog(str(f.path)).data_list if d.name == "vehicle_local_position_groundtruth").data
    assert len(gt["timestamp"]) == 41 and gt["timestamp"][0] == 500_000


def test_the_logger_keeps_at_most_its_bound_of_logs(tmp_path):
    k = iter(range(100))
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, max_files=3,
                     utc_now=lambda: T0 + dt.timedelta(minutes=next(k)))
    for i in range(5):
        _fly(fl, 1.0 + 2 * i)
    logs = storage.list_logs(storage.flight_log_dir(tmp_path, 3))
    assert [f.path for f in logs] == fl.closed[-3:]


def test_a_message_that_does_not_decode_is_counted_and_loses_nothing(tmp_path):
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: T0)
    fl.on(3, topics.STATUS.name, _status(1.0, True))
    fl.on(3, topics.TELEMETRY.name, b"\x00" * 7)
    fl.on(3, topics.STATUS.name, b"garbage")
    fl.on(3, topics.TELEMETRY.name, _state(1.02, 0.5))
    fl.on(3, topics.STATUS.name, _status(1.04, False))
    assert fl.drops.total == 2 and len(fl.closed) == 1
    assert len(next(d for d in ULog(str(fl.closed[0])).data_list if d.name == "vehicle_local_position").data["x"]) == 1


# --- the log protocol -----------------------------------------------------------------------------


class Peer:
    def __init__(self) -> None:
        self.sent: list = []

    def send(self, m) -> None:
        self.sent.append(m)

    def of(self, t: str) -> list:
        return [m for m in self.sent if m.get_type() == t]


M = mavlink.MAVLink(None)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _server(tmp_path, sizes, rate=1e9):
    d = tmp_path / "log"
    blobs = []
    for k, n in enumerate(sizes):
        p = storage.new_log_path(d, T0 + dt.timedelta(minutes=k))
        p.parent.mkdir(parents=True, exist_ok=True)
        b = os.urandom(n)
        p.write_bytes(b)
        blobs.append(b)
    texts = []
    clock = Clock()
    srv = LogServer(lambda: storage.list_logs(d), storage.remove_log, lambda to, _sev, t: texts.append((to, t)), LOG,
                    clock=clock, rate_bytes_s=rate)
    return srv, blobs, texts, clock, d


def _pump(srv, clock, n=10000):
    for _ in range(n):  # bounded
        before = srv.counters["pieces"]
        clock.t += 0.01
        srv.tick()
        if srv.counters["pieces"] == before and not any(tr.remaining for tr in srv.transfers.values()):
            return


def _assemble(peer: Peer, log_id: int) -> bytes:
    out = bytearray()
    for m in peer.of("LOG_DATA"):
        assert m.id == log_id and m.ofs % PIECE == 0 and m.ofs == len(out)  # in order, aligned, no gap
        out += bytes(m.data[:m.count])
    return bytes(out)


def test_the_listing_is_every_log_oldest_first_and_an_empty_one_says_none(tmp_path):
    srv, blobs, _, _, _ = _server(tmp_path, [1000, 250, 91])
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    es = p.of("LOG_ENTRY")
    assert [(e.id, e.num_logs, e.last_log_num, e.size) for e in es] == [(0, 3, 2, 1000), (1, 3, 2, 250), (2, 3, 2, 91)]
    assert es[1].time_utc - es[0].time_utc == 60
    p2 = Peer()
    srv.handle(p2, M.log_request_list_encode(1, 1, 1, 1))  # a range: one entry
    assert [(e.id, e.last_log_num) for e in p2.of("LOG_ENTRY")] == [(1, 1)]
    empty, _, _, _, _ = _server(tmp_path / "e", [])
    p3 = Peer()
    empty.handle(p3, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    assert [(e.id, e.num_logs) for e in p3.of("LOG_ENTRY")] == [(0, 0)]  # what MAVSDK waits for


@given(st.integers(0, 2000), st.integers(0, 2100), st.integers(0, 3000))
def test_a_request_gets_exactly_its_bytes_in_aligned_pieces(tmp_path_factory, size, ofs, count):
    srv, blobs, _, clock, _ = _server(tmp_path_factory.mktemp("l"), [size])
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    srv.handle(p, M.log_request_data_encode(1, 1, 0, ofs, count))
    _pump(srv, clock)
    data = p.of("LOG_DATA")
    want = blobs[0][ofs:ofs + count]
    if not want:  # past the end, or nothing asked: one empty piece
        assert [(m.ofs, m.count) for m in data] == [(ofs, 0)]
        return
    assert b"".join(bytes(m.data[:m.count]) for m in data) == want
    assert [m.ofs for m in data] == list(range(ofs, ofs + len(want), PIECE))
    assert all(m.count == PIECE for m in data[:-1]) and 0 < data[-1].count <= PIECE


def test_a_whole_log_downloads_byte_identical_in_mavsdks_chunks(tmp_path):
    srv, blobs, _, clock, _ = _server(tmp_path, [100_000, 5])
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    chunk = 512 * PIECE  # MAVSDK's log_files asks 512 pieces at a time
    for ofs in range(0, 100_000, chunk):
        srv.handle(p, M.log_request_data_encode(1, 1, 0, ofs, min(chunk, 100_000 - ofs)))
        _pump(srv, clock)
    assert _assemble(p, 0) == blobs[0]
    srv.handle(p, M.log_request_end_encode(1, 1))
    assert srv.transfers == {}


def test_two_clients_at_once_each_get_their_own_log_only(tmp_path):
    srv, blobs, _, clock, _ = _server(tmp_path, [20_000, 30_000], rate=90 * 1000)
    a, b = Peer(), Peer()
    for p, i in ((a, 0), (b, 1)):
        srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
        srv.handle(p, M.log_request_data_encode(1, 1, i, 0, 0xFFFFFFFF))  # QGroundControl's "all"
    clock.t += 0.1
    srv.tick()
    # they share the rate: both are under way after the first tick
    assert a.of("LOG_DATA") and b.of("LOG_DATA")
    _pump(srv, clock)
    assert _assemble(a, 0) == blobs[0] and _assemble(b, 1) == blobs[1]


def test_the_pieces_go_out_at_the_rate_with_a_bounded_burst(tmp_path):
    srv, _, _, clock, _ = _server(tmp_path, [1_000_000], rate=90_000)  # 1000 pieces/s
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    srv.handle(p, M.log_request_data_encode(1, 1, 0, 0, 0xFFFFFFFF))
    srv.tick()
    assert len(p.of("LOG_DATA")) == BURST_PIECES  # at once: the bucket's depth, never the whole log
    for _ in range(100):  # 1 s in 10 ms ticks
        clock.t += 0.01
        srv.tick()
    assert len(p.of("LOG_DATA")) == pytest.approx(BURST_PIECES + 1000, abs=2)


def test_a_new_request_replaces_the_one_in_progress_and_a_missing_piece_comes_again(tmp_path):
    srv, blobs, _, clock, _ = _server(tmp_path, [9000])
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    srv.handle(p, M.log_request_data_encode(1, 1, 0, 0, 9000))
    srv.tick()
    srv.handle(p, M.log_request_data_encode(1, 1, 0, 180, 90))  # "piece 2 went missing"
    _pump(srv, clock)
    last = p.of("LOG_DATA")[-1]
    assert (last.ofs, last.count, bytes(last.data)) == (180, 90, blobs[0][180:270])
    assert sum(m.count for m in p.of("LOG_DATA")) == BURST_PIECES * PIECE + 90  # the rest was not sent


def test_a_new_listing_gives_new_ids_and_a_request_then_reads_the_file_of_its_id(tmp_path):
    srv, blobs, _, clock, d = _server(tmp_path, [300])
    p = Peer()
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    srv.handle(p, M.log_request_data_encode(1, 1, 0, 0, 90))
    _pump(srv, clock)
    older = storage.new_log_path(d, T0 - dt.timedelta(days=1))  # a log older than the first: it is id 0 now
    older.parent.mkdir(parents=True, exist_ok=True)
    older.write_bytes(b"o" * 200)
    srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    assert [(e.id, e.size) for e in p.of("LOG_ENTRY")[-2:]] == [(0, 200), (1, 300)]
    p.sent.clear()
    srv.handle(p, M.log_request_data_encode(1, 1, 0, 0, 0xFFFFFFFF))
    _pump(srv, clock)
    assert _assemble(p, 0) == b"o" * 200  # the older file, not the one open before the listing


def test_bad_requests_get_a_reason_and_change_nothing(tmp_path):
    srv, _, texts, clock, _ = _server(tmp_path, [500])
    p = Peer()
    srv.handle(p, M.log_request_data_encode(1, 1, 5, 0, 100))  # no such id (listed on demand)
    assert texts[-1][1].startswith("log 5: no such log") and not p.of("LOG_DATA")
    peers = [Peer() for _ in range(MAX_REQUESTERS + 1)]
    for q in peers:
        srv.handle(q, M.log_request_list_encode(1, 1, 0, 0xFFFF))
    assert not peers[-1].of("LOG_ENTRY") and "clients at once" in texts[-1][1]
    assert len(srv.transfers) == MAX_REQUESTERS
    clock.t += IDLE_S + 1  # silent requesters with nothing to send are forgotten
    srv.tick()
    assert srv.transfers == {}
    assert not srv.handle(p, M.heartbeat_encode(6, 8, 0, 0, 0))


def test_erase_removes_every_log_but_the_one_being_written(tmp_path):
    srv, _, texts, _, d = _server(tmp_path, [100, 200])
    fh = storage.open_locked(storage.new_log_path(d, T0 + dt.timedelta(hours=1)))
    try:
        p = Peer()
        srv.handle(p, M.log_erase_encode(1, 1))
        assert [f.path.name for f in storage.list_logs(d)] == ["04_04_05.ulg"] and "kept" in texts[-1][1]
        srv.handle(p, M.log_request_list_encode(1, 1, 0, 0xFFFF))
        assert [(e.id, e.num_logs) for e in p.of("LOG_ENTRY")] == [(0, 1)]
    finally:
        fh.close()


def test_a_log_that_cannot_be_written_costs_the_log_not_the_logger(tmp_path, monkeypatch):
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: T0)
    real = storage.open_locked

    def full(path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(storage, "open_locked", full)  # the disk is full when the flight begins
    _fly(fl, 1.0)
    assert fl.failed == {3} and fl.closed == [] and not fl.files
    monkeypatch.setattr(storage, "open_locked", real)
    _fly(fl, 3.0)  # room again: the next flight is logged
    assert len(fl.closed) == 1 and fl.failed == set()

    class Full:  # the disk fills up mid-flight
        def __init__(self, fh) -> None:
            self.fh, self.name = fh, fh.name

        def write(self, _b) -> int:
            raise OSError(28, "No space left on device")

        def __getattr__(self, a):
            return getattr(self.fh, a)

    opened = []
    monkeypatch.setattr(storage, "open_locked", lambda p: opened.append(Full(real(p))) or opened[-1])
    _fly(fl, 5.0)  # the header's write fails: no log, and the logger goes on
    assert len(fl.closed) == 1 and not fl.files and opened and all(f.fh.closed for f in opened)


def test_the_logger_takes_the_outdoor_sensors_and_the_sticks_from_their_messages(tmp_path):
    """EST_STATUS with GNSS and barometer flags, and MANUAL, decoded into Flight Review's topics."""
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: T0)
    fl.on(3, topics.STATUS.name, _status(1.0, True))
    rec = np.zeros((), msg.PAYLOADS[msg.Kind.EST_STATUS])
    rec["accel_b"], rec["gnss_pos_w"], rec["gnss_t_s"], rec["gnss_h_sigma_m"], rec["baro_h_m"] = (0, 0, 9.81), \
        (1.0, 2.0, 3.0), 0.9, 0.02, 3.1
    rec["flags"] = int(msg.EstFlags.INITIALISED | msg.EstFlags.GNSS | msg.EstFlags.BARO)
    fl.on(3, topics.EST_STATUS.name, msg.encode(msg.Kind.EST_STATUS, rec, seq=0, t_ns=int(1.01e9), vehicle=3))
    sticks = np.zeros((), msg.PAYLOADS[msg.Kind.MANUAL])
    sticks["roll"], sticks["throttle"] = 0.5, -1.0
    fl.on(3, topics.MANUAL.name, msg.encode(msg.Kind.MANUAL, sticks, seq=0, t_ns=int(1.02e9), vehicle=3))
    fl.on(3, topics.STATUS.name, _status(1.04, False))
    got = {d.name: d.data for d in ULog(str(fl.closed[0])).data_list}
    assert got["vehicle_gps_position"]["fix_type"][0] == 6  # RTK: a 2 cm receiver
    assert got["vehicle_air_data"]["baro_alt_meter"][0] == pytest.approx(HomePosition().alt_m + 3.1)
    assert (got["manual_control_setpoint"]["roll"][0], got["manual_control_setpoint"]["throttle"][0]) == (0.5, -1.0)
    assert fl.drops.total == 0
