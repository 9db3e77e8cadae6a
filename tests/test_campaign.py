"""Campaigns: the draws, the criteria, the report's numbers, and a real 50-run campaign on the local
pool and on a Dask LocalCluster (the same rows), replayed, and interrupted with Ctrl-C."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest, kstest

from autopilot.config import ROBUST_K_V, ROBUST_LAMBDA, ControllerGains, GainSet, gain_set
from autopilot.controller import TricopterController
from autopilot.trajectories import HoverPose
from sitl.campaign import report
from sitl.campaign.engine import open_engine
from sitl.campaign.execute import read, run_campaign
from sitl.campaign.run import WALL_COLUMNS, controller_of, fly, initial_state, outcome, plant_of
from sitl.campaign.spec import ERROR_NAMES, NEAR_ANTIPODAL_MIN_DEG, X_REF_M, Campaign, Criteria, FaultCase, draw
from sitl.scenario import RunResult, run_closed_loop
from tricopter_common.layout import N_STATE
from tricopter_common.params import ParameterError, paper_model_errors

ROOT = Path(__file__).resolve().parents[1]


# --- the draws -----------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**40), run=st.integers(0, 10**6))
def test_a_run_is_its_seed_and_index_and_within_its_bounds(seed, run):
    a, b = draw(Campaign.RECOVERY, seed, run), draw(Campaign.RECOVERY, seed, run)
    assert a == b
    assert abs(np.linalg.norm(a.q0) - 1.0) < 1e-12
    assert np.linalg.norm(np.subtract(a.x0_m, X_REF_M)) <= 3.0
    assert np.linalg.norm(a.omega0_b) <= 2.0
    bounds = paper_model_errors()
    for name, e in zip(ERROR_NAMES, a.errors, strict=True):
        assert abs(e) <= abs(getattr(bounds, name))
    assert a.gain_scale == (1.0,) * 5
    assert a.near_antipodal == (run % 10 == 9)
    if a.near_antipodal:
        assert NEAR_ANTIPODAL_MIN_DEG - 1e-9 <= a.angle0_deg <= 180.0
    g = draw(Campaign.GAINS, seed, run)  # the same start, with its gains drawn after it
    assert (g.q0, g.x0_m, g.errors, g.wind_seed) == (a.q0, a.x0_m, a.errors, a.wind_seed)
    assert all(0.5 <= s <= 2.0 for s in g.gain_scale)


def test_the_attitudes_are_uniform_on_so3():
    """The rotation angle of a uniform rotation has the CDF (t - sin t) / pi on [0, pi]."""
    angles = np.radians([draw(Campaign.RECOVERY, 3, k).angle0_deg for k in range(3000) if k % 10 != 9])
    assert kstest(angles, lambda t: (t - np.sin(t)) / np.pi).pvalue > 0.01
    axes = np.array([draw(Campaign.RECOVERY, 3, k).q0[1:] for k in range(3000) if k % 10 != 9])
    assert np.all(np.abs(axes.mean(axis=0)) < 0.05)  # no preferred axis


def test_different_runs_and_seeds_differ():
    assert draw(Campaign.RECOVERY, 1, 0).q0 != draw(Campaign.RECOVERY, 1, 1).q0
    assert draw(Campaign.RECOVERY, 1, 0).q0 != draw(Campaign.RECOVERY, 2, 0).q0


@pytest.mark.parametrize("kw", [dict(duration_s=0.0), dict(settle_by_s=10.0), dict(psi_tol=2.0),
                                dict(pos_tol_m=math.nan), dict(duration_s="10")])
def test_bad_criteria_are_refused(kw):
    with pytest.raises(ParameterError):
        Criteria(**kw)


@pytest.mark.parametrize("seed,run", [(-1, 0), (1, -1), (1.5, 0), (True, 0)])
def test_bad_seeds_and_runs_are_refused(seed, run):
    with pytest.raises(ParameterError):
        draw(Campaign.RECOVERY, seed, run)


def test_the_gain_sets_differ_by_k_v_and_lambda_only():
    paper, robust = gain_set(GainSet.PAPER), gain_set("robust")
    assert paper.to_dict() == ControllerGains().to_dict()
    assert robust.k_v == ROBUST_K_V < paper.k_v
    assert robust.Lambda == ROBUST_LAMBDA < paper.Lambda
    # the error's decay on the surface (Lambda/eta) about the surface's reaching rate (gamma), not twice it
    assert robust.Lambda / robust.eta == pytest.approx(robust.gamma, rel=0.05)
    assert paper.Lambda / paper.eta > 2 * paper.gamma
    assert {k: v for k, v in robust.to_dict().items() if k not in ("k_v", "Lambda")} == \
        {k: v for k, v in paper.to_dict().items() if k not in ("k_v", "Lambda")}
    with pytest.raises(ParameterError, match="not one of"):
        gain_set("fast")


@pytest.mark.parametrize("gains,recovers", [(GainSet.PAPER, False), (GainSet.ROBUST, True)])
def test_the_hover_with_light_propellers_in_the_model_needs_the_robust_gains(gains, recovers):
    """docs/campaigns.md: started at the reference, at rest, with the model's propeller mass and
    inertia 33 % low (a corner of Section V's error box), the paper's k_v lets a VA oscillation
    grow from rest; k_v = 15 holds the hover."""
    base = draw(Campaign.RECOVERY, 1, 0, gains)
    inputs = replace(base, q0=(1.0, 0.0, 0.0, 0.0), x0_m=X_REF_M, omega0_b=(0.0, 0.0, 0.0),
                     errors=(0.0, 0.0, 0.0, 0.0, -0.33, -0.33))
    _, row = fly(inputs, Criteria())
    assert row["recovered"] is recovers
    assert (row["psi_max_late"] < 1e-4) is recovers


@pytest.mark.parametrize("seed,run", [(2, 806), (1, 70)])
@pytest.mark.parametrize("lam,recovers", [(360000.0, False), (ROBUST_LAMBDA, True)])
def test_the_runs_that_k_v_alone_lost_recover_with_the_slower_va_surface(seed, run, lam, recovers):
    """docs/campaigns.md: with k_v = 15 and the paper's Lambda, run 806 of seed 2 diverged (a VA
    tumbled as its spin fell) and run 70 of seed 1 settled at 8.5 s; with Lambda/eta = 150 1/s
    both settle within the 5 s."""
    inputs = draw(Campaign.RECOVERY, seed, run, GainSet.ROBUST)
    c0 = controller_of(inputs)
    ctl = TricopterController(c0.model, c0.gains.replace(Lambda=lam))
    crit = Criteria()
    res, timing = run_closed_loop(plant_of(inputs), ctl, HoverPose(x=X_REF_M), initial_state(inputs), crit.duration_s)
    assert outcome(res, crit, timing["diverged_at_s"])["recovered"] is recovers
    if lam == ROBUST_LAMBDA:  # the robust set is that controller
        assert fly(inputs, crit)[1]["recovered"]


# --- what recovered means ------------------------------------------------------------------------
def _result(e_x: np.ndarray, psi: np.ndarray, dt: float = 0.01) -> RunResult:
    n = e_x.size
    t = np.arange(n) * dt
    y = np.zeros((n, N_STATE))
    s = {"pos_err_m": e_x, "psi": psi, "thrust_n": np.ones((n, 3)), "spin_rad_s": np.ones((n, 3))}
    return RunResult(t=t, y=y, u=np.zeros((n, 9)), aux=np.zeros((n, 1)), refs=np.zeros((n, 19)), series=s)


def test_recovered_needs_both_errors_below_by_the_settle_time_and_to_the_end():
    crit = Criteria()
    t = np.arange(1001) * 0.01  # 0..10 s
    e_x = np.where(t < 4.0, 1.0, 0.01)
    psi = np.where(t < 3.0, 1.0, 1e-4)
    row = outcome(_result(e_x, psi), crit, None)
    assert row["recovered"] and row["t_pos_settle_s"] == pytest.approx(4.0) and row["t_settle_s"] == pytest.approx(4.0)
    late = np.where(t < 6.0, 1.0, 0.01)  # settles after 5 s
    assert not outcome(_result(late, psi), crit, None)["recovered"]
    blip = e_x.copy()
    blip[900] = 0.06  # above the tolerance once, at 9 s
    r = outcome(_result(blip, psi), crit, None)
    assert not r["recovered"] and r["pos_err_max_late_m"] == pytest.approx(0.06)
    assert not outcome(_result(e_x[:800], psi[:800]), crit, None)["recovered"]  # stopped before the end
    far = e_x.copy()
    far[500] = 150.0
    r = outcome(_result(far, psi), crit, None)
    assert r["diverged"] and r["diverged_at_s"] == pytest.approx(5.0) and not r["recovered"]
    r = outcome(_result(e_x, psi), crit, 7.5)  # the loop stopped on a non-finite state
    assert r["diverged"] and r["diverged_at_s"] == 7.5 and not r["recovered"]


# --- the report ----------------------------------------------------------------------------------
@pytest.mark.parametrize("k,n", [(0, 10), (10, 10), (7, 50), (999, 1000), (1000, 1000)])
def test_the_interval_is_clopper_pearson(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert report.clopper_pearson(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)


# --- real campaigns ------------------------------------------------------------------------------
RUNS = 50


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The same 50-run recovery campaign on the local pool and on a Dask LocalCluster of two workers."""
    out = {}
    for name, scheduler in (("local", None), ("dask", "local")):
        d = tmp_path_factory.mktemp(name)
        with open_engine(workers=2, scheduler=scheduler) as engine:
            out[name] = (run_campaign(Campaign.RECOVERY, RUNS, 11, Criteria(), engine, d, progress=False), d)
    return out


