"""Benchmark: real-time factor of the plant-autopilot lockstep over Zenoh at 1 kHz control,
next to a bare Zenoh round trip of the same payloads measured in the same run.

Prints the bare round trip (STATE 400 B out, ACTUATOR 104 B back) median/p99 and the lockstep
limit it implies (1 ms / RTT), in two receive styles measured in the same run (the processes'
callback-to-queue, and a FifoChannel read on the loop's thread), then the lockstep real-time
factor of the paper scenario run across the real processes (`tricopter-sitl scenario`, the fleet
path with one vehicle), and the ratios. Goal (issue 11): >= 0.7 of the best bare limit.
--pin runs every process on CPU 0.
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


def bare_rtt(n: int, pin: bool) -> dict[str, list[float]]:
    """Round trips of n pings in each receive style, interleaved in rounds: "queue" (a callback
    feeding a SimpleQueue, as the processes do today) and "fifo" (a FifoChannel read by recv() on
    the loop's thread, the best style in bench/zenoh_exchange.py)."""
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
        pub = s.declare_publisher("bench/ping", express=True)
        payload = bytes(400)
        out: dict[str, list[float]] = {"queue": [], "fifo": []}
        for _ in range(5):  # rounds, so that the host's drift hits both styles alike
            for style in out:
                if style == "queue":
                    sub = s.declare_subscriber("bench/pong", lambda smp: q.put(smp.payload.to_bytes()))
                    get = lambda: q.get(timeout=2.0)  # noqa: E731
                else:
                    sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
                    def get(sub=sub) -> bytes:  # blocks: the echo always answers
                        return sub.recv().payload.to_bytes()
                t0 = time.monotonic()
                while not pub.matching_status.matching and time.monotonic() - t0 < 10:
                    time.sleep(0.01)
                time.sleep(0.2)
                for _ in range(n // 5):
                    a = time.perf_counter()
                    pub.put(payload)
                    get()
                    out[style].append(time.perf_counter() - a)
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
    rtts = bare_rtt(5000, args.pin)
    meds = {}
    for style, rtt in rtts.items():
        rtt = sorted(rtt)
        meds[style] = statistics.median(rtt)
        print(f"bare Zenoh round trip, {style} receive (400 B / 104 B, same transport options): median "
              f"{meds[style] * 1e6:.0f} us, p99 {rtt[int(0.99 * len(rtt))] * 1e6:.0f} us -> lockstep limit at "
              f"1 kHz: {1e-3 / meds[style]:.1f}x real time")
    best = min(meds.values())
    limit = 1e-3 / best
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
    print(f"ratio to the best bare round-trip limit: {rtf / limit:.2f} (goal >= 0.7); to the processes' style "
          f"(queue): {rtf / (1e-3 / meds['queue']):.2f}")


if __name__ == "__main__":
    main()
