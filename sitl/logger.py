"""`python -m sitl.logger`: the vehicles' ULog flight logs, from the Zenoh topics (not MAVLink).

One process serves a fleet (--vehicle-id, --count). By default (--log-mode flight, PX4's
SDLOG_MODE 0) each flight is a log, from arming to disarming; --log-mode boot writes one log from
the vehicle's first plant state until the logger stops. Vehicle N's logs are
ROOT/vehicle-N/log/YYYY-MM-DD/HH_MM_SS.ulg (the UTC time each began; tricopter_common/storage.py),
ROOT being --log-root or the per-user data directory; the bridge serves them to QGroundControl
and MAVSDK (gcs_bridge/logs.py). Before a log begins, the oldest are removed to keep at most
--log-max-files logs and --log-max-mb megabytes per vehicle. sitl/logbook.py has the topics.

At the start it asks the autopilot for its parameters (PARAM_LIST): a log's initial parameters are
the values last reported (the definitions' defaults until then), and every later PARAM is a change.
A message that does not decode is counted and skipped; the logs are flushed every second and
closed on SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import enum
import queue
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from autopilot.params import SPECS
from sitl.logbook import VehicleLog
from sitl.view.record import RECORDED
from tricopter_common import messages as msg
from tricopter_common import storage, topics
from tricopter_common.layout import N_STATE
from tricopter_common.params import HomePosition
from tricopter_common.runtime import StopFlag, add_fleet_args, fleet_ids, fleet_name, setup_logging
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

SUBSCRIBED = (topics.TELEMETRY, topics.ESTIMATE, topics.EST_STATUS, topics.STATUS, topics.PARAM, topics.MANUAL,
              topics.VIEW, topics.LISTS)  # the recordings' reference, thrusts, fence, mission (sitl/view/record.py)
FLUSH_S = 1.0
QUEUE_MAX = 20000  # messages waiting to be written (~20 s of a vehicle's); past it they are dropped, counted
VERSION = "0.1.0"
RECORDED_NAMES = frozenset(t.name for t in RECORDED)  # what a recording takes (sitl/view/record.py)
MAX_FILES = 100  # per vehicle, as a bound (PX4 bounds its logs by SDLOG_DIRS_MAX and the free space)
MAX_MB = 2000
PARAM_ASKS, PARAM_ASK_EVERY_S = 3, 2.0


class LogMode(enum.Enum):
    """When a vehicle's log begins and ends (PX4's SDLOG_MODE 0 and 2)."""

    FLIGHT = "flight"  # one log per flight: from arming to disarming
    BOOT = "boot"  # one log from the vehicle's first plant state until the logger stops


class FleetLogger:
    """The logs of a fleet: :meth:`on` takes one message of one vehicle's topic. Vehicle N's logs go
    to tricopter_common.storage.flight_log_dir(root, N), named by the UTC time they begin (``utc_now``)."""

    def __init__(self, root: Path, ids: list[int], home: HomePosition, log, mode: LogMode = LogMode.FLIGHT,
                 max_files: int = MAX_FILES, max_bytes: int = MAX_MB * 2**20,
                 utc_now: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC), record: bool = False) -> None:
        self.root, self.home, self.log, self.mode = Path(root), home, log, mode
        # with the [view] extra: each log's Foxglove recording beside it (sitl/view/record.py)
        self.record = record
        self.recordings: dict[int, Any] = {}
        self._geom = None
        self.max_files, self.max_bytes, self.utc_now = max_files, max_bytes, utc_now
        self.logs: dict[int, VehicleLog] = {}
        self.files: dict[int, BinaryIO] = {}
        self.paths: dict[int, Path] = {}
        self.closed: list[Path] = []  # the logs completed, in order
        self.ids = set(ids)
        # each vehicle's parameters as last reported (the defaults until then): a new log's initial ones
        self.params = {v: {s.name: (s.default, s.integer) for s in SPECS} for v in ids}
        self.params_heard = {v: False for v in ids}
        self.failed: set[int] = set()  # vehicles whose last log could not be opened
        self.drops = msg.DropCounter(log)
        self.imu_dt_us = 1000

    def _open(self, vid: int, t_ns: int) -> VehicleLog | None:
        try:
            return self._try_open(vid, t_ns)
        except OSError as exc:  # a full disk or a directory it may not write: no log, the vehicle flies on
            if vid not in self.failed:
                self.log.error("vehicle %d: cannot write its flight log (%s); no log until it can", vid, exc)
            self.failed.add(vid)
            return None

    def _try_open(self, vid: int, t_ns: int) -> VehicleLog:
        d = storage.flight_log_dir(self.root, vid)
        for old in storage.bound_logs(d, self.max_files - 1, self.max_bytes):
            self.log.info("vehicle %d: removed the oldest flight log %s (at most %d logs, %d MB)", vid, old,
                          self.max_files, self.max_bytes // 2**20)
        path = storage.new_log_path(d, self.utc_now())
        fh = storage.open_locked(path)
        try:
            vl = VehicleLog(fh, self.home, max(t_ns, 0) // 1000)
            vl.start({"sys_name": "tricopter-sitl", "ver_sw": VERSION, "ver_hw": "SITL", "vehicle_id": vid},
                     [(name, v, is_int) for name, (v, is_int) in self.params[vid].items()])
            fh.flush()  # the definitions on disk at once: a log that has begun is a readable one
        except OSError:
            fh.close()  # and its lock
            raise
        self.files[vid], self.logs[vid], self.paths[vid] = fh, vl, path
        self.failed.discard(vid)
        self.log.info("vehicle %d: logging to %s", vid, path)
        if self.record:
            self._start_recording(vid, path.with_suffix(storage.RECORDING_SUFFIX))
        return vl

    def _start_recording(self, vid: int, path: Path) -> None:
        from sitl.view.record import FlightRecording
        from sitl.view.scene import VehicleGeometry
        from tricopter_common.params import sitl_vehicle

        if self._geom is None:
            self._geom = VehicleGeometry.from_params(sitl_vehicle())
        try:
            self.recordings[vid] = FlightRecording(path, vid, self._geom)
        except Exception as exc:  # the SDK's error (a file it cannot create): the ULog goes on without it
            self.log.error("vehicle %d: no recording %s (%s)", vid, path, exc)

    def _stop_recording(self, vid: int) -> None:
        rec = self.recordings.pop(vid, None)
        if rec is None:
            return
        try:
            rec.close()
            self.log.info("vehicle %d: recording %s closed (%s)", vid, rec.path,
                          ", ".join(f"{n} {k}" for n, k in rec.counts.items()))
        except Exception as exc:
            self.log.error("vehicle %d: recording %s not closed cleanly (%s)", vid, rec.path, exc)

    def _close(self, vid: int) -> None:
        self._stop_recording(vid)
        fh, path = self.files.pop(vid), self.paths.pop(vid)
        del self.logs[vid]
        fh.close()
        self.closed.append(path)
        self.log.info("vehicle %d: flight log %s closed (%d bytes)", vid, path, path.stat().st_size)

    def on(self, vid: int, topic: str, payload: bytes) -> None:
        try:
            self._on(vid, topic, payload)
        except msg.MessageError as exc:
            self.drops.drop(topic, exc)
        except OSError as exc:  # the disk filled up mid-flight: the log ends there, the vehicle flies on
            self.log.error("vehicle %d: flight log write failed (%s); the log ends here", vid, exc)
            self._stop_recording(vid)
            fh = self.files.pop(vid, None)
            self.logs.pop(vid, None)
            self.paths.pop(vid, None)
            if fh is not None:
                with contextlib.suppress(OSError):
                    fh.close()

    def _on(self, vid: int, topic: str, b: bytes) -> None:
        if vid not in self.ids:
            return
        self._record(vid, topic, b)
        vl = self.logs.get(vid)
        if topic == topics.TELEMETRY.name:
            self._on_state(vid, vl, b)
        elif topic == topics.STATUS.name:
            self._on_status(vid, vl, b)
        elif topic == topics.PARAM.name:
            self._on_param(vid, vl, b)
        elif vl is not None:  # nothing outside a log
            self._on_logged(vl, topic, b)

    def _on_state(self, vid: int, vl: VehicleLog | None, b: bytes) -> None:
        """A plant state: it begins the log in boot mode."""
        h = msg.decode_header(b, msg.Kind.STATE)
        if vl is None and self.mode == LogMode.BOOT:
            vl = self._open(vid, h.t_ns)
        if vl is not None:
            f = msg.floats(b, msg.Kind.STATE)
            vl.on_state(h.t_ns, f[:N_STATE], f[N_STATE:N_STATE + 9])

    def _on_status(self, vid: int, vl: VehicleLog | None, b: bytes) -> None:
        """The autopilot's status: in flight mode the arming begins the log, the disarming ends it."""
        h, r = msg.decode(b, msg.Kind.STATUS)
        armed = bool(r["armed"])
        if vl is None and armed and self.mode == LogMode.FLIGHT:
            vl = self._open(vid, h.t_ns)
        if vl is None:
            return
        st = {n: r[n] for n in ("mode", "armed", "failsafe", "severity", "x_ref", "q_ref", "v_ref", "w_ref",
                                "bat_v", "bat_a", "bat_mah", "bat_rem", "bat_time_s", "bat_warn", "bat_cells")}
        st["text"] = msg.text(r["text"])
        vl.on_status(h.t_ns, st)
        if not armed and self.mode == LogMode.FLIGHT:  # the disarm ends the flight's log
            self._close(vid)

    def _on_param(self, vid: int, vl: VehicleLog | None, b: bytes) -> None:
        """A parameter's value: kept for the next log's header, and logged if a log is open."""
        _, r = msg.decode(b, msg.Kind.PARAM)
        name, value, is_int = msg.text(r["name"]), float(r["value"]), int(r["ptype"]) == msg.ParamType.INTEGER
        self.params[vid][name] = (value, is_int)
        self.params_heard[vid] = True
        if vl is not None:
            vl.on_param(name, value, is_int)

    def _on_logged(self, vl: VehicleLog, topic: str, b: bytes) -> None:
        """The topics that are only logged: the estimate, the estimator's status, the manual control."""
        if topic == topics.ESTIMATE.name:
            h = msg.decode_header(b, msg.Kind.STATE)
            vl.on_estimate(h.t_ns, msg.floats(b, msg.Kind.STATE)[:N_STATE])
        elif topic == topics.EST_STATUS.name:
            h, r = msg.decode(b, msg.Kind.EST_STATUS)
            flags = msg.EstFlags(int(r["flags"]))
            outdoor = {n: r[n] for n in ("gnss_pos_w", "gnss_vel_w", "gnss_t_s", "gnss_h_sigma_m", "gnss_v_sigma_m",
                                         "baro_h_m")} if flags & (msg.EstFlags.GNSS | msg.EstFlags.BARO) else None
            if outdoor is not None:
                outdoor["gnss"], outdoor["baro"] = bool(flags & msg.EstFlags.GNSS), bool(flags & msg.EstFlags.BARO)
            vl.on_est_status(h.t_ns, r["gyro_b"], r["accel_b"], self.imu_dt_us, outdoor)
        elif topic == topics.MANUAL.name:
            h, r = msg.decode(b, msg.Kind.MANUAL)
            vl.on_manual(h.t_ns, {n: r[n] for n in ("roll", "pitch", "yaw", "throttle", "aux", "buttons")})

    def _record(self, vid: int, topic: str, b: bytes) -> None:
        rec = self.recordings.get(vid)
        if rec is None or topic not in RECORDED_NAMES:
            return
        try:
            rec.on(topic, b)
        except Exception as exc:  # the recording ends there; the ULog goes on
            self.log.error("vehicle %d: recording %s failed (%s); it ends here", vid, rec.path, exc)
            self._stop_recording(vid)

    def flush(self) -> None:
        for fh in self.files.values():
            fh.flush()

    def close(self) -> None:
        for vid in list(self.files):
            self._close(vid)


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-logger", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "logged")
    p.add_argument("--log-root", default=None, metavar="ROOT",
                   help="vehicle N's logs go to ROOT/vehicle-N/log (default: the per-user data directory, "
                        f"{storage.data_dir()})")
    p.add_argument("--log-mode", choices=[m.value for m in LogMode], default=LogMode.FLIGHT.value,
                   help="flight: a log from each arming to its disarming (default); boot: one log from the first "
                        "plant state until the logger stops")
    p.add_argument("--log-max-files", type=_positive, default=MAX_FILES, metavar="N",
                   help=f"keep at most N logs per vehicle: the oldest go first (default {MAX_FILES})")
    p.add_argument("--log-max-mb", type=_positive, default=MAX_MB, metavar="MB",
                   help=f"keep at most MB megabytes of logs per vehicle (default {MAX_MB})")
    p.add_argument("--home", type=lambda s: tuple(float(v) for v in s.split(",")), default=None, metavar="LAT,LON,ALT")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    args.ids = fleet_ids(p, args)
    args.log_mode = LogMode(args.log_mode)
    return args


