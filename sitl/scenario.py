"""Section V in one process: the paper scenario ("paper-fig2") and its outputs.

The run uses the product's modules: the plant (plant.dynamics / plant.integrator) with the paper
preset as truth, the autopilot's TricopterController with its own model (the truth with the
paper's parameter errors), the figure-8 reference, stepped by sitl.closed_loop.run_periods.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from autopilot.config import ControllerGains, paper_controller_model
from autopilot.controller import AUX_SIZE, TricopterController
from autopilot.kernels import ALL as CONTROL
from autopilot.trajectories import Figure8Roll, Tabulated
from plant.dynamics import pack_plant
from plant.integrator import new_work, steps_per_period
from plant.kernels import PLANT
from plant.state import paper_initial_state
from sitl.closed_loop import run_periods
from sitl.metrics import PAIRS, paper_metrics, series
from tricopter_common import jit
from tricopter_common.layout import N_STATE, REF, STATE
from tricopter_common.params import ParameterError, PlantConfig, check_positive, paper_plant
from tricopter_common.sensor_params import SensorProfile


@dataclass
class PaperRun:
    """Inputs of the paper scenario (defaults: Section V)."""

    wind: bool = True
    control_rate_hz: float = 1000.0
    step_s: float = 0.0005
    duration_s: float = 210.0
    spin_sign: int = 1  # the printed model; see docs/model.md "Spin sign"
    model_errors: bool = True
    sensors: str = "truth"  # SensorProfile: the paper's full state (Section III), or what a vehicle measures
    sensor_seed: int = 1
    gnss: str = "standard"  # GnssKind (outdoor): standard or rtk

    def sensor_suite(self):
        """The sensors of a run on sensors (ParameterError for an unknown profile)."""
        from tricopter_common.params import ParameterError
        from tricopter_common.sensor_params import GNSS_PRESETS, GnssKind, SensorSuite

        try:
            gnss = GNSS_PRESETS[GnssKind(self.gnss)]()
        except ValueError:
            raise ParameterError(f"PaperRun.gnss: {self.gnss!r} is not one of {[m.value for m in GnssKind]}") from None
        return SensorSuite(profile=self.sensors, seed=self.sensor_seed, gnss=gnss)

    def steps_per_period(self) -> int:
        check_positive("PaperRun.control_rate_hz", self.control_rate_hz, "Hz")
        check_positive("PaperRun.duration_s", self.duration_s, "s")
        ratio = (1.0 / self.control_rate_hz) / self.step_s
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * ratio:
            raise ParameterError(
                f"step_s: the control period 1/{self.control_rate_hz:g} Hz must be a whole number of "
                f"plant steps, got step_s={self.step_s:g} (ratio {ratio:.6g})")
        return n


@dataclass
class RunResult:
    t: NDArray[np.float64]
    y: NDArray[np.float64]
    u: NDArray[np.float64]
    aux: NDArray[np.float64]
    refs: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]
    metrics: dict[str, object] = field(default_factory=dict)


initial_state = paper_initial_state  # Section V's (plant/state.py: the plant's --initial paper starts there too)


def run_closed_loop(plant_cfg: PlantConfig, ctl: TricopterController, trajectory, y0: NDArray[np.float64],
                    duration_s: float, progress: bool = False, chunk_s: float = 1.0,
                    desc: str = "sim") -> tuple[RunResult, dict[str, object]]:
    """Fly `trajectory` (anything with sample(t) -> (n, 19)) from y0 with the controller at its rate.

    Stops early if the state stops being finite. Returns the run and timing facts.
    """
    dt = ctl.dt
    steps = steps_per_period(ctl.rate_hz, plant_cfg.step_s)
    P = pack_plant(plant_cfg)
    _, t = Tabulated.grid(duration_s, ctl.rate_hz)  # the SITL timebase, t_k = k dt_ns 1e-9
    n = t.size
    refs = trajectory.sample(t)
    y = np.array(y0, dtype=float)
    log_y = np.zeros((n, N_STATE))
    log_u = np.zeros((n, 9))
    log_aux = np.zeros((n, AUX_SIZE))
    work, u, aux = new_work(), np.zeros(9), np.zeros(AUX_SIZE)
    chunk = max(1, int(round(chunk_s / dt)))
    # The kernels, and a zero-length call, compile (or load from the JIT cache) outside the timed loop.
    t_jit = time.perf_counter()
    jit.load(PLANT + CONTROL)
    run_periods(y, 0.0, refs, 0, 0, ctl.kernel, ctl.mem, dt, P, plant_cfg.step_s, steps, work, u, aux,
                log_y, log_u, log_aux)
    jit_s = time.perf_counter() - t_jit
    t_wall = time.perf_counter()
    diverged = None
    with tqdm(total=n, unit="step", unit_scale=True, disable=not progress, desc=desc, mininterval=0.5) as bar:
        k = 0
        while k < n:
            m = min(chunk, n - k)
            run_periods(y, 0.0, refs, k, m, ctl.kernel, ctl.mem, dt, P, plant_cfg.step_s, steps, work, u, aux,
                        log_y, log_u, log_aux)
            k += m
            bar.update(m)
            if not np.all(np.isfinite(y)):
                diverged = float(t[k - 1])
                break
    wall = time.perf_counter() - t_wall
    t, log_y, log_u, log_aux, refs = t[:k], log_y[:k], log_u[:k], log_aux[:k], refs[:k]
    s = series(t, log_y, refs, plant_cfg.vehicle.b_F)
    timing: dict[str, object] = {
        "sim_time_s": float(t[-1]), "wall_time_s": wall,
        "realtime_factor": float(t[-1]) / wall if wall > 0 else None, "jit_load_s": jit_s,
        "diverged_at_s": diverged,
    }
    return RunResult(t, log_y, log_u, log_aux, refs, s), timing


def run_on_sensors(plant_cfg: PlantConfig, ctl: TricopterController, suite, trajectory, y0: NDArray[np.float64],
                   duration_s: float, progress: bool = False) -> tuple[RunResult, dict[str, object], dict[str, object]]:
    """:func:`run_closed_loop` flown on sensors through the estimator (sitl/sensed_loop.py):
    the run (the truth's), its timing, and the estimator's metrics against the truth."""
    from sitl.sensed_loop import fly_on_sensors

    _, t = Tabulated.grid(duration_s, ctl.rate_hz)
    refs = trajectory.sample(t)
    t_wall = time.perf_counter()
    run = fly_on_sensors(plant_cfg, ctl.model, suite, y0, refs, rate_hz=ctl.rate_hz, progress=progress,
                         gains=ctl.gains)
    wall = time.perf_counter() - t_wall
    n = run.t.size
    refs = refs[:n]
    res = RunResult(t=run.t, y=run.y, u=run.u, aux=run.aux, refs=refs,
                    series=series(run.t, run.y, refs, plant_cfg.vehicle.b_F))
    timing: dict[str, object] = {"sim_time_s": float(run.t[-1]), "wall_time_s": wall,
                                 "realtime_factor": float(run.t[-1]) / wall if wall > 0 else None, "jit_load_s": 0.0,
                                 "diverged_at_s": run.diverged_at_s}
    last = run.t >= run.t[-1] - 50.0
    e_pos = np.linalg.norm(run.y_hat[:, STATE.X] - run.y[:, STATE.X], axis=1)
    dots = np.minimum(1.0, np.abs(np.sum(run.y_hat[:, STATE.Q] * run.y[:, STATE.Q], axis=1)))
    e_att = np.degrees(2.0 * np.arccos(dots))
    est = {"est_pos_err_max_m_last50": float(np.nanmax(e_pos[last])),
           "est_att_err_max_deg_last50": float(np.nanmax(e_att[last])),
           "est_vision_fused": run.estimator.fused, "est_vision_rejected": run.estimator.rejected}
    if suite.has_gnss:  # outdoors: the receiver's stated accuracy, which the position bound is taken against
        from autopilot.estimator import Source

        est.update(gnss_cep_m=suite.gnss.cep_m, gnss_h95_m=suite.gnss.h95_m,
                   est_gnss_fused=run.estimator.source(Source.GNSS)[0],
                   est_gnss_rejected=run.estimator.source(Source.GNSS)[1])
    return res, timing, est


def run_paper(cfg: PaperRun, progress: bool = True, chunk_s: float = 1.0) -> RunResult:
    """Run Section V; stops early (metrics 'diverged_at_s') if the state stops being finite."""
    cfg.steps_per_period()
    plant_cfg = paper_plant(wind=cfg.wind, step_s=cfg.step_s)
    plant_cfg = plant_cfg.replace(vehicle=plant_cfg.vehicle.replace(spin_sign=cfg.spin_sign))
    model = paper_controller_model() if cfg.model_errors else plant_cfg.vehicle
    ctl = TricopterController(model.replace(spin_sign=cfg.spin_sign), ControllerGains(),
                              rate_hz=cfg.control_rate_hz)
    suite = cfg.sensor_suite()
    if suite.kind == SensorProfile.TRUTH:
        res, timing = run_closed_loop(plant_cfg, ctl, Figure8Roll(), initial_state(), cfg.duration_s,
                                      progress=progress, chunk_s=chunk_s, desc="paper-fig2")
        est_metrics: dict[str, object] = {}
    else:
        res, timing, est_metrics = run_on_sensors(plant_cfg, ctl, suite, Figure8Roll(), initial_state(),
                                                  cfg.duration_s, progress=progress)
    metrics: dict[str, object] = {"scenario": "paper-fig2", **timing,
                                  "control_rate_hz": cfg.control_rate_hz, "plant_step_s": cfg.step_s,
                                  "wind": cfg.wind, "spin_sign": cfg.spin_sign, "model_errors": cfg.model_errors,
                                  "sensors": suite.profile}
    metrics.update(paper_metrics(res.t, res.series))
    metrics.update(est_metrics)
    res.metrics = metrics
    return res


LOG_COLUMNS_DOC = """\
log.csv columns (SI units, world frame z up, quaternions w x y z):
  t_s; x_m y_m z_m; qw qx qy qz (base -> world); vx vy vz; wx wy wz (base rate, base frame);
  per VA i=1..3: va{i}_qw..qz (VA -> base), va{i}_wx..wz (absolute VA rate in the VA frame);
  xd_m yd_m zd_m; qd_w..qd_z (desired attitude); u{i}_x u{i}_y u{i}_z (VA torques about the gimbal
  frame's axes, docs/model.md 2.8);
  F{i}d_x..z (desired thrust vectors, base frame); pos_err_m; psi; va_pair_psi_12 13 23;
  thrust{i}_n; spin{i}_rad_s.
"""


def log_header() -> list[str]:
    h = ["t_s", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz"]
    for i in range(1, 4):
        h += [f"va{i}_qw", f"va{i}_qx", f"va{i}_qy", f"va{i}_qz", f"va{i}_wx", f"va{i}_wy", f"va{i}_wz"]
    h += ["xd_m", "yd_m", "zd_m", "qd_w", "qd_x", "qd_y", "qd_z"]
    h += [f"u{i}_{a}" for i in range(1, 4) for a in "xyz"]
    h += [f"F{i}d_{a}" for i in range(1, 4) for a in "xyz"]
    h += ["pos_err_m", "psi"] + [f"va_pair_psi_{i + 1}{j + 1}" for i, j in PAIRS]
    h += [f"thrust{i}_n" for i in range(1, 4)] + [f"spin{i}_rad_s" for i in range(1, 4)]
    return h


def write_outputs(res: RunResult, out: Path, log_rate_hz: float = 100.0, figure: bool = True) -> None:
    """metrics.json, log.csv (decimated to log_rate_hz) and fig2.png into out/."""
    out.mkdir(parents=True, exist_ok=True)
    dt = float(res.t[1] - res.t[0]) if res.t.size > 1 else 1.0
    every = max(1, int(round((1.0 / log_rate_hz) / dt)))
    idx = np.arange(0, res.t.size, every)
    s = res.series
    cols = [res.t[idx, None], res.y[idx], res.refs[idx, REF.X], res.refs[idx, REF.Q], res.u[idx], res.aux[idx, 0:9],
            s["pos_err_m"][idx, None], s["psi"][idx, None]]
    cols += [s[f"va_pair_psi_{i + 1}{j + 1}"][idx, None] for i, j in PAIRS]
    cols += [s["thrust_n"][idx], s["spin_rad_s"][idx]]
    table = np.hstack(cols)
    tmp = out / "log.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(log_header())
        np.savetxt(fh, table, delimiter=",", fmt="%.10g")
    tmp.replace(out / "log.csv")
    metrics = dict(res.metrics)
    metrics["log"] = {"file": "log.csv", "rate_hz": 1.0 / (every * dt), "rows": int(idx.size)}
    tmpj = out / "metrics.json.tmp"
    tmpj.write_text(json.dumps(metrics, indent=2) + "\n")
    tmpj.replace(out / "metrics.json")
    if figure:
        try:
            from sitl.plots import plot_fig2
        except ImportError:  # matplotlib is the optional [plots] extra
            print("fig2.png not written: matplotlib is not installed (pip install 'tricopter-sitl[plots]')",
                  file=sys.stderr)
            return
        plot_fig2(res, out / "fig2.png")
