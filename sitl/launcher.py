"""`tricopter-sitl`: start the SITL processes of one or more vehicles with one command.

    tricopter-sitl [--count N] [--vehicle-id ID] [--speed F] [--wind] [--log-dir DIR] [--log-mode flight|boot|off]
    tricopter-sitl scenario paper-fig2 --out DIR [--no-wind]

All vehicles share one plant, one autopilot and one MAVLink bridge process (a fleet: one exchange
of all states and one of all commands per control period), each in its own process group; with
--process-per-vehicle each vehicle gets its own three, as a way to spread them over machines.
The launcher owns the one ready timeout: its children wait for their Zenoh router as long as it
takes, and it waits as long as a first start's kernel compile advances, showing how far it
is. Once they are ready it starts the flight logger (sitl/logger.py; a ULog per flight in the
per-user data directory, or --log-dir). Ctrl-C or SIGTERM stops them all: SIGTERM to each group,
then SIGKILL to whatever is left after a grace period, so no process outlives the launcher. The
container image runs it as its default command; the environment (VEHICLE_ID, SIM_SPEED,
GCS_HOST, API_HOST, LOG_LEVEL) gives the defaults there.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sitl import port_check
from tricopter_common.lifetime import child_env, exit_with_parent
from tricopter_common.sensor_profile import SensorProfile, add_sensor_args
from tricopter_common.transport import default_endpoint

# numpy, zenoh and the message schema are imported where they are used, after the children are
# started: the launcher's own start is on the path to "ready" (0.2 s of imports).


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    log_path: Path | None = None


@dataclass
class ProcessGroup:
    """Children started in their own process groups and stopped together."""

    children: list[Child] = field(default_factory=list)
    log_dir: Path | None = None

    def start(self, name: str, module: str, args: list[str], env: dict[str, str] | None = None) -> Child:
        argv = [sys.executable, "-m", module, *args]
        c = Child(name, argv)
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            c.log_path = self.log_dir / f"{name}.log"
        # the child writes to its own copy of the descriptor: ours is closed once it is started
        with open(c.log_path, "ab") if c.log_path else contextlib.nullcontext() as out:
            c.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out,
                                      stderr=subprocess.STDOUT if out else None, start_new_session=True,
                                      env=child_env(env))
        self.children.append(c)
        return c

    def poll_dead(self) -> list[Child]:
        return [c for c in self.children if c.proc is not None and c.proc.poll() is not None]

    def stop(self, timeout_s: float = 5.0) -> None:
        for c in self.children:
            if c.proc and c.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for c in self.children:
            if c.proc is None:
                continue
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            with contextlib.suppress(ProcessLookupError):  # the group, in case the child left grandchildren
                os.killpg(c.proc.pid, signal.SIGKILL)
            c.proc.wait()


def _common(args: argparse.Namespace, first: int, count: int = 1) -> list[str]:
    # the launcher owns the one ready timeout: its children wait for their router as long as it takes
    return ["--vehicle-id", str(first), "--count", str(count), "--log-level", args.log_level, "--router-wait", "0"]


def start_fleet(group: ProcessGroup, args: argparse.Namespace, first: int, count: int) -> None:
    """One autopilot, one plant and one bridge process for vehicles first ... first + count - 1
    (the default layout; with --process-per-vehicle, each vehicle is a fleet of one)."""
    name = (lambda role: f"{role}-{first}") if args.process_per_vehicle else (lambda role: role)
    ap = _common(args, first, count)
    if args.zenoh_listen or args.zenoh_connect:  # the fleet's router also reaches other hosts' routers
        ap += ["--zenoh-mode", "router"]
        for ep in [default_endpoint(v) for v in range(first, first + count)] + (args.zenoh_listen or []):
            ap += ["--zenoh-listen", ep]
        for ep in args.zenoh_connect or []:
            ap += ["--zenoh-connect", ep]
    if args.zenoh_tls:  # across hosts: the router's TLS identity and access control (tricopter_common.security)
        ap += ["--zenoh-tls", str(args.zenoh_tls), "--zenoh-tls-name", args.zenoh_tls_name]
    if args.params_dir:
        ap += ["--params-dir", str(args.params_dir)]
    rt = ["--realtime"] if args.realtime and args.speed > 0 else []  # the 1 kHz loops of both, at real-time priority
    # the plant's and the autopilot's (they must agree)
    sensors = ["--sensors", args.sensors, "--sensor-seed", str(args.sensor_seed), "--gnss", args.gnss]
    ap += rt + sensors
    group.start(name("autopilot"), "autopilot.process", ap)
    pl = _common(args, first, count) + ["--speed", str(args.speed), "--wait-peer", "0"] + rt + sensors
    if args.wind:
        pl.append("--wind")
    group.start(name("plant"), "plant.process", pl)
    if not args.no_bridge:
        br = _common(args, first, count) + ["--gcs-host", args.gcs_host, "--api-host", args.api_host]
        if args.log_dir:
            br += ["--tlog-dir", str(args.log_dir)]
        br += ["--log-root", str(flight_log_root(args))]  # the ULogs its log protocol serves
        if args.signing_key_dir:
            br += ["--signing-key-dir", str(args.signing_key_dir)]
        for lk in args.trusted_link or ():
            br += ["--trusted-link", lk]
        if args.heartbeat_mirror:  # vehicle N mirrors to PORT + (N - the first id): one port each
            host, _, port = args.heartbeat_mirror.rpartition(":")
            br += ["--heartbeat-mirror", f"{host}:{int(port) + first - args.vehicle_id}"]
        group.start(name("bridge"), "gcs_bridge.process", br)


def start_view(group: ProcessGroup, args: argparse.Namespace, fleets: dict[int, list[int]]) -> None:
    """The live view (sitl/view/process.py) of every vehicle of the launcher: one Foxglove WebSocket
    server, connected to each fleet's router; started once they are ready, as the logger."""
    ids = sorted(v for members in fleets.values() for v in members)
    cmd = _common(args, ids[0], len(ids)) + ["--view-port", str(args.view), "--view-host", args.view_host]
    if ids != list(range(ids[0], ids[0] + len(ids))):  # not one contiguous range: cannot happen today
        raise SystemExit("--view: the vehicles are not one range of ids")
    for first in fleets:
        cmd += ["--zenoh-connect", default_endpoint(first)]
    group.start("view", "sitl.view.process", cmd)


