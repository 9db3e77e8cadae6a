"""Preflight calibration (MAV_CMD_PREFLIGHT_CALIBRATION) of the gyroscope, as PX4's commander runs it.

Pure: the autopilot's core starts it (:meth:`Calibrator.start`), feeds it each period's IMU sample
on simulated time (:meth:`Calibrator.sample`) and says when the vehicle arms; it reports through
``event`` with PX4's ``[cal]`` texts, which QGroundControl and MAVSDK's calibration plugin parse
(PX4's calibration_messages.h):

    [cal] calibration started: 2 gyro
    [cal] progress <N>                      N = 0 ... 100, every 10
    [cal] calibration done: gyro            the results are parameters, then this
    [cal] calibration failed: <why>         motion, armed, no IMU sample
    [cal] calibration cancelled             MAV_CMD_PREFLIGHT_CALIBRATION with every parameter 0

The gyroscope: the mean rate over ``GYRO_AVERAGE_S`` of simulated time at rest is its bias
(CAL_GYRO0_XOFF/YOFF/ZOFF [rad/s], body FLU; CAL_GYRO0_ID the calibrated device, PX4's names),
which the estimator's input has taken off since (autopilot/node.py). Its standard error per axis is
the noise density over sqrt(GYRO_AVERAGE_S) (docs/sensors.md). At rest means every sample within
``MOTION_RAD_S`` of the running mean, and the specific force within ``MOTION_ACC_M_S2`` of its own
(and near g): a vehicle that moves fails the calibration, and keeps its old values.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from tricopter_common.messages import CalKind, Result, Severity

if TYPE_CHECKING:
    from autopilot.params import ParamStore

GYRO_AVERAGE_S = 2.0  # simulated seconds of samples averaged
MOTION_RAD_S = 0.02  # a sample this far from the running mean is motion (13 sigma of the 1 kHz noise)
# the specific force this far from its running mean is motion: a push; at rest on its feet the base's
# horizontal specific force varies by 0.12 m/s^2 (1 sigma) with the ground contact
MOTION_ACC_M_S2 = 1.5
GRAVITY_TOL_M_S2 = 2.0  # |f| this far from g is not a vehicle at rest (its turn-on bias is 0.2 m/s^2)
SETTLE_SAMPLES = 20  # the first samples only seed the running mean of the motion test
GYRO_DEVICE_ID = 1310988  # PX4 SITL's simulated IMU's device id: CAL_GYRO0_ID once calibrated
GYRO_OFFSETS = ("CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF")
CANCELLED = "[cal] calibration cancelled"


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
        self.event(f"[cal] calibration started: 2 {self._name()}", Severity.INFO)
        self._progress(0)
        return Result.ACCEPTED, f"{self._name()} calibration started"

    def _name(self) -> str:
        return "gyro" if self.kind == CalKind.GYRO else ""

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
        """One period's IMU sample (gyro [rad/s], accelerometer [m/s^2], body FLU) at simulated time t."""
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
            return self._end("[cal] calibration failed: motion, keep the vehicle still", Severity.CRITICAL)
        self.sum += w
        self.sum_f += f
        self.n += 1
        frac = (t - self.t0) / GYRO_AVERAGE_S
        if frac < 1.0:
            return self._progress(int(frac * 10) * 10)
        bias = self.sum / self.n
        for name, v in zip(GYRO_OFFSETS, bias, strict=True):
            self.params.set(name, float(v))
        self.params.set("CAL_GYRO0_ID", GYRO_DEVICE_ID)
        self._progress(100)
        self._end("[cal] calibration done: gyro", Severity.INFO)


def gyro_offsets(params: ParamStore) -> NDArray[np.float64]:
    """The calibrated gyro bias (body FLU) [rad/s]; zero when not calibrated (CAL_GYRO0_ID 0)."""
    if not params["CAL_GYRO0_ID"]:
        return np.zeros(3)
    return np.array([params[n] for n in GYRO_OFFSETS])
