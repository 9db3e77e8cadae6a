"""`tricopter-sim campaign NAME ...` and `tricopter-sim replay DIR --run K`."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

from tricopter_common.params import ParameterError


def add_parsers(sub) -> None:
    c = sub.add_parser("campaign", help="many seeded runs (recovery over SO(3), gains) on a local pool or Dask",
                       description="Seeded one-process runs on a local process pool or a Dask cluster: a table "
                                   "(runs.parquet), campaign.json and report.md with its figures (docs/campaigns.md).")
    from sitl.campaign.spec import Campaign, Criteria

    d = Criteria()
    c.add_argument("name", choices=[m.value for m in Campaign], help="the campaign")
    c.add_argument("--runs", type=int, required=True, metavar="N", help="runs 0..N-1")
    c.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    c.add_argument("--seed", type=int, default=1, metavar="S", help="the campaign's seed (default 1)")
    from autopilot.config import GainSet

    c.add_argument("--gains", choices=[g.value for g in GainSet], default=GainSet.ROBUST.value,
                   help="the controller's gains: robust (the paper's with k_v = 15, docs/campaigns.md; default) "
                        "or the paper's printed ones")
    c.add_argument("--workers", type=int, default=None, metavar="K",
                   help="local pool size (default: every core this process may use)")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask scheduler at tcp://HOST:PORT, or 'local' for a Dask LocalCluster of "
                        "--workers processes on loopback")
    c.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="how long to wait for the Dask scheduler (default 30)")
    c.add_argument("--duration", type=float, default=d.duration_s, metavar="S",
                   help=f"simulated time of a run (default {d.duration_s:g})")
    c.add_argument("--settle-by", type=float, default=d.settle_by_s, metavar="S",
                   help=f"recovered by this time (default {d.settle_by_s:g})")
    c.add_argument("--pos-tol", type=float, default=d.pos_tol_m, metavar="M",
                   help=f"recovered: ||e_x|| below this (default {d.pos_tol_m:g})")
    c.add_argument("--psi-tol", type=float, default=d.psi_tol, metavar="PSI",
                   help=f"recovered: Psi below this (default {d.psi_tol:g})")
    c.add_argument("--battery", action="store_true",
                   help="also each flight's discharge through the SITL's pack (plant/battery.py), as battery_* "
                        "columns and a table in report.md; the flights are the ideal pack's (bit for bit)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    r = sub.add_parser("replay", help="rerun one row of a campaign with its full log and figure")
    r.add_argument("dir", type=Path, help="the campaign's --out directory")
    r.add_argument("--run", type=int, required=True, metavar="K", help="the row's run index")
    r.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default DIR/replay-K)")
    r.add_argument("--no-figure", action="store_true", help="skip fig2.png")
    r.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                   help="also write the run to FILE, an .mcap with the live view's channels that Foxglove opens "
                        "offline (docs/view.md; the [view] extra)")


def _criteria(args):
    from sitl.campaign.spec import Criteria

    return Criteria(duration_s=args.duration, settle_by_s=args.settle_by, pos_tol_m=args.pos_tol,
                    psi_tol=args.psi_tol)


EXTRA = "pip install 'tricopter-sitl[campaign]' (pandas, pyarrow, Dask distributed, matplotlib)"


def _missing(exc: ImportError) -> int:
    print(f"tricopter-sim: error: campaigns need {exc.name or 'a module'}: {EXTRA}", file=sys.stderr)
    return 2


def campaign_main(args) -> int:
    try:
        from sitl.campaign.engine import open_engine
        from sitl.campaign.execute import run_campaign
        from sitl.campaign.spec import Campaign, check_runs, check_seed
    except ImportError as exc:
        return _missing(exc)

    try:
        crit = _criteria(args)
        check_runs(args.runs)
        check_seed(args.seed)
        with open_engine(args.workers, args.scheduler, connect_timeout_s=args.connect_timeout) as engine:
            print(f"campaign {args.name}: {args.runs} runs, seed {args.seed}, {args.gains} gains, on "
                  f"{engine.description}" + (", with each flight's discharge" if args.battery else ""), flush=True)
            res = run_campaign(Campaign(args.name), args.runs, args.seed, crit, engine, args.out,
                               progress=not args.no_progress, gains=args.gains, battery=args.battery)
    except ParameterError as exc:
        print(f"tricopter-sim: error: {exc}", file=sys.stderr)
        return 2
    s, info = res.info.get("report") or {}, res.info
    print(json.dumps({k: info[k] for k in ("runs_done", "interrupted", "wall_s", "runs_per_min")}
                     | {k: s[k] for k in ("recovered", "rate", "ci95") if k in s}, indent=2))
    print(f"wrote {args.out}/runs.parquet, campaign.json" + (", report.md" if s else ""))
    return 130 if info["interrupted"] else 0


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def replay_main(args, on_run: Callable[[object], int] | None = None) -> int:
    """Fly one row of a campaign again and compare it with the row; ``on_run(res)`` (the run's
    result), if given, is called with the run and its exit code joins the replay's (``--mcap``)."""
    try:
        from sitl.campaign.execute import read
        from sitl.campaign.run import WALL_COLUMNS, fly
        from sitl.campaign.spec import Campaign, Criteria, draw
        from sitl.scenario import write_outputs
    except ImportError as exc:
        return _missing(exc)

    try:
        done = read(args.dir)
    except FileNotFoundError as exc:
        print(f"tricopter-sim: error: {exc}", file=sys.stderr)
        return 2
    info, table = done.info, done.table
    rows = table[table["run"] == args.run]
    if rows.empty:
        print(f"tricopter-sim: error: run {args.run} is not in {args.dir} (runs {int(table['run'].min())}.."
              f"{int(table['run'].max())}, {len(table)} rows)", file=sys.stderr)
        return 2
    stored = {k: (v.item() if hasattr(v, "item") else v) for k, v in rows.iloc[0].to_dict().items()}
    inputs = draw(Campaign(info["campaign"]), int(info["seed"]), args.run, info["gains"])
    # a campaign written before --battery existed has no "battery": it flew without
    res, row = fly(inputs, Criteria.from_dict(info["criteria"]), battery=bool(info.get("battery", False)))
    row.setdefault("error", "")
    out = args.out or args.dir / f"replay-{args.run}"
    res.metrics = {"scenario": f"campaign {info['campaign']} seed {info['seed']} run {args.run}",
                   **{k: v for k, v in row.items() if k not in WALL_COLUMNS}}
    write_outputs(res, out, figure=not args.no_figure)
    (out / "row.json").write_text(json.dumps(row, indent=2, default=str) + "\n")
    extra_rc = on_run(res) if on_run is not None else 0
    differ = sorted(k for k in set(stored) | set(row)
                    if k not in WALL_COLUMNS and not _same(stored.get(k), row.get(k)))
    print(f"wrote {out}/log.csv, metrics.json, row.json" + ("" if args.no_figure else ", fig2.png"))
    if differ:
        for k in differ:
            print(f"  {k}: table {stored.get(k)!r}, replay {row.get(k)!r}", file=sys.stderr)
        print(f"tricopter-sim: replay of run {args.run} differs from its row in {len(differ)} column(s)",
              file=sys.stderr)
        return 1
    print(f"run {args.run} reproduced: every column but {', '.join(WALL_COLUMNS)} equals its row "
          f"(recovered: {row['recovered']})")
    return extra_rc