def test_the_local_pool_and_dask_give_the_same_rows(campaigns):
    (local, _), (dask, _) = campaigns["local"], campaigns["dask"]
    assert "process pool" in local.info["engine"] and "Dask LocalCluster" in dask.info["engine"]
    a, b = local.table, dask.table
    assert len(a) == len(b) == RUNS and list(a["run"]) == list(range(RUNS))
    cols = [c for c in a.columns if c not in WALL_COLUMNS]
    assert list(a.columns) == list(b.columns) and len(cols) > 40
    pd.testing.assert_frame_equal(a[cols], b[cols], check_exact=True)
    assert (a["error"] == "").all()
    assert set(a["recovered"]) <= {True, False} and a["recovered"].any()
    for t in (a, b):  # each worker process loaded the kernels once, and there were two of them
        assert (t["worker_jit_loads"] == 1).all() and t["worker"].nunique() <= 2


def test_the_report_holds_the_numbers_of_the_table(campaigns):
    res, d = campaigns["local"]
    for f in ("runs.parquet", "campaign.json", "report.md", "settle_times.png", "success_vs_angle.png"):
        assert (d / f).is_file() and (d / f).stat().st_size > 0, f
    t = pd.read_parquet(d / "runs.parquet")
    k, n = int(t["recovered"].sum()), len(t)
    lo, hi = report.clopper_pearson(k, n)
    md = (d / "report.md").read_text()
    assert f"Recovered: **{k} of {n}**, {100 * k / n:.2f} %" in md
    assert f"interval {100 * lo:.2f}-{100 * hi:.2f} %" in md
    near = t[t["near_antipodal"]]
    assert f"{int(near['recovered'].sum())} of {len(near)} recovered" in md
    rows = re.findall(r"^\| (\d+)-(\d+) \| (\d+) \| (\d+) \|", md, re.M)
    assert sum(int(r[2]) for r in rows) == n and sum(int(r[3]) for r in rows) == k
    a = t["angle0_deg"]
    for lo_deg, hi_deg, runs, ok in rows:  # bins (lo, hi], the first one [0, hi]
        inside = t[((a > float(lo_deg)) | (lo_deg == "0")) & (a <= float(hi_deg))]
        assert (len(inside), int(inside["recovered"].sum())) == (int(runs), int(ok))
    info = json.loads((d / "campaign.json").read_text())
    assert info["runs_done"] == n and info["report"]["recovered"] == k and not info["interrupted"]