def flight_log_root(args: argparse.Namespace) -> Path:
    """Where the vehicles' flight logs go: --log-dir, else the per-user data directory."""
    from tricopter_common import storage

    return Path(args.log_dir) if args.log_dir else storage.data_dir()


def start_logger(group: ProcessGroup, args: argparse.Namespace, first: int, count: int) -> None:
    """The flight logger of vehicles first ... first + count - 1 (sitl/logger.py): started once they
    are ready, so its start takes nothing from theirs."""
    name = f"logger-{first}" if args.process_per_vehicle else "logger"
    group.start(name, "sitl.logger", _common(args, first, count) + ["--log-root", str(flight_log_root(args)),
                                                                      "--log-mode", args.log_mode])


class Watch:
    """The vehicles' start-up and flight-kernel messages, over one Zenoh client session per router
    (each fleet's autopilot is its router: ``routers`` maps a router's first vehicle id to the ids
    it serves), into a :class:`Readiness`."""

    def __init__(self, routers: dict[int, list[int]], bridge: bool, t0: float) -> None:
        from sitl.readiness import Readiness
        from tricopter_common import messages as msg
        from tricopter_common import topics
        from tricopter_common.transport import ZenohOptions, open_session

        self.t0 = t0
        self.state = Readiness.of([v for ids in routers.values() for v in ids], bridge)
        self.lock = threading.Lock()
        self.sessions = []
        self.subs = []
        feeds = ((topics.STATUS, msg.Kind.STATUS, self.state.on_status),
                 (topics.PLANT_STATUS, msg.Kind.PLANT_STATUS, self.state.on_plant_status),
                 (topics.LINK, msg.Kind.LINK_STATUS, self.state.on_link))

        def feed(kind, handler):
            def cb(sample) -> None:
                try:
                    h, rec = msg.decode(sample.payload.to_bytes(), kind)
                except msg.MessageError:
                    return
                with self.lock:
                    handler(h.vehicle, {n: rec[n] for n in rec.dtype.names}, time.perf_counter() - self.t0)
            return cb

        for first, ids in routers.items():  # the router may not be up yet: wait for it (the caller bounds the wait)
            s = open_session(ZenohOptions(connect=[default_endpoint(first)], router_wait_s=math.inf))
            self.sessions.append(s)
            self.subs += [s.declare_subscriber(t.key(v), feed(kind, handler)) for v in ids
                          for t, kind, handler in feeds]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        for s in self.sessions:
            s.close()


