"""MAVSDK-Python 4.x (the native ctypes binding, synchronous API) against the real processes and the bridge.

MAVSDK listens on the API link (udpin://127.0.0.1:14540+N) as a ground station (system 245, component
190). Its timers (command retries, the 20 Hz offboard stream, the 1 Hz heartbeat) are wall clock, so the
plant runs paced at --speed 1.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe, log_unsubscribe
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.log_files import LogFiles, LogFilesResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.offboard import Offboard, PositionNedYaw
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
from pymavlink import mavutil
from pyulog import ULog

from autopilot.params import SPECS
from gcs_bridge import ned
from tests.mavlink_client import Client
from tests.procs import Proc
from tests.test_ulog import FLIGHT_REVIEW
from tricopter_common import storage
from tricopter_common.params import HomePosition, sitl_vehicle

HOME = (47.397742, 8.545594, 488.0)
INDOOR = ["--sensors", "indoor"]
Z0 = 0.15  # height of the body origin above the ground when landed [m]


def until(pred, timeout: float, poll: float = 0.05):
    """pred() until truthy (returned) or the timeout [s] (None)."""
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v or time.monotonic() > deadline:
            return v or None
        time.sleep(poll)


def sim_time(d: Drone) -> float:
    """The vehicle's simulated time [s]: MAVSDK's ATTITUDE timestamp (time_boot_ms)."""
    return d.telemetry.attitude_euler().timestamp_us * 1e-6


FORCE_FULL_SCALE_N = 3 * sitl_vehicle().b_F * 170.0 ** 2  # a force setpoint's 1 (docs/mavlink.md)


def wait_sim(d: Drone, sim_s: float, wall_s: float = 60.0) -> None:
    """Wait for sim_s of the vehicle's simulated time (bounded in wall time)."""
    t_end = sim_time(d) + sim_s
    assert until(lambda: sim_time(d) >= t_end, wall_s), f"simulated time stalled at {sim_time(d):.2f} s"


def value_when(get, cond, timeout: float):
    """The first value of get() that satisfies cond, polled until the timeout [s] (then None)."""
    deadline = time.monotonic() + timeout
    while True:
        v = get()
        if cond(v):
            return v
        if time.monotonic() > deadline:
            return None
        time.sleep(0.05)


class Drone:
    """One MAVSDK instance connected to one vehicle, with the plugins the tests use."""

    def __init__(self, vid: int, timeout: float = 60.0) -> None:
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + vid}")
            self.system = self.mavsdk.first_autopilot(timeout)
            assert self.system is not None, "MAVSDK discovered no autopilot"
        except BaseException:
            self.mavsdk.destroy()
            raise
        self.telemetry = Telemetry(self.system)
        self.action = Action(self.system)
        self.param = Param(self.system)
        self.offboard = Offboard(self.system)
        self.direct = MavlinkDirect(self.system)
        self.texts: list[str] = []
        self.telemetry.subscribe_status_text(lambda st, _ud: self.texts.append(st.text))

    def close(self) -> None:
        self.mavsdk.destroy()


