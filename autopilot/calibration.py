"""Preflight calibration (MAV_CMD_PREFLIGHT_CALIBRATION) of the gyroscope and of the level horizon,
as PX4's commander runs them.

Pure: the autopilot's core starts it (:meth:`Calibrator.start`), feeds it each period's IMU sample
on simulated time (:meth:`Calibrator.sample`) and says when the vehicle arms; it reports through
``event`` with PX4's ``[cal]`` texts, which QGroundControl and MAVSDK's calibration plugin parse
(PX4's calibration_messages.h):

    [cal] calibration started: 2 gyro       (2 level)
    [cal] progress <N>                      N = 0 ... 100, every 10
    [cal] calibration done: gyro            (done: level) the results are parameters, then this
    [cal] calibration failed: <why>         motion, armed, no IMU sample; level: excess roll / pitch angle
    [cal] calibration cancelled             MAV_CMD_PREFLIGHT_CALIBRATION with every parameter 0

Both take the raw IMU samples, in the board's (the IMU's own) axes, FLU: what the corrections take off.

The gyroscope: the mean rate over ``GYRO_AVERAGE_S`` of simulated time at rest is its bias
(CAL_GYRO0_XOFF/YOFF/ZOFF [rad/s], in the board's axes as PX4 keeps them in the sensor's; CAL_GYRO0_ID
the calibrated device, PX4's names), which the estimator's input has taken off since
(autopilot/node.py). Its standard error per axis is the noise density over sqrt(GYRO_AVERAGE_S)
(docs/sensors.md).

The level horizon (PX4's commander/level_calibration.cpp): the vehicle at rest on level ground, the
roll and pitch of the board from the mean specific force over ``LEVEL_AVERAGE_S`` (gravity's
reaction: up) are SENS_BOARD_X_OFF and SENS_BOARD_Y_OFF [deg], the board's rotation from the body
(:func:`board_rotation`), which the estimator's input is rotated back by since. PX4 averages its
attitude estimate, which has the offsets in force taken off, and composes them with it; the raw
samples give that sum at once. SENS_BOARD_Z_OFF (yaw) is neither measured nor changed (gravity does
not see it). Refused, with PX4's texts, beyond ``LEVEL_MAX_TILT_DEG`` (PX4: 0.8 rad; a vehicle this
far off is not on level ground). Its standard error per axis is the accelerometer's turn-on bias over
g (the bias tilts the measured gravity as a misalignment does: the accelerometer calibration, not
built, would tell them apart) and its noise over sqrt(N): :func:`level_standard_error_rad`.

At rest means every sample within ``MOTION_RAD_S`` of the running mean, and the specific force
within ``MOTION_ACC_M_S2`` of its own (and near g); for the level horizon also the tilt of each
``LEVEL_BLOCK_S`` of samples within ``LEVEL_MOTION_DEG`` of the others' (PX4's test on its
attitude: a slow tilt the rate test does not see). A vehicle that moves fails the calibration, and
keeps its old values.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from tricopter_common.messages import CalKind, Result, Severity
from tricopter_common.sensor_params import board_rotation as _board_rotation

if TYPE_CHECKING:
    from autopilot.params import ParamStore
    from tricopter_common.sensor_params import ImuParams

GYRO_AVERAGE_S = 2.0  # simulated seconds of samples averaged
MOTION_RAD_S = 0.02  # a sample this far from the running mean is motion (13 sigma of the 1 kHz noise)
# the specific force this far from its running mean is motion: a push; at rest on its feet the base's
# horizontal specific force varies by 0.12 m/s^2 (1 sigma) with the ground contact
MOTION_ACC_M_S2 = 1.5
GRAVITY_TOL_M_S2 = 2.0  # |f| this far from g is not a vehicle at rest (its turn-on bias is 0.2 m/s^2)
SETTLE_SAMPLES = 20  # the first samples only seed the running mean of the motion test
GYRO_DEVICE_ID = 1310988  # PX4 SITL's simulated IMU's device id: CAL_GYRO0_ID once calibrated
GYRO_OFFSETS = ("CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF")
LEVEL_AVERAGE_S = 2.0  # simulated seconds of accelerometer samples averaged (PX4: 0.5 s of its attitude)
LEVEL_MAX_TILT_DEG = 10.0  # a board tilted further from the horizon: "excess roll/pitch angle"
LEVEL_BLOCK_S = 0.1  # the motion test's blocks of samples (at rest their tilts spread by 0.07 deg)
LEVEL_MOTION_DEG = 0.5  # the largest spread of the blocks' tilts (PX4's, of its attitude samples)
BOARD_OFFSETS = ("SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF", "SENS_BOARD_Z_OFF")  # roll, pitch, yaw [deg]
CANCELLED = "[cal] calibration cancelled"
MOTION = "[cal] calibration failed: motion, keep the vehicle still"
NAMES = {CalKind.GYRO: "gyro", CalKind.LEVEL: "level"}


class Calibrator:
    """One calibration at a time; ``event(text, severity)`` reports, ``params`` takes the results."""

    def __init__(self, params: ParamStore, event: Callable[[str, Severity], None], g: float) -> None:
        self.params, self.event, self.g = params, event, g
        self.kind: CalKind | None = None
        self.t0 = math.nan
        self.n = 0
        self.sum = np.zeros(3)
        self.sum_f = np.zeros(3)
        self.progress = -1
        # the level horizon's motion test: the running block (its start, samples, sum) and the extremes
        # of the blocks' roll and pitch [rad]
        self.block_t0, self.block_n, self.block_f = math.nan, 0, np.zeros(3)
        self.tilt_lo, self.tilt_hi = np.full(2, math.inf), np.full(2, -math.inf)

    @property
    def busy(self) -> bool:
        return self.kind is not None

    def start(self, kind: CalKind, t: float, armed: bool, has_imu: bool) -> tuple[Result, str]:
        """Begin (or, CANCEL, end) a calibration at simulated time t; the COMMAND_ACK's answer."""
        if kind == CalKind.CANCEL:
            if self.kind is None:
                return Result.ACCEPTED, "no calibration to cancel"
            self._end(CANCELLED, Severity.INFO)
            return Result.ACCEPTED, "calibration cancelled"
        if armed:  # PX4 commander: TEMPORARILY_REJECTED while armed or while another one runs
            return Result.TEMPORARILY_REJECTED, "calibration refused: armed"
        if self.kind is not None:
            return Result.TEMPORARILY_REJECTED, f"calibration refused: the {self.kind.name.lower()} one is running"
        if not has_imu:
            return Result.DENIED, "calibration refused: no IMU (flying on the truth, --sensors truth)"
        self.kind, self.t0, self.n, self.progress = kind, t, 0, -1
        self.sum[:] = 0.0
        self.sum_f[:] = 0.0
        self.block_t0, self.block_n = t, 0
        self.block_f[:] = 0.0
        self.tilt_lo[:], self.tilt_hi[:] = math.inf, -math.inf
        self.event(f"[cal] calibration started: 2 {self._name()}", Severity.INFO)
        self._progress(0)
        return Result.ACCEPTED, f"{self._name()} calibration started"

    def _name(self) -> str:
        return NAMES.get(self.kind, "") if self.kind is not None else ""

    def _progress(self, pct: int) -> None:
        if pct > self.progress:
            self.progress = pct
            self.event(f"[cal] progress <{pct}>", Severity.INFO)

    def _end(self, text: str, severity: Severity) -> None:
        self.kind = None
        self.event(text, severity)

    def armed(self) -> None:
        """The vehicle armed during a calibration: it fails (PX4 refuses to arm while it runs; a
        forced arm ends it)."""
        if self.kind is not None:
            self._end("[cal] calibration failed: armed", Severity.CRITICAL)

    def sample(self, t: float, imu_b: NDArray[np.float64] | None) -> None:
        """One period's raw IMU sample (gyro [rad/s], accelerometer [m/s^2], board axes, FLU) at simulated time t."""
        if self.kind is None:
            return
        if imu_b is None or not np.all(np.isfinite(imu_b)):
            return self._end("[cal] calibration failed: no IMU sample", Severity.CRITICAL)
        w, f = imu_b[0:3], imu_b[3:6]
        moving = abs(math.sqrt(float(f @ f)) - self.g) > GRAVITY_TOL_M_S2
        if self.n >= SETTLE_SAMPLES:
            moving |= bool(np.max(np.abs(w - self.sum / self.n)) > MOTION_RAD_S)
            moving |= bool(np.max(np.abs(f - self.sum_f / self.n)) > MOTION_ACC_M_S2)
        if moving:
            return self._end(MOTION, Severity.CRITICAL)
        self.sum += w
        self.sum_f += f
        self.n += 1
        if self.kind == CalKind.LEVEL and not self._level_block(t, f):
            return self._end(MOTION, Severity.CRITICAL)
        frac = (t - self.t0) / (GYRO_AVERAGE_S if self.kind == CalKind.GYRO else LEVEL_AVERAGE_S)
        if frac < 1.0:
            return self._progress(int(frac * 10) * 10)
        if self.kind == CalKind.GYRO:
            bias = self.sum / self.n
            for name, v in zip(GYRO_OFFSETS, bias, strict=True):
                self.params.set(name, float(v))
            self.params.set("CAL_GYRO0_ID", GYRO_DEVICE_ID)
        else:
            roll, pitch = level_angles(self.sum_f / self.n)
            for axis, a in (("roll", roll), ("pitch", pitch)):
                if abs(a) > math.radians(LEVEL_MAX_TILT_DEG):  # PX4's texts (QGroundControl shows them)
                    return self._end(f"[cal] calibration failed: excess {axis} angle", Severity.CRITICAL)
            self.params.set(BOARD_OFFSETS[0], math.degrees(roll))
            self.params.set(BOARD_OFFSETS[1], math.degrees(pitch))
        self._progress(100)
        self._end(f"[cal] calibration done: {self._name()}", Severity.INFO)

    def _level_block(self, t: float, f: NDArray[np.float64]) -> bool:
        """The level horizon's motion test, one sample on: False if the blocks' tilts spread too far."""
        self.block_f += f
        self.block_n += 1
        if t - self.block_t0 < LEVEL_BLOCK_S - 1e-9:
            return True
        tilt = np.array(level_angles(self.block_f / self.block_n))
        np.minimum(self.tilt_lo, tilt, out=self.tilt_lo)
        np.maximum(self.tilt_hi, tilt, out=self.tilt_hi)
        self.block_t0, self.block_n = t, 0
        self.block_f[:] = 0.0
        return bool(np.all(self.tilt_hi - self.tilt_lo < math.radians(LEVEL_MOTION_DEG)))


