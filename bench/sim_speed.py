"""Benchmark: real-time factor of the one-process paper scenario, and the cold-start cost.

Prints, measured in this one run:
  - cold start: a fresh process with an empty JIT cache (NUMBA_CACHE_DIR -> new temp dir) that
    imports, compiles and runs 1 s of the scenario; and the same with the cache warm;
  - the real-time factor (simulated s / wall s) of the full 210 s scenario at the defaults
    (1 kHz control, 0.5 ms RK4, wind, parameter errors), median of --repeats runs;
  - the same at a 1 ms plant step, for comparison;
  - per-call costs of the plant derivative and the controller update.
Goals (issue 2): >= 50x real time (stretch 100x), cold start < 15 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import time, sys
t0 = time.perf_counter()
from sitl.scenario import PaperRun, run_paper
res = run_paper(PaperRun(duration_s=1.0), progress=False)
print(time.perf_counter() - t0)
"""


def child_time(cache_dir: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=600,
                         check=True)
    total = time.perf_counter() - t0
    inner = float(out.stdout.strip().splitlines()[-1])
    return total, inner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=210.0)
    ap.add_argument("--skip-cold", action="store_true")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))

    if not args.skip_cold:
        with tempfile.TemporaryDirectory(prefix="numba-cold-") as d:
            cold_total, cold_inner = child_time(d)
            warm_total, warm_inner = child_time(d)
        print(f"cold start (empty JIT cache, process start -> 1 s simulated): {cold_total:.2f} s "
              f"(in-process {cold_inner:.2f} s)")
        print(f"warm start (cache filled):                                  {warm_total:.2f} s "
              f"(in-process {warm_inner:.2f} s)")
        print(f"cold / warm: {cold_total / warm_total:.1f}x   goal: cold < 15 s -> "
              f"{'met' if cold_total < 15 else 'NOT met'}")

    import numpy as np

    from autopilot.config import paper_controller_model
    from autopilot.controller import TricopterController
    from autopilot.trajectories import Figure8Roll
    from plant.dynamics import derivative, pack_plant
    from sitl.scenario import PaperRun, initial_state, run_paper
    from tricopter_common.layout import N_STATE
    from tricopter_common.params import paper_plant

    run_paper(PaperRun(duration_s=0.5), progress=False)  # compile / load cache
    for step in (0.0005, 0.001):
        rtfs = []
        for _ in range(args.repeats):
            r = run_paper(PaperRun(duration_s=args.duration, step_s=step), progress=False)
            rtfs.append(r.metrics["realtime_factor"])
        med = statistics.median(rtfs)
        print(f"paper-fig2 {args.duration:g} s, 1 kHz control, step {step * 1e3:g} ms: real-time factor median "
              f"{med:.1f}x (runs: {', '.join(f'{x:.1f}' for x in rtfs)}); vs goal 50x: {med / 50:.2f}, "
              f"vs stretch 100x: {med / 100:.2f}")

    P = pack_plant(paper_plant(wind=True))
    y = initial_state()
    u = np.zeros(9)
    dy = np.zeros(N_STATE)
    derivative(0.0, y, u, P, dy)
    n = 200000
    t0 = time.perf_counter()
    for _ in range(n // 1000):
        for _ in range(1000):
            derivative(0.0, y, u, P, dy)
    per_py = (time.perf_counter() - t0) / n
    ctl = TricopterController(paper_controller_model())
    ref = Figure8Roll().sample([0.0])[0]
    ctl.update(y, ref)
    m = 50000
    t0 = time.perf_counter()
    for _ in range(m):
        ctl.update(y, ref)
    per_ctl = (time.perf_counter() - t0) / m
    print(f"plant derivative called from Python (includes ~call overhead): {per_py * 1e6:.2f} us; "
          f"controller update from Python: {per_ctl * 1e6:.2f} us")


if __name__ == "__main__":
    main()
