"""The paper's Section V in one process: the bounds of issue 2, the CLI and its outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sitl.scenario import PaperRun, log_header, run_paper, write_outputs
from sitl.sim_cli import main as sim_main
from tricopter_common.params import ParameterError


@pytest.fixture(scope="module")
def paper_wind():
    return run_paper(PaperRun(wind=True), progress=False)


@pytest.mark.scenario
def test_paper_fig2_with_wind_meets_section_v_bounds(paper_wind):
    m = paper_wind.metrics
    assert m["sim_time_s"] == pytest.approx(210.0)
    assert m["diverged_at_s"] is None
    assert m["pos_err_initial_m"] == pytest.approx(math.sqrt(6.0), rel=1e-9)  # erratum E5
    assert m["att_psi_initial"] == pytest.approx(2.0 - math.sqrt(2.0 + 2.0 * math.cos(math.radians(179))))
    assert m["pos_err_max_last50_m"] < 0.02
    assert m["att_psi_max_last50"] < 1e-4
    assert m["va_pair_psi_max_last50"] < 0.006
    assert m["t_pos_settle_s"] < 1.0
    assert m["t_att_settle_s"] < 2.0


@pytest.mark.scenario
def test_paper_fig2_thrusts_and_spins_are_hover_like_after_the_transient(paper_wind):
    m = paper_wind.metrics
    lo, hi = m["thrust_range_after5s_n"]
    hover = 1.18 * 9.81 / 3.0  # truth mass over three rotors
    assert 0.8 * hover < lo < hover < hi < 1.2 * hover
    slo, shi = m["spin_range_after5s_rad_s"]
    assert 0 < slo < shi  # spin_sign +1 in the paper preset
    assert shi == pytest.approx(math.sqrt(hi / 3.409e-4), rel=1e-6)


@pytest.mark.scenario
def test_paper_fig2_without_wind_tracks_to_two_millimetres():
    m = run_paper(PaperRun(wind=False), progress=False).metrics
    assert m["pos_err_max_last50_m"] < 0.002
    assert m["att_psi_max_last50"] < 1e-4
    assert m["t_pos_settle_s"] < 1.0


@pytest.mark.scenario
def test_wind_makes_a_measurable_difference(paper_wind):
    calm = run_paper(PaperRun(wind=False, duration_s=30.0), progress=False)
    k = slice(10000, 30000)
    assert np.max(paper_wind.series["pos_err_m"][k]) > 3.0 * np.max(calm.series["pos_err_m"][k])


def test_control_rate_500_hz_still_flies_the_scenario_start():
    res = run_paper(PaperRun(control_rate_hz=500.0, duration_s=8.0), progress=False)
    m = res.metrics
    assert m["diverged_at_s"] is None
    after = res.t >= 3.0  # Psi < 1e-4 from about 2 s at 1 kHz too (docs/model.md)
    assert np.max(res.series["pos_err_m"][after]) < 0.02
    assert np.max(res.series["psi"][after]) < 1e-4
    assert m["t_pos_settle_s"] < 1.5


def test_plant_step_must_divide_the_control_period():
    with pytest.raises(ParameterError, match="step_s"):
        PaperRun(step_s=0.0003).steps_per_period()
    with pytest.raises(ParameterError, match="control_rate_hz"):
        PaperRun(control_rate_hz=0.0).steps_per_period()
    with pytest.raises(ParameterError, match="control_rate_hz"):
        PaperRun(control_rate_hz=float("nan")).steps_per_period()


def test_cli_writes_metrics_log_and_figure(tmp_path, capsys):
    out = tmp_path / "run"
    rc = sim_main(["paper-fig2", "--out", str(out), "--duration", "6", "--no-progress", "--log-rate", "50"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "sim_time_s", "wall_time_s", "realtime_factor", "control_rate_hz", "plant_step_s",
                "pos_err_max_last50_m", "att_psi_max_last50", "va_pair_psi_max_last50", "t_pos_settle_s",
                "t_att_settle_s", "thrust_range_after5s_n", "spin_range_after5s_rad_s"):
        assert key in m, key
    assert m["scenario"] == "paper-fig2" and m["sim_time_s"] == pytest.approx(6.0)
    data = np.genfromtxt(out / "log.csv", delimiter=",", names=True)
    assert list(data.dtype.names) == log_header()
    assert data.size == m["log"]["rows"] == 301  # 6 s at 50 Hz, both ends
    assert data["t_s"][1] - data["t_s"][0] == pytest.approx(0.02)
    assert data["pos_err_m"][0] == pytest.approx(math.sqrt(6.0), rel=1e-6)
    assert np.allclose(np.hypot(np.hypot(data["x_m"] - data["xd_m"], data["y_m"] - data["yd_m"]),
                                data["z_m"] - data["zd_m"]), data["pos_err_m"], atol=1e-8)
    png = (out / "fig2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    assert "pos_err_max_last50_m" in capsys.readouterr().out


def test_cli_rejects_bad_arguments_with_a_clear_error(tmp_path, capsys):
    rc = sim_main(["paper-fig2", "--out", str(tmp_path / "x"), "--step", "0.0003", "--no-progress"])
    assert rc == 2
    assert "step_s" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    rc = sim_main(["paper-fig2", "--out", str(tmp_path / "y"), "--control-rate", "-5", "--no-progress"])
    assert rc == 2
    assert "control_rate_hz" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sim_main(["paper-fig2", "--out", str(tmp_path / "z"), "--control-rate", "fast"])


def test_a_diverging_run_stops_and_says_so(tmp_path):
    # 300 Hz is below the paper gains' limit (notes: diverges at <= 444 Hz in the first 70 ms).
    res = run_paper(PaperRun(control_rate_hz=250.0, step_s=0.0005 * 8, duration_s=5.0), progress=False)
    assert res.metrics["diverged_at_s"] is not None
    write_outputs(res, tmp_path / "d", figure=False)
    m = json.loads((tmp_path / "d" / "metrics.json").read_text())
    assert m["diverged_at_s"] is not None


@pytest.mark.scenario
def test_paper_fig2_on_the_indoor_sensors_meets_section_v_bounds_against_the_truth():
    """Issue 12: the same run flown on the IMU, motion capture, encoders and ESC through the
    estimator, with wind and the paper's parameter errors; every error is the truth's."""
    m = run_paper(PaperRun(wind=True, sensors="indoor"), progress=False).metrics
    assert m["sensors"] == "indoor" and m["diverged_at_s"] is None
    assert m["sim_time_s"] == pytest.approx(210.0)
    assert m["t_pos_settle_s"] < 1.0 and m["t_att_settle_s"] < 2.0  # it recovers from upside down
    assert m["pos_err_max_last50_m"] < 0.02
    assert m["att_psi_max_last50"] < 1e-4
    assert m["va_pair_psi_max_last50"] < 0.006
    assert m["est_pos_err_max_m_last50"] < 0.002 and m["est_att_err_max_deg_last50"] < 0.1
    assert m["est_vision_fused"] > 20000 and m["est_vision_rejected"] < 0.01 * m["est_vision_fused"]


def test_the_cli_refuses_an_unknown_gnss_receiver(tmp_path, capsys):
    with pytest.raises(ParameterError, match="PaperRun.gnss"):
        PaperRun(sensors="outdoor", gnss="glonass").sensor_suite()
    with pytest.raises(SystemExit):
        sim_main(["paper-fig2", "--out", str(tmp_path / "o"), "--sensors", "outdoor", "--gnss", "glonass"])
    assert "glonass" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.scenario
@pytest.mark.parametrize("gnss, h95_m, att_settle_s", [("rtk", 0.023, 2.0), ("standard", 3.106, None)])
def test_paper_fig2_on_the_outdoor_sensors_recovers_within_the_receivers_accuracy(gnss, h95_m, att_settle_s):
    """Issue 12: Section V on the IMU, GNSS, barometer, magnetometer, encoders and ESC: it
    recovers from upside down (the filter starts 50 ms in, at the first fix's epoch), and over the
    last 50 s ||e_x|| against the truth stays within the receiver's stated 95 % horizontal accuracy
    plus 0.05 m, for both receivers. On the standard one the attitude tracks within 1e-3 (Psi) only
    late (178 s): the paper's gains on a position jittering with the fixes (docs/estimator.md)."""
    m = run_paper(PaperRun(wind=True, sensors="outdoor", gnss=gnss), progress=False).metrics
    assert m["sensors"] == "outdoor" and m["diverged_at_s"] is None
    assert m["sim_time_s"] == pytest.approx(210.0)
    if att_settle_s is not None:
        assert m["t_att_settle_s"] < att_settle_s  # upright again
    assert m["gnss_h95_m"] == pytest.approx(h95_m, abs=0.001)
    assert m["pos_err_max_last50_m"] < m["gnss_h95_m"] + 0.05
    assert m["est_gnss_fused"] > 2000 and m["est_gnss_rejected"] < 0.01 * m["est_gnss_fused"]
