"""Benchmark: cost of autopilot.reference.SmoothReference in the 1 kHz control loop.

Prints, measured in this one run (per-call wall times, perf_counter_ns around each call, GC on;
each workload is run --repeats times and the run with the lowest median is shown, with the range of
the runs' medians, so that other processes on the machine disturb the figures less):
  - sample(): median and p99 over calls spread along a mid-flight plan with a curved attitude path;
  - set_target() over three workloads:
      (a) rest-to-rest steps of 10 m and 180 deg (random directions and axes),
      (b) a stream of 500 replans at 50 Hz whose target moves 2 cm and 0.5 deg per replan, the
          stream starting mid-ramp of a step and re-started mid-ramp (turning direction, new
          rotation axis) every 100 replans,
      (c) 100 random mid-flight replans (random targets within 10 m, random attitudes, random
          replan times in [0, 6] s);
    and, for information, (d) the same setpoint re-sent at 50 Hz mid-flight (the no-op path);
  - the cold start: a fresh process with an empty JIT cache (NUMBA_CACHE_DIR -> new temp dir)
    that imports the module (the kernels have explicit signatures: they compile at import) and
    makes its first plans, and the same again with the cache filled.
Targets: sample() <= 15 us median; set_target() <= 2 ms median and <= 8 ms p99 in each workload;
cold start < ~10 s.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SAMPLE_TARGET_US = 15.0
SET_MEDIAN_TARGET_MS = 2.0
SET_P99_TARGET_MS = 8.0

CHILD = """
import math, time
t0 = time.perf_counter()
import numpy as np
from autopilot.reference import ReferenceLimits, SmoothReference
from tricopter_common import so3
t1 = time.perf_counter()
ref = SmoothReference(ReferenceLimits(), 0.0, [0.0, 0.0, 0.0], np.eye(3))
ref.set_target(0.0, [10.0, 0.0, 0.0], so3.rot_x(math.pi))
ref.sample(0.3)
ref.set_target(0.6, [-3.0, 4.0, 1.0], so3.rot_y(1.0) @ so3.rot_z(2.0))      # mid-ramp, curved
ref.set_target(0.7, [0.0, 0.0, 0.0], np.eye(3), v_ff=[3.0, 0.0, 0.0])       # infeasible start
ref.sample(1.0)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def child_time(cache_dir: str) -> tuple[float, float, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=600,
                         check=True)
    total = time.perf_counter() - t0
    imp, first = (float(x) for x in out.stdout.strip().splitlines()[-1].split())
    return total, imp, first


def stats(ns: list[int]) -> tuple[float, float, float]:
    a = np.asarray(ns, dtype=float) * 1e-6  # ms
    return float(np.median(a)), float(np.percentile(a, 99)), float(np.max(a))


def timed(f, *args, **kw) -> int:
    t0 = time.perf_counter_ns()
    f(*args, **kw)
    return time.perf_counter_ns() - t0


def random_rot(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()


def rotvec(v) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(v, dtype=float)).as_matrix()


def bench_sample(SmoothReference, LIM, n: int) -> list[int]:
    from tricopter_common import so3

    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], np.eye(3))
    ref.set_target(0.0, [10.0, 0.0, 0.0], so3.rot_x(math.pi))
    ref.set_target(0.6, [-3.0, 4.0, 1.0], rotvec([0.5, -1.2, 2.0]))
    ref.set_target(1.3, [2.0, 2.0, 2.0], so3.rot_y(-2.0) @ so3.rot_z(1.0))  # curved attitude path
    ts = 1.3 + np.random.default_rng(0).uniform(0.0, 10.0, n)
    for t in ts[:200]:
        ref.sample(t)
    return [timed(ref.sample, float(t)) for t in ts]


def bench_rest_to_rest(SmoothReference, LIM, n: int) -> list[int]:
    rng = np.random.default_rng(1)
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        ax = rng.normal(size=3)
        R0 = random_rot(rng)
        x0 = rng.uniform(-5.0, 5.0, 3)
        ref = SmoothReference(LIM, 0.0, x0, R0)
        out.append(timed(ref.set_target, 0.0, x0 + 10.0 * d / np.linalg.norm(d),
                         R0 @ rotvec(math.pi * ax / np.linalg.norm(ax))))
    return out