@pytest.fixture
def sitl(tmp_path):
    """Start autopilot, plant (paced, --speed 1) and bridge of vehicle `vid`, then MAVSDK on its API link."""
    procs: list[Proc] = []
    drones: list[Drone] = []
    mavsdk_log: list[str] = []

    def on_log(level, message, _file, _line):  # keep MAVSDK's log for failure messages, off the console
        mavsdk_log.append(f"[{level.name}] {message}")
        del mavsdk_log[:-300]
        return True

    log_subscribe(on_log)

    def make(vid: int, fleet: tuple[int, int] | None = None, ulog: bool = False, gcs_port: int | None = None,
             speed: str = "1"):
        """Vehicle vid alone (its tlog: tmp_path/v.tlog), or in a fleet (first id, count) of one plant,
        autopilot and bridge process (its tlog: tmp_path/vehicle-<vid>.tlog); ulog: and one flight
        logger for all of them (a log per flight in tmp_path/ulog/vehicle-<id>/log); gcs_port: the GCS
        link sends there, not to 14550; speed: the plant's pace (a machine that cannot keep it runs
        slower, as on --speed 1)."""
        first, n = fleet or (vid, 1)
        ids = ["--vehicle-id", str(first), "--count", str(n)]
        tlog = ["--tlog-dir", str(tmp_path)] if fleet else ["--tlog", str(tmp_path / "v.tlog")]
        tlog += ["--gcs-port", str(gcs_port)] if gcs_port else []
        tlog += ["--log-root", str(tmp_path / "ulog")]  # the flight logs its log protocol serves
        # on the indoor sensors, as tricopter-sitl flies by default (the autopilot on its estimate)
        procs.extend([Proc(f"ap{first}", "autopilot.process", [*ids, *INDOOR], tmp_path),
                      Proc(f"pl{first}", "plant.process", [*ids, "--speed", speed, *INDOOR], tmp_path),
                      Proc(f"br{first}", "gcs_bridge.process", [*ids, *tlog], tmp_path)])
        if ulog:
            procs.append(Proc(f"log{first}", "sitl.logger", [*ids, "--log-root", str(tmp_path / "ulog")], tmp_path))
        d = Drone(vid)
        drones.append(d)
        # the vehicle is up once telemetry flows (MAVSDK has discovered it at its first HEARTBEAT)
        assert until(lambda: math.isfinite(d.telemetry.position().latitude_deg), 60), logs()
        return d, procs

    def logs() -> str:
        return "\n".join([p.log()[-1500:] for p in procs] + mavsdk_log[-40:])

    make.logs = logs
    try:
        yield make
    finally:
        for d in drones:
            d.close()
        log_unsubscribe()
        for p in procs:
            p.stop()
        assert not any(p.alive() for p in procs)


def test_discovery_telemetry_parameters_and_arming(sitl):
    d, ps = sitl(70)
    sysid = 71
    assert d.system.get_system_id() == sysid and 1 in d.system.component_ids()
    # telemetry, PX4-style unprompted streams
    pos = d.telemetry.position()
    assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-6)
    assert pos.longitude_deg == pytest.approx(HOME[1], abs=1e-6)
    assert pos.absolute_altitude_m == pytest.approx(HOME[2] + Z0, abs=0.01)
    assert pos.relative_altitude_m == pytest.approx(Z0, abs=0.01)
    att = value_when(d.telemetry.attitude_euler, lambda a: math.isfinite(a.roll_deg), 5)
    assert att is not None
    assert abs(att.roll_deg) < 0.5 and abs(att.pitch_deg) < 0.5
    assert att.yaw_deg == pytest.approx(90.0, abs=0.5)  # ENU/FLU identity = facing east
    pv = d.telemetry.position_velocity_ned()
    assert np.allclose([pv.position.north_m, pv.position.east_m, pv.position.down_m], [0, 0, -Z0], atol=0.01)
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.READY, 30), d.telemetry.flight_mode()
    assert until(lambda: d.telemetry.landed_state() == LandedState.ON_GROUND, 30)
    assert not d.telemetry.armed() and not d.telemetry.in_air()
    home = value_when(d.telemetry.home, lambda h: math.isfinite(h.latitude_deg), 30)
    assert home is not None and home.absolute_altitude_m == pytest.approx(HOME[2], abs=0.01)
    # what MAVSDK's examples wait for before arming
    health = value_when(d.telemetry.health, lambda h: h.is_armable, 30)
    assert health is not None, d.telemetry.health()
    assert health.is_global_position_ok and health.is_home_position_ok and health.is_local_position_ok

    # parameters: read by name, set, refused set (out of range -> error, value unchanged)
    assert d.param.get_param_float("POS_KX") == pytest.approx(100.0)
    assert d.param.get_param_int("COM_OBL_RC_ACT") == 0
    with pytest.raises(ParamError):  # the bridge echoes the unchanged value: MAVSDK retries, then TIMEOUT
        d.param.set_param_float("POS_KX", 1e9)
    assert d.param.get_param_float("POS_KX") == pytest.approx(100.0)
    assert until(lambda: any("POS_KX" in t and "outside" in t for t in d.texts), 5), d.texts
    d.param.set_param_float("POS_KX", 90.0)
    assert d.param.get_param_float("POS_KX") == pytest.approx(90.0)
    d.param.set_param_int("COM_OBL_RC_ACT", 4)  # an INT32 parameter, byte-wise encoded
    assert d.param.get_param_int("COM_OBL_RC_ACT") == 4
    with pytest.raises(ParamError):
        d.param.set_param_int("COM_OBL_RC_ACT", 6)  # PX4's terminate: not on this vehicle
    assert d.param.get_param_int("COM_OBL_RC_ACT") == 4
    with pytest.raises(ParamError):
        d.param.get_param_int("POS_KX")  # wrong type
    allp = d.param.get_all_params()
    assert len(allp.float_params) + len(allp.int_params) == len(SPECS)
    assert {p.name: p.value for p in allp.int_params}["COM_OBL_RC_ACT"] == 4
    assert {p.name: p.value for p in allp.float_params}["POS_KX"] == pytest.approx(90.0)

    # arm and disarm on the ground
    d.action.arm()
    assert until(d.telemetry.armed, 15), sitl.logs()
    assert until(lambda: any(t == "armed" for t in d.texts), 15), d.texts
    d.action.disarm()
    assert until(lambda: not d.telemetry.armed(), 15)
    with pytest.raises(ActionError):
        d.action.takeoff()  # not armed: TEMPORARILY_REJECTED

    assert all(p.alive() for p in ps)


