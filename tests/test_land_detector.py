"""The land detector on estimates whose height is off or drifting (autopilot/modes/land_detector.py):
PX4's low-thrust ground contact, rest on idle rotors without altitude, a LAND during a landing that
does not restart it; the pure tests, then the loop of the whole autopilot core (sitl/managed_loop.py)
on an estimate made wrong on purpose, then every sensor failure's landing on the simulated sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.modes import land_detector as ld
from sitl.managed_loop import ManagedLoop
from tricopter_common import so3
from tricopter_common.faults import Fault, FaultKind, Sensor
from tricopter_common.layout import N_STATE, STATE
from tricopter_common.messages import Command, FlightMode, LandedState, Result
from tricopter_common.params import sitl_vehicle
from tricopter_common.sensor_params import SensorSuite

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
V = sitl_vehicle()
G = V.g


# --- the pure tests ------------------------------------------------------------------------------

def _y(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> np.ndarray:
    y = np.zeros(N_STATE)
    y[STATE.Q] = (1.0, 0.0, 0.0, 0.0)
    y[STATE.V] = v
    y[STATE.W] = w
    return y


@pytest.mark.parametrize(("share", "want"), [(0.0, True), (0.29, True), (-2.0, True), (0.31, False), (1.0, False),
                                            (math.nan, False)])  # NaN: not flying (rotors idle)
def test_low_thrust_is_below_a_third_of_the_weight(share, want):
    assert ld.low_thrust(share) is want


@pytest.mark.parametrize(("dz", "dt", "want"), [(0.0, 0.1, True), (-0.01, 0.1, True), (0.05, 0.1, True),
                                                (-0.05, 0.1, False), (0.0, 0.0, False)])
def test_the_descent_stopped_is_the_mean_over_the_window(dz, dt, want):
    """LND_SPEED 0.5 m/s: stopped below 0.15 m/s down on average (a bouncing base swings both ways)."""
    assert ld.descent_stopped(dz, dt, lnd_speed=0.5) is want


def test_still_needs_no_height_and_imu_rest_needs_no_estimate():
    assert ld.still(_y()) and not ld.still(_y(v=(0.3, 0.0, 0.0))) and not ld.still(_y(w=(0.0, 0.6, 0.0)))
    on_ground = np.array([0.0, 0.0, 0.0, 0.0, 0.0, G])
    assert ld.imu_at_rest(on_ground, G)
    tilted = np.array([0.01, 0.0, 0.0, 0.0, G * math.sin(0.3), G * math.cos(0.3)])  # resting on a slope
    assert ld.imu_at_rest(tilted, G)
    assert not ld.imu_at_rest(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3]), G)  # falling on idle rotors
    assert not ld.imu_at_rest(np.array([0.0, 0.0, 0.8, 0.0, 0.0, G]), G)  # turning


# --- the closed loop on a wrong estimate ---------------------------------------------------------

class WrongEstimate(ManagedLoop):
    """On the truth, but the autopilot sees it off by ``dz`` metres up and drifting at ``drift_v`` (m/s,
    world) from the moment ``wrong`` is set: the worst an estimate that lost its aiding does, in a
    form the test controls. The IMU it is given is the truth's (gyro, specific force), as the
    sensors would give it without noise."""

    def __init__(self) -> None:
        super().__init__()
        self.wrong = False
        self.dz = 0.0
        self.drift_v = np.zeros(3)
        self._offset = np.zeros(3)
        self._v_prev: np.ndarray | None = None
        self._imu = np.zeros(6)

    def step(self, n: int = 1) -> None:
        fleet, node = self.sim.fleet, self.node
        dt = self.sim.dt
        for _ in range(n):
            y = fleet.Y[0].copy()
            R_wb = so3.quat_to_rot(y[STATE.Q])
            a_w = np.zeros(3) if self._v_prev is None else (y[STATE.V] - self._v_prev) / dt
            self._v_prev = y[STATE.V].copy()
            self._imu[0:3] = y[STATE.W]
            self._imu[3:6] = R_wb.T @ (a_w + np.array([0.0, 0.0, G]))
            if self.wrong:
                self._offset += self.drift_v * dt
                y[STATE.X] += self._offset + np.array([0.0, 0.0, self.dz])
                y[STATE.V] += self.drift_v
            self.ap.imu_b = self._imu
            u = node.on_state(fleet.t, fleet.k, fleet.t_ns, y)
            fleet.step(u[None, :])
            node.after_state()


def _hovering(L: ManagedLoop) -> None:
    L.ap.sensors = frozenset({int(Sensor.VISION)})
    L.step(10)
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED and L.cmd(Command.TAKEOFF, 2.0)[0] == Result.ACCEPTED
    assert L.run_until(lambda: L.ap.fm.landed == LandedState.IN_AIR and L.ap.fm.mode == FlightMode.HOLD, 20.0)
    L.run_until(lambda: False, 1.0)


def _lands_and_disarms(L: ManagedLoop, t_max_s: float = 30.0) -> float:
    """LAND; the simulated seconds to the disarm, with the vehicle on the ground then and never pushed
    into it harder than its weight (a vectoring rotor can push down)."""
    fm = L.ap.fm
    assert L.cmd(Command.LAND)[0] == Result.ACCEPTED
    t0, pushing_s = L.t, 0.0
    for _ in range(int(t_max_s / 0.001)):
        if not fm.armed:
            break
        L.step(1)
        if fm.thrust_share < 0.0:
            pushing_s += L.sim.dt
    assert not fm.armed, (fm.events[-5:], L.y[STATE.X])
    assert abs(L.y[STATE.X][2] - L.z0) < 0.02 and float(np.linalg.norm(L.y[STATE.V])) < 0.05
    # pushing down at the contact for less than LND_LOW_T_S and a margin (for ever, at 6.8 g, before)
    assert pushing_s < ld.LND_LOW_T_S + 0.2, pushing_s
    return L.t - t0


@pytest.mark.parametrize("dz", [0.4, -0.4])
def test_a_landing_on_an_estimate_off_in_height_ends_disarmed_on_the_ground(dz):
    """0.4 m high: the ground stops the vehicle while the estimate says it is 0.4 m up; before, the
    reference went on down and the rotors pushed the vehicle into the ground at 6.8 times its weight
    for ever. 0.4 m low: the descent goes on until the ground stops it."""
    L = WrongEstimate()
    _hovering(L)
    L.wrong, L.dz = True, dz
    L.run_until(lambda: False, 3.0)  # the hover settles on the wrong height first
    t = _lands_and_disarms(L)
    texts = [e for e, _ in L.ap.fm.events]
    assert "ground contact: rotors to idle" in texts and "landed: disarmed" in texts
    assert t < 2.15 / 0.5 + 2.0 + 2.0  # the descent at LND_SPEED from 2.15 m, the contact, LND_DET_T and a margin


def test_a_landing_on_an_estimate_drifting_at_its_worst_ends_disarmed():
    """Off 0.4 m up and drifting at 1 m/s across and 0.3 m/s up: neither the height nor the estimated
    velocity says the vehicle rests; the thrust it commands and the IMU do."""
    L = WrongEstimate()
    _hovering(L)
    L.wrong, L.dz = True, 0.4
    L.run_until(lambda: False, 3.0)
    L.drift_v = np.array([1.0, 0.0, 0.3])
    _lands_and_disarms(L, t_max_s=60.0)


def test_land_again_during_a_landing_does_not_restart_it():
    L = WrongEstimate()
    _hovering(L)
    fm = L.ap.fm
    assert L.cmd(Command.LAND)[0] == Result.ACCEPTED
    assert L.run_until(lambda: fm.contact_t is not None, 20.0)
    n = sum(1 for e, _ in fm.events if e == "landing")
    assert L.cmd(Command.LAND)[0] == Result.ACCEPTED  # as PX4's same mode again: accepted, nothing new
    assert L.run_until(lambda: not fm.armed, 10.0)
    assert sum(1 for e, _ in fm.events if e == "landing") == n


# --- every sensor failure's landing on the simulated sensors -------------------------------------

@pytest.mark.scenario
@pytest.mark.parametrize(("profile", "sensor", "seed"), [
    ("outdoor", Sensor.GNSS, 1), ("outdoor", Sensor.GNSS, 2), ("outdoor", Sensor.GNSS, 3),
    ("outdoor", Sensor.BARO, 1), ("outdoor", Sensor.MAG, 1), ("indoor", Sensor.VISION, 1),
])
def test_every_sensor_failures_landing_ends_disarmed_on_the_ground(profile, sensor, seed):
    """The sensor drops out in a hover; the estimator failsafe lands (or, where the estimate stays aided,
    the pilot does). Before, GNSS seeds 2 and 3 never disarmed: the estimate ran away on the ground (one
    at 33 m/s) or stayed above it, and seed 2's plant diverged chasing it."""
    L = ManagedLoop(suite=SensorSuite(profile=profile, seed=seed))
    fm = L.ap.fm
    L.run_until(lambda: False, 3.0)
    assert L.cmd(Command.ARM)[0] == Result.ACCEPTED and L.cmd(Command.TAKEOFF, 3.0)[0] == Result.ACCEPTED
    assert L.run_until(lambda: fm.landed == LandedState.IN_AIR and fm.mode == FlightMode.HOLD, 30.0)
    L.run_until(lambda: False, 2.0)
    L.inject(Fault(FaultKind.SENSOR_DROPOUT, int(sensor)))
    L.run_until(lambda: fm.mode == FlightMode.LAND, 5.0)
    if fm.mode != FlightMode.LAND:  # still aided (the barometer or magnetometer lost outdoors): the pilot lands
        assert L.cmd(Command.LAND)[0] == Result.ACCEPTED
    assert L.run_until(lambda: not fm.armed, 90.0), (fm.events[-6:], L.y[STATE.X])
    assert np.all(np.isfinite(L.y))
    assert abs(L.y[STATE.X][2] - L.z0) < 0.05 and float(np.linalg.norm(L.y[STATE.V])) < 0.05