def bench_stream(SmoothReference, LIM, n: int = 500, moving: bool = True) -> list[int]:
    """50 Hz stream; the target moves 2 cm and 0.5 deg per replan (or not at all: moving=False)."""
    rng = np.random.default_rng(2)
    ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], np.eye(3))
    x, R = np.array([3.0, 1.0, 0.5]), rotvec([0.0, 0.0, 1.2])
    ref.set_target(0.0, x, R)  # a step; the stream starts 0.5 s later, mid-ramp
    t, out = 0.5, []
    step_m, step_rad = (0.02, math.radians(0.5)) if moving else (0.0, 0.0)
    for k in range(n):
        if k % 100 == 0:  # re-start: new direction and rotation axis (mid-ramp of the chase)
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            ax = rng.normal(size=3)
            ax /= np.linalg.norm(ax)
            if not moving and k:
                x, R = x + 2.0 * d, R @ rotvec(1.0 * ax)
        turn = rotvec(0.01 * np.cross(d, ax))  # the direction turns slowly
        d = turn @ d
        x = x + step_m * d
        R = R @ rotvec(step_rad * ax)
        for tt in np.arange(t, t + 0.02, 0.002):  # the loop samples in between (not timed)
            ref.sample(tt)
        out.append(timed(ref.set_target, t, x, R))
        t += 0.02
    return out


def bench_mid_flight(SmoothReference, LIM, n: int) -> list[int]:
    rng = np.random.default_rng(3)
    out = []
    for _ in range(n):
        x1, x2 = rng.uniform(-10.0, 10.0, 3), rng.uniform(-10.0, 10.0, 3)
        R1, R2 = random_rot(rng), random_rot(rng)
        t_r = float(rng.uniform(0.0, 6.0))
        ref = SmoothReference(LIM, 0.0, [0.0, 0.0, 0.0], np.eye(3))
        ref.set_target(0.0, x1, R1)
        out.append(timed(ref.set_target, t_r, x2, R2))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=20000, help="sample() calls")
    ap.add_argument("--steps", type=int, default=50, help="rest-to-rest steps (a)")
    ap.add_argument("--replans", type=int, default=100, help="random mid-flight replans (c)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each workload (the best is shown)")
    ap.add_argument("--skip-cold", action="store_true")
    args = ap.parse_args()

    if not args.skip_cold:
        with tempfile.TemporaryDirectory(prefix="numba-cold-") as d:
            cold = child_time(d)
            warm = child_time(d)
        print(f"cold start (empty JIT cache): process {cold[0]:.2f} s; import {cold[1]:.2f} s, "
              f"first plans + samples (compile) {cold[2]:.2f} s   goal < 10 s -> "
              f"{'met' if cold[0] < 10 else 'NOT met'}")
        print(f"warm start (cache filled):    process {warm[0]:.2f} s; import {warm[1]:.2f} s, "
              f"first plans + samples (cache load) {warm[2]:.2f} s")

    from autopilot.reference import ReferenceLimits, SmoothReference

    LIM = ReferenceLimits()
    bench_mid_flight(SmoothReference, LIM, 3)  # compile / load the cache

    runs = [stats(bench_sample(SmoothReference, LIM, args.samples)) for _ in range(args.repeats)]
    med, p99, mx = min(runs)
    print(f"sample():                       median {med * 1e3:7.2f} us  p99 {p99 * 1e3:7.2f} us  "
          f"max {mx * 1e3:8.2f} us   median/target({SAMPLE_TARGET_US:g} us) = {med * 1e3 / SAMPLE_TARGET_US:.3f}"
          f"   (run medians {', '.join(f'{r[0] * 1e3:.2f}' for r in runs)} us)")
    loads = [
        ("(a) rest-to-rest 10 m, 180 deg", lambda: bench_rest_to_rest(SmoothReference, LIM, args.steps)),
        ("(b) 50 Hz stream, 500 replans", lambda: bench_stream(SmoothReference, LIM)),
        ("(c) random mid-flight replans", lambda: bench_mid_flight(SmoothReference, LIM, args.replans)),
        ("(d) same setpoint re-sent", lambda: bench_stream(SmoothReference, LIM, moving=False)),
    ]
    for name, f in loads:
        all_ns = [f() for _ in range(args.repeats)]
        runs = [stats(ns) for ns in all_ns]
        med, p99, mx = min(runs)
        print(f"set_target {name:31s} n={len(all_ns[0]):3d}: median {med:7.3f} ms  p99 {p99:7.3f} ms  "
              f"max {mx:7.3f} ms   median/target({SET_MEDIAN_TARGET_MS:g}) = {med / SET_MEDIAN_TARGET_MS:.3f}"
              f"  p99/target({SET_P99_TARGET_MS:g}) = {p99 / SET_P99_TARGET_MS:.3f}"
              f"   (run medians {', '.join(f'{r[0]:.3f}' for r in runs)} ms)")


if __name__ == "__main__":
    main()
