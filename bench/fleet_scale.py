"""Benchmark: how a fleet scales on this machine.

For each N (default 1, 2, 5, 10, 20, 30) it starts one autopilot, one plant and one bridge
process for N vehicles (or, with --process-per-vehicle, three per vehicle), arms every vehicle,
takes them all off to a hover, and then measures over a window of wall time:

- at --speed 1: the slowest vehicle's simulated seconds per wall second, and the missed deadlines
  (periods that ran without their own command, from the plant's --timing record);
- at --speed 0 (lockstep, as fast as possible): the real-time factor;
- the CPU (fraction of one core, all the fleet's processes) and memory (RSS) per vehicle.

It prints one row per N and, at speed 1, each N's rate as a ratio to N=1's measured in the same
run (hosts are shared and their speed drifts). Goals (issue 11): 10 vehicles at >= 0.99 of real
time with 0 missed deadlines on 2 cores; the ratio to N=1 >= 0.9 at N=10; stretch 30.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tricopter_common import messages as msg  # noqa: E402
from tricopter_common import topics  # noqa: E402
from tricopter_common.messages import Command, FlightMode, Kernels  # noqa: E402
from tricopter_common.transport import ZenohOptions, default_endpoint, open_session  # noqa: E402

FIRST = 150  # vehicle ids 150 ... (Zenoh 7600 ..., API ports 14690 ...)
CLK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class FleetWatch:
    """One Zenoh session: every vehicle's status and plant status; commands to any vehicle."""

    ids: list[int]
    status: dict[int, dict] = field(default_factory=dict)
    t_ns: dict[int, int] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def open(self, fleets: list[list[int]]) -> None:
        """One session per router (a fleet's first vehicle's endpoint), for that fleet's vehicles."""
        self.sessions, self.subs, self.pubs = [], [], {}
        for f in fleets:
            s = open_session(ZenohOptions(connect=[default_endpoint(f[0])], router_wait_s=60.0))
            self.sessions.append(s)
            self.subs += [s.declare_subscriber(topics.STATUS.key(v), self._on_status) for v in f]
            self.subs += [s.declare_subscriber(topics.TELEMETRY.key(v), self._on_tel) for v in f]
            self.pubs.update({v: s.declare_publisher(topics.COMMAND.key(v)) for v in f})
        self.rid = int(time.time()) % 100000 * 1000

    def _on_status(self, sample) -> None:
        try:
            h, r = msg.decode(sample.payload.to_bytes(), msg.Kind.STATUS)
        except msg.MessageError:
            return
        with self.lock:
            self.status[h.vehicle] = {n: r[n] for n in ("mode", "armed", "kernels", "state_age_s")}

    def _on_tel(self, sample) -> None:
        try:
            h = msg.decode_header(sample.payload.to_bytes(), msg.Kind.STATE)
        except msg.MessageError:
            return
        with self.lock:
            self.t_ns[h.vehicle] = h.t_ns

    def command(self, cmd: Command, *p: float) -> None:
        for v, pub in self.pubs.items():
            self.rid += 1
            pp = np.full(7, np.nan)
            pp[:len(p)] = p
            pub.put(msg.encode(msg.Kind.COMMAND, {"request_id": self.rid, "command": int(cmd), "params": pp},
                               seq=self.rid, t_ns=0, vehicle=v))

    def wait(self, pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.status) == len(self.ids) and all(pred(self.status[v]) for v in self.ids):
                    return True
            time.sleep(0.05)
        return False

    def sim_times(self) -> dict[int, float]:
        with self.lock:
            return {v: self.t_ns.get(v, -1) * 1e-9 for v in self.ids}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        for s in self.sessions:
            s.close()


