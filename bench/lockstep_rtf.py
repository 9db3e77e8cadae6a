"""Benchmark: real-time factor of the plant-autopilot lockstep over Zenoh at 1 kHz control,
next to a bare Zenoh round trip of the same payloads measured in the same run.

Prints the bare round trip (STATE 400 B out, ACTUATOR 104 B back) median/p99 and the lockstep
limit it implies (1 ms / RTT), then the lockstep real-time factor of the paper scenario run
across the real processes (`tricopter-sitl scenario`), and the ratios. Goal (issue 3): >= 5x real
time and within 2x of the bare round-trip limit. --pin runs every process on CPU 0.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ECHO = r"""
import sys, time, zenoh
sys.path.insert(0, sys.argv[1])
from tricopter_common.transport import ZenohOptions
s = zenoh.open(ZenohOptions(mode="router", listen=["tcp/127.0.0.1:7499"]).build())  # like the autopilot
pub = s.declare_publisher("bench/pong", express=True)
sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(bytes(104)))
t_end = time.time() + float(sys.argv[2])
while time.time() < t_end:
    time.sleep(0.05)
s.close()
"""


def bare_rtt(n: int, pin: bool) -> list[float]:
    import queue

    import zenoh

    sys.path.insert(0, str(ROOT))
    from tricopter_common.transport import ZenohOptions

    pre = ["taskset", "-c", "0"] if pin else []
    echo = subprocess.Popen(pre + [sys.executable, "-c", ECHO, str(ROOT), "60"], start_new_session=True)
    try:
        time.sleep(1.0)
        s = zenoh.open(ZenohOptions(connect=["tcp/127.0.0.1:7499"]).build())
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = s.declare_subscriber("bench/pong", lambda smp: q.put(smp.payload.to_bytes()))
        pub = s.declare_publisher("bench/ping", express=True)
        t0 = time.monotonic()
        while not pub.matching_status.matching and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        payload = bytes(400)
        out = []
        for _ in range(n):
            a = time.perf_counter()
            pub.put(payload)
            q.get(timeout=2.0)
            out.append(time.perf_counter() - a)
        sub.undeclare()
        s.close()
        return out
    finally:
        echo.terminate()
        echo.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the lockstep run")
    ap.add_argument("--pin", action="store_true", help="pin all processes to CPU 0")
    args = ap.parse_args()
    if args.pin:
        os.sched_setaffinity(0, {0})
    rtt = sorted(bare_rtt(5000, args.pin))
    med, p99 = statistics.median(rtt), rtt[int(0.99 * len(rtt))]
    limit = 1e-3 / med
    print(f"bare Zenoh round trip (400 B / 104 B, same transport options): median {med * 1e6:.0f} us, "
          f"p99 {p99 * 1e6:.0f} us -> lockstep limit at 1 kHz: {limit:.1f}x real time")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "sitl.launcher", "--log-level", "WARNING", "scenario", "paper-fig2", "--out", d,
               "--duration", str(args.duration), "--no-figure"]
        if args.pin:
            cmd = ["taskset", "-c", "0"] + cmd
        subprocess.run(cmd, check=True, env=env, timeout=1200, capture_output=True)
        m = json.loads((Path(d) / "metrics.json").read_text())
    rtf = m["realtime_factor"]
    print(f"lockstep paper-fig2 over Zenoh, {m['sim_time_s']:.0f} s simulated: {rtf:.2f}x real time "
          f"({1e6 / (rtf * 1000):.0f} us per 1 kHz period)")
    print(f"ratio to the bare round-trip limit: {rtf / limit:.2f} (goal >= 0.5); vs 5x goal: {rtf / 5:.2f}")


if __name__ == "__main__":
    main()