def gyro_offsets(params: ParamStore) -> NDArray[np.float64]:
    """The calibrated gyro bias (the board's axes, FLU) [rad/s]; zero when not calibrated (CAL_GYRO0_ID 0)."""
    if not params["CAL_GYRO0_ID"]:
        return np.zeros(3)
    return np.array([params[n] for n in GYRO_OFFSETS])


def board_rotation(params: ParamStore) -> NDArray[np.float64]:
    """The board's rotation from the body that SENS_BOARD_X/Y/Z_OFF say (v_body = R v_board, FLU), as
    PX4's sensors module applies it to every IMU sample (tricopter_common.sensor_params.board_rotation)."""
    return np.array(_board_rotation(*(params[n] for n in BOARD_OFFSETS)))


def level_angles(f_board: NDArray[np.float64]) -> tuple[float, float]:
    """The roll and pitch [rad] of the board (PX4's conventions: right wing down, nose up) whose
    specific force, at rest on level ground, is ``f_board`` (its axes, FLU): the SENS_BOARD_X/Y_OFF
    that rotate it back to the vertical, whatever SENS_BOARD_Z_OFF."""
    fx, fy, fz = (float(v) for v in f_board)
    return math.atan2(fy, fz), math.atan2(fx, math.hypot(fy, fz))


def level_standard_error_rad(imu: ImuParams, g: float, average_s: float = LEVEL_AVERAGE_S) -> float:
    """The level calibration's standard error per axis [rad]: the accelerometer's turn-on bias (1
    sigma) over g, and its white noise over the averaging time, over g."""
    return math.hypot(imu.accel_turn_on_bias, imu.accel_noise_density / math.sqrt(average_s)) / g
