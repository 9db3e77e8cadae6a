"""The autopilot's whole node (flight manager, failsafes, fault detection, controllers, and on
sensors its estimator) and the plant with its faults (and its sensor models), in one process at
1 kHz, stepped alternately with no transport: the loop of the faults campaign and of the tests of
what only the flight manager shows.

Order per period, as across the processes: (on sensors: r_k = sensors(y(t_k)), the estimate from
r_k); u_k = autopilot(y(t_k) or the estimate); y(t_k+1) = plant(y(t_k), u_k). The node's clock is
the simulated one. Slower than sitl/closed_loop.py (the flight manager is Python): ~0.1-0.3 ms a
period.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray

from autopilot.core import Autopilot
from autopilot.node import AutopilotNode, KernelState, Outputs
from autopilot.params import ParamStore
from plant.battery import BATTERY_READING_S, battery_message
from plant.fleet import PlantSim
from plant.state import make_state
from tricopter_common import messages as msg
from tricopter_common.faults import Fault, profile_sensors
from tricopter_common.messages import Command, Kernels, Result
from tricopter_common.params import PlantConfig, VehicleParams, sitl_plant, sitl_vehicle
from tricopter_common.sensor_params import SensorProfile, SensorSuite

_LOG = logging.getLogger("managed_loop")


def load_kernels(suite: SensorSuite | None = None) -> None:
    """Every kernel the loop calls, loaded (or compiled) once per process."""
    from autopilot.kernels import ALL as AUTOPILOT
    from plant.kernels import PLANT, sensor_kernels
    from tricopter_common import jit

    jit.load(PLANT + AUTOPILOT)
    if suite is not None and suite.kind != SensorProfile.TRUTH:
        from autopilot.kernels import estimator_kernels

        jit.load(sensor_kernels(suite.has_gnss) + estimator_kernels(suite.has_gnss))


def _discard(_b: bytes) -> None:
    pass


class ManagedLoop:
    """One vehicle: ``node`` (its ``ap``, autopilot.core.Autopilot) flying ``sim`` (plant.fleet.PlantSim),
    on the truth, or on the sensors of ``suite`` through the estimator."""

    def __init__(self, plant_cfg: PlantConfig | None = None, model: VehicleParams | None = None,
                 params: ParamStore | None = None, rate_hz: float = 1000.0,
                 y0: NDArray[np.float64] | None = None, suite: SensorSuite | None = None) -> None:
        on_sensors = suite is not None and suite.kind != SensorProfile.TRUTH
        load_kernels(suite if on_sensors else None)
        cfg = plant_cfg or sitl_plant(wind=False)
        model = model or sitl_vehicle()
        z0 = cfg.contact.rest_height_m
        self.cfg, self.z0 = cfg, z0
        self.sim = PlantSim(cfg, make_state(x=(0.0, 0.0, z0)) if y0 is None else y0, rate_hz)
        self.ap = Autopilot(model, params or ParamStore(None), rate_hz, cfg.contact.rest_height_m,
                            cfg.contact.feet_b)
        kernels = KernelState(loaded=Kernels.HOLD | Kernels.FLIGHT)
        self.node = AutopilotNode(0, self.ap, Outputs(_discard, _discard, _discard, fault=self._to_plant),
                                  lambda: self.sim.t, _LOG, kernels=kernels)
        self._bat_every = max(1, round(BATTERY_READING_S * rate_hz))
        self.sensors = None
        if on_sensors:
            from autopilot.estimator import Estimator
            from plant.sensor_models import SensorModels

            self.sensors = SensorModels(suite, rate_hz, cfg.vehicle.g)
            tau = cfg.limits.gimbal_torque_max_nm if cfg.limits.enabled else math.inf
            self.node.estimator = Estimator(suite, rate_hz, model.g, model.J_p, torque_limit_nm=tau)
            self.ap.sensors = frozenset(int(s) for s in profile_sensors(suite))
        self.faults_began: list[tuple[float, Fault]] = []
        self._stopped = np.ones(1, dtype=bool)

    @property
    def t(self) -> float:
        return self.sim.t

    @property
    def y(self) -> NDArray[np.float64]:
        return self.sim.y

    def step(self, n: int = 1) -> None:
        fleet, node = self.sim.fleet, self.node
        for _ in range(n):
            k, t_ns = fleet.k, fleet.t_ns
            if self.sensors is None:
                u = node.on_state(fleet.t, k, t_ns, fleet.Y[0])
            else:
                r = self.sensors.read(fleet.Y[0], k)
                if fleet.faults[0].dropped:
                    fleet.faults[0].readings(r)
                u = node.on_readings(fleet.t, k, t_ns) if node.estimate(k, r) else None
            began = fleet.step(fleet.U, self._stopped) if u is None else fleet.step(u[None, :])
            node.after_state()
            if fleet.battery is not None and fleet.k % self._bat_every == 0:  # the BATTERY topic's reading
                node.on_battery(battery_message(fleet.battery, 0, fleet.k, fleet.t_ns, 0))
            for _, f in began:
                self.faults_began.append((fleet.t, f))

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

    def _to_plant(self, b: bytes) -> None:
        """The node's FAULT messages (failure injections, SIM_BAT_*), as the plant takes them."""
        h, rec = msg.decode(b, msg.Kind.FAULT)
        self.sim.fleet.inject(0, Fault(int(rec["kind"]), int(rec["instance"]), float(rec["value"]), max(int(h.t_ns), 0),
                                       float(rec["value2"])))

    def inject(self, fault: Fault) -> None:
        """A fault for the plant, at its t_ns (0: the next period): as the FAULT topic gives one."""
        self.sim.fleet.inject(0, fault)