def wait_ready(watch: Watch, timeout_s: float, group: ProcessGroup, stopping, out=sys.stdout) -> bool:
    """Wait until every vehicle is ready, showing the kernels' progress on a first start. Gives up
    when nothing has moved for ``timeout_s`` (a compile that advances is waited for, however long it
    takes), or when a process dies."""
    tty = out.isatty()
    last_move = time.perf_counter()
    last_line = -math.inf
    shown = False
    compile_shown = False  # a compile was shown (a first start)
    compiled_at = None  # when the kernels shown compiling were in
    while not stopping():
        with watch.lock:
            st = watch.state
            if st.changed:
                st.changed = False
                last_move = time.perf_counter()
            if st.all_ready():
                break
            compiling = st.kernels_left()
            line = st.progress_line() if compiling else st.waiting_line()
        now = time.perf_counter()
        if group.poll_dead() or now - last_move > timeout_s:
            if tty and shown:
                out.write("\n")
            return False
        since = now - watch.t0
        if compile_shown and not compiling and compiled_at is None:
            compiled_at = since
        if (compiling and since > 1.5 or since > 5.0) and (tty or now - last_line > 5.0):
            what = "compiling flight kernels (first start only)" if compiling else "waiting"
            text = f"{what} [{since:.0f} s]: {line}"
            out.write(("\r" + text[:160].ljust(160)) if tty else text + "\n")
            out.flush()
            last_line, shown, compile_shown = now, True, compile_shown or compiling
        time.sleep(0.05)
    if tty and shown:
        out.write("\r" + " " * 160 + "\r")
    if compile_shown:
        took = compiled_at if compiled_at is not None else time.perf_counter() - watch.t0
        out.write(f"kernels compiled in {took:.1f} s (first start only: later starts load them from the JIT cache)\n")
        out.flush()
    return watch.state.all_ready()


def _report_ready(args: argparse.Namespace, ids: list[int], watch: Watch, group: ProcessGroup,
                  t0: float) -> tuple[int, set[int]]:
    """Each vehicle's line: ready to arm and how to reach it, or not ready and why; returns 1 if one
    is not ready (else 0) and the vehicles whose flight kernels are still to come."""
    rc = 0
    flight_pending = set()
    for v in ids:
        vs = watch.state.vehicles[v]
        if vs.ready_at is not None:
            extra = "" if vs.flight_at is not None else (
                "; its flight kernels are still compiling (first start only): a takeoff waits for them"
                if vs.flight_compiling() else "; its flight kernels are loading")
            print(f"vehicle {v}: ready to arm after {vs.ready_at:.2f} s; Zenoh {default_endpoint(v)}, "
                  f"keys tricopter/{v}/*{extra}", flush=True)
            if vs.flight_at is None:
                flight_pending.add(v)
            if not args.no_bridge:
                print(f"vehicle {v}: MAVLink system {v + 1}: QGroundControl on UDP {args.gcs_host}:14550 "
                      f"(sent there, any GCS that answers is served); MAVSDK/pymavlink on "
                      f"udpin://{args.api_host}:{14540 + v}", flush=True)
        else:
            dead = [c.name for c in group.poll_dead()]
            why = f"{', '.join(dead)} exited" if dead else f"nothing moved for {args.ready_timeout:g} s"
            print(f"vehicle {v}: NOT ready after {time.perf_counter() - t0:.1f} s ({why}); it was waiting for "
                  f"{vs.waiting_for()}; see the logs", flush=True)
            rc = 1
    return rc, flight_pending


