"""`python -m sitl.logger`: one ULog flight log per vehicle, from the Zenoh topics (not MAVLink).

One process serves a fleet (--vehicle-id, --count): vehicle N's log is DIR/vehicle-N.ulg, begun at
its first plant state (sitl/logbook.py has the topics). The launcher starts it with --log-dir.
At the start it asks the autopilot for its parameters (PARAM_LIST) and logs the answers, and every
later PARAM, as changes of the defaults the definitions carry. A message that does not decode
is counted and skipped; the logs are flushed every second and closed on SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from pathlib import Path

from autopilot.params import SPECS
from sitl.logbook import VehicleLog
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.layout import N_STATE
from tricopter_common.params import HomePosition
from tricopter_common.runtime import StopFlag, add_fleet_args, fleet_ids, fleet_name, setup_logging
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

SUBSCRIBED = (topics.TELEMETRY, topics.ESTIMATE, topics.EST_STATUS, topics.STATUS, topics.PARAM)
FLUSH_S = 1.0
QUEUE_MAX = 20000  # messages waiting to be written (~20 s of a vehicle's); past it they are dropped, counted
VERSION = "0.1.0"


class FleetLogger:
    """The logs of a fleet: :meth:`on` takes one message of one vehicle's topic."""

    def __init__(self, log_dir: Path, ids: list[int], home: HomePosition, ask_params, log) -> None:
        self.dir, self.home, self.ask_params, self.log = log_dir, home, ask_params, log
        self.logs: dict[int, VehicleLog] = {}
        self.files = {}
        self.ids = set(ids)
        self.drops = msg.DropCounter(log)
        self.imu_dt_us = 1000

    def _open(self, vid: int, t_ns: int) -> VehicleLog:
        path = self.dir / f"vehicle-{vid}.ulg"
        fh = open(path, "wb")  # noqa: SIM115 (closed in close())
        vl = VehicleLog(fh, self.home, max(t_ns, 0) // 1000)
        vl.start({"sys_name": "tricopter-sitl", "ver_sw": VERSION, "ver_hw": "SITL", "vehicle_id": vid},
                 [(s.name, s.default, s.integer) for s in SPECS])
        fh.flush()  # the definitions on disk at once: a log that has begun is a readable one
        self.files[vid], self.logs[vid] = fh, vl
        self.ask_params(vid)
        self.log.info("vehicle %d: logging to %s", vid, path)
        return vl

    def on(self, vid: int, topic: str, payload: bytes) -> None:
        try:
            self._on(vid, topic, payload)
        except msg.MessageError as exc:
            self.drops.drop(topic, exc)

    def _on(self, vid: int, topic: str, b: bytes) -> None:
        vl = self.logs.get(vid)
        if topic == topics.TELEMETRY.name:
            h = msg.decode_header(b, msg.Kind.STATE)
            f = msg.floats(b, msg.Kind.STATE)
            (vl or self._open(vid, h.t_ns)).on_state(h.t_ns, f[:N_STATE], f[N_STATE:N_STATE + 9])
        elif vl is None:  # nothing before the first plant state
            return
        elif topic == topics.ESTIMATE.name:
            h = msg.decode_header(b, msg.Kind.STATE)
            vl.on_estimate(h.t_ns, msg.floats(b, msg.Kind.STATE)[:N_STATE])
        elif topic == topics.EST_STATUS.name:
            h, r = msg.decode(b, msg.Kind.EST_STATUS)
            vl.on_est_status(h.t_ns, r["gyro_b"], r["accel_b"], self.imu_dt_us)
        elif topic == topics.STATUS.name:
            h, r = msg.decode(b, msg.Kind.STATUS)
            st = {n: r[n] for n in ("mode", "armed", "failsafe", "severity", "x_ref", "q_ref")}
            st["text"] = msg.text(r["text"])
            vl.on_status(h.t_ns, st)
        elif topic == topics.PARAM.name:
            _, r = msg.decode(b, msg.Kind.PARAM)
            vl.on_param(msg.text(r["name"]), float(r["value"]), int(r["ptype"]) == msg.ParamType.INTEGER)

    def flush(self) -> None:
        for fh in self.files.values():
            fh.flush()

    def close(self) -> None:
        for fh in self.files.values():
            fh.close()
        self.files.clear()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-logger", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "logged")
    p.add_argument("--log-dir", required=True, help="vehicle N's log is DIR/vehicle-N.ulg")
    p.add_argument("--home", type=lambda s: tuple(float(v) for v in s.split(",")), default=None, metavar="LAT,LON,ALT")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    args.ids = fleet_ids(p, args)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    log = setup_logging(fleet_name("logger", ids), args.log_level)
    out = Path(args.log_dir)
    out.mkdir(parents=True, exist_ok=True)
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

    def ask_params(vid: int) -> None:
        rec = {"request_id": 0x7FF00000 + vid, "command": int(msg.Command.PARAM_LIST)}
        cmd[vid].put(msg.encode(msg.Kind.COMMAND, rec, seq=0, t_ns=0, vehicle=vid))

    fleet = FleetLogger(out, ids, HomePosition(*args.home) if args.home else HomePosition(), ask_params, log)
    subs = [session.declare_subscriber(t.key(v), (lambda v_, n_: lambda s: put((v_, n_, s.payload.to_bytes())))(
        v, t.name)) for v in ids for t in SUBSCRIBED]
    flushed = time.monotonic()
    try:
        while not stop:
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
        for _ in range(100000):  # what is queued still goes in (bounded)
            try:
                vid, name, payload = events.get_nowait()
            except queue.Empty:
                break
            fleet.on(vid, name, payload)
        fleet.close()
        log.info("stopped; %d messages refused, %d dropped behind", fleet.drops.total, lost[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