def test_takeoff_offboard_moves_full_pose_and_land(sitl, tmp_path):
    d, ps = sitl(71)
    _fly_offboard_full_pose_and_land(sitl, d, ps, 72, tmp_path / "v.tlog")


def test_the_same_flight_for_vehicle_2_of_a_fleet_of_three_and_its_flight_log(sitl, tmp_path):
    """Vehicles 73-75 in one plant, autopilot and bridge process, and one flight logger: vehicle 75's
    flight is a ULog (pyulog) with the plant's state as vehicle_local_position_groundtruth and the
    autopilot's estimate as vehicle_local_position (PX4's topics), each to 1 mm at the same simulated
    times. Landed, it downloads as QGroundControl and MAVSDK download a log (the MAVLink log protocol):
    MAVSDK's log_files plugin, and two pymavlink clients at once, each its own log, byte for byte."""
    d, ps = sitl(75, fleet=(73, 3), ulog=True)
    rec = Recorder(75, first=73)
    log_dir = storage.flight_log_dir(tmp_path / "ulog", 75)
    flight: list[Path] = []

    def download() -> None:
        closed = until(lambda: [f for f in storage.list_logs(log_dir) if not storage.is_being_written(f.path)], 30)
        assert closed is not None and len(closed) == 1, storage.list_logs(log_dir)  # closed at the disarm
        flight.append(closed[0].path)
        older = storage.new_log_path(log_dir, dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC))  # an earlier "flight"
        older.parent.mkdir(parents=True, exist_ok=True)
        older.write_bytes(np.random.default_rng(1).bytes(50_000))
        files = [older, flight[0]]
        lf = LogFiles(d.system)
        entries = lf.get_entries()
        assert [(e.id, e.size_bytes) for e in entries] == [(i, f.stat().st_size) for i, f in enumerate(files)]
        assert entries[0].date == "2026-01-02T03:04:05Z"
        done = threading.Event()
        result = []

        def progress(res, _data, _ud) -> None:
            if res != LogFilesResult.NEXT:
                result.append(res)
                done.set()

        lf.download_log_file_async(entries[1], str(tmp_path / "mavsdk.ulg"), progress)
        assert done.wait(120), "MAVSDK's download did not end"
        assert result == [LogFilesResult.SUCCESS]
        assert (tmp_path / "mavsdk.ulg").read_bytes() == flight[0].read_bytes()
        # two clients at once on the API link, each downloading its own log (all of it, as QGroundControl asks)
        clients = [Client(0) for _ in range(2)]
        try:
            for c in clients:
                c.remote = ("127.0.0.1", 14580 + 75)  # the bridge's API-link port
                c.send(c.mav.log_request_list_encode(76, 1, 0, 0xFFFF))
            got = _download_at_once(clients, [0, 1], [f.stat().st_size for f in files], 120)
        finally:
            for c in clients:
                c.close()
        for g, f in zip(got, files, strict=True):
            assert g == f.read_bytes()

    try:
        _fly_offboard_full_pose_and_land(sitl, d, ps, 76, tmp_path / "vehicle-75.tlog", landed=download)
    finally:
        rec.close()
    ps[3].stop()  # the logger
    assert [f.path for f in storage.list_logs(log_dir)][-1] == flight[0]
    assert ULog(str(tmp_path / "mavsdk.ulg")).msg_info_dict["vehicle_id"] == 75  # the download reads as the log
    log = ULog(str(flight[0]))
    topics = {d_.name: d_.data for d_ in log.data_list}
    for name, truth in (("vehicle_local_position_groundtruth", rec.truth), ("vehicle_local_position", rec.estimate)):
        lp = topics[name]
        n = matched = 0
        for t_us, x, y, z in zip(lp["timestamp"], lp["x"], lp["y"], lp["z"], strict=True):
            want = truth.get(int(t_us))
            n += 1
            if want is not None:
                matched += 1
                assert (x, y, z) == pytest.approx(tuple(ned.enu_to_ned(want)), abs=1e-3), (name, t_us)
        assert n > 1000 and matched > 0.9 * n, (name, n, matched)  # 50 Hz over the flight
    # what Flight Review plots (indoors: no GNSS, barometer or sticks)
    for name in set(FLIGHT_REVIEW) - {"vehicle_gps_position", "vehicle_air_data", "manual_control_setpoint"}:
        assert name in topics and not [f for f in FLIGHT_REVIEW[name] if f not in topics[name]], name
    vs = topics["vehicle_status"]
    assert 14 in set(vs["nav_state"]) and 2 in set(vs["arming_state"])  # OFFBOARD, armed
    assert vs["arming_state"][-1] == 1  # the disarm ends the flight's log
    assert any("offboard" in m.message for m in log.logged_messages)
    assert log.msg_info_dict["sys_name"] == "tricopter-sitl"
    # the fleet's other two never armed: no flight, no log
    assert storage.list_logs(storage.flight_log_dir(tmp_path / "ulog", 73)) == []
    assert storage.list_logs(storage.flight_log_dir(tmp_path / "ulog", 74)) == []


