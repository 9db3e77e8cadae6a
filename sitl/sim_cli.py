"""`tricopter-sim`: one-process scenarios (the paper's Section V), campaigns of them, and replays."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from tricopter_common.params import ParameterError, check_positive


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tricopter-sim", description=__doc__)
    sub = p.add_subparsers(dest="scenario", required=True)
    f = sub.add_parser("paper-fig2", help="Section V: recovery from upside down, figure 8 with a 360 deg rotation")
    f.add_argument("--out", type=Path, required=True, help="output directory (metrics.json, log.csv, fig2.png)")
    f.add_argument("--no-wind", action="store_true", help="calm air instead of the fresh breeze")
    f.add_argument("--control-rate", type=float, default=1000.0, metavar="HZ",
                   help="controller rate, zero-order hold (default 1000)")
    f.add_argument("--step", type=float, default=0.0005, metavar="S", help="plant RK4 step (default 0.0005)")
    f.add_argument("--duration", type=float, default=210.0, metavar="S", help="simulated time (default 210)")
    f.add_argument("--log-rate", type=float, default=100.0, metavar="HZ", help="log.csv rate (default 100)")
    f.add_argument("--spin-sign", type=int, choices=(-1, 1), default=1,
                   help="propeller spin sign (+1 the printed model, -1 dissipative; docs/model.md)")
    f.add_argument("--no-model-errors", action="store_true", help="controller model = truth")
    f.add_argument("--sensors", choices=("truth", "indoor", "outdoor"), default="truth",
                   help="what the autopilot flies on: the true state (the paper's assumption, default), or the "
                        "indoor sensors (IMU, motion capture, joint encoders, ESC) through the estimator "
                        "(docs/estimator.md), or the outdoor ones (IMU, GNSS, barometer, magnetometer, encoders, ESC)")
    f.add_argument("--sensor-seed", type=int, default=1, help="the sensors' noise seed (default 1)")
    f.add_argument("--gnss", choices=("standard", "rtk"), default="standard",
                   help="outdoor: the GNSS receiver, standard (u-blox M9N class, 1.5 m CEP) or rtk (ZED-F9P class, "
                        "1 cm); default standard")
    f.add_argument("--battery", action="store_true",
                   help="also the flight's discharge through the SITL's pack (plant/battery.py), into metrics.json; "
                        "the flight itself is the ideal pack's (bit for bit)")
    f.add_argument("--no-figure", action="store_true", help="skip fig2.png")
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                   help="also write the run to FILE, an .mcap with the live view's channels that Foxglove opens "
                        "offline (docs/view.md; the [view] extra)")
    from sitl.campaign.cli import add_parsers

    add_parsers(sub)
    return p


def mcap_error(path: Path, out: Path | None = None) -> str | None:
    """Why ``--mcap path`` cannot be written (None: it can), checked before the run: the [view] extra
    importable, the path not a directory (nor the run's --out), its nearest existing ancestor a
    writable directory (the missing ones are made, as --out's are)."""
    from sitl.view.run_record import ViewExtraMissing, require_sdk  # numpy only; the SDK in require_sdk

    try:
        require_sdk()
    except ViewExtraMissing as exc:
        return f"--mcap: {exc}"
    if path.is_dir():
        return f"--mcap {path}: is a directory"
    if out is not None and path.resolve() == out.resolve():
        return f"--mcap {path}: is the --out directory"
    parent = path.resolve().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"--mcap {path}: {parent} is not a directory"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"--mcap {path}: {parent} is not writable"
    return None


def write_mcap(path: Path, res) -> int:
    """The run's recording (sitl/view/run_record.py) at ``path``: 0, or 1 if it could not be written."""
    from sitl.view.run_record import record_result

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        counts = record_result(path, res)
    except (OSError, ValueError) as exc:
        print(f"tricopter-sim: error: --mcap {path}: not written: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path} (" + ", ".join(f"{topic} {n}" for topic, n in counts.items()) + " messages)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    mcap = getattr(args, "mcap", None)
    if mcap is not None:
        err = mcap_error(mcap, getattr(args, "out", None))
        if err is not None:
            print(f"tricopter-sim: error: {err}", file=sys.stderr)
            return 2
    from sitl.campaign.cli import campaign_main, replay_main

    if args.scenario == "replay" and mcap is not None:
        return replay_main(args, on_run=lambda res: write_mcap(mcap, res))
    commands = {"campaign": campaign_main, "replay": replay_main}
    if args.scenario in commands:
        return commands[args.scenario](args)
    from sitl.scenario import PaperRun, run_paper, write_outputs

    cfg = PaperRun(wind=not args.no_wind, control_rate_hz=args.control_rate, step_s=args.step,
                   duration_s=args.duration, spin_sign=args.spin_sign, model_errors=not args.no_model_errors,
                   sensors=args.sensors, sensor_seed=args.sensor_seed, gnss=args.gnss)
    try:
        cfg.steps_per_period()
        cfg.sensor_suite()
        check_positive("--log-rate", args.log_rate, "Hz")
    except ParameterError as exc:
        print(f"tricopter-sim: error: {exc}", file=sys.stderr)
        return 2
    res = run_paper(cfg, progress=not args.no_progress)
    if args.battery:
        from plant.battery import discharge_of_run
        from tricopter_common.params import BatteryParams, paper_plant

        res.metrics["battery"] = discharge_of_run(paper_plant(wind=cfg.wind).replace(
            battery=BatteryParams(enabled=True)), res.t, res.y, res.u)
    write_outputs(res, args.out, log_rate_hz=args.log_rate, figure=not args.no_figure)
    m = res.metrics
    keys = ("sim_time_s", "wall_time_s", "realtime_factor", "pos_err_max_last50_m", "att_psi_max_last50",
            "va_pair_psi_max_last50", "t_pos_settle_s", "t_att_settle_s", "sensors", "est_pos_err_max_m_last50",
            "est_att_err_max_deg_last50", "gnss_h95_m", "battery")
    print(json.dumps({k: m[k] for k in keys if k in m}, indent=2))
    print(f"wrote {args.out}/metrics.json, log.csv" + ("" if args.no_figure else ", fig2.png"))
    rc = 0 if mcap is None else write_mcap(mcap, res)
    if m.get("diverged_at_s") is not None:
        print(f"tricopter-sim: the run diverged at t = {m['diverged_at_s']:.3f} s", file=sys.stderr)
        return 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
