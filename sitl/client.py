"""A small Zenoh client of one vehicle: commands with replies, pose setpoints, status, telemetry;
and a swarm of them over one session.

For scripts, tests and benchmarks that talk to the processes directly (the MAVLink bridge is the
way for ground stations). Every wait is bounded by a timeout. As a command, a swarm script that
reads every vehicle's status and commands any of them, from this host or another one:

    python -m sitl.client --vehicles 0-5 status
    python -m sitl.client --connect tls/10.0.0.1:7447 --tls certs --tls-name ground --vehicles 0-5 status
    python -m sitl.client --vehicles 4 arm    (also: disarm, takeoff [HEIGHT_M], land, hold)

Across hosts it connects to any fleet's router, which reaches the other hosts' vehicles.
"""

from __future__ import annotations

import collections
import itertools
import threading
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tricopter_common import messages as msg
from tricopter_common import so3, topics
from tricopter_common.layout import N_STATE
from tricopter_common.messages import Command, FlightMode, Result, SetpointMask
from tricopter_common.transport import ZenohOptions, default_endpoint, open_session


@dataclass
class Reply:
    result: Result
    text: str
    value: float


HISTORY_LEN = 500  # states kept: 10 s of simulated time at the telemetry's 50 Hz


class VehicleClient:
    """One vehicle's topics, over its own session or over one it is given (``session``, which it
    then leaves open on :meth:`close`)."""

    def __init__(self, vehicle_id: int = 0, options: ZenohOptions | None = None, session=None) -> None:
        self.vid = vehicle_id
        self._own_session = session is None
        self.session = session or open_session(options or ZenohOptions(connect=[default_endpoint(vehicle_id)]))
        self._cmd = self.session.declare_publisher(topics.COMMAND.key(vehicle_id))
        self._sp = self.session.declare_publisher(topics.SETPOINT.key(vehicle_id))
        self._lock = threading.Lock()
        self._replies: dict[int, Reply] = {}
        self._progress: dict[int, Reply] = {}  # the latest IN_PROGRESS reply of a command still running
        self._reply_ev = threading.Condition(self._lock)
        self._ids = itertools.count(int(time.time() * 1000) % 1_000_000)
        self.status: dict | None = None
        self.status_t_ns = -1
        self.texts: list[str] = []
        self.y: NDArray[np.float64] | None = None
        self.t_ns = -1
        # the plant's last states (TELEMETRY, every 20 ms of simulated time), for state_at()
        self.history: collections.deque[tuple[int, NDArray[np.float64]]] = collections.deque(maxlen=HISTORY_LEN)
        self.plant_status: dict | None = None
        self.params: dict[str, float] = {}
        s = self.session
        self._subs = [
            s.declare_subscriber(topics.REPLY.key(vehicle_id), self._on_reply),
            s.declare_subscriber(topics.STATUS.key(vehicle_id), self._on_status),
            s.declare_subscriber(topics.TELEMETRY.key(vehicle_id), self._on_telemetry),
            s.declare_subscriber(topics.PLANT_STATUS.key(vehicle_id), self._on_plant_status),
            s.declare_subscriber(topics.PARAM.key(vehicle_id), self._on_param),
        ]

    # --- callbacks ---
    def _on_reply(self, sample) -> None:
        try:
            _, r = msg.decode(sample.payload.to_bytes(), msg.Kind.REPLY)
        except msg.MessageError:
            return
        reply = Reply(Result(int(r["result"])), msg.text(r["text"]), float(r["value"]))
        with self._lock:
            (self._progress if reply.result == Result.IN_PROGRESS else self._replies)[int(r["request_id"])] = reply
            self._reply_ev.notify_all()

    def _on_status(self, sample) -> None:
        try:
            h, r = msg.decode(sample.payload.to_bytes(), msg.Kind.STATUS)
        except msg.MessageError:
            return
        st = {n: (r[n].copy() if getattr(r[n], "shape", ()) else r[n].item()) for n in r.dtype.names if n != "text"}
        st["text"] = msg.text(r["text"])
        st["mode"] = FlightMode(st["mode"])
        with self._lock:
            self.status, self.status_t_ns = st, h.t_ns
            if st["text"] and (not self.texts or self.texts[-1] != st["text"]):
                self.texts.append(st["text"])

    def _on_telemetry(self, sample) -> None:
        try:
            h = msg.decode_header(sample.payload.to_bytes(), msg.Kind.STATE)
            y = np.array(msg.floats(sample.payload.to_bytes(), msg.Kind.STATE)[:N_STATE])
        except msg.MessageError:
            return
        with self._lock:
            self.y, self.t_ns = y, h.t_ns
            self.history.append((h.t_ns, y))

    def _on_plant_status(self, sample) -> None:
        try:
            _, r = msg.decode(sample.payload.to_bytes(), msg.Kind.PLANT_STATUS)
        except msg.MessageError:
            return
        with self._lock:
            self.plant_status = {"mode": msg.PlantMode(int(r["mode"])), "dropped": int(r["dropped"]),
                                 "timeouts": int(r["timeouts"]), "rtf": float(r["rtf"]), "text": msg.text(r["text"])}

    def _on_param(self, sample) -> None:
        try:
            _, r = msg.decode(sample.payload.to_bytes(), msg.Kind.PARAM)
        except msg.MessageError:
            return
        with self._lock:
            self.params[msg.text(r["name"])] = float(r["value"])

    # --- requests ---
    def command(self, cmd: Command, params: ArrayLike = (), name: str = "", timeout: float = 5.0,
                retry_s: float = 0.5) -> Reply:
        """Send a command and wait for its final reply, resending it (same request id, so the
        autopilot runs it once) every retry_s until the reply or the timeout. An IN_PROGRESS reply
        (e.g. a takeoff waiting for the flight kernels on a first start) restarts the timeout."""
        p = np.full(7, np.nan)
        p[:len(params)] = params
        rid = next(self._ids)
        payload = msg.encode(msg.Kind.COMMAND, {"request_id": rid, "command": int(cmd), "params": p,
                                                "name": name}, seq=rid, t_ns=0, vehicle=self.vid)
        deadline = time.monotonic() + timeout
        with self._lock:
            while rid not in self._replies:
                if self._progress.pop(rid, None) is not None:
                    deadline = time.monotonic() + timeout
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no reply to {cmd.name} within {timeout} s")
                self._cmd.put(payload)
                self._reply_ev.wait(min(left, retry_s))
            self._progress.pop(rid, None)
            return self._replies.pop(rid)

    def arm(self, force: bool = False) -> Reply:
        return self.command(Command.ARM, [1.0 if force else 0.0])

    def disarm(self, force: bool = False) -> Reply:
        return self.command(Command.DISARM, [1.0 if force else 0.0])

    def takeoff(self, height_m: float = float("nan")) -> Reply:
        return self.command(Command.TAKEOFF, [height_m])

    def land(self) -> Reply:
        return self.command(Command.LAND)

    def set_mode(self, mode: FlightMode) -> Reply:
        return self.command(Command.SET_MODE, [float(mode)])

    def set_param(self, name: str, value: float) -> Reply:
        return self.command(Command.PARAM_SET, [value], name=name)

    def get_param(self, name: str) -> Reply:
        return self.command(Command.PARAM_GET, name=name)

    def setpoint(self, x_w: ArrayLike | None = None, R_wb: ArrayLike | None = None,
                 v_ff: ArrayLike | None = None, a_ff: ArrayLike | None = None) -> None:
        mask = 0
        rec = msg.new(msg.Kind.SETPOINT)
        if x_w is not None:
            rec["x_w"], mask = x_w, mask | SetpointMask.POSITION
        if R_wb is not None:
            rec["q_wb"], mask = so3.rot_to_quat(R_wb), mask | SetpointMask.ATTITUDE
        else:
            rec["q_wb"] = (1.0, 0.0, 0.0, 0.0)
        if v_ff is not None:
            rec["v_w"], mask = v_ff, mask | SetpointMask.VELOCITY
        if a_ff is not None:
            rec["a_w"], mask = a_ff, mask | SetpointMask.ACCELERATION
        rec["mask"] = mask
        self._sp.put(msg.encode(msg.Kind.SETPOINT, rec, seq=0, t_ns=0, vehicle=self.vid))

    def put_raw(self, topic: topics.Topic, payload: bytes) -> None:
        """Publish arbitrary bytes on one of this vehicle's topics (for fault injection)."""
        self.session.put(topic.key(self.vid), payload)

    def snapshot(self) -> tuple[dict | None, NDArray[np.float64] | None]:
        """The latest status and telemetry state (None before the first)."""
        with self._lock:
            return self.status, self.y

    def state_at(self, t_ns: int) -> tuple[int, NDArray[np.float64]] | None:
        """The kept plant state nearest to simulated time t_ns, with its own time (None: none kept),
        to compare what a message says of time t_ns with the truth then."""
        with self._lock:
            if not self.history:
                return None
            return min(self.history, key=lambda s: abs(s[0] - t_ns))

    def wait_for(self, pred, timeout: float, poll_s: float = 0.02) -> bool:
        """Poll pred(client) until true or timeout (wall seconds)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                ok = pred(self)
            if ok:
                return True
            time.sleep(poll_s)
        return False

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._cmd.undeclare()
        self._sp.undeclare()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> VehicleClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Swarm:
    """Clients of several vehicles over one Zenoh session (wherever their fleets run: the router
    it connects to reaches the others)."""

    def __init__(self, vehicle_ids: list[int], options: ZenohOptions | None = None) -> None:
        self.session = open_session(options or ZenohOptions(connect=[default_endpoint(vehicle_ids[0])]))
        self.vehicles = {v: VehicleClient(v, session=self.session) for v in vehicle_ids}

    def __getitem__(self, vehicle_id: int) -> VehicleClient:
        return self.vehicles[vehicle_id]

    def statuses(self) -> dict[int, dict | None]:
        return {v: c.status for v, c in self.vehicles.items()}

    def wait_status(self, timeout: float) -> bool:
        """Wait until every vehicle has sent a status and a telemetry state (wall seconds)."""
        deadline = time.monotonic() + timeout
        return all(c.wait_for(lambda c: c.status is not None and c.y is not None,
                              max(0.0, deadline - time.monotonic()))
                   for c in self.vehicles.values())

    def close(self) -> None:
        for c in self.vehicles.values():
            c.close()
        self.session.close()

    def __enter__(self) -> Swarm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def parse_ids(spec: str) -> list[int]:
    """``0-5``, ``1,3,7`` or ``2``."""
    ids: list[int] = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        ids += list(range(int(a), int(b) + 1)) if b else [int(a)]
    if not ids or min(ids) < 0 or len(set(ids)) != len(ids):
        raise ValueError(f"not a list of distinct vehicle ids: {spec!r}")
    return ids


def status_line(v: int, st: dict | None, y: NDArray[np.float64] | None) -> str:
    if st is None:
        return f"vehicle {v}: no status"
    pos = "" if y is None else " position_m " + " ".join(f"{p:+.2f}" for p in y[:3])
    return (f"vehicle {v}: {st['mode'].name} {'armed' if st['armed'] else 'disarmed'}"
            f"{' failsafe' if st['failsafe'] else ''}{pos}" + (f" \"{st['text']}\"" if st["text"] else ""))


ACTIONS = {  # the swarm command's actions on one vehicle's client (status: every vehicle's)
    "status": None,
    "arm": lambda c, _a: c.arm(),
    "disarm": lambda c, _a: c.disarm(),
    "takeoff": lambda c, a: c.takeoff(float(a) if a is not None else float("nan")),
    "land": lambda c, _a: c.land(),
    "hold": lambda c, _a: c.set_mode(FlightMode.HOLD),
}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    from tricopter_common.transport import tls_from_args

    p = argparse.ArgumentParser(prog="python -m sitl.client", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", default="0", help="vehicle ids: 0-5, 1,3 or 2 (default 0)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="a fleet's router (default: the first vehicle's, tcp/127.0.0.1:7450+id)")
    p.add_argument("--zenoh-tls", "--tls", dest="zenoh_tls", default=None, metavar="DIR",
                   help="the certificates of `tricopter-sitl certs`")
    p.add_argument("--zenoh-tls-name", "--tls-name", dest="zenoh_tls_name", default=None, metavar="NAME",
                   help="this client's certificate (a ground name)")
    p.add_argument("--timeout", type=float, default=10.0, help="wall seconds to wait for statuses or a reply")
    p.add_argument("action", choices=tuple(ACTIONS), nargs="?", default="status")
    p.add_argument("arg", nargs="?", default=None, help="takeoff: the height in m")
    args = p.parse_args(argv)
    try:
        ids = parse_ids(args.vehicles)
    except ValueError as exc:
        p.error(str(exc))
    if args.action != "status" and len(ids) != 1:
        p.error(f"{args.action} takes one vehicle (--vehicles N)")
    opts = ZenohOptions(connect=args.connect or [default_endpoint(ids[0])], router_wait_s=args.timeout,
                        connect_timeout_ms=int(args.timeout * 1000), tls=tls_from_args(args))
    try:
        swarm = Swarm(ids, opts)
    except Exception as exc:  # zenoh.ZError: no router, or refused (TLS)
        print(f"cannot join the vehicles' Zenoh network at {', '.join(opts.connect)}: {exc}", file=sys.stderr)
        return 1
    with swarm:
        if args.action == "status":
            ok = swarm.wait_status(args.timeout)
            for v, c in swarm.vehicles.items():
                print(status_line(v, *c.snapshot()), flush=True)
            return 0 if ok else 1
        try:
            r = ACTIONS[args.action](swarm[ids[0]], args.arg)
        except TimeoutError as exc:
            print(f"vehicle {ids[0]}: {exc}", file=sys.stderr)
            return 1
        print(f"vehicle {ids[0]}: {args.action}: {r.result.name}{' ' + r.text if r.text else ''}", flush=True)
        return 0 if r.result == Result.ACCEPTED else 1


if __name__ == "__main__":
    raise SystemExit(main())
