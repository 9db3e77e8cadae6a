"""One run of the faults campaign: the whole autopilot node and the plant with its faults, on the
indoor sensors (sitl/managed_loop.py); the inputs to the row.

The outcome, at the end of the run (Criteria.duration_s after the fault):
- ``landed``: disarmed, on the ground, upright (tilt below 30 deg);
- ``holding``: still armed and in the air, within 1 m of where the fault struck and slower than
  0.5 m/s (a fault the vehicle flies on with);
- ``tipped``: disarmed on the ground, tilted 30 deg or more;
- ``flyaway``: armed, but away from where it was, or still moving;
- ``diverged``: the state stopped being finite.
Survived: landed or holding.
"""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np

from autopilot.config import gain_set
from autopilot.failsafe import Failsafe
from autopilot.params import ParamStore
from sitl.campaign.spec import Criteria, FaultCase, FaultInputs
from sitl.managed_loop import ManagedLoop
from sitl.metrics import series
from sitl.scenario import RunResult
from tricopter_common import gimbal, so3
from tricopter_common.faults import Fault, FaultKind, Sensor
from tricopter_common.layout import N_STATE, REF, STATE, va_q
from tricopter_common.messages import Command, FlightMode, LandedState
from tricopter_common.params import PlantConfig, sitl_plant
from tricopter_common.sensor_params import SensorSuite

TAKEOFF_M = 2.0
TAKEOFF_MAX_S = 20.0
OUTCOMES = ("landed", "holding", "tipped", "flyaway", "diverged")
SURVIVED = frozenset({"landed", "holding"})


def _params(inputs: FaultInputs) -> ParamStore:
    p = ParamStore(None)
    g = gain_set(inputs.gains)
    p.set("POS_KV", g.k_v)
    p.set("POS_KX", g.k_x)
    return p


def _fault(inputs: FaultInputs, y: np.ndarray) -> Fault:
    i = inputs.instance
    if inputs.case == FaultCase.VA_JAM:
        th1, th2, _ = gimbal.joint_angles(so3.quat_to_rot(y[va_q(i)]))
        return Fault(FaultKind.VA_JAM, i, th1 + inputs.jam_offset_rad[0], value2=th2 + inputs.jam_offset_rad[1])
    if inputs.case == FaultCase.ROTOR_LOSS:
        return Fault(FaultKind.ROTOR_THRUST, i, 1.0 - inputs.value)
    if inputs.case == FaultCase.GIMBAL_RATE_LIMIT:
        return Fault(FaultKind.GIMBAL_RATE_LIMIT, i, inputs.value)
    return Fault(FaultKind.SENSOR_DROPOUT, int(Sensor.VISION))


def _tilt_deg(y: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(so3.quat_to_rot(y[STATE.Q])[2, 2])))))


def fault_plant() -> PlantConfig:
    """The faults campaign's plant: the SITL preset in calm air (ManagedLoop's default), an ideal pack."""
    return sitl_plant(wind=False)


def fly_fault(inputs: FaultInputs, crit: Criteria,
              cfg: PlantConfig | None = None) -> tuple[RunResult, dict[str, object]]:
    """The run on plant cfg (default :func:`fault_plant`), logged every period, and its row."""
    t_wall = time.perf_counter()
    L = ManagedLoop(plant_cfg=cfg or fault_plant(), params=_params(inputs),
                    suite=SensorSuite(profile="indoor", seed=inputs.sensor_seed))
    fm, ap = L.ap.fm, L.ap
    rows_t, rows_y, rows_u = [], [], []

    def step(n: int) -> None:
        for _ in range(n):
            L.step(1)
            rows_t.append(L.t)
            rows_y.append(L.y.copy())
            rows_u.append(L.sim.u_applied.copy())

    step(10)
    L.cmd(Command.ARM)
    L.cmd(Command.TAKEOFF, TAKEOFF_M)
    airborne = False
    for _ in range(int(TAKEOFF_MAX_S * 100)):
        if fm.landed == LandedState.IN_AIR and fm.mode == FlightMode.HOLD:
            airborne = True
            break
        step(10)
    row = inputs.columns()
    if airborne:
        step(int(round(inputs.after_s * 1000)))
    t_fault = L.t
    x_fault = L.y[STATE.X].copy()
    L.inject(_fault(inputs, L.y))
    t_detect = math.nan
    diverged = False
    latched = failsafes = 0  # what was detected and fired (the detector forgets at the disarm)
    n_end = int(round(crit.duration_s * 1000))
    for k in range(n_end // 10):
        step(10)
        if math.isnan(t_detect) and ap.failsafes.active & (Failsafe.ACTUATOR | Failsafe.ESTIMATOR):
            t_detect = L.t - t_fault
        latched |= int(ap.fd.latched)
        failsafes |= int(ap.failsafes.active)
        if not np.all(np.isfinite(L.y)):
            diverged = True
            break
        if not fm.armed and k * 10 > 1000:  # disarmed after the fault: landed (or tipped)
            break
    y = L.y
    on_ground = bool(np.all(np.isfinite(y))) and y[STATE.X][2] - L.z0 < 0.1
    if diverged:
        outcome = "diverged"
    elif not fm.armed:
        outcome = "landed" if on_ground and _tilt_deg(y) < 30.0 else "tipped"
    elif np.linalg.norm(y[STATE.X] - x_fault) < 1.0 and np.linalg.norm(y[STATE.V]) < 0.5 and not on_ground:
        outcome = "holding"
    else:
        outcome = "flyaway"
    row.update({
        "airborne": airborne, "t_fault_s": t_fault, "detected": bool(not math.isnan(t_detect)),
        "t_detect_s": t_detect, "act_faults": latched, "failsafes": failsafes,
        "mode_end": fm.mode.name, "armed_end": bool(fm.armed), "outcome": outcome, "survived": outcome in SURVIVED,
        "drift_m": float(np.linalg.norm(y[STATE.X] - x_fault)) if not diverged else math.nan,
        "tilt_end_deg": _tilt_deg(y) if not diverged else math.nan, "t_end_s": L.t,
        # the recovery campaign's columns that the engine and the report share
        "recovered": outcome in SURVIVED, "diverged": diverged, "error": "",
    })
    t = np.array(rows_t)
    Y = np.array(rows_y).reshape(-1, N_STATE)
    refs = np.zeros((t.size, 19))
    refs[:, REF.X] = x_fault
    refs[:, REF.Q] = (1.0, 0.0, 0.0, 0.0)
    res = RunResult(t=t, y=Y, u=np.array(rows_u).reshape(-1, 9), aux=np.zeros((t.size, 23)), refs=refs,
                    series=series(t, Y, refs, L.cfg.vehicle.b_F))
    row.update(wall_s=time.perf_counter() - t_wall, worker=f"{socket.gethostname()}:{os.getpid()}")
    return res, row