def _download_at_once(clients: list[Client], ids: list[int], sizes: list[int], wall_s: float) -> list[bytes]:
    """Each client asks for its whole log at once and reads its LOG_DATA, side by side, within wall_s
    (straight from its socket: a reader slower than the pieces would lose datagrams); a piece of
    another log, or a piece twice, fails."""
    bufs = [bytearray(n) for n in sizes]
    seen: list[set[int]] = [set() for _ in clients]
    for c, i in zip(clients, ids, strict=True):
        c.sock.settimeout(0.005)
        c.send(c.mav.log_request_data_encode(76, 1, i, 0, 0xFFFFFFFF))
    deadline = time.monotonic() + wall_s
    for _ in range(10_000_000):  # bounded; the deadline ends it first
        if all(len(s) * 90 >= n for s, n in zip(seen, sizes, strict=True)) or time.monotonic() > deadline:
            break
        for k, c in enumerate(clients):
            try:
                data, _ = c.sock.recvfrom(65536)
            except TimeoutError:
                continue
            for m in c.mav.parse_buffer(data) or []:
                if m.get_type() != "LOG_DATA":
                    continue
                assert m.id == ids[k] and m.ofs % 90 == 0 and m.ofs not in seen[k], (k, m.id, m.ofs)
                seen[k].add(m.ofs)
                bufs[k][m.ofs:m.ofs + m.count] = bytes(m.data[:m.count])
    assert [len(s) for s in seen] == [-(-n // 90) for n in sizes]
    return [bytes(b) for b in bufs]


class Recorder:
    """The plant's truth and the autopilot's estimate of one vehicle over Zenoh, by simulated time [us]."""

    def __init__(self, vid: int, first: int) -> None:
        from tricopter_common import messages as msg
        from tricopter_common import topics
        from tricopter_common.layout import N_STATE
        from tricopter_common.transport import ZenohOptions, default_endpoint, open_session

        self.truth: dict[int, np.ndarray] = {}
        self.estimate: dict[int, np.ndarray] = {}
        self.session = open_session(ZenohOptions(connect=[default_endpoint(first)]))

        def into(store):
            def cb(sample) -> None:
                b = sample.payload.to_bytes()
                h = msg.decode_header(b, msg.Kind.STATE)
                store[h.t_ns // 1000] = np.array(msg.floats(b, msg.Kind.STATE)[:N_STATE][0:3])
            return cb

        self.subs = [self.session.declare_subscriber(topics.TELEMETRY.key(vid), into(self.truth)),
                     self.session.declare_subscriber(topics.ESTIMATE.key(vid), into(self.estimate))]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _fly_offboard_full_pose_and_land(sitl, d: Drone, ps: list[Proc], sysid: int, tlog, landed=None) -> None:
    """... then, if given, landed() on the ground (disarmed), before the bridge stops."""
    assert until(lambda: d.telemetry.health().is_armable, 30)
    # takeoff: MAVSDK sends NAV_TAKEOFF with param7 = its takeoff altitude, a height above home (checked in
    # the tlog below), which the bridge reads as relative since it is below the home altitude
    d.action.set_takeoff_altitude(2.5)
    assert d.action.get_takeoff_altitude() == pytest.approx(2.5)
    d.action.arm()
    d.action.takeoff()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.TAKEOFF, 30), d.telemetry.flight_mode()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 60), sitl.logs()
    assert d.telemetry.in_air() and d.telemetry.landed_state() == LandedState.IN_AIR and d.telemetry.armed()
    z = -(Z0 + 2.5)
    p = d.telemetry.position_velocity_ned().position
    assert (p.north_m, p.east_m, p.down_m) == pytest.approx((0.0, 0.0, z), abs=0.03)
    assert d.telemetry.position().relative_altitude_m == pytest.approx(-z, abs=0.03)

    # offboard, PX4's contract: MAVSDK's start() right after the first setpoint, as in its examples (the
    # setpoint is younger than COM_OF_LOSS_T)
    d.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, z, 90.0))
    d.offboard.start()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.OFFBOARD, 15)
    assert d.offboard.is_active()

    def at(n, e, tol=0.03):
        q = d.telemetry.position_velocity_ned().position
        return abs(q.north_m - n) < tol and abs(q.east_m - e) < tol and abs(q.down_m - z) < tol

    d.offboard.set_position_ned(PositionNedYaw(1.5, 1.0, z, 90.0))
    assert until(lambda: at(1.5, 1.0), 60), d.telemetry.position_velocity_ned()
    d.offboard.set_position_ned(PositionNedYaw(0.5, 1.0, z, 90.0))
    assert until(lambda: at(0.5, 1.0), 60), d.telemetry.position_velocity_ned()

    # force + attitude (docs/mavlink.md): SET_ATTITUDE_TARGET with thrust_body through MavlinkDirect, 1 m/s^2
    # up (FRD -z), level, heading east, while MAVSDK's position stream goes on; force has precedence, so
    # the vehicle climbs; when the force stops, the position stream takes over and brings it back
    f = -sitl_vehicle().m_total * (9.81 + 1.0) / FORCE_FULL_SCALE_N
    fields = json.dumps({"time_boot_ms": 0, "target_system": sysid, "target_component": 1, "type_mask": 0b10_0111,
                         "q": [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], "body_roll_rate": 0.0,
                         "body_pitch_rate": 0.0, "body_yaw_rate": 0.0, "thrust": 0.0, "thrust_body": [0.0, 0.0, f]})
    force_msg = MavlinkMessage(message_name="SET_ATTITUDE_TARGET", system_id=245, component_id=190,
                               target_system_id=sysid, target_component_id=1, fields_json=fields)
    t0 = sim_time(d)
    deadline = time.monotonic() + 60
    top = z
    for _ in range(2000):  # 20 Hz for 0.8 s of simulated time, at most 60 s of wall time
        d.direct.send_message(force_msg)
        top = min(top, d.telemetry.position_velocity_ned().position.down_m)
        if sim_time(d) - t0 >= 0.8 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert z - top > 0.15, (z, top)  # 1 m/s^2 for 0.8 s: 0.32 m, less the telemetry's lag
    assert until(lambda: "force setpoints stopped: to the setpoints" in d.texts, 15), d.texts[-5:]
    assert until(lambda: at(0.5, 1.0), 60), d.telemetry.position_velocity_ned()
    assert d.telemetry.flight_mode() == FlightMode.OFFBOARD

    # full pose: hover rolled 90 deg. MAVSDK has no API for a position with an attitude, so SET_ATTITUDE_TARGET
    # goes through MavlinkDirect next to MAVSDK's own position stream; yaw stays 90 deg (east).
    q = ned.quat_enu_flu_to_ned_frd(np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]))
    fields = json.dumps({"time_boot_ms": 0, "target_system": sysid, "target_component": 1, "type_mask": 0b111,
                         "q": [float(v) for v in q], "body_roll_rate": 0.0, "body_pitch_rate": 0.0,
                         "body_yaw_rate": 0.0, "thrust": 0.5, "thrust_body": [0.0, 0.0, 0.0]})
    att_msg = MavlinkMessage(message_name="SET_ATTITUDE_TARGET", system_id=245, component_id=190,
                             target_system_id=sysid, target_component_id=1, fields_json=fields)
    since = None  # the simulated time since which the roll holds
    deadline = time.monotonic() + 60
    for _ in range(2000):  # 10 Hz, at most 60 s of wall time
        d.direct.send_message(att_msg)
        e = d.telemetry.attitude_euler()
        since = (since if since is not None else e.timestamp_us) if abs(e.roll_deg - 90.0) < 1.0 else None
        if since is not None and e.timestamp_us - since >= 1_000_000 or time.monotonic() > deadline:
            break  # held for 1 s of simulated time
        time.sleep(0.1)
    e = d.telemetry.attitude_euler()
    assert abs(e.roll_deg - 90.0) < 1.0 and abs(e.pitch_deg) < 1.0 and abs(e.yaw_deg - 90.0) < 1.0, (
        e.roll_deg, e.pitch_deg, e.yaw_deg, " | ".join(d.texts[-14:]))
    assert at(0.5, 1.0, tol=0.05), d.telemetry.position_velocity_ned()
    assert d.telemetry.flight_mode() == FlightMode.OFFBOARD

    # land (levels first), touchdown, the autopilot disarms
    d.action.land()
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.LAND, 15)
    assert until(lambda: not d.telemetry.armed(), 120), sitl.logs()
    assert not d.telemetry.in_air() and d.telemetry.landed_state() == LandedState.ON_GROUND
    e = d.telemetry.attitude_euler()
    assert abs(e.roll_deg) < 2.0 and abs(e.pitch_deg) < 2.0
    assert d.telemetry.position().relative_altitude_m == pytest.approx(Z0, abs=0.03)
    assert all(p.alive() for p in ps)
    if landed is not None:
        landed()

    # what MAVSDK put on the wire (the bridge's .tlog, complete once the bridge has stopped)
    ps[2].stop()
    log = mavutil.mavlink_connection(str(tlog))
    takeoff, modes = [], []
    for _ in range(500000):
        m = log.recv_match(type=["COMMAND_LONG"])
        if m is None:
            break
        if m.get_srcSystem() == 245 and m.command == mavutil.mavlink.MAV_CMD_NAV_TAKEOFF:
            takeoff.append(m)
        if m.get_srcSystem() == 245 and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            modes.append((m.param1, m.param2, m.param3))
    assert takeoff and all(m.param7 == pytest.approx(2.5) for m in takeoff)
    assert (129.0, 6.0, 0.0) in modes  # PX4 main mode OFFBOARD