def cpu_s(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(f[11]) + int(f[12])  # utime, stime
        except (OSError, IndexError):
            pass
    return total / CLK


def rss_mb(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        with contextlib.suppress(OSError, IndexError):
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE
    return total / 2**20


def run(n: int, speed: float, window_s: float, per_vehicle: bool, d: Path, sensors: str = "indoor") -> dict:
    ids = list(range(FIRST, FIRST + n))
    fleets = [[v] for v in ids] if per_vehicle else [ids]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs: list[subprocess.Popen] = []
    timing = [d / f"timing-{f[0]}.npz" for f in fleets]

    def start(module: str, args: list[str]) -> None:
        procs.append(subprocess.Popen([sys.executable, "-m", module, *args, "--log-level", "WARNING"], env=env,
                                      start_new_session=True, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    for f, tim in zip(fleets, timing, strict=True):
        common = ["--vehicle-id", str(f[0]), "--count", str(len(f)), "--router-wait", "0"]
        sens = ["--sensors", sensors]  # the plant's and the autopilot's (the bridge has none)
        start("autopilot.process", common + sens)
        start("plant.process", common + sens + ["--speed", str(speed), "--wait-peer", "0", "--timing", str(tim)])
        start("gcs_bridge.process", common)
    w = FleetWatch(ids)
    try:
        w.open(fleets)
        ok = w.wait(lambda s: s["kernels"] & Kernels.FLIGHT and s["state_age_s"] < 0.5, 300)
        if not ok:
            raise RuntimeError(f"N={n}: not every vehicle came up")
        w.command(Command.ARM, 0.0)
        if not w.wait(lambda s: s["armed"], 60):
            raise RuntimeError(f"N={n}: not every vehicle armed")
        w.command(Command.TAKEOFF, 1.5)
        if not w.wait(lambda s: s["mode"] == FlightMode.HOLD, 600):
            raise RuntimeError(f"N={n}: not every vehicle reached its hover")
        pids = [p.pid for p in procs]
        t0, c0, s0 = time.perf_counter(), cpu_s(pids), w.sim_times()
        time.sleep(window_s)
        t1, c1, s1 = time.perf_counter(), cpu_s(pids), w.sim_times()
        mem = rss_mb(pids)
    finally:
        w.close()
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    wall = t1 - t0
    rate = min((s1[v] - s0[v]) / wall for v in ids)
    missed = 0
    for f, tim in zip(fleets, timing, strict=True):
        if speed > 0 and tim.exists():
            T = np.load(tim)
            k = np.arange(T["late"].size)
            in_window = (k * 1e-3 >= s0[f[0]]) & (k * 1e-3 < s1[f[0]])
            missed += int(np.count_nonzero(T["late"][in_window]))
    return {"rate": rate, "missed": missed, "cpu_per_vehicle": (c1 - c0) / wall / n, "mem_per_vehicle_mb": mem / n,
            "procs": len(procs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", default="1,2,5,10,20,30")
    ap.add_argument("--window", type=float, default=15.0, help="wall seconds measured per run (default 15)")
    ap.add_argument("--process-per-vehicle", action="store_true", help="three processes per vehicle instead")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the --speed 0 runs")
    ap.add_argument("--sensors", choices=("indoor", "truth"), default="indoor",
                    help="what the autopilots fly on (default indoor, tricopter-sitl's default)")
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    layout = "three processes per vehicle" if args.process_per_vehicle else "one plant, autopilot, bridge process"
    print(f"fleet scale, {layout}, {os.cpu_count()} CPUs, window {args.window:g} s of wall time per run, "
          f"on the {args.sensors} sensors")
    print(f"{'N':>3} {'sim s/wall s':>13} {'ratio to N=1':>13} {'missed':>7} {'lockstep RTF':>13} "
          f"{'CPU/vehicle':>12} {'MB/vehicle':>11}")
    base = None
    with tempfile.TemporaryDirectory() as d:
        for n in counts:
            r = run(n, 1.0, args.window, args.process_per_vehicle, Path(d), args.sensors)
            ls = math.nan if args.no_lockstep else run(n, 0.0, args.window, args.process_per_vehicle, Path(d),
                                                       args.sensors)["rate"]
            base = r["rate"] if base is None and n == counts[0] else base
            print(f"{n:>3} {r['rate']:>13.3f} {r['rate'] / base:>13.3f} {r['missed']:>7d} {ls:>12.2f}x "
                  f"{r['cpu_per_vehicle']:>11.1%} {r['mem_per_vehicle_mb']:>11.0f}", flush=True)
    print("goals: N=10 at >= 0.99 sim s per wall s with 0 missed deadlines; ratio to N=1 >= 0.9 at N=10")


if __name__ == "__main__":
    main()
