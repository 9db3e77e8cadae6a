"""Campaigns with --battery: each flight's discharge through the SITL's pack (plant.battery.discharge_of_run)
in its row, the table and the report; without it, the rows are the ones before the option, bit for bit.

Flights of 0.2 s (the criteria's shortest sensible) and campaigns of one run keep this module short."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from autopilot.config import GainSet
from autopilot.trajectories import HoverPose
from plant.battery import discharge_of_run
from sitl.campaign.cli import campaign_main, replay_main
from sitl.campaign.report import BATTERY_COLUMNS
from sitl.campaign.run import BATTERY_PREFIX, WALL_COLUMNS, controller_of, fly, initial_state, outcome, plant_of
from sitl.campaign.spec import X_REF_M, Campaign, Criteria, draw
from sitl.scenario import run_closed_loop
from sitl.sim_cli import build_parser
from tricopter_common.params import BatteryParams, sitl_plant

CRIT = Criteria(duration_s=0.2, settle_by_s=0.1)
SHORT = ("--duration", "0.2", "--settle-by", "0.1")


def _metrics(row: dict[str, object]) -> dict[str, object]:
    return {k: v for k, v in row.items() if k not in WALL_COLUMNS}


def _battery(row: dict[str, object]) -> dict[str, object]:
    return {k: v for k, v in row.items() if k.startswith(BATTERY_PREFIX)}


def test_without_battery_a_row_is_the_one_before_the_option():
    """The row fly() gave before --battery: the inputs' columns and outcome() of the same flight."""
    inputs = draw(Campaign.RECOVERY, 1, 0)
    res, timing = run_closed_loop(plant_of(inputs), controller_of(inputs), HoverPose(x=X_REF_M),
                                  initial_state(inputs), CRIT.duration_s)
    before = inputs.columns() | outcome(res, CRIT, timing["diverged_at_s"])
    _, row = fly(inputs, CRIT)
    assert list(row) == list(before) + list(WALL_COLUMNS) and not _battery(row)
    np.testing.assert_equal(_metrics(row), before)  # exact, NaN equal to NaN


@pytest.mark.parametrize("campaign", [Campaign.RECOVERY, Campaign.FAULTS])
def test_with_battery_a_row_adds_the_discharge_of_the_same_flight(campaign):
    inputs = draw(campaign, 1, 0)
    res0, row0 = fly(inputs, CRIT)
    res, row = fly(inputs, CRIT, battery=True)
    np.testing.assert_array_equal(res.y, res0.y)  # the flight is the ideal pack's, with or without
    bat = _battery(row)
    np.testing.assert_equal({k: v for k, v in _metrics(row).items() if k not in bat}, _metrics(row0))
    cfg = plant_of(inputs) if campaign is Campaign.RECOVERY else sitl_plant(wind=False)
    d = discharge_of_run(cfg.replace(battery=BatteryParams(enabled=True)), res.t, res.y, res.u)
    assert bat == {BATTERY_PREFIX + k: v for k, v in d.items()}
    assert all(math.isfinite(v) for v in bat.values())
    assert bat["battery_consumed_mah"] > 0.0 and 0.0 < bat["battery_min_voltage_v"] <= 12.6
    assert list(row)[-len(WALL_COLUMNS):] == list(WALL_COLUMNS)  # the discharge before the wall-clock columns


def test_the_flag_is_off_unless_given():
    argv = ["campaign", "recovery", "--runs", "1", "--out", "x"]
    assert build_parser().parse_args(argv).battery is False
    assert build_parser().parse_args([*argv, "--battery"]).battery is True


def _campaign(out, *flags: str) -> tuple[pd.DataFrame, dict[str, object], str]:
    """A one-run recovery campaign through the CLI on a Dask LocalCluster of one worker (closed on return)."""
    args = build_parser().parse_args(["campaign", "recovery", "--runs", "1", "--out", str(out), "--seed", "3",
                                      "--scheduler", "local", "--workers", "1", "--no-progress", *SHORT, *flags])
    assert campaign_main(args) == 0
    return pd.read_parquet(out / "runs.parquet"), json.loads((out / "campaign.json").read_text()), \
        (out / "report.md").read_text()


def test_a_battery_campaign_on_dask_tabulates_reports_and_replays_the_discharge(tmp_path):
    table, info, md = _campaign(tmp_path / "plain")
    assert info["battery"] is False and "battery" not in info["report"] and "## Battery" not in md
    assert not [c for c in table.columns if c.startswith(BATTERY_PREFIX)]

    table_b, info_b, md_b = _campaign(tmp_path / "battery", "--battery")
    _, row = fly(draw(Campaign.RECOVERY, 3, 0, GainSet.ROBUST), CRIT, battery=True)  # the CLI's default gains
    stored = table_b.iloc[0].to_dict()
    assert {k: stored[k] for k in _battery(row)} == _battery(row)  # the worker's discharge, exactly
    cols = [c for c in table.columns if c not in WALL_COLUMNS]
    pd.testing.assert_frame_equal(table_b[cols], table[cols], check_exact=True)  # the rest unchanged
    s = info_b["report"]["battery"]
    assert info_b["battery"] is True and set(s) == set(BATTERY_COLUMNS)
    assert s["battery_consumed_mah"]["median"] == row["battery_consumed_mah"]
    assert "## Battery" in md_b and "| consumed [mAh] | energy [Wh] | mean power [W] | peak current [A] | " \
        "min voltage [V] |" in md_b
    assert f"| median | {row['battery_consumed_mah']:.4g} | {row['battery_energy_wh']:.4g} |" in md_b
    replay = build_parser().parse_args(["replay", str(tmp_path / "battery"), "--run", "0", "--no-figure"])
    assert replay_main(replay) == 0  # campaign.json's battery: the replay's row has (and matches) the discharge
    again = json.loads((tmp_path / "battery" / "replay-0" / "row.json").read_text())
    assert _battery(again) == _battery(row)
