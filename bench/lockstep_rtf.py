"""Benchmark: real-time factor of the plant-autopilot lockstep over Zenoh at 1 kHz control,
next to a bare Zenoh round trip of the same payloads measured in the same run.

Prints the bare round trip (STATE 400 B out, ACTUATOR 104 B back) median/p99 and the lockstep
limit it implies (1 ms / RTT), in three receive styles measured in the same run, interleaved
("queue": a callback feeding a SimpleQueue, the processes' style before issue 11; "fifo": a
FifoChannel read on the loop's thread; "loop": tricopter_common.receiver.LoopReceiver, a
RingChannel read on the loop's thread with its timeout watchdog, the processes' style now), then
the lockstep real-time factor of the paper scenario run across the real processes
(`tricopter-sitl scenario`, the fleet path with one vehicle), the CPU time each process spent per
period (every thread, Zenoh's too: what is left of our own cost), and the ratios. Goal (issue
11): >= 0.7 of the best bare limit. --pin runs every process on CPU 0; --repeat N alternates N
bare measurements and N lockstep runs (the host drifts).
"""

from __future__ import annotations

import argparse
import json
import math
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


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (every thread), from /proc."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def bare_rtt(n: int, pin: bool) -> tuple[dict[str, list[float]], dict[str, float]]:
    """Round trips of n pings in each receive style, interleaved in rounds: "queue" (a callback
    feeding a SimpleQueue, as the processes did before), "fifo" (a FifoChannel read by recv() on
    the loop's thread, the best style in bench/zenoh_exchange.py) and "loop" (LoopReceiver, as the
    processes do now). Also the CPU per round trip of both sides together (us), per style."""
    import queue

    import zenoh

    sys.path.insert(0, str(ROOT))
    from tricopter_common.receiver import LoopReceiver
    from tricopter_common.transport import ZenohOptions

    pre = ["taskset", "-c", "0"] if pin else []
    echo = subprocess.Popen(pre + [sys.executable, "-c", ECHO, str(ROOT), "60"], start_new_session=True)
    try:
        time.sleep(1.0)
        s = zenoh.open(ZenohOptions(connect=["tcp/127.0.0.1:7499"]).build())
        q: queue.SimpleQueue = queue.SimpleQueue()
        pub = s.declare_publisher("bench/ping", express=True)
        payload = bytes(400)
        out: dict[str, list[float]] = {"queue": [], "fifo": [], "loop": []}
        cpu = dict.fromkeys(out, 0.0)
        for _ in range(5):  # rounds, so that the host's drift hits both styles alike
            for style in out:
                if style == "queue":
                    sub = s.declare_subscriber("bench/pong", lambda smp: q.put(smp.payload.to_bytes()))
                    get = lambda: q.get(timeout=2.0)  # noqa: E731
                elif style == "fifo":
                    sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
                    def get(sub=sub) -> bytes:  # blocks: the echo always answers
                        return sub.recv().payload.to_bytes()
                else:
                    sub = LoopReceiver(s, "bench/pong")
                    def get(sub=sub) -> bytes:
                        b = sub.recv(2.0)
                        if b is None:
                            raise TimeoutError("no pong within 2 s")
                        return b
                t0 = time.monotonic()
                while not pub.matching_status.matching and time.monotonic() - t0 < 10:
                    time.sleep(0.01)
                time.sleep(0.2)
                c0 = time.process_time() + _cpu_s(echo.pid)
                for _ in range(n // 5):
                    a = time.perf_counter()
                    pub.put(payload)
                    get()
                    out[style].append(time.perf_counter() - a)
                cpu[style] += time.process_time() + _cpu_s(echo.pid) - c0
                sub.close() if style == "loop" else sub.undeclare()
        s.close()
        return out, {k: v / len(out[k]) * 1e6 for k, v in cpu.items()}
    finally:
        echo.terminate()
        echo.wait(10)


def lockstep(duration: float, pin: bool) -> dict[str, float]:
    """One run of the paper scenario across the processes: its real-time factor and each process's
    CPU time per period (from their --record files)."""
    import numpy as np

    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "sitl.launcher", "--log-level", "WARNING", "scenario", "paper-fig2", "--out", d,
               "--duration", str(duration), "--no-figure"]
        if pin:
            cmd = ["taskset", "-c", "0"] + cmd
        subprocess.run(cmd, check=True, env=env, timeout=1200, capture_output=True)
        m = json.loads((Path(d) / "metrics.json").read_text())
        periods = m["sim_time_s"] * 1000.0
        out = {"rtf": m["realtime_factor"], "sim_s": m["sim_time_s"]}
        for who in ("plant", "autopilot"):
            rec = np.load(Path(d) / f"{who}.npz")
            out[who + "_cpu_us"] = float(rec["cpu_s"]) / periods * 1e6 if "cpu_s" in rec else math.nan
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the lockstep run")
    ap.add_argument("--pin", action="store_true", help="pin all processes to CPU 0")
    ap.add_argument("--repeat", type=int, default=1, help="alternate this many bare and lockstep runs")
    args = ap.parse_args()
    if args.pin:
        os.sched_setaffinity(0, {0})
    for r in range(args.repeat):
        if args.repeat > 1:
            print(f"--- run {r + 1}/{args.repeat} (load average {os.getloadavg()[0]:.2f})")
        rtts, cpus = bare_rtt(6000, args.pin)
        meds = {}
        for style, rtt in rtts.items():
            rtt = sorted(rtt)
            meds[style] = statistics.median(rtt)
            print(f"bare Zenoh round trip, {style} receive (400 B / 104 B, same transport options): median "
                  f"{meds[style] * 1e6:.0f} us, p99 {rtt[int(0.99 * len(rtt))] * 1e6:.0f} us -> lockstep limit at "
                  f"1 kHz: {1e-3 / meds[style]:.1f}x real time; CPU {cpus[style]:.0f} us per round trip (both sides)")
        best = min(meds.values())
        limit = 1e-3 / best
        m = lockstep(args.duration, args.pin)
        rtf = m["rtf"]
        print(f"lockstep paper-fig2 over Zenoh, {m['sim_s']:.0f} s simulated: {rtf:.2f}x real time "
              f"({1e6 / (rtf * 1000):.0f} us per 1 kHz period; CPU per period: plant {m['plant_cpu_us']:.0f} us, "
              f"autopilot {m['autopilot_cpu_us']:.0f} us, together {m['plant_cpu_us'] + m['autopilot_cpu_us']:.0f} us "
              f"= {(m['plant_cpu_us'] + m['autopilot_cpu_us']) / cpus['loop']:.2f}x the bare loop round trip's)")
        print(f"ratio to the best bare round-trip limit: {rtf / limit:.2f} (goal >= 0.7); to the processes' style "
              f"(loop): {rtf * meds['loop'] / 1e-3:.2f}; to the old style (queue): {rtf * meds['queue'] / 1e-3:.2f}")


if __name__ == "__main__":
    main()