def _sim(*argv: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl.sim_cli", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout_s, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_replay_reproduces_its_row(campaigns):
    res, d = campaigns["dask"]
    k = int(res.table.loc[~res.table["recovered"], "run"].min()) if (~res.table["recovered"]).any() else 9
    p = _sim("replay", str(d), "--run", str(k), "--no-figure")
    assert p.returncode == 0, p.stderr
    assert f"run {k} reproduced" in p.stdout
    log = pd.read_csv(d / f"replay-{k}" / "log.csv")
    assert len(log) == 1001 and log["t_s"].iloc[-1] == pytest.approx(10.0)
    row = json.loads((d / f"replay-{k}" / "row.json").read_text())
    assert row["recovered"] == bool(res.table.loc[res.table["run"] == k, "recovered"].iloc[0])


def test_replay_of_a_row_not_in_the_table_is_a_clear_error(campaigns, tmp_path):
    _, d = campaigns["local"]
    p = _sim("replay", str(d), "--run", str(RUNS + 5))
    assert p.returncode == 2 and f"run {RUNS + 5} is not in" in p.stderr
    p = _sim("replay", str(tmp_path), "--run", "0")
    assert p.returncode == 2 and "not a campaign directory" in p.stderr


@pytest.mark.parametrize("argv,msg", [
    (("--runs", "0"), "--runs"),
    (("--runs", "5", "--seed", "-3"), "--seed"),
    (("--runs", "5", "--settle-by", "20"), "settle_by_s"),
    (("--runs", "5", "--scheduler", "nowhere:1"), "not a Dask scheduler address"),
    (("--runs", "5", "--scheduler", "tcp://127.0.0.1:9", "--workers", "2"), "has its own workers"),
])
def test_bad_campaign_arguments_are_clear_errors(argv, msg, tmp_path):
    p = _sim("campaign", "recovery", "--out", str(tmp_path / "c"), "--no-progress", *argv)
    assert p.returncode == 2 and msg in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_a_scheduler_that_does_not_answer_is_a_clear_error(tmp_path):
    p = _sim("campaign", "recovery", "--runs", "2", "--out", str(tmp_path / "c"), "--no-progress",
             "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "2")
    assert p.returncode == 2 and "no Dask scheduler answered" in p.stderr, p.stderr


def test_ctrl_c_keeps_the_rows_finished_so_far(tmp_path):
    out = tmp_path / "c"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "sitl.sim_cli", "campaign", "recovery", "--runs", "2000",
                          "--out", str(out), "--workers", "1"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=True)
    try:
        os.set_blocking(p.stderr.fileno(), False)
        err, deadline = b"", time.monotonic() + 180.0
        while time.monotonic() < deadline and p.poll() is None:  # until the bar shows 5 runs done
            time.sleep(0.2)
            err += p.stderr.read() or b""
            done = [int(m) for m in re.findall(rb"(\d+)/2000", err)]
            if done and max(done) >= 5:
                break
        assert p.poll() is None, err.decode(errors="replace")
        os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        out_s, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    assert p.returncode == 130, out_s
    done = read(out)
    assert done.info["interrupted"] and 5 <= done.info["runs_done"] < 2000
    assert len(done.table) == done.info["runs_done"] and (done.table["error"] == "").all()
    assert "Interrupted" in (out / "report.md").read_text()


# --- the faults campaign ---------------------------------------------------------------------------
def test_faults_runs_are_drawn_from_their_seed_within_their_ranges():
    cases = set()
    for k in range(200):
        f = draw(Campaign.FAULTS, 5, k)
        assert f == draw(Campaign.FAULTS, 5, k) and 0 <= f.instance <= 2 and 0.5 <= f.after_s <= 2.0
        cases.add(f.case)
        if f.case == FaultCase.ROTOR_LOSS:
            assert 0.3 <= f.value <= 1.0
        elif f.case == FaultCase.GIMBAL_RATE_LIMIT:
            assert 0.2 <= f.value <= 2.0
        elif f.case == FaultCase.VA_JAM:
            assert all(abs(math.degrees(a)) <= 30.0 for a in f.jam_offset_rad)
    assert cases == set(FaultCase)


def test_a_faults_run_detects_reports_and_survives_what_it_can():
    """Seed 1: run 6 loses 59 % of rotor 3's thrust (detected, landed upright), run 0 limits gimbal
    2 to 0.78 rad/s (nothing to detect in a hover: it holds). Replayed, a row is reproduced."""
    crit = Criteria()
    loss, limit = draw(Campaign.FAULTS, 1, 6), draw(Campaign.FAULTS, 1, 0)
    assert loss.case == FaultCase.ROTOR_LOSS and limit.case == FaultCase.GIMBAL_RATE_LIMIT
    _, r = fly(loss, crit)
    assert r["detected"] and r["t_detect_s"] < 0.5 and r["act_faults"] == 32  # ROTOR3_LOSS
    assert r["outcome"] == "landed" and r["survived"] and not r["armed_end"]
    _, r2 = fly(limit, crit)
    assert not r2["detected"] and r2["outcome"] == "holding" and r2["drift_m"] < 0.05
    _, again = fly(loss, crit)
    assert {k: v for k, v in again.items() if k not in WALL_COLUMNS} == \
        {k: v for k, v in r.items() if k not in WALL_COLUMNS}