def _print_running(args: argparse.Namespace, n_vehicles: int) -> None:
    """What runs, at what pace, and where its logs, parameters and flight logs are kept."""
    pace = "lockstep, as fast as possible" if args.speed == 0 else f"{args.speed:g}x real time"
    roles = ["plant", "autopilot"] + ([] if args.no_bridge else ["bridge"])
    roles += ["flight logger"] if args.log_mode != "off" else []
    roles += ["view"] if args.view is not None else []
    procs = ", ".join(roles[:-1]) + " and " + roles[-1]
    layout = f"a {procs} process per vehicle" if args.process_per_vehicle else f"one {procs} process for all"
    logs = f"; process logs and .tlog in {args.log_dir}" if args.log_dir else ""
    print(f"{n_vehicles} vehicle(s) running at {pace}, {layout}{logs}. "
          "Ctrl-C stops them.", flush=True)
    from tricopter_common import storage

    kept = Path(args.params_dir) / "params-N.json, lists-N.json" if args.params_dir else \
        storage.vehicle_dir(storage.data_dir(), "N") / "{params,lists}.json"
    print(f"parameters, missions, geofence and rally points kept in {kept} (vehicle N)", flush=True)
    if args.log_mode != "off":
        what = "a ULog per flight (arm to disarm)" if args.log_mode == "flight" else "a ULog per run"
        where = storage.flight_log_dir(flight_log_root(args), "N")
        print(f"flight logs: {what} in {where} (vehicle N; downloadable with QGroundControl's Log Download "
              "and MAVSDK's log_files)", flush=True)


def _supervise(group: ProcessGroup, watch: Watch, flight_pending: set[int], stopping: Callable[[], bool]) -> int:
    """Until stopping(): says when a vehicle's flight kernels are ready; 1 as soon as a process
    has exited (0 if none did)."""
    while not stopping():
        dead = group.poll_dead()
        if dead:
            for c in dead:
                print(f"{c.name} exited with code {c.proc.returncode}; stopping the others", flush=True)
            return 1
        with watch.lock:
            for v in sorted(flight_pending):
                at = watch.state.vehicles[v].flight_at
                if at is not None:
                    print(f"vehicle {v}: flight kernels ready after {at:.2f} s", flush=True)
                    flight_pending.discard(v)
        time.sleep(0.1)
    return 0


