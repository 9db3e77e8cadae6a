"""The autopilot's whole core (flight manager, failsafes, fault detection, controllers) and the
plant with its faults, in one process at 1 kHz, stepped alternately with no transport: the loop
of the faults campaign and of the tests of what only the flight manager shows.

Order per period, as across the processes: u_k = autopilot(y(t_k)); y(t_k+1) = plant(y(t_k), u_k).
Slower than sitl/closed_loop.py (the flight manager is Python): ~0.1 ms a period.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from autopilot.core import Autopilot
from autopilot.params import ParamStore
from plant.fleet import PlantSim
from plant.state import make_state
from tricopter_common.faults import Fault
from tricopter_common.messages import Command, Result
from tricopter_common.params import PlantConfig, VehicleParams, sitl_plant, sitl_vehicle


def load_kernels() -> None:
    """Every kernel the loop calls, loaded (or compiled) once per process."""
    from autopilot.kernels import ALL as AUTOPILOT
    from plant.kernels import PLANT
    from tricopter_common import jit

    jit.load(PLANT + AUTOPILOT)


class ManagedLoop:
    """One vehicle: ``ap`` (autopilot.core.Autopilot) flying ``sim`` (plant.fleet.PlantSim)."""

    def __init__(self, plant_cfg: PlantConfig | None = None, model: VehicleParams | None = None,
                 params: ParamStore | None = None, rate_hz: float = 1000.0,
                 y0: NDArray[np.float64] | None = None) -> None:
        load_kernels()
        cfg = plant_cfg or sitl_plant(wind=False)
        z0 = cfg.contact.rest_height_m
        self.cfg, self.z0 = cfg, z0
        self.sim = PlantSim(cfg, make_state(x=(0.0, 0.0, z0)) if y0 is None else y0, rate_hz)
        self.ap = Autopilot(model or sitl_vehicle(), params or ParamStore(None), rate_hz, cfg.contact.rest_height_m)
        self.faults_began: list[tuple[float, Fault]] = []

    @property
    def t(self) -> float:
        return self.sim.t

    @property
    def y(self) -> NDArray[np.float64]:
        return self.sim.y

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            u = self.ap.on_state(self.sim.t, self.sim.y.copy())
            began = self.sim.fleet.step(u[None, :])
            for _, f in began:
                self.faults_began.append((self.sim.t, f))

    def run_until(self, pred, t_max_s: float, every: int = 10) -> bool:
        """Step until pred() is true (True) or t_max_s more of simulated time (False); bounded."""
        for _ in range(int(math.ceil(t_max_s / (every * self.sim.dt)))):
            if pred():
                return True
            self.step(every)
        return bool(pred())

    def cmd(self, c: Command, *p: float) -> tuple[Result, str]:
        params = tuple(float(v) for v in p) + (math.nan,) * (7 - len(p))
        r, text, _ = self.ap.command(int(c), params, "")
        return r, text

    def inject(self, fault: Fault) -> None:
        """A fault for the plant, at its t_ns (0: the next period): as the FAULT topic gives one."""
        self.sim.fleet.inject(0, fault)
