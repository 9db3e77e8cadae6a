"""A campaign's report: report.md with its figures (PNG), from the table alone.

The numbers in the report are computed here from the table, and :func:`summary` returns them,
so that a test can hold the report to the table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import beta

ANGLE_BINS_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 170.0, 178.0, 180.0)
WORST = 10
# the discharge columns of a --battery campaign (sitl.campaign.run) the report tabulates, and their headings
BATTERY_COLUMNS = {"battery_consumed_mah": "consumed [mAh]", "battery_energy_wh": "energy [Wh]",
                   "battery_mean_power_w": "mean power [W]", "battery_peak_current_a": "peak current [A]",
                   "battery_min_voltage_v": "min voltage [V]"}
BATTERY_STATS = ("median", "min", "max")


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact two-sided confidence interval of a binomial proportion k / n."""
    if n <= 0:
        return math.nan, math.nan
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


def by_angle(table: pd.DataFrame) -> pd.DataFrame:
    """Runs, recovered and the rate with its 95 % interval per bin of the initial angle."""
    edges = ANGLE_BINS_DEG
    labels = [f"{a:g}-{b:g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    bins = pd.cut(table["angle0_deg"].clip(edges[0], edges[-1]), edges, labels=labels, include_lowest=True)
    g = table.groupby(bins, observed=False)["recovered"]
    out = pd.DataFrame({"runs": g.size(), "recovered": g.sum().astype(int)})
    out["lo_deg"], out["hi_deg"] = edges[:-1], edges[1:]
    ci = [clopper_pearson(int(r), int(n)) for r, n in zip(out["recovered"], out["runs"], strict=True)]
    out["rate"] = out["recovered"] / out["runs"].where(out["runs"] > 0)
    out["ci_lo"], out["ci_hi"] = [c[0] for c in ci], [c[1] for c in ci]
    return out


def summary(table: pd.DataFrame) -> dict[str, object]:
    """The report's headline numbers."""
    n, k = int(len(table)), int(table["recovered"].sum())
    lo, hi = clopper_pearson(k, n)
    near = table[table["near_antipodal"]]
    kn = int(near["recovered"].sum())
    ok = table[table["recovered"]]
    q = ok["t_settle_s"].quantile([0.5, 0.9, 0.99]).to_list() if len(ok) else [math.nan] * 3
    return {
        "runs": n, "recovered": k, "rate": k / n if n else math.nan, "ci95": [lo, hi],
        "near_antipodal_runs": int(len(near)), "near_antipodal_recovered": kn,
        "diverged": int(table["diverged"].sum()), "errors": int((table["error"] != "").sum()),
        "t_settle_median_s": q[0], "t_settle_p90_s": q[1], "t_settle_p99_s": q[2],
        "t_settle_max_s": float(ok["t_settle_s"].max()) if len(ok) else math.nan,
    }


def worst(table: pd.DataFrame, n: int = WORST) -> pd.DataFrame:
    """The failed runs, worst (largest late attitude error) first; if none failed, the slowest."""
    failed = table[~table["recovered"]]
    if len(failed):
        return failed.sort_values(["psi_max_late", "pos_err_max_late_m"], ascending=False).head(n)
    return table.sort_values("t_settle_s", ascending=False).head(n)


def _fmt(x: object, digits: int = 4) -> str:
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return "-" if math.isnan(x) else f"{x:.{digits}g}"
    return str(x)


def battery_summary(table: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Each discharge column's median, smallest and largest over the runs; empty without --battery."""
    return {c: {st: float(table[c].agg(st)) for st in BATTERY_STATS} for c in BATTERY_COLUMNS if c in table}


def _with_battery(s: dict[str, object], table: pd.DataFrame) -> dict[str, object]:
    """A summary with its "battery" numbers, if the table has them (without, unchanged)."""
    b = battery_summary(table)
    return s | {"battery": b} if b else s


def _battery_lines(b: dict[str, dict[str, float]]) -> list[str]:
    """The report's battery section: the discharge columns (as its columns) over the runs."""
    if not b:
        return []
    lines = ["## Battery", "",
             "Each flight's discharge through the SITL's pack (plant/battery.py; `battery_*` in the table), "
             "drawn after the flight, which the ideal pack flew (`--battery`).", "",
             "| over the runs | " + " | ".join(BATTERY_COLUMNS[c] for c in b) + " |", "|---" * (1 + len(b)) + "|"]
    for st in BATTERY_STATS:
        lines.append(f"| {st} | " + " | ".join(_fmt(b[c][st]) for c in b) + " |")
    return lines + [""]


def _figures(table: pd.DataFrame, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    ok = table[table["recovered"]]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for a, col, title in ((ax[0], "t_pos_settle_s", "position"), (ax[1], "t_att_settle_s", "attitude")):
        a.hist(ok[col].dropna(), bins=40, color="tab:blue")
        a.set_xlabel(f"{title} settle time [s]")
        a.set_ylabel("runs")
        a.set_title(f"{title}: recovered runs ({len(ok)})", fontsize=10)
        a.grid(True, alpha=0.3)
    fig.savefig(out / "settle_times.png", dpi=110)
    plt.close(fig)
    names.append("settle_times.png")

    b = by_angle(table)
    mid = (b["lo_deg"] + b["hi_deg"]).to_numpy() / 2
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    rate = b["rate"].to_numpy(dtype=float)
    err = np.vstack([rate - b["ci_lo"].to_numpy(dtype=float), b["ci_hi"].to_numpy(dtype=float) - rate])
    ax[0].errorbar(mid, rate, yerr=err, fmt="o-", capsize=3)
    ax[0].set_xlabel("initial angle from the reference [deg]")
    ax[0].set_ylabel("recovered (95 % interval)")
    ax[0].set_ylim(-0.02, 1.02)
    ax[0].grid(True, alpha=0.3)
    ax[1].scatter(table["angle0_deg"], table["omega0_rad_s"], s=6,
                  c=np.where(table["recovered"], "tab:green", "tab:red"))
    ax[1].set_xlabel("initial angle from the reference [deg]")
    ax[1].set_ylabel("initial body rate [rad/s]")
    ax[1].set_title("green: recovered, red: not", fontsize=10)
    ax[1].grid(True, alpha=0.3)
    fig.savefig(out / "success_vs_angle.png", dpi=110)
    plt.close(fig)
    names.append("success_vs_angle.png")
    return names


def write_report(table: pd.DataFrame, info: dict[str, object], out: Path, figures: bool = True) -> dict[str, object]:
    """report.md (and its PNGs) into out/; returns :func:`summary` (with --battery, its battery numbers)."""
    s = _with_battery(summary(table), table)
    crit = info["criteria"]
    pngs = _figures(table, out) if figures else []
    lines = [f"# Campaign `{info['campaign']}`: seed {info['seed']}, {s['runs']} runs, {info['gains']} gains", ""]
    if info.get("interrupted"):
        lines += [f"**Interrupted:** {s['runs']} of {info['runs_requested']} runs finished.", ""]
    lines += [
        f"Engine: {info['engine']}; {info['wall_s']:.1f} s of wall time, {info['runs_per_min']:.0f} runs/min.", "",
        f"**Recovered** means: by {crit['settle_by_s']:g} s, ||e_x|| < {crit['pos_tol_m']:g} m and "
        f"Psi < {crit['psi_tol']:g}, both staying below to the end of the run ({crit['duration_s']:g} s), "
        f"with no divergence (a state not finite, or ||e_x|| > {crit['diverge_pos_m']:g} m).", "",
        f"- Recovered: **{s['recovered']} of {s['runs']}**, {100 * s['rate']:.2f} % "
        f"(95 % Clopper-Pearson interval {100 * s['ci95'][0]:.2f}-{100 * s['ci95'][1]:.2f} %).",
        f"- Near-antipodal starts (at least 178 deg from the reference): {s['near_antipodal_recovered']} of "
        f"{s['near_antipodal_runs']} recovered.",
        f"- Diverged: {s['diverged']}; runs that raised an error: {s['errors']}.",
        f"- Settle time of the recovered runs (the later of position and attitude): median "
        f"{_fmt(s['t_settle_median_s'])} s, 90th percentile {_fmt(s['t_settle_p90_s'])} s, 99th "
        f"{_fmt(s['t_settle_p99_s'])} s, largest {_fmt(s['t_settle_max_s'])} s.", "",
        "## Recovery against the initial angle", "",
        "| initial angle [deg] | runs | recovered | rate | 95 % interval |", "|---|---|---|---|---|",
    ]
    for label, r in by_angle(table).iterrows():
        ci = f"{_fmt(r['ci_lo'])}-{_fmt(r['ci_hi'])}" if r["runs"] else "-"
        lines.append(f"| {label} | {int(r['runs'])} | {int(r['recovered'])} | {_fmt(r['rate'])} | {ci} |")
    lines.append("")
    for p in pngs:
        lines += [f"![{p}]({p})", ""]
    w = worst(table)
    failed = not bool(w["recovered"].all())
    lines += ["## " + ("The worst failures" if failed else "The slowest recoveries (none failed)"), "",
              "| run | angle0 [deg] | omega0 [rad/s] | pos_err0 [m] | recovered | t_settle [s] | psi late max | "
              "pos_err late max [m] | omega final [rad/s] |", "|---|---|---|---|---|---|---|---|---|"]
    for _, r in w.iterrows():
        lines.append(" | ".join(["", _fmt(r["run"]), _fmt(r["angle0_deg"]), _fmt(r["omega0_rad_s"]),
                                 _fmt(r["pos_err0_m"]), _fmt(r["recovered"]), _fmt(r.get("t_settle_s", math.nan)),
                                 _fmt(r.get("psi_max_late", math.nan)), _fmt(r.get("pos_err_max_late_m", math.nan)),
                                 _fmt(r.get("omega_final_rad_s", math.nan)), ""]).strip())
    lines += [""] + _battery_lines(s.get("battery", {}))
    lines += [f"Replay one: `tricopter-sim replay {out} --run K` (its full log and figure).", ""]
    tmp = out / "report.md.tmp"
    tmp.write_text("\n".join(lines))
    tmp.replace(out / "report.md")
    return s


# --- the faults campaign ---------------------------------------------------------------------------
def faults_summary(table: pd.DataFrame) -> dict[str, object]:
    """The faults report's headline numbers: survived (landed upright, or holding) and detected."""
    n, k = int(len(table)), int(table["survived"].sum())
    lo, hi = clopper_pearson(k, n)
    return {"runs": n, "survived": k, "recovered": k, "rate": k / n if n else math.nan, "ci95": [lo, hi],
            "detected": int(table["detected"].sum()), "errors": int((table["error"] != "").sum())}


def by_fault(table: pd.DataFrame) -> pd.DataFrame:
    """Per fault: runs, detected, the median and largest detection time, and each outcome's count."""
    from sitl.campaign.fault_run import OUTCOMES

    g = table.groupby("fault")
    out = pd.DataFrame({"runs": g.size(), "detected": g["detected"].sum().astype(int),
                        "t_detect_median_s": g["t_detect_s"].median(), "t_detect_max_s": g["t_detect_s"].max(),
                        "survived": g["survived"].sum().astype(int)})
    for o in OUTCOMES:
        out[o] = g["outcome"].apply(lambda s, o=o: int((s == o).sum()))
    return out


def write_faults_report(table: pd.DataFrame, info: dict[str, object], out: Path) -> dict[str, object]:
    from sitl.campaign.fault_run import OUTCOMES

    s = _with_battery(faults_summary(table), table)
    crit = info["criteria"]
    lines = [f"# Campaign `faults`: seed {info['seed']}, {s['runs']} runs, {info['gains']} gains", ""]
    if info.get("interrupted"):
        lines += [f"**Interrupted:** {s['runs']} of {info['runs_requested']} runs finished.", ""]
    lines += [
        f"Engine: {info['engine']}; {info['wall_s']:.1f} s of wall time, {info['runs_per_min']:.1f} runs/min.", "",
        "Each run: the SITL vehicle (actuator limits, ground contact, the indoor sensors through the "
        "estimator, the whole autopilot node) takes off to 2 m, hovers, takes one fault, and flies "
        f"{crit['duration_s']:g} s more. **Survived**: landed upright and disarmed, or still holding within "
        "1 m of where the fault struck (sitl/campaign/fault_run.py).", "",
        f"- Survived: **{s['survived']} of {s['runs']}**, {100 * s['rate']:.1f} % (95 % Clopper-Pearson interval "
        f"{100 * s['ci95'][0]:.1f}-{100 * s['ci95'][1]:.1f} %).",
        f"- Detected (the actuator or the estimator failsafe fired): {s['detected']} of {s['runs']}; runs that "
        f"raised an error: {s['errors']}.", "",
        "| fault | runs | detected | detection median [s] | detection max [s] | survived | "
        + " | ".join(OUTCOMES) + " |", "|---" * (6 + len(OUTCOMES)) + "|",
    ]
    for fault, r in by_fault(table).iterrows():
        lines.append(f"| {fault} | {int(r['runs'])} | {int(r['detected'])} | {_fmt(r['t_detect_median_s'])} | "
                     f"{_fmt(r['t_detect_max_s'])} | {int(r['survived'])} | "
                     + " | ".join(str(int(r[o])) for o in OUTCOMES) + " |")
    bad = table[~table["survived"]].head(WORST)
    lines += ["", "## Runs that did not survive (the first ten)", "",
              "| run | fault | instance | value | detected | outcome | mode at the end | drift [m] |",
              "|---|---|---|---|---|---|---|---|"]
    for _, r in bad.iterrows():
        lines.append(f"| {int(r['run'])} | {r['fault']} | {int(r['instance'])} | {_fmt(r['value'])} | "
                     f"{_fmt(r['detected'])} | {r['outcome']} | {r['mode_end']} | {_fmt(r['drift_m'])} |")
    lines += [""] + _battery_lines(s.get("battery", {}))
    lines += [f"Replay one: `tricopter-sim replay {out} --run K` (its full log and figure).", ""]
    tmp = out / "report.md.tmp"
    tmp.write_text("\n".join(lines))
    tmp.replace(out / "report.md")
    return s
