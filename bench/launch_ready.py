"""Benchmark: launch to ready-to-arm of `tricopter-sitl` (one vehicle, with its bridge), cold and warm,
on every core of the machine and on one (`taskset -c 0`).

Cold: an empty JIT cache (NUMBA_CACHE_DIR -> a new temp dir), as in a fresh clone: the kernels
compile. Warm: the cache that a cold run filled. Each run starts the launcher and times, from the
command, its "ready to arm" line (ground kernels, a fresh plant state, the bridge heart-beating
with the whole parameter list) and, cold, its "flight kernels ready" line (the takeoff kernels,
compiled in the background), then stops it with SIGTERM and checks that it exits 0 with no
traceback.

Prints the medians and their ratios to the goals of issue 9: cold < 10 s on 2 cores and < 20 s on
one, warm < 2 s.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VID = 45
GOALS = {("cold", "all"): 10.0, ("cold", "one"): 20.0, ("warm", "all"): 2.0, ("warm", "one"): 2.0}


def once(cache_dir: str, one_core: bool, want_flight: bool, timeout_s: float = 300.0) -> tuple[float, float | None]:
    """(ready s, flight-kernels-ready s or None) of one launch, from the command (as a user waits)."""
    # its data directory (the flight logs) a temporary one: nothing left in the user's
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=cache_dir,
               TRICOPTER_SITL_DATA_DIR=os.path.join(cache_dir, "data"))
    # as on a user's machine: with it every process compiled the project's modules from source at
    # every start (0.15 s of CPU each, three processes), which a warm start on one core pays in full
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    argv = [sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(VID), "--log-level", "WARNING"]
    if one_core:
        argv = ["taskset", "-c", "0", *argv]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True)
    out, ready, flight = "", None, None
    deadline = time.monotonic() + timeout_s
    try:
        fd = p.stdout.fileno()
        os.set_blocking(fd, False)
        while time.monotonic() < deadline and p.poll() is None:
            if select.select([fd], [], [], 0.2)[0]:
                out += os.read(fd, 65536).decode(errors="replace")
            m = re.search(r"ready to arm after ([0-9.]+) s(.*)\n", out)
            if m and ready is None:
                ready = time.monotonic() - t0
                if "still compiling" not in m.group(2):
                    flight = ready
            f = re.search(r"flight kernels ready after ([0-9.]+) s", out)
            if f and flight is None:
                flight = time.monotonic() - t0
            if ready is not None and (flight is not None or not want_flight):
                break
        if ready is None:
            raise RuntimeError(f"the launcher never reported ready:\n{out[-3000:]}")
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            rest, _ = p.communicate(timeout=30)
            out += rest.decode(errors="replace")
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    if p.returncode != 0 or "Traceback" in out:
        raise RuntimeError(f"the launcher exited {p.returncode}:\n{out[-3000:]}")
    return ready, flight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cold", type=int, default=2, help="cold runs per core setting (default 2)")
    ap.add_argument("--warm", type=int, default=5, help="warm runs per core setting (default 5)")
    args = ap.parse_args()
    ncpu = len(os.sched_getaffinity(0))
    rows = []
    for cores in ("all", "one"):
        one = cores == "one"
        colds, flights = [], []
        warm_dir = None
        for _ in range(args.cold):
            d = tempfile.mkdtemp(prefix="numba-cold-")
            r, f = once(d, one, want_flight=True)
            colds.append(r)
            flights.append(f)
            if warm_dir is None:
                warm_dir = d
            else:
                shutil.rmtree(d, ignore_errors=True)
        warms = [once(warm_dir, one, want_flight=False)[0] for _ in range(args.warm)]
        shutil.rmtree(warm_dir, ignore_errors=True)
        rows.append((cores, colds, flights, warms))
    print(f"command -> ready to arm, one vehicle with its bridge; this machine has {ncpu} cores "
          "('one': taskset -c 0)")
    if "PYTHONDONTWRITEBYTECODE" in os.environ:
        print("  (PYTHONDONTWRITEBYTECODE is set here; the launches ran without it, as a user's do)")
    for cores, colds, flights, warms in rows:
        label = f"{ncpu} cores" if cores == "all" else "1 core "
        for kind, xs in (("cold", colds), ("warm", warms)):
            med = statistics.median(xs)
            goal = GOALS[(kind, cores)]
            print(f"  {label} {kind}: median {med:5.2f} s of {len(xs)} ({', '.join(f'{x:.2f}' for x in xs)}); "
                  f"goal < {goal:g} s: ratio {med / goal:.2f} ({'met' if med < goal else 'NOT met'})")
        print(f"  {label} cold: flight kernels (takeoff possible) after a median {statistics.median(flights):5.2f} s "
              f"({', '.join(f'{x:.2f}' for x in flights)}), compiled in the background")


if __name__ == "__main__":
    main()
