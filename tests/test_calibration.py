"""The gyro and level-horizon calibrations (autopilot/calibration.py): the pure core, the bridge's
mapping of MAV_CMD_PREFLIGHT_CALIBRATION, and, in one process on the indoor sensors, the bias and
the board misalignment they find against the IMU model's, and the estimator that takes them. The
IMU model's misalignment is here too. MAVSDK's calibration plugin is in tests/test_mavsdk.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from autopilot.calibration import (
    BOARD_OFFSETS,
    GYRO_AVERAGE_S,
    GYRO_DEVICE_ID,
    GYRO_OFFSETS,
    LEVEL_AVERAGE_S,
    Calibrator,
    board_rotation,
    gyro_offsets,
    level_angles,
    level_standard_error_rad,
)
from autopilot.params import ParamStore
from gcs_bridge import commands
from tricopter_common.messages import CalKind, Command, Result
from tricopter_common.params import HomePosition
from tricopter_common.sensor_params import SITL_BOARD_MISALIGNMENT_DEG, ImuParams, SensorSuite, sitl_suite
from tricopter_common.sensor_params import board_rotation as board_rotation_of

G = 9.81
DT = 0.001
A = mavlink


class Rig:
    def __init__(self) -> None:
        self.params = ParamStore(None)
        self.texts: list[str] = []
        self.cal = Calibrator(self.params, lambda text, _sev: self.texts.append(text), G)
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
    out = commands.handle(ctx, A.MAV_CMD_PREFLIGHT_CALIBRATION, (0, 0, 0, 0, 2.0, nan, nan))  # QGC's level horizon
    assert out == commands.Forward(Command.CALIBRATE, (float(CalKind.LEVEL),))
    for p, why in (((0, 1, 0, 0, 0, 0, 0), "magnetometer"), ((0, 0, 0, 0, 1, 0, 0), "accel"),
                   ((0, 0, 0, 0, 4, 0, 0), "accel"), ((1, 0, 0, 0, 2, 0, 0), "accel"),
                   ((0, 0, 1, 0, 0, 0, 0), "ground pressure"),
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


# --- the level horizon ---------------------------------------------------------------------------


def _board_f(roll_deg: float, pitch_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """The specific force a board rotated so from a level body reads at rest (its axes, FLU)."""
    R = np.array(board_rotation_of(roll_deg, pitch_deg, yaw_deg))
    return R.T @ np.array([0.0, 0.0, G])


class LevelRig(Rig):
    def feed_f(self, n: int, f, noise: float = 0.02, seed: int = 0, tilt_rate: float = 0.0) -> None:
        """n samples of specific force f (board axes) with white noise, still; or turning about x at
        tilt_rate [rad/s] (the gyro says so), f turning with it; none once the calibration has ended."""
        rng = np.random.default_rng(seed)
        f = np.asarray(f, dtype=float)
        for _ in range(n):
            if not self.cal.busy:
                break
            self.t += DT
            if tilt_rate:
                c, s_ = math.cos(tilt_rate * DT), math.sin(tilt_rate * DT)
                f = np.array([f[0], c * f[1] + s_ * f[2], -s_ * f[1] + c * f[2]])  # R_x(-a) f: the body turned by +a
            w = np.array([0.01 + tilt_rate, -0.02, 0.005]) + rng.normal(0, 1e-3, 3)
            self.cal.sample(self.t, np.concatenate([w, f + rng.normal(0, noise, 3)]))


def test_the_board_rotation_is_pxs_euler_angles_in_flu_and_the_level_angles_invert_it():
    """SENS_BOARD_X/Y/Z_OFF as PX4's Dcmf(Eulerf(roll, pitch, yaw)) (FRD), in FLU: roll right wing down,
    pitch nose up; the tilt of gravity in the board's axes gives roll and pitch back, whatever the yaw."""
    from tricopter_common import so3

    r, p, y = 3.0, -2.0, 25.0
    R = np.array(board_rotation_of(r, p, y))
    T = np.diag([1.0, -1.0, -1.0])
    frd = so3.rot_z(math.radians(y)) @ so3.rot_y(math.radians(p)) @ so3.rot_x(math.radians(r))
    np.testing.assert_allclose(R, T @ frd @ T, atol=1e-15)
    assert np.degrees(level_angles(_board_f(r, p, y))) == pytest.approx([r, p], abs=1e-12)
    nose_up = np.array(board_rotation_of(0.0, 10.0)) @ [1.0, 0.0, 0.0]
    assert nose_up[2] > 0.17  # the board's x axis, pitched up, points up in the body's FLU
    params = ParamStore(None)
    assert np.array_equal(board_rotation(params), np.eye(3))
    for n, v in zip(BOARD_OFFSETS, (r, p, y), strict=True):
        params.set(n, v)
    np.testing.assert_allclose(board_rotation(params), R, atol=1e-15)


