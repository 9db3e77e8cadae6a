"""The gyro calibration (autopilot/calibration.py): the pure core, the bridge's mapping of
MAV_CMD_PREFLIGHT_CALIBRATION, and, in one process on the indoor sensors, the bias it finds
against the IMU model's and the estimator that starts with it. MAVSDK's calibration plugin is in
tests/test_mavsdk.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from autopilot.calibration import GYRO_AVERAGE_S, GYRO_DEVICE_ID, GYRO_OFFSETS, Calibrator, gyro_offsets
from autopilot.params import ParamStore
from gcs_bridge import commands
from tricopter_common.messages import CalKind, Command, Result
from tricopter_common.params import HomePosition
from tricopter_common.sensor_params import ImuParams, SensorSuite

G = 9.81
DT = 0.001
A = mavlink


class Rig:
    def __init__(self) -> None:
        self.params = ParamStore(None)
        self.texts: list[str] = []
        self.cal = Calibrator(self.params, lambda text, sev: self.texts.append(text), G)
        self.t = 0.0

    def feed(self, n: int, bias=(0.01, -0.02, 0.005), noise=1e-3, seed=0, rate=(0.0, 0.0, 0.0)) -> None:
        rng = np.random.default_rng(seed)
        for _ in range(n):
            self.t += DT
            imu = np.concatenate([np.array(bias) + np.array(rate) + rng.normal(0, noise, 3), [0.0, 0.0, G]])
            self.cal.sample(self.t, imu)


def test_at_rest_the_mean_rate_is_the_bias_with_pxs_texts_and_the_results_are_parameters():
    r = Rig()
    assert r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)[0] == Result.ACCEPTED
    r.feed(int(GYRO_AVERAGE_S / DT) + 5)
    assert not r.cal.busy
    assert r.texts[0] == "[cal] calibration started: 2 gyro" and r.texts[-1] == "[cal] calibration done: gyro"
    assert r.texts[1:-1] == [f"[cal] progress <{p}>" for p in range(0, 101, 10)]
    se = 1e-3 / math.sqrt(GYRO_AVERAGE_S / DT)  # the mean's standard error
    assert gyro_offsets(r.params) == pytest.approx([0.01, -0.02, 0.005], abs=4 * se)
    assert r.params["CAL_GYRO0_ID"] == GYRO_DEVICE_ID


def test_a_vehicle_that_moves_fails_and_keeps_its_old_values():
    for how in ({"rate": (0.0, 0.2, 0.0)}, {"noise": 0.05}):
        r = Rig()
        r.params.set("CAL_GYRO0_XOFF", 0.003)
        r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)
        r.feed(100)  # still first: the running mean
        r.feed(100, **how)
        assert r.texts[-1] == "[cal] calibration failed: motion, keep the vehicle still" and not r.cal.busy
        assert r.params["CAL_GYRO0_XOFF"] == 0.003 and r.params["CAL_GYRO0_ID"] == 0
    r = Rig()
    r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)
    r.cal.sample(0.001, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5 * G]))  # falling: the specific force is not g
    assert r.texts[-1].startswith("[cal] calibration failed: motion")
    r = Rig()
    r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)
    r.feed(100)
    r.cal.sample(r.t + DT, np.array([0.01, -0.02, 0.005, 2.0, 0.0, G]))  # pushed sideways, not turned
    assert r.texts[-1].startswith("[cal] calibration failed: motion")


def test_refusals_cancel_and_arming():
    r = Rig()
    assert r.cal.start(CalKind.GYRO, 0.0, armed=True, has_imu=True) == (Result.TEMPORARILY_REJECTED,
                                                                         "calibration refused: armed")
    assert r.cal.start(CalKind.GYRO, 0.0, armed=False, has_imu=False)[0] == Result.DENIED
    assert r.cal.start(CalKind.CANCEL, 0.0, armed=False, has_imu=True)[0] == Result.ACCEPTED  # nothing to cancel
    assert r.texts == []
    assert r.cal.start(CalKind.GYRO, 0.0, armed=False, has_imu=True)[0] == Result.ACCEPTED
    assert r.cal.start(CalKind.GYRO, 0.0, armed=False, has_imu=True)[0] == Result.TEMPORARILY_REJECTED  # busy
    r.feed(10)
    assert r.cal.start(CalKind.CANCEL, r.t, armed=False, has_imu=True)[0] == Result.ACCEPTED
    assert r.texts[-1] == "[cal] calibration cancelled" and not r.cal.busy and r.params["CAL_GYRO0_ID"] == 0
    r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)
    r.cal.armed()  # a forced arm during it
    assert r.texts[-1] == "[cal] calibration failed: armed" and not r.cal.busy
    r.cal.start(CalKind.GYRO, r.t, armed=False, has_imu=True)
    r.cal.sample(r.t, None)
    assert r.texts[-1] == "[cal] calibration failed: no IMU sample"


def test_the_bridge_maps_preflight_calibration_as_px4_commander():
    ctx = commands.Context(HomePosition())
    out = commands.handle(ctx, A.MAV_CMD_PREFLIGHT_CALIBRATION, (1.0, 0, 0, 0, 0, 0, 0))
    assert out == commands.Forward(Command.CALIBRATE, (float(CalKind.GYRO),))
    nan = math.nan
    out = commands.handle(ctx, A.MAV_CMD_PREFLIGHT_CALIBRATION, (1.0, 0, 0, 0, 0, nan, nan))  # MAVSDK's, unset: NaN
    assert out == commands.Forward(Command.CALIBRATE, (float(CalKind.GYRO),))
    out = commands.handle(ctx, A.MAV_CMD_PREFLIGHT_CALIBRATION, (0.0,) * 7)  # MAVSDK's cancel
    assert out == commands.Forward(Command.CALIBRATE, (float(CalKind.CANCEL),))
    for p, why in (((0, 1, 0, 0, 0, 0, 0), "magnetometer"), ((0, 0, 0, 0, 1, 0, 0), "accel"),
                   ((0, 0, 0, 0, 2, 0, 0), "level"), ((0, 0, 1, 0, 0, 0, 0), "ground pressure"),
                   ((0, 0, 0, 0, 0, 0, 1), "ESC"), ((1, 1, 0, 0, 0, 0, 0), "magnetometer")):
        out = commands.handle(ctx, A.MAV_CMD_PREFLIGHT_CALIBRATION, tuple(map(float, p)))
        assert isinstance(out, commands.Ack) and out.result == A.MAV_RESULT_UNSUPPORTED and why in out.text, (p, out)


@pytest.mark.parametrize("seed", [3, 4])
def test_in_the_loop_the_bias_found_is_the_models_and_the_estimator_starts_with_it(seed):
    """Indoor sensors, on the ground: the bias found is within 3 standard errors of the IMU model's
    (its mean over the averaging time; the standard error from the noise density); and a vehicle
    started again with it (its parameters) has its rate estimate at rest within those errors at once,
    where without it the estimate is the turn-on bias until the filter has learnt it."""
    from sitl.managed_loop import ManagedLoop

    imu = ImuParams()
    L = ManagedLoop(suite=SensorSuite(profile="indoor", seed=seed))
    assert L.run_until(lambda: L.node.estimator is not None and L.node._y_hat is not None, 5.0)
    L.step(1000)  # settled on its feet (it starts just above them), as a user asks once connected
    assert L.cmd(Command.CALIBRATE, float(CalKind.GYRO))[0] == Result.ACCEPTED
    biases = []
    for _ in range(int((GYRO_AVERAGE_S + 0.5) / 0.001)):  # bounded: the averaging time and a margin
        L.step()
        biases.append(L.sensors.gyro_bias)
        if not L.ap.cal.busy:
            break
    assert not L.ap.cal.busy and L.ap.params["CAL_GYRO0_ID"] == GYRO_DEVICE_ID, L.ap.fm.events[-3:]
    found = gyro_offsets(L.ap.params)
    model = np.mean(biases, axis=0)
    se = imu.gyro_noise_density / math.sqrt(GYRO_AVERAGE_S)
    assert np.all(np.abs(found - model) < 3 * se), ((found - model) / se, se)
    assert np.max(np.abs(model)) > 30 * se  # a turn-on bias, well above what the test resolves
    def mean_rate(M, n: int = 100) -> np.ndarray:
        """The rate estimate's mean over n periods (one sample's noise is 1.5e-3 rad/s)."""
        w = np.zeros(3)
        for _ in range(n):
            M.step()
            w += M.node._y_hat[STATE.W]
        return w / n

    # the estimator takes the offsets in its stride: its bias (and its history's, which a delayed vision
    # sample propagates again) moves by as much, so the vision gate goes on accepting and the pose holds
    from tricopter_common.layout import STATE

    est = L.node.estimator
    rejected = est.rejected
    L.step(3000)
    assert est.rejected - rejected <= 3, (est.rejected - rejected, est.cnt)
    assert np.linalg.norm(L.node._y_hat[STATE.X] - L.y[STATE.X]) < 0.005
    sample_sigma = imu.gyro_noise_density / math.sqrt(0.001)  # one 1 kHz sample's
    assert np.max(np.abs(mean_rate(L))) < 5 * sample_sigma / 10  # 100 samples' mean, at rest

    def rate_error_at_start(params: dict[str, float]) -> float:
        M = ManagedLoop(suite=SensorSuite(profile="indoor", seed=seed))  # the same IMU, powered up again
        for name, v in params.items():
            M.ap.params.set(name, v)
        assert M.run_until(lambda: M.node._y_hat is not None, 5.0)
        return float(np.max(np.abs(mean_rate(M))))

    cal = {n: L.ap.params[n] for n in (*GYRO_OFFSETS, "CAL_GYRO0_ID")}
    with_cal, without = rate_error_at_start(cal), rate_error_at_start({})
    assert with_cal < 0.2 * without and without > 0.5 * np.max(np.abs(model)), (with_cal, without)
