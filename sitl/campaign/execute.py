"""A campaign from start to files: submit every run to the engine, collect them as they complete,
then write the table (runs.parquet), campaign.json and the report.

Ctrl-C (SIGINT) stops submitting: the runs not started are dropped, and the rows finished so
far are written, with ``interrupted`` in campaign.json.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import signal
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from autopilot.config import GainSet
from sitl.campaign.engine import Engine
from sitl.campaign.run import run_row
from sitl.campaign.spec import Campaign, Criteria, check_runs, check_seed, draw

TABLE = "runs.parquet"
INFO = "campaign.json"


@dataclass
class CampaignResult:
    table: pd.DataFrame
    info: dict[str, object]


@contextmanager
def _sigint_flag() -> Iterator[threading.Event]:
    """Ctrl-C sets the flag instead of raising KeyboardInterrupt wherever the main thread is (once
    inside concurrent.futures' locks, which then hung the shutdown); the loop polls it."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, old)


def _failed_row(campaign: Campaign, seed: int, run: int, gains: GainSet, exc: BaseException) -> dict[str, object]:
    """A run whose task raised: its inputs, not recovered, and the error (the campaign goes on)."""
    row = draw(campaign, seed, run, gains).columns()
    row.update(recovered=False, diverged=False, error="".join(traceback.format_exception_only(exc)).strip())
    return row


def run_campaign(campaign: Campaign, runs: int, seed: int, crit: Criteria, engine: Engine, out: Path,
                 progress: bool = True, report: bool = True, gains: GainSet = GainSet.ROBUST,
                 battery: bool = False) -> CampaignResult:
    """Runs 0..runs-1 of `campaign` with `seed` and the gain set `gains` on `engine`; writes out/
    and returns the table. With `battery`, each row also has its flight's discharge (sitl.campaign.run)."""
    campaign, gains = Campaign(campaign), GainSet(gains)
    check_runs(runs)
    check_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, object]] = []
    t0 = time.perf_counter()
    futures: dict[cf.Future, int] = {}
    with _sigint_flag() as stop, tqdm(total=runs, unit="run", disable=not progress, desc=campaign.value,
                                      mininterval=0.5, smoothing=0.1) as bar:
        for k in range(runs):
            if stop.is_set():
                break
            futures[engine.executor.submit(run_row, draw(campaign, seed, k, gains), crit, battery)] = k
        pending = set(futures)
        while pending and not stop.is_set():
            done, pending = cf.wait(pending, timeout=0.25, return_when=cf.FIRST_COMPLETED)
            for f in done:
                k = futures[f]
                exc = f.exception()
                rows.append(_failed_row(campaign, seed, k, gains, exc) if exc is not None else f.result())
                bar.update(1)
            if done:
                elapsed = time.perf_counter() - t0
                bar.set_postfix_str(f"{len(rows) / elapsed * 60:.0f} runs/min, "
                                    f"{sum(bool(r['recovered']) for r in rows)} recovered", refresh=False)
        interrupted = stop.is_set()
        if interrupted:
            for f in pending:
                f.cancel()
            engine.cancel()
    wall = time.perf_counter() - t0
    table = pd.DataFrame(rows)
    if not table.empty:
        table = table.sort_values("run", kind="stable").reset_index(drop=True)
        if "error" not in table:
            table["error"] = ""
        table["error"] = table["error"].fillna("")
    info: dict[str, object] = {
        "campaign": campaign.value, "seed": seed, "gains": gains.value, "battery": bool(battery),
        "runs_requested": runs,
        "runs_done": int(len(table)),
        "interrupted": interrupted, "criteria": asdict(crit), "engine": engine.description,
        "workers": engine.workers, "wall_s": wall,
        "runs_per_min": len(table) / wall * 60.0 if wall > 0 else math.nan,
    }
    write(table, info, out)
    if report and not table.empty:
        from sitl.campaign.report import write_faults_report, write_report

        info["report"] = (write_faults_report if campaign is Campaign.FAULTS else write_report)(table, info, out)
        _write_info(info, out)
    return CampaignResult(table, info)


def _write_info(info: dict[str, object], out: Path) -> None:
    tmp = out / (INFO + ".tmp")
    tmp.write_text(json.dumps(info, indent=2) + "\n")
    tmp.replace(out / INFO)


def write(table: pd.DataFrame, info: dict[str, object], out: Path) -> None:
    """The table and campaign.json, each written whole or not at all (a temp file, renamed)."""
    tmp = out / (TABLE + ".tmp")
    table.to_parquet(tmp, index=False)
    tmp.replace(out / TABLE)
    _write_info(info, out)


def read(out: Path) -> CampaignResult:
    """A campaign's table and info, as written (FileNotFoundError naming the missing file)."""
    info_path, table_path = out / INFO, out / TABLE
    for p in (info_path, table_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: not a campaign directory (tricopter-sim campaign ... --out {out})")
    return CampaignResult(pd.read_parquet(table_path), json.loads(info_path.read_text()))