def test_a_still_imu_on_a_misaligned_board_reads_gravity_in_the_boards_axes():
    """The IMU model: its samples are the body's rotated into the board's axes, then biased and scaled
    per board axis. The default is an ideal mount (the paper's); the SITL's profiles are misaligned."""
    from plant.sensor_models import N_NOISE, SensorModels
    from plant.state import make_state
    from tricopter_common import so3
    from tricopter_common.layout import READING

    ideal = ImuParams(gyro_turn_on_bias=0.0, accel_turn_on_bias=0.0, gyro_scale_error=0.0, accel_scale_error=0.0,
                      bits=32)
    imu = ideal.replace(board_roll_deg=0.8, board_pitch_deg=-0.5)
    s, s0 = (SensorModels(SensorSuite(imu=i), 1000.0, G) for i in (imu, ideal))
    R_wb = so3.rot_x(0.3)
    w = 2.0
    for k in range(3):  # rolling at w about the body's x: the board reads the rate in its own axes
        y = make_state(R_wb=R_wb @ so3.rot_x(w * k * 1e-3), omega_b=(w, 0.0, 0.0))
        rd, rd0 = (m.read(y, k, np.zeros(N_NOISE)).copy() for m in (s, s0))
    Rb = np.array(imu.board_rotation)
    np.testing.assert_allclose(rd0[READING.GYRO], [w, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rd[READING.GYRO], Rb.T @ rd0[READING.GYRO], atol=1e-7)  # (32-bit quantized)
    np.testing.assert_allclose(rd[READING.ACCEL], Rb.T @ rd0[READING.ACCEL], atol=2e-7)
    assert abs(rd[READING.ACCEL][0] - rd0[READING.ACCEL][0]) > 0.05  # gravity on the board's x: it shows
    assert ImuParams().board_rotation == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert sitl_suite("truth").imu.board_roll_deg == sitl_suite("truth").imu.board_pitch_deg == 0.0
    for profile in ("indoor", "outdoor"):
        im = sitl_suite(profile, seed=7).imu
        assert (im.board_roll_deg, im.board_pitch_deg) == SITL_BOARD_MISALIGNMENT_DEG
    with pytest.raises(Exception, match="board_roll_deg"):
        ImuParams(board_roll_deg=30.0)


def test_level_at_rest_the_tilt_of_gravity_is_the_board_offsets_with_pxs_texts():
    """The mean specific force's roll and pitch in the board's axes are SENS_BOARD_X/Y_OFF: absolute
    (the raw samples; PX4 composes its corrected attitude with the offsets in force: the same sum),
    the yaw offset kept."""
    r = LevelRig()
    r.params.set("SENS_BOARD_X_OFF", 0.3)  # an earlier calibration's, and a yaw set by hand
    r.params.set("SENS_BOARD_Z_OFF", 20.0)
    assert r.cal.start(CalKind.LEVEL, r.t, armed=False, has_imu=True) == (Result.ACCEPTED, "level calibration started")
    r.feed_f(int(LEVEL_AVERAGE_S / DT) + 5, _board_f(1.5, -0.7))
    assert not r.cal.busy
    assert r.texts[0] == "[cal] calibration started: 2 level" and r.texts[-1] == "[cal] calibration done: level"
    assert r.texts[1:-1] == [f"[cal] progress <{p}>" for p in range(0, 101, 10)]
    se = math.degrees(0.02 / math.sqrt(LEVEL_AVERAGE_S / DT) / G)  # the noise's, over the samples
    assert (r.params["SENS_BOARD_X_OFF"], r.params["SENS_BOARD_Y_OFF"]) == pytest.approx((1.5, -0.7), abs=4 * se)
    assert r.params["SENS_BOARD_Z_OFF"] == 20.0
    assert gyro_offsets(r.params).tolist() == [0.0, 0.0, 0.0]  # the gyro's are not touched


def test_level_refused_beyond_10_deg_moving_or_armed_keeps_the_old_values():
    def rig() -> LevelRig:
        r = LevelRig()
        r.params.set("SENS_BOARD_X_OFF", 0.3)
        r.params.set("SENS_BOARD_Y_OFF", -0.2)
        assert r.cal.start(CalKind.LEVEL, r.t, armed=False, has_imu=True)[0] == Result.ACCEPTED
        return r

    def kept(r: LevelRig) -> bool:
        return not r.cal.busy and (r.params["SENS_BOARD_X_OFF"], r.params["SENS_BOARD_Y_OFF"]) == (0.3, -0.2)

    n = int(LEVEL_AVERAGE_S / DT) + 5
    for f, why in ((_board_f(12.0, 0.0), "excess roll angle"), (_board_f(0.0, -11.0), "excess pitch angle")):
        r = rig()
        r.feed_f(n, f)
        assert r.texts[-1] == f"[cal] calibration failed: {why}" and kept(r), r.texts[-2:]
    # a slow tilt, 0.6 deg/s: each sample within the rate test's 0.02 rad/s, the blocks' tilts spread
    r = rig()
    r.feed_f(n, _board_f(0.0, 0.0), tilt_rate=math.radians(0.6))
    assert r.texts[-1] == "[cal] calibration failed: motion, keep the vehicle still" and kept(r)
    assert r.t < 1.5  # found as it spread past 0.5 deg, not at the end
    r = rig()
    r.feed_f(100, _board_f(1.0, 1.0))
    r.feed_f(1, _board_f(1.0, 1.0) + [2.0, 0.0, 0.0])  # pushed sideways
    assert r.texts[-1] == "[cal] calibration failed: motion, keep the vehicle still" and kept(r)
    r = rig()
    r.feed_f(100, _board_f(1.0, 1.0))
    r.cal.armed()  # a forced arm during it
    assert r.texts[-1] == "[cal] calibration failed: armed" and kept(r)
    assert r.cal.start(CalKind.LEVEL, r.t, armed=True, has_imu=True) == (Result.TEMPORARILY_REJECTED,
                                                                         "calibration refused: armed")
    assert r.cal.start(CalKind.LEVEL, r.t, armed=False, has_imu=False)[0] == Result.DENIED and kept(r)


MISALIGNED_DEG = (2.0, -1.5)  # roll, pitch: a board several standard errors off (the SITL mounts it ideally)


def test_in_the_loop_the_level_calibration_finds_the_boards_misalignment_and_the_estimator_takes_it():
    """The SITL's indoor sensors with the board misaligned by MISALIGNED_DEG, at rest on its
    feet on level ground: the offsets found are the misalignment within 3 standard errors (the
    accelerometer's turn-on bias over g, and its noise: level_standard_error_rad), and the model's
    tilt of gravity in the board's axes (bias and scale error included) within the noise's. From
    then on the estimator's samples are level, its attitude too, and its stride is kept: the
    horizontal accelerometer bias it held for the board's tilt is gone, vision goes on being fused
    and the pose holds. Arming is refused while it runs; a forced arm fails it and keeps the values."""
    from autopilot.estimator import X_BA
    from plant.sensor_models import M_SA
    from sitl.managed_loop import ManagedLoop
    from tricopter_common import so3
    from tricopter_common.layout import STATE

    seed = 3
    suite = sitl_suite("indoor", seed=seed)
    suite = suite.replace(imu=suite.imu.replace(board_roll_deg=MISALIGNED_DEG[0], board_pitch_deg=MISALIGNED_DEG[1]))
    L = ManagedLoop(suite=suite)
    g = L.cfg.vehicle.g
    assert L.run_until(lambda: L.node.estimator is not None and L.node._y_hat is not None, 5.0)
    L.step(1000)  # settled on its feet
    est = L.node.estimator
    ba_before = est.x[X_BA:X_BA + 2].copy()  # the horizontal bias, which holds the board's tilt
    assert L.cmd(Command.CALIBRATE, float(CalKind.LEVEL)) == (Result.ACCEPTED, "level calibration started")
    assert L.cmd(Command.ARM, 0.0)[0] == Result.TEMPORARILY_REJECTED  # PX4: no arming while calibrating
    Rb = np.array(suite.imu.board_rotation)
    f_true, bias = [], []
    for _ in range(int((LEVEL_AVERAGE_S + 0.5) / 0.001)):  # bounded: the averaging time and a margin
        L.step()
        f_true.append(Rb.T @ so3.quat_to_rot(L.y[STATE.Q]).T @ [0.0, 0.0, g])  # at rest, in the board's axes
        bias.append(L.sensors.accel_bias)
        if not L.ap.cal.busy:
            break
    texts = [t for t, _ in L.ap.fm.events if t.startswith("[cal]")]
    assert texts[0] == "[cal] calibration started: 2 level" and texts[-1] == "[cal] calibration done: level", texts
    found = np.array([L.ap.params["SENS_BOARD_X_OFF"], L.ap.params["SENS_BOARD_Y_OFF"]])
    se = math.degrees(level_standard_error_rad(suite.imu, g))
    assert np.all(np.abs(found - MISALIGNED_DEG) < 3 * se), ((found - MISALIGNED_DEG) / se)
    f_model = L.sensors.mem[M_SA:M_SA + 3] * np.mean(f_true, axis=0) + np.mean(bias, axis=0)
    se_noise = math.degrees(suite.imu.accel_noise_density / math.sqrt(LEVEL_AVERAGE_S) / g)
    err = found - np.degrees(level_angles(f_model))
    assert np.all(np.abs(err) < 4 * se_noise), (err / se_noise, se_noise)  # (and the ground contact's shaking)

    rejected = est.rejected
    f_body = np.zeros(3)
    for _ in range(2000):
        L.step()
        f_body += L.node._imu_body[3:6] / 2000  # the corrected samples: the estimator's, HIGHRES_IMU's
    assert np.degrees(np.abs(level_angles(f_body))).max() < 4 * se_noise, np.degrees(level_angles(f_body))
    z = so3.quat_to_rot(L.node._y_hat[STATE.Q])[:, 2]  # the estimate's up
    assert math.degrees(math.acos(min(1.0, z[2]))) < se
    ba_after = est.x[X_BA:X_BA + 2]
    assert np.linalg.norm(ba_before) > 0.1 and np.linalg.norm(ba_after) < 0.01, (ba_before, ba_after)
    assert est.rejected - rejected <= 3 and np.linalg.norm(L.node._y_hat[STATE.X] - L.y[STATE.X]) < 0.005

    cal = found.copy()
    assert L.cmd(Command.CALIBRATE, float(CalKind.LEVEL))[0] == Result.ACCEPTED
    L.step(200)
    assert L.cmd(Command.ARM, 1.0)[0] == Result.ACCEPTED  # forced
    L.step(1)
    texts = [t for t, _ in L.ap.fm.events if t.startswith("[cal]")]
    assert texts[-1] == "[cal] calibration failed: armed" and not L.ap.cal.busy, texts[-3:]
    assert (L.ap.params["SENS_BOARD_X_OFF"], L.ap.params["SENS_BOARD_Y_OFF"]) == tuple(cal)
