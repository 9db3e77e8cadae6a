"""Benchmark: launch to ready-to-arm of `tricopter-sitl` (one vehicle), warm JIT cache.

Starts the launcher, reads its "ready to arm after X s" line (measured by the launcher from
its start to the first autopilot status with a fresh plant state), then stops it with SIGTERM
and checks that it exits. Repeats --repeats times; prints the median. Goal (issue 3): < 3 s.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def once(vid: int) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(vid), "--log-level", "WARNING"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        inner = None
        while time.perf_counter() - t0 < 120:
            line = p.stdout.readline()
            if not line:
                break
            m = re.search(r"ready to arm after ([0-9.]+) s", line)
            if m:
                inner = float(m.group(1))
                break
        outer = time.perf_counter() - t0
        if inner is None:
            raise RuntimeError("the launcher never reported ready")
        return outer, inner
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    once(45)  # fill the JIT cache
    runs = [once(45) for _ in range(args.repeats)]
    outer = statistics.median(r[0] for r in runs)
    inner = statistics.median(r[1] for r in runs)
    print(f"launch -> ready to arm (median of {args.repeats}): {outer:.2f} s from the command "
          f"({inner:.2f} s from the launcher's start to a fresh status); goal < 3 s: "
          f"{'met' if outer < 3 else 'NOT met'} (ratio {outer / 3:.2f})")


if __name__ == "__main__":
    main()