def _drain(events: queue.Queue[tuple[int, str, bytes]], fleet: FleetLogger) -> None:
    """What is queued still goes in (bounded)."""
    for _ in range(100000):
        try:
            vid, name, payload = events.get_nowait()
        except queue.Empty:
            break
        fleet.on(vid, name, payload)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    log = setup_logging(fleet_name("logger", ids), args.log_level)
    root = Path(args.log_root) if args.log_root else storage.data_dir()
    stop = StopFlag()
    session = open_session(options_from_args(args, ids[0], "logger"), log, stop=lambda: bool(stop))
    if session is None:
        return 0
    events: queue.Queue[tuple[int, str, bytes]] = queue.Queue(QUEUE_MAX)
    lost = [0]

    def put(item: tuple[int, str, bytes]) -> None:
        try:
            events.put_nowait(item)
        except queue.Full:  # the simulation runs faster than this can write: a gap, never unbounded memory
            if lost[0] == 0:
                log.warning("falling behind: messages dropped (counted) until it catches up")
            lost[0] += 1

    cmd = {v: session.declare_publisher(topics.COMMAND.key(v)) for v in ids}

    def ask_params(vid: int) -> None:  # and the lists (the recordings draw the fence and the mission)
        for k, c in enumerate((msg.Command.PARAM_LIST, msg.Command.LIST_GET)):
            rec = {"request_id": 0x7FF00000 + 2 * vid + k, "command": int(c)}
            cmd[vid].put(msg.encode(msg.Kind.COMMAND, rec, seq=0, t_ns=0, vehicle=vid))

    from sitl.view import record

    recording = record.available()  # the SDK importable (not imported: only a log's recording does)
    fleet = FleetLogger(root, ids, HomePosition(*args.home) if args.home else HomePosition(), log, args.log_mode,
                        args.log_max_files, args.log_max_mb * 2**20, record=recording)
    if not recording:
        log.info("no .mcap recordings beside the logs: the [view] extra (foxglove-sdk) is not installed")
    log.info("flight logs (%s mode) in %s", args.log_mode.value,
             ", ".join(str(storage.flight_log_dir(root, v)) for v in ids[:3]) + (", ..." if len(ids) > 3 else ""))
    subs = [session.declare_subscriber(t.key(v), (lambda v_, n_: lambda s: put((v_, n_, s.payload.to_bytes())))(
        v, t.name)) for v in ids for t in SUBSCRIBED]
    # a log's initial parameters are the vehicle's values, not the defaults: asked once subscribed,
    # and again (a bounded number of times) while a vehicle has not answered
    asked = {v: 0 for v in ids}
    next_ask = time.monotonic()
    flushed = time.monotonic()
    try:
        while not stop:
            if time.monotonic() >= next_ask:
                for v in [v for v in ids if not fleet.params_heard[v] and asked[v] < PARAM_ASKS]:
                    ask_params(v)
                    asked[v] += 1
                next_ask = time.monotonic() + PARAM_ASK_EVERY_S
            try:
                vid, name, payload = events.get(timeout=0.1)
            except queue.Empty:
                continue
            fleet.on(vid, name, payload)
            if time.monotonic() - flushed > FLUSH_S:
                fleet.flush()
                flushed = time.monotonic()
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        _drain(events, fleet)
        fleet.close()
        log.info("stopped; %d messages refused, %d dropped behind", fleet.drops.total, lost[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
