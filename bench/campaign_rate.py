"""Benchmark: campaign throughput, 1000 `recovery` runs of 10 s simulated, on the local process
pool and through Dask (a LocalCluster of as many workers on loopback), in one run.

Prints each engine's wall time and runs per minute, the ratio of the two, the ratio to the goal
of issue 14 (1000 runs in under 3 minutes on 2 cores), the recovery rate, and whether the two
engines gave the same rows (every column but the wall-clock ones). The JIT cache is whatever
NUMBA_CACHE_DIR holds: warm it first (one `tricopter-sim campaign recovery --runs 2 ...`) to
measure the runs and not a first compile.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GOAL_S = 180.0  # 1000 runs on 2 cores


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None, help="default: every core this process may use")
    ap.add_argument("--skip-dask", action="store_true")
    args = ap.parse_args(argv)
    from sitl.campaign.engine import open_engine
    from sitl.campaign.execute import run_campaign
    from sitl.campaign.run import WALL_COLUMNS
    from sitl.campaign.spec import Campaign, Criteria

    results = {}
    engines = [("local", None)] + ([] if args.skip_dask else [("dask", "local")])
    with tempfile.TemporaryDirectory(prefix="campaign-bench-") as tmp:
        for name, scheduler in engines:
            t0 = time.perf_counter()
            with open_engine(args.workers, scheduler) as engine:
                t_up = time.perf_counter() - t0
                res = run_campaign(Campaign.RECOVERY, args.runs, args.seed, Criteria(), engine, Path(tmp) / name,
                                   progress=False, report=False)
            total = time.perf_counter() - t0
            results[name] = res
            rate = res.info["runs_per_min"]
            print(f"{name:5s}: {engine.description}: {args.runs} runs in {res.info['wall_s']:.1f} s "
                  f"({rate:.0f} runs/min), {total:.1f} s with the engine's start ({t_up:.1f} s) and stop; "
                  f"recovered {int(res.table['recovered'].sum())}/{len(res.table)}")
    loc = results["local"]
    scale = 1000 / args.runs
    print(f"goal: 1000 runs in < {GOAL_S:.0f} s on 2 cores: local {loc.info['wall_s'] * scale:.1f} s for 1000 "
          f"(ratio to the goal {loc.info['wall_s'] * scale / GOAL_S:.2f})")
    if "dask" in results:
        d = results["dask"]
        cols = [c for c in loc.table.columns if c not in WALL_COLUMNS]
        same = loc.table[cols].equals(d.table[cols])
        print(f"dask / local runs per minute: {d.info['runs_per_min'] / loc.info['runs_per_min']:.2f}; "
              f"the same rows: {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