def run_sitl(args: argparse.Namespace) -> int:
    ids = list(range(args.vehicle_id, args.vehicle_id + args.count))
    group = ProcessGroup(log_dir=Path(args.log_dir) if args.log_dir else None)
    stopping = {"flag": False}

    def on_signal(signum, frame):  # noqa: ARG001
        stopping["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    exit_with_parent()  # a parent that asked (a test): its death stops the SITL like a SIGTERM
    t0 = time.perf_counter()
    rc = 0
    watch = None
    fleets = fleets_of(args)
    try:
        for first, members in fleets.items():
            start_fleet(group, args, first, len(members))
        watch = Watch(fleets, not args.no_bridge, t0)
        ok = wait_ready(watch, args.ready_timeout, group, lambda: stopping["flag"])
        if stopping["flag"]:
            return 0
        rc, flight_pending = _report_ready(args, ids, watch, group, t0)
        if rc or not ok:
            return rc or 1
        if args.log_mode != "off":
            for first, members in fleets.items():
                start_logger(group, args, first, len(members))
        if args.view is not None:
            start_view(group, args, fleets)
            print(f"live view: ws://{args.view_host}:{args.view} in Foxglove (Open connection > Foxglove WebSocket; "
                  "docs/view.md)", flush=True)
        _print_running(args, len(ids))
        rc = _supervise(group, watch, flight_pending, lambda: stopping["flag"])
    finally:
        if watch is not None:
            watch.close()
        group.stop()
        print("stopped", flush=True)
    return rc


def run_scenario(args: argparse.Namespace) -> int:
    """Section V across the real processes, in lockstep; same outputs as `tricopter-sim`."""
    import numpy as np

    from sitl.metrics import paper_metrics, series
    from sitl.scenario import RunResult, write_outputs
    from tricopter_common.params import paper_vehicle

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup(log_dir=out / "logs")
    vid = args.vehicle_id
    common = _common(args, vid)  # a fleet of one, through the fleet path
    rec_p, rec_a = out / "plant.npz", out / "autopilot.npz"
    t0 = time.perf_counter()
    try:
        # The run must be deterministic, so no wall-clock failsafe may interrupt it: a busy machine
        # can stall a process for more than the defaults (0.5 s of lockstep grace, COM_STATE_TO).
        group.start("autopilot", "autopilot.process", common + ["--preset", "paper", "--model-errors", "--trajectory",
                                                                "paper-fig2", "--record", str(rec_a),
                                                                "--param", "COM_STATE_TO=10"])
        pl = common + ["--preset", "paper", "--initial", "paper", "--duration", str(args.duration), "--record",
                       str(rec_p), "--wait-peer", "0", "--grace", "30"]
        if not args.no_wind:
            pl.append("--wind")
        plant = group.start("plant", "plant.process", pl)
        while plant.proc.poll() is None:
            if any(c.name == "autopilot" for c in group.poll_dead()):
                print("autopilot exited early; see logs", file=sys.stderr)
                return 1
            time.sleep(0.05)
        if plant.proc.returncode != 0:
            print(f"plant exited with {plant.proc.returncode}; see {out / 'logs'}", file=sys.stderr)
            return 1
    finally:
        group.stop()
    wall = time.perf_counter() - t0
    P = np.load(rec_p)
    A = np.load(rec_a)
    t, y = P["t"], P["y"][:, 0]  # (periods, vehicles, 34): the one vehicle
    n = min(len(t), len(A["t"]))
    if n < 2 or not np.allclose(t[:n], A["t"][:n]):
        print("the plant and autopilot records do not line up", file=sys.stderr)
        return 1
    from autopilot.trajectories import Figure8Roll

    refs = Figure8Roll().sample(t[:n])
    s = series(t[:n], y[:n], refs, paper_vehicle().b_F)
    res = RunResult(t[:n], y[:n], A["u"][:n, 0], A["aux"][:n, 0], refs, s)
    plant_wall = float(P["wall_s"])  # the plant's own clock, from time 0 to the end (no start-up)
    res.metrics = {"scenario": "paper-fig2", "mode": "processes, lockstep", "sim_time_s": float(t[n - 1]),
                   "wall_time_s": plant_wall, "launch_to_end_s": wall,
                   "realtime_factor": float(t[n - 1]) / plant_wall, "control_rate_hz": 1000.0,
                   "plant_step_s": 0.0005, "wind": not args.no_wind, "spin_sign": 1, "model_errors": True,
                   "diverged_at_s": None if np.all(np.isfinite(y)) else math.nan}
    res.metrics.update(paper_metrics(res.t, s))
    write_outputs(res, out, figure=not args.no_figure)
    keys = ("sim_time_s", "wall_time_s", "realtime_factor", "pos_err_max_last50_m", "att_psi_max_last50",
            "va_pair_psi_max_last50", "t_pos_settle_s", "t_att_settle_s")
    print(json.dumps({k: res.metrics[k] for k in keys}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tricopter-sitl", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    env = os.environ.get  # the container image's settings (docker/README.md), as compose names them
    p.add_argument("--vehicle-id", type=int, default=env("VEHICLE_ID", "0"),
                   help="first vehicle id (default 0, or $VEHICLE_ID)")
    p.add_argument("--count", type=int, default=1, help="number of vehicles (ids vehicle-id ...)")
    p.add_argument("--process-per-vehicle", action="store_true",
                   help="a plant, autopilot and bridge process for each vehicle (default: one of each for all)")
    p.add_argument("--speed", type=float, default=env("SIM_SPEED", "1"),  # argparse converts (and checks) it
                   help="simulation speed, x real time (default 1, or $SIM_SPEED; 0: lockstep as fast as possible)")
    p.add_argument("--wind", action="store_true", help="fresh-breeze wind")
    add_sensor_args(p, default=env("SENSORS", SensorProfile.INDOOR.value))
    p.add_argument("--realtime", action="store_true",
                   help="paced runs: the plant's and the autopilot's 1 kHz loops (and their Zenoh threads) under "
                        "SCHED_FIFO, where permitted (root, CAP_SYS_NICE or an rtprio limit): no scheduler stalls")
    p.add_argument("--log-dir", default=None,
                   help="write there each process's log, each vehicle's MAVLink tlog and its flight logs "
                        "(DIR/vehicle-N/log/DATE/TIME.ulg, PX4's ULog; default: the process logs to this terminal, "
                        "the flight logs in the per-user data directory)")
    p.add_argument("--view", nargs="?", type=int, const=8765, default=env("VIEW_PORT") or None, metavar="PORT",
                   help="serve a live 3D view for Foxglove on ws://127.0.0.1:PORT (default 8765; the [view] extra; "
                        "or $VIEW_PORT)")
    p.add_argument("--view-host", default=env("VIEW_HOST", "127.0.0.1"),
                   help="the address the view listens on (default 127.0.0.1, or $VIEW_HOST)")
    p.add_argument("--log-mode", choices=("flight", "boot", "off"), default="flight",
                   help="flight logs: one per flight, from arming to disarming (default; PX4's SDLOG_MODE 0); boot: "
                        "one from the start until the stop; off: none")
    p.add_argument("--params-dir", default=None,
                   help="keep each vehicle's parameters and lists (mission, geofence, rally points) there, "
                        "params-<id>.json and lists-<id>.json (default: the per-user data directory's vehicle-<id>/)")
    p.add_argument("--ready-timeout", type=float, default=60.0, metavar="S",
                   help="give up when the start has not moved for S seconds (a compile that advances is waited "
                        "for, however long it takes; default 60)")
    p.add_argument("--no-bridge", action="store_true", help="do not start the MAVLink bridge")
    p.add_argument("--gcs-host", default=env("GCS_HOST", "127.0.0.1"),
                   help="where the GCS link sends (default 127.0.0.1, or $GCS_HOST; e.g. host.docker.internal)")
    p.add_argument("--api-host", default=env("API_HOST", env("GCS_HOST", "127.0.0.1")),
                   help="where the API link sends (default: as --gcs-host, or $API_HOST)")
    p.add_argument("--heartbeat-mirror", default=None, metavar="HOST:PORT",
                   help="the bridges also send each GCS-link HEARTBEAT there (vehicle N: PORT + N - the first id), "
                        "for the container health check")
    p.add_argument("--signing-key-dir", default=None, metavar="DIR",
                   help="MAVLink 2 signing: vehicle N's key is DIR/vehicle-N.key (signing is on where it exists)")
    p.add_argument("--trusted-link", action="append", choices=("gcs", "api"), default=None,
                   help="a link whose SETUP_SIGNING is accepted (repeatable; default none)")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="the fleet's router also listens here (repeatable), e.g. tcp/0.0.0.0:7447 for other hosts")
    p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help="the fleet's router connects to another host's router (repeatable)")
    p.add_argument("--zenoh-tls", default=None, metavar="DIR",
                   help="across hosts: the routers talk mutual TLS with the certificates of `tricopter-sitl certs` "
                        "in DIR, and enforce the access control of DIR/roles.json")
    p.add_argument("--zenoh-tls-name", default=None, metavar="NAME",
                   help="with --zenoh-tls: this host's certificate name (DIR/NAME.pem, DIR/NAME.key)")
    p.add_argument("--log-level", default=env("LOG_LEVEL", "INFO"))
    sub = p.add_subparsers(dest="command")
    sc = sub.add_parser("scenario", help="run a scenario across the processes")
    sc.add_argument("name", choices=("paper-fig2",))
    sc.add_argument("--out", required=True)
    sc.add_argument("--no-wind", action="store_true")
    sc.add_argument("--duration", type=float, default=210.0)
    sc.add_argument("--no-figure", action="store_true")
    from sitl import certs

    certs.build_parser(sub.add_parser("certs", help="make the TLS certificates of a deployment over several hosts",
                                      description=certs.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter))
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.count < 1 or args.vehicle_id < 0 or args.vehicle_id + args.count > 200:
        print("tricopter-sitl: error: need count >= 1 and vehicle ids in [0, 200)", file=sys.stderr)
        return 2
    if not (math.isfinite(args.speed) and args.speed >= 0):
        print(f"tricopter-sitl: error: --speed must be >= 0, got {args.speed}", file=sys.stderr)
        return 2
    if args.view is not None:
        why = port_check.view_port_problem(args.view_host, args.view)
        if why:
            print(f"tricopter-sitl: error: --view {args.view}: {why}", file=sys.stderr)
            return 2
    if args.command == "certs":
        from sitl import certs

        return certs.run(args)
    if args.command == "scenario":
        return run_scenario(args)
    if args.realtime and args.speed == 0:
        print("tricopter-sitl: error: --realtime is for paced runs (--speed > 0): a lockstep run goes flat out, "
              "and at real-time priority it would starve every other process", file=sys.stderr)
        return 2
    open_eps = [ep for ep in (args.zenoh_listen or []) + (args.zenoh_connect or []) if not ep.startswith("tls/")]
    if open_eps and not args.zenoh_tls:
        print(f"tricopter-sitl: warning: {', '.join(open_eps)} without TLS: any process that reaches it joins the "
              "vehicles' bus and may publish anything (across hosts, use tls/ endpoints with --zenoh-tls; "
              "docs/sitl.md)", file=sys.stderr)
    if args.zenoh_tls or args.zenoh_tls_name:
        from tricopter_common.transport import tls_from_args

        tls_from_args(args)  # a clear error now, not in the autopilot's log
        if not (args.zenoh_listen or args.zenoh_connect):
            print("tricopter-sitl: error: --zenoh-tls is for routers across hosts: add --zenoh-listen "
                  "tls/ADDR:PORT and/or --zenoh-connect tls/OTHER:PORT", file=sys.stderr)
            return 2
    why = running_vehicle(args)
    if why:
        print(f"tricopter-sitl: error: {why}", file=sys.stderr)
        return 2
    return run_sitl(args)


def fleets_of(args: argparse.Namespace, first: int | None = None) -> dict[int, list[int]]:
    """The fleets the launcher starts (each fleet's first id -> its vehicles), from ``first`` (default
    --vehicle-id): one for all vehicles, or one per vehicle with --process-per-vehicle."""
    ids = list(range(args.vehicle_id if first is None else first, (args.vehicle_id if first is None else first)
                     + args.count))
    return {v: [v] for v in ids} if args.process_per_vehicle else {ids[0]: ids}


def running_vehicle(args: argparse.Namespace) -> str:
    """Why the vehicles cannot start because their ports are taken (a vehicle of these ids runs already),
    with who holds them and a free --vehicle-id; '' if they are free (sitl/port_check.py)."""
    problems = port_check.taken(port_check.vehicle_ports(fleets_of(args), not args.no_bridge))
    if not problems:
        return ""
    free = next((f for f in range(0, 200 - args.count + 1)
                 if not port_check.taken(port_check.vehicle_ports(fleets_of(args, f), not args.no_bridge))), None)
    return port_check.running_vehicle_message(problems, free)


if __name__ == "__main__":
    sys.exit(main())