def _plan(path: Path, waypoint, rally) -> Path:
    """A QGroundControl .plan (its JSON, as its plan editor saves it): a takeoff and a waypoint, and rally
    points; positions (east, north, height above home) [m]."""
    home = HomePosition(*HOME)

    def geo(e, n, h):
        lat, lon, _ = ned.local_enu_to_global((e, n, 0.0), home)
        return [lat, lon, h]

    def item(seq, cmd, params, pos):
        return {"AMSLAltAboveTerrain": None, "Altitude": pos[2], "AltitudeMode": 1, "autoContinue": True,
                "command": cmd, "doJumpId": seq + 1, "frame": 3, "params": [*params, *geo(*pos)],
                "type": "SimpleItem"}

    doc = {"fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
           "geoFence": {"circles": [], "polygons": [], "version": 2},
           "mission": {"cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                       "plannedHomePosition": [HOME[0], HOME[1], HOME[2]], "vehicleType": 2, "version": 2,
                       "items": [item(0, 22, [0, 0, 0, None], (0.0, 0.0, waypoint[2])),
                                 item(1, 16, [0, 0, 0, None], waypoint)]},
           "rallyPoints": {"points": [geo(*r) for r in rally], "version": 2}}
    path.write_text(json.dumps(doc))
    return path


