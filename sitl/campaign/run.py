"""One campaign run: its inputs to its table row, in the one-process closed loop (what a worker
executes, locally or on a Dask worker).

The JIT kernels are loaded once per worker process (:func:`ensure_loaded`, also a pool's
initializer and a Dask worker plugin), never once per run.

Every run flies the ideal pack (its figures stay bit for bit); with ``battery`` (``--battery``) its
row also has the flight's discharge through the SITL's pack afterwards, as ``tricopter-sim
paper-fig2 --battery`` reports it: discharge_of_run's keys as ``battery_*`` columns.
"""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np

from autopilot.config import gain_set
from autopilot.controller import TricopterController
from autopilot.trajectories import HoverPose
from plant.state import make_state
from sitl.campaign.spec import ERROR_NAMES, GAIN_NAMES, X_REF_M, Criteria, FaultInputs, RunInputs
from sitl.metrics import settle_time
from sitl.scenario import RunResult, run_closed_loop
from tricopter_common import so3
from tricopter_common.layout import STATE
from tricopter_common.params import BatteryParams, ModelErrors, PlantConfig, paper_plant, paper_vehicle

WALL_COLUMNS = ("wall_s", "worker", "worker_jit_loads")  # the columns that depend on the machine, not the seed
BATTERY_PREFIX = "battery_"  # a row's discharge columns (--battery): discharge_of_run's keys, prefixed
_jit_loads = 0


def ensure_loaded() -> float:
    """Load (or compile) the one-process loop's kernels in this process, once; seconds spent."""
    global _jit_loads
    if _jit_loads:
        return 0.0
    t0 = time.perf_counter()
    from autopilot.kernels import ALL as CONTROL
    from plant.kernels import PLANT
    from tricopter_common import jit

    jit.load(PLANT + CONTROL)
    _jit_loads += 1
    return time.perf_counter() - t0


def plant_of(inputs: RunInputs) -> PlantConfig:
    """Section V's plant (no contact, no limits) with the run's wind seed."""
    cfg = paper_plant(wind=True)
    return cfg.replace(wind=cfg.wind.replace(seed=inputs.wind_seed))


def controller_of(inputs: RunInputs) -> TricopterController:
    """The autopilot's model (the truth with the run's errors) and its gains."""
    model = paper_vehicle().with_errors(ModelErrors(**dict(zip(ERROR_NAMES, inputs.errors, strict=True))))
    g = gain_set(inputs.gains)
    scale = dict(zip(GAIN_NAMES, inputs.gain_scale, strict=True))
    gains = g.replace(k_x=g.k_x * scale["k_x"], k_v=g.k_v * scale["k_v"], gamma=g.gamma * scale["gamma"],
                      K_Q=tuple(v * scale["K_Q"] for v in g.K_Q),
                      K_omega=tuple(v * scale["K_omega"] for v in g.K_omega))
    return TricopterController(model, gains)


def initial_state(inputs: RunInputs) -> np.ndarray:
    return make_state(x=inputs.x0_m, R_wb=so3.quat_to_rot(np.asarray(inputs.q0)), omega_b=inputs.omega0_b)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def outcome(res: RunResult, crit: Criteria, diverged_at_s: float | None) -> dict[str, object]:
    """The metric columns of a run (Criteria's docstring says what recovered means)."""
    t, e_x, psi = res.t, res.series["pos_err_m"], res.series["psi"]
    far = np.nonzero(~(e_x <= crit.diverge_pos_m))[0]  # NaN counts as far
    if far.size and diverged_at_s is None:
        diverged_at_s = float(t[far[0]])
    diverged = diverged_at_s is not None
    complete = t[-1] >= crit.duration_s - 1e-9
    t_pos = settle_time(t, e_x, crit.pos_tol_m)
    t_att = settle_time(t, psi, crit.psi_tol)
    t_settle = max(t_pos, t_att) if not (math.isnan(t_pos) or math.isnan(t_att)) else math.nan
    late = t >= crit.settle_by_s
    recovered = bool(not diverged and complete and t_settle <= crit.settle_by_s)
    omega = np.linalg.norm(res.y[-1, STATE.W])
    return {
        "recovered": recovered,
        "diverged": diverged,
        "diverged_at_s": _nan(diverged_at_s),
        "t_pos_settle_s": t_pos,
        "t_att_settle_s": t_att,
        "t_settle_s": t_settle,
        "pos_err_peak_m": float(np.max(e_x)),
        "psi_peak": float(np.max(psi)),
        "pos_err_max_late_m": float(np.max(e_x[late])) if late.any() else math.nan,
        "psi_max_late": float(np.max(psi[late])) if late.any() else math.nan,
        "pos_err_final_m": float(e_x[-1]),
        "psi_final": float(psi[-1]),
        "omega_final_rad_s": float(omega),
        "thrust_peak_n": float(np.max(res.series["thrust_n"])),
        "spin_peak_abs_rad_s": float(np.max(np.abs(res.series["spin_rad_s"]))),
        "sim_time_s": float(t[-1]),
    }


def discharge_columns(cfg: PlantConfig, res: RunResult) -> dict[str, object]:
    """The flight's discharge through the SITL's pack (plant.battery.discharge_of_run on cfg with the
    pack enabled), as ``battery_*`` columns."""
    from plant.battery import discharge_of_run

    d = discharge_of_run(cfg.replace(battery=BatteryParams(enabled=True)), res.t, res.y, res.u)
    return {BATTERY_PREFIX + k: v for k, v in d.items()}


def _before_wall(row: dict[str, object], cols: dict[str, object]) -> dict[str, object]:
    """row with cols added before its wall-clock columns (the table's order: inputs, metrics, wall)."""
    wall = {k: row[k] for k in WALL_COLUMNS if k in row}
    return {k: v for k, v in row.items() if k not in wall} | cols | wall


def _fly_recovery(inputs: RunInputs, crit: Criteria, cfg: PlantConfig, jit_s: float
                  ) -> tuple[RunResult, dict[str, object]]:
    """A recovery or gains run on plant cfg, and its row."""
    t0 = time.perf_counter()
    res, timing = run_closed_loop(cfg, controller_of(inputs), HoverPose(x=X_REF_M), initial_state(inputs),
                                  crit.duration_s)
    row = inputs.columns()
    row.update(outcome(res, crit, timing["diverged_at_s"]))
    row.update(wall_s=time.perf_counter() - t0 + jit_s, worker=f"{socket.gethostname()}:{os.getpid()}",
               worker_jit_loads=_jit_loads)
    return res, row


def fly(inputs: RunInputs | FaultInputs, crit: Criteria, battery: bool = False
        ) -> tuple[RunResult, dict[str, object]]:
    """The run, with its full log, and its row (with ``battery``, also its discharge columns)."""
    jit_s = ensure_loaded()
    if isinstance(inputs, FaultInputs):
        from sitl.campaign.fault_run import fault_plant, fly_fault

        cfg = fault_plant()
        res, row = fly_fault(inputs, crit, cfg)
        row["worker_jit_loads"] = _jit_loads
    else:
        cfg = plant_of(inputs)
        res, row = _fly_recovery(inputs, crit, cfg, jit_s)
    if battery:  # after the flight, which the ideal pack flew: the same flight and metrics as without
        row = _before_wall(row, discharge_columns(cfg, res))
    return res, row


def run_row(inputs: RunInputs | FaultInputs, crit: Criteria, battery: bool = False) -> dict[str, object]:
    """A worker's task: the row only (the log stays in the worker)."""
    return fly(inputs, crit, battery)[1]
