"""`tricopter-sitl`: start the SITL processes of one or more vehicles with one command.

    tricopter-sitl [--count N] [--vehicle-id ID] [--speed F] [--wind] [--log-dir DIR]
    tricopter-sitl scenario paper-fig2 --out DIR [--no-wind]

Each vehicle gets its own plant and autopilot process (and, once it exists, MAVLink bridge),
each in its own process group. Ctrl-C or SIGTERM stops them all: SIGTERM to each group, then
SIGKILL to whatever is left after a grace period, so no process outlives the launcher.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from tricopter_common.transport import default_endpoint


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
        out = None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            c.log_path = self.log_dir / f"{name}.log"
            out = open(c.log_path, "ab")
        c.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT if out else None,
                                  start_new_session=True, env=env)
        if out:
            out.close()
        self.children.append(c)
        return c

    def poll_dead(self) -> list[Child]:
        return [c for c in self.children if c.proc is not None and c.proc.poll() is not None]

    def stop(self, timeout_s: float = 5.0) -> None:
        for c in self.children:
            if c.proc and c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in self.children:
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            try:  # the group, in case the child left grandchildren
                os.killpg(c.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            c.proc.wait()


def _common(args: argparse.Namespace, vid: int) -> list[str]:
    return ["--vehicle-id", str(vid), "--log-level", args.log_level]


def start_vehicle(group: ProcessGroup, args: argparse.Namespace, vid: int) -> None:
    ap = _common(args, vid)
    if args.params_dir:
        ap += ["--params", str(Path(args.params_dir) / f"params-{vid}.json")]
    group.start(f"autopilot-{vid}", "autopilot.process", ap)
    pl = _common(args, vid) + ["--speed", str(args.speed)]
    if args.wind:
        pl.append("--wind")
    group.start(f"plant-{vid}", "plant.process", pl)
    if not args.no_bridge:
        br = _common(args, vid) + ["--gcs-host", args.gcs_host, "--api-host", args.api_host]
        if args.log_dir:
            br += ["--tlog", str(Path(args.log_dir) / f"vehicle-{vid}.tlog")]
        if args.signing_key_dir:
            br += ["--signing-key-file", str(Path(args.signing_key_dir) / f"vehicle-{vid}.key")]
        for lk in args.trusted_link or ():
            br += ["--trusted-link", lk]
        group.start(f"bridge-{vid}", "gcs_bridge.process", br)


def wait_ready(vehicle_ids: list[int], timeout_s: float, group: ProcessGroup) -> dict[int, float]:
    """Wait until each vehicle's autopilot reports status while the plant's state is fresh."""
    import zenoh

    from tricopter_common import messages as msg
    from tricopter_common import topics
    from tricopter_common.transport import ZenohOptions

    t0 = time.perf_counter()
    ready: dict[int, float] = {}

    def cb(sample):
        try:
            h, rec = msg.decode(sample.payload.to_bytes(), msg.Kind.STATUS)
        except msg.MessageError:
            return
        if h.vehicle not in ready and float(rec["state_age_s"]) < 0.2 and h.t_ns > 0:
            ready[h.vehicle] = time.perf_counter() - t0

    # one client session per vehicle: each vehicle's plant is its own router
    sessions = [zenoh.open(ZenohOptions(connect=[default_endpoint(v)]).build()) for v in vehicle_ids]
    try:
        subs = [s.declare_subscriber(topics.STATUS.key(v), cb) for s, v in zip(sessions, vehicle_ids)]
        while len(ready) < len(vehicle_ids) and time.perf_counter() - t0 < timeout_s:
            if group.poll_dead():
                break
            time.sleep(0.02)
        for sub in subs:
            sub.undeclare()
    finally:
        for s in sessions:
            s.close()
    return ready


def run_sitl(args: argparse.Namespace) -> int:
    ids = list(range(args.vehicle_id, args.vehicle_id + args.count))
    group = ProcessGroup(log_dir=Path(args.log_dir) if args.log_dir else None)
    stopping = {"flag": False}

    def on_signal(signum, frame):  # noqa: ARG001
        stopping["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.perf_counter()
    rc = 0
    try:
        for v in ids:
            start_vehicle(group, args, v)
        ready = wait_ready(ids, args.ready_timeout, group)
        for v in ids:
            if v in ready:
                print(f"vehicle {v}: ready to arm after {ready[v]:.2f} s; Zenoh {default_endpoint(v)}, "
                      f"keys tricopter/{v}/*", flush=True)
                if not args.no_bridge:
                    print(f"vehicle {v}: MAVLink system {v + 1}: QGroundControl on UDP {args.gcs_host}:14550 "
                          f"(sent there, any GCS that answers is served); MAVSDK/pymavlink on "
                          f"udpin://{args.api_host}:{14540 + v}", flush=True)
            else:
                print(f"vehicle {v}: NOT ready after {time.perf_counter() - t0:.1f} s (see the logs)", flush=True)
                rc = 1
        if rc:
            return rc
        print(f"{len(ids)} vehicle(s) running at {'lockstep, as fast as possible' if args.speed == 0 else f'{args.speed:g}x real time'}"
              f"{'; logs in ' + args.log_dir if args.log_dir else ''}. Ctrl-C stops them.", flush=True)
        while not stopping["flag"]:
            dead = group.poll_dead()
            if dead:
                for c in dead:
                    print(f"{c.name} exited with code {c.proc.returncode}; stopping the others", flush=True)
                rc = 1
                break
            time.sleep(0.1)
    finally:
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
    common = ["--vehicle-id", str(vid), "--log-level", args.log_level]
    rec_p, rec_a = out / "plant.npz", out / "autopilot.npz"
    t0 = time.perf_counter()
    try:
        group.start("autopilot", "autopilot.process",
                    common + ["--preset", "paper", "--model-errors", "--trajectory", "paper-fig2", "--record", str(rec_a)])
        pl = common + ["--preset", "paper", "--initial", "paper", "--duration", str(args.duration), "--record", str(rec_p)]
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
    t, y = P["t"], P["y"]
    n = min(len(t), len(A["t"]))
    if n < 2 or not np.allclose(t[:n], A["t"][:n]):
        print("the plant and autopilot records do not line up", file=sys.stderr)
        return 1
    from autopilot.trajectories import Figure8Roll

    refs = Figure8Roll().sample(t[:n])
    s = series(t[:n], y[:n], refs, paper_vehicle().b_F)
    res = RunResult(t[:n], y[:n], A["u"][:n], A["aux"][:n], refs, s)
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
    p.add_argument("--vehicle-id", type=int, default=0, help="first vehicle id (default 0)")
    p.add_argument("--count", type=int, default=1, help="number of vehicles (ids vehicle-id ...)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="simulation speed, x real time (default 1; 0: lockstep as fast as possible)")
    p.add_argument("--wind", action="store_true", help="fresh-breeze wind")
    p.add_argument("--log-dir", default=None, help="write each process's log there (default: to this terminal)")
    p.add_argument("--params-dir", default=None, help="persist each vehicle's parameters there")
    p.add_argument("--ready-timeout", type=float, default=60.0)
    p.add_argument("--no-bridge", action="store_true", help="do not start the MAVLink bridge")
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the GCS link sends (e.g. host.docker.internal)")
    p.add_argument("--api-host", default="127.0.0.1", help="where the API link sends")
    p.add_argument("--signing-key-dir", default=None, metavar="DIR",
                   help="MAVLink 2 signing: vehicle N's key is DIR/vehicle-N.key (signing is on where it exists)")
    p.add_argument("--trusted-link", action="append", choices=("gcs", "api"), default=None,
                   help="a link whose SETUP_SIGNING is accepted (repeatable; default none)")
    p.add_argument("--log-level", default="INFO")
    sub = p.add_subparsers(dest="command")
    sc = sub.add_parser("scenario", help="run a scenario across the processes")
    sc.add_argument("name", choices=("paper-fig2",))
    sc.add_argument("--out", required=True)
    sc.add_argument("--no-wind", action="store_true")
    sc.add_argument("--duration", type=float, default=210.0)
    sc.add_argument("--no-figure", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.count < 1 or args.vehicle_id < 0 or args.vehicle_id + args.count > 200:
        print("tricopter-sitl: error: need count >= 1 and vehicle ids in [0, 200)", file=sys.stderr)
        return 2
    if not (math.isfinite(args.speed) and args.speed >= 0):
        print(f"tricopter-sitl: error: --speed must be >= 0, got {args.speed}", file=sys.stderr)
        return 2
    if args.command == "scenario":
        return run_scenario(args)
    return run_sitl(args)


if __name__ == "__main__":
    sys.exit(main())
