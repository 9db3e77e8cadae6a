"""Benchmark: the 1 kHz loop at --speed 1 (real time): period error p50/p99/max and missed deadlines.

Runs the plant (paced at 1x) and the autopilot for --duration seconds (default 60) with the
vehicle taking off and hovering, and reads the plant's per-period timing: the start of each
step against its deadline k * 1 ms. A deadline is missed when a period runs without its own
command (it was later than the plant's 20 ms catch-up, so the previous one was held); late
starts (more than half a period behind, caught up afterwards) are reported separately.
Goal (issue 3, issue 11): p99 < 0.3 ms, no missed deadline. Runs under the normal scheduler, then
with --realtime (the loop threads under SCHED_FIFO, where permitted), one after the other, and
says what began each run of late starts.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run(args: argparse.Namespace, realtime: bool) -> None:
    """One run of --duration s; prints its figures."""
    from sitl.client import VehicleClient
    from tricopter_common.messages import Command

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    fleet = ["--vehicle-id", str(args.vehicle_id), "--count", str(args.count)] + (["--realtime"] if realtime else [])
    with tempfile.TemporaryDirectory() as d:
        timing = Path(d) / "timing.npz"
        procs = [subprocess.Popen([sys.executable, "-m", "autopilot.process", *fleet, "--log-level",
                                   "WARNING"], env=env, start_new_session=True),
                 subprocess.Popen([sys.executable, "-m", "plant.process", *fleet, "--speed", "1",
                                   "--duration", str(args.duration), "--timing", str(timing), "--log-level", "WARNING"],
                                  env=env, start_new_session=True)]
        try:
            for v in range(args.vehicle_id, args.vehicle_id + args.count):
                with VehicleClient(v) as c:
                    c.wait_for(lambda c: c.status is not None and c.y is not None and c.status["state_age_s"] < 0.2,
                               60)
                    print(f"vehicle {v}: arm:", c.command(Command.ARM, [0.0], timeout=15).result.name,
                          "takeoff:", c.takeoff(2.0).result.name)
            procs[1].wait(timeout=args.duration + 120)
        finally:
            for p in procs:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
            for p in procs:
                p.wait(timeout=30)
        T = np.load(timing)
    print(f"--- {'--realtime (the loop threads under SCHED_FIFO)' if realtime else 'the normal scheduler'}:")
    start, late, period = T["start_s"], T["late"], float(T["period_s"])
    k = np.arange(start.size)
    lag = start - (k + 1) * period  # each step starts at its deadline (k + 1) * period
    per_err = np.abs(np.diff(start) - period)
    missed_start = int(np.count_nonzero(lag > 0.5 * period))
    missed_cmd = int(np.count_nonzero(late))
    print(f"{start.size} periods at 1 kHz, real time ({start.size * period:.0f} s), {args.count} vehicle(s)")
    print(f"period error |T_k - 1 ms|: p50 {np.percentile(per_err, 50) * 1e3:.3f} ms, "
          f"p99 {np.percentile(per_err, 99) * 1e3:.3f} ms, max {per_err.max() * 1e3:.3f} ms "
          f"(goal p99 < 0.3 ms: {'met' if np.percentile(per_err, 99) < 3e-4 else 'NOT met'}; "
          f"ratio p99/goal {np.percentile(per_err, 99) / 3e-4:.2f})")
    print(f"start lag behind deadline: p50 {np.percentile(lag, 50) * 1e3:.3f} ms, max {lag.max() * 1e3:.3f} ms")
    print(f"late starts (> 0.5 ms behind, then caught up): {missed_start} of {start.size}")
    print(f"missed deadlines (periods run without their own command): {missed_cmd} "
          f"(goal 0: {'met' if missed_cmd == 0 else 'NOT met'})")
    if "cmd_s" in T.files and T["cmd_s"].size == start.size:
        # where the late starts come from: each period sends its states (pub), gets its commands
        # (cmd), sleeps to its deadline and steps (start)
        pub, cmd = T["pub_s"], T["cmd_s"]
        deadline = (k + 1) * period
        exch = (cmd - pub) * 1e6
        late = lag > 0.5 * period
        onset = late & ~np.concatenate(([False], late[:-1]))  # the first late start of a run (the rest catch up)
        prev_start = np.concatenate(([0.0], start[:-1]))
        by_pub = onset & (pub - prev_start > 0.5 * period)  # the step before, or sending, ran long
        by_cmd = onset & ~by_pub & (cmd > deadline)  # the round trip to the autopilot outlasted the period
        by_wake = onset & ~by_pub & ~by_cmd  # the commands were in time: the wake-up at the deadline was late
        print(f"states -> commands round trip through the autopilot: p50 {np.percentile(exch, 50):.0f} us, "
              f"p99 {np.percentile(exch, 99):.0f} us, max {exch.max():.0f} us; over one period: "
              f"{int(np.count_nonzero(exch > period * 1e6))}")
        print(f"runs of late starts: {int(onset.sum())}, begun by: the step or the sending of states running long "
              f"{int(by_pub.sum())}, commands late {int(by_cmd.sum())}, a late wake-up {int(by_wake.sum())}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--vehicle-id", type=int, default=40)
    ap.add_argument("--count", type=int, default=1, help="a fleet of N vehicles (one plant, one autopilot)")
    ap.add_argument("--modes", default="normal,realtime",
                    help="normal (the default scheduler) and/or realtime (--realtime: SCHED_FIFO, where permitted)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    for m in args.modes.split(","):
        run(args, realtime=m == "realtime")


if __name__ == "__main__":
    main()