def _fields(m) -> tuple:
    """A MissionRaw item's fields, NaN as None (NaN != NaN)."""
    f = (m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z,
         m.mission_type)
    return tuple(None if isinstance(v, float) and math.isnan(v) else v for v in f)


def test_mission_of_four_waypoints(sitl, tmp_path):
    """MAVSDK's mission plugin: upload four waypoints, fly them in MISSION mode, download, clear; then a
    QGroundControl plan with rally points through MissionRaw, and RETURN to the nearest rally point."""
    d, ps = sitl(72)
    mission = Mission(d.system)
    assert until(lambda: d.telemetry.health().is_armable, 30)
    alt = 2.5
    square = [(3.0, 0.0), (3.0, 3.0), (0.0, 3.0), (0.0, 0.0)]  # (north, east) [m]
    items = []
    for n, e in square:
        lat, lon, _ = ned.local_enu_to_global((e, n, 0.0), HomePosition(*HOME))
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, speed_m_s=1.5,
                                 is_fly_through=False, gimbal_pitch_deg=math.nan, gimbal_yaw_deg=math.nan,
                                 camera_action=MissionItem.CameraAction.NONE, loiter_time_s=math.nan,
                                 camera_photo_interval_s=math.nan, acceptance_radius_m=0.3, yaw_deg=math.nan,
                                 camera_photo_distance_m=math.nan, vehicle_action=MissionItem.VehicleAction.NONE))
    mission.upload_mission(MissionPlan(items))
    got = mission.download_mission().mission_items
    assert len(got) == 4
    for a, b in zip(got, items, strict=True):  # (the lengths are equal: asserted above)
        assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-6)
        assert a.longitude_deg == pytest.approx(b.longitude_deg, abs=1e-6)
        assert a.relative_altitude_m == pytest.approx(alt, abs=1e-3)
    progress: list[tuple[int, int]] = []
    mission.subscribe_mission_progress(lambda p, _ud: progress.append((p.current, p.total)))
    d.action.arm()
    assert until(d.telemetry.armed, 15)
    mission.start_mission()  # from the ground: the vehicle takes off to the first item's height first
    assert until(lambda: d.telemetry.flight_mode() == FlightMode.MISSION, 30), d.telemetry.flight_mode()
    track = []

    def done():
        q = d.telemetry.position_velocity_ned().position
        track.append((q.north_m, q.east_m, q.down_m))
        return mission.is_mission_finished()

    assert until(done, 300, poll=0.1), (progress[-5:], sitl.logs())
    assert d.telemetry.flight_mode() == FlightMode.MISSION and d.telemetry.in_air()
    track_a = np.array(track)
    for n, e in square:  # every corner was flown through, at the mission's height
        dist = np.linalg.norm(track_a - (n, e, -(alt)), axis=1)
        assert dist.min() < 0.35, (n, e, dist.min())
    assert progress and progress[-1] == (4, 4), progress[-5:]
    currents = [c for c, _ in progress]
    assert currents == sorted(currents)  # progress only moves forward

    mission.clear_mission()
    assert mission.download_mission().mission_items == []

    # a QGroundControl .plan with a mission and two rally points, as MAVSDK's mission_import example
    # imports and uploads it: what is uploaded downloads field for field; then RETURN goes to the
    # nearest of home and the rally points (RTL_TYPE 0, PX4's default) and lands there
    raw = MissionRaw(d.system)
    plan = _plan(tmp_path / "rally.plan", waypoint=(2.0, 2.0, 3.0), rally=[(6.0, 0.0, 3.0), (-12.0, 0.0, 3.0)])
    imported = raw.import_qgroundcontrol_mission(str(plan))
    assert len(imported.mission_items) == 2 and len(imported.rally_items) == 2  # takeoff and waypoint
    raw.upload_mission(imported.mission_items)
    raw.upload_rally_points(imported.rally_items)
    for up, down in ((imported.mission_items, raw.download_mission()), (imported.rally_items,
                                                                        raw.download_rallypoints())):
        assert [_fields(m) for m in down] == [_fields(m) for m in up]
    assert imported.rally_items[0].command == mavutil.mavlink.MAV_CMD_NAV_RALLY_POINT
    lat, lon, _ = ned.local_enu_to_global((4.0, 0.0, 0.0), HomePosition(*HOME))  # 4 m east: rally 0 is 2 m away
    d.action.goto_location(lat, lon, HOME[2] + alt, math.nan)

    def east() -> float:
        return d.telemetry.position_velocity_ned().position.east_m

    assert until(lambda: abs(east() - 4.0) < 0.1, 60), d.telemetry.position_velocity_ned()
    d.action.return_to_launch()
    assert until(lambda: "returning to rally point 0" in d.texts, 15), d.texts[-5:]
    assert until(lambda: not d.telemetry.armed(), 120), sitl.logs()
    q = d.telemetry.position_velocity_ned().position
    assert (q.north_m, q.east_m) == pytest.approx((0.0, 6.0), abs=0.3)  # landed at the rally point
    assert all(p.alive() for p in ps)

    # on the wire: MAVSDK's items (NAV_WAYPOINT, DO_CHANGE_SPEED) and one MISSION_ITEM_REACHED per item
    ps[2].stop()
    log = mavutil.mavlink_connection(str(tmp_path / "v.tlog"))
    uploaded, reached, first_done = {}, [], False  # the first mission's upload (the plan's came later)
    for _ in range(500000):
        m = log.recv_match(type=["MISSION_ITEM_INT", "MISSION_ITEM_REACHED", "MISSION_ACK"])
        if m is None:
            break
        if m.get_type() == "MISSION_ACK" and m.get_srcSystem() == 73:
            first_done = True
        elif m.get_type() == "MISSION_ITEM_INT" and m.get_srcSystem() == 245 and not first_done:
            uploaded[m.seq] = m.command
        elif m.get_type() == "MISSION_ITEM_REACHED":
            reached.append(m.seq)
    assert sorted(uploaded.values()).count(mavutil.mavlink.MAV_CMD_NAV_WAYPOINT) == 4, uploaded
    assert mavutil.mavlink.MAV_CMD_DO_CHANGE_SPEED in uploaded.values()
    assert sorted(set(reached)) == sorted(uploaded), (reached, uploaded)
