"""The sensors' parameters: rates, noise, biases, limits (docs/sensors.md cites the parts).

The plant's sensor models (plant/sensors.py) take them as truth; the estimator
(autopilot/estimator.py) takes its noise model from the same numbers. Every field is validated
on construction with the checks of :mod:`tricopter_common.params` (a bad value raises
ParameterError naming it).

Profiles (``--sensors``): ``indoor`` (IMU, motion-capture vision, joint encoders, ESC telemetry),
``outdoor`` (IMU, GNSS, barometer, magnetometer, joint encoders, ESC), ``truth`` (the plant's
state itself, the paper's assumption of Section III). The GNSS receiver is ``standard``
(u-blox M9N class, metres) or ``rtk`` (u-blox ZED-F9P class, centimetres): ``--gnss``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields
from typing import cast

from tricopter_common.params import (
    HomePosition,
    ParameterError,
    _set,
    _Validated,
    check_array,
    check_int,
    check_nonnegative,
    check_number,
    check_positive,
)
from tricopter_common.sensor_profile import GnssKind, SensorProfile, add_sensor_args  # noqa: F401  (re-exported)

DEG = math.pi / 180.0
G0 = 9.80665  # m/s^2 per g, for datasheet figures in g


def _check_all_nonnegative(obj, prefix: str, skip: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        if f.name not in skip and isinstance(getattr(obj, f.name), (int, float)) and not isinstance(
                getattr(obj, f.name), bool):
            _set(obj, f.name, check_nonnegative(f"{prefix}.{f.name}", getattr(obj, f.name)))


BOARD_MISALIGNMENT_MAX_DEG = 10.0  # ImuParams.board_*_deg: a small mounting error (the level calibration's limit)
# the SITL's indoor and outdoor IMU mount (sitl_suite): ideal. A board off by a fraction of a degree (a flight
# controller on foam) is what the level calibration measures (ImuParams.board_*_deg); flown uncalibrated at
# (0.8, -0.5) deg, the indoor estimator's vision gate rejected the attitude at liftoff (chi2 42 for 0.17 deg)
# and the estimator failsafe landed, so the SITL mounts it ideally until the estimator copes with that
SITL_BOARD_MISALIGNMENT_DEG = (0.0, 0.0)  # roll, pitch [deg]


def board_rotation(roll_deg: float, pitch_deg: float, yaw_deg: float = 0.0) -> tuple[tuple[float, float, float], ...]:
    """The rotation (rows, body FLU) that takes a vector in the board's (the IMU's) axes into the
    body's, v_body = R v_board, for a board rotated from the body by PX4's SENS_BOARD_X/Y/Z_OFF
    Euler angles: R_frd = Rz(yaw) Ry(pitch) Rx(roll) about the body's FRD axes (PX4's Dcmf(Eulerf);
    roll right wing down, pitch nose up, yaw nose right positive), in FLU R = T R_frd T with
    T = diag(1, -1, -1): Rz(-yaw) Ry(-pitch) Rx(roll)."""
    r, p, y = math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    frd = ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
           (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
           (-sp, cp * sr, cp * cr))
    t = (1.0, -1.0, -1.0)
    return cast("tuple[tuple[float, float, float], ...]",
                tuple(tuple(t[i] * t[j] * frd[i][j] for j in range(3)) for i in range(3)))


@dataclass(frozen=True, eq=False)
class ImuParams(_Validated):
    """A 6-axis MEMS IMU on the base, sampled every control period. Defaults: TDK ICM-42688-P
    (gyro +-2000 dps, accel +-16 g, 16-bit) where its datasheet gives a figure, typical
    consumer-MEMS values for the bias random walks it does not give (docs/sensors.md).

    ``board_roll_deg``, ``board_pitch_deg``: the board's (the IMU's) mounting misalignment, its frame
    rotated from the body's by these roll and pitch angles (yaw 0; PX4's SENS_BOARD_X/Y_OFF
    convention, :func:`board_rotation`). 0 here (an ideal mount: the paper's, the library's
    default; the SITL's too, :data:`SITL_BOARD_MISALIGNMENT_DEG`): what the level-horizon calibration
    finds, with the accelerometer's bias."""

    lever_arm_b_m: tuple = (0.02, -0.01, 0.01)  # IMU position from the base CM, I_b [m]
    gyro_noise_density: float = 2.8e-3 * DEG  # rad/s/sqrt(Hz) (2.8 mdps/sqrt(Hz))
    gyro_bias_rw: float = 2e-5  # rad/s^2/sqrt(Hz) (rate random walk of the bias)
    gyro_turn_on_bias: float = 0.5 * DEG  # rad/s, 1 sigma per axis (ZRO tolerance +-0.5 dps)
    gyro_scale_error: float = 0.005  # 1 sigma per axis (sensitivity tolerance +-0.5 %)
    gyro_range: float = 2000.0 * DEG  # rad/s
    accel_noise_density: float = 70e-6 * G0  # m/s^2/sqrt(Hz) (70 ug/sqrt(Hz))
    accel_bias_rw: float = 3e-4  # m/s^3/sqrt(Hz)
    accel_turn_on_bias: float = 0.020 * G0  # m/s^2, 1 sigma per axis (zero-g offset +-20 mg)
    accel_scale_error: float = 0.005
    accel_range: float = 16.0 * G0  # m/s^2
    bits: int = 16
    board_roll_deg: float = 0.0  # the mounting misalignment: roll of the board from the body [deg]
    board_pitch_deg: float = 0.0  # and pitch (nose up positive, as PX4's) [deg]

    def __post_init__(self) -> None:
        n = "ImuParams"
        _set(self, "lever_arm_b_m", tuple(check_array(f"{n}.lever_arm_b_m", self.lever_arm_b_m, (3,), lo=-0.5,
                                                      hi=0.5)))
        _check_all_nonnegative(self, n, skip=("bits", "board_roll_deg", "board_pitch_deg"))
        for k in ("board_roll_deg", "board_pitch_deg"):  # a mounting error, not a mounting orientation
            _set(self, k, check_number(f"{n}.{k}", getattr(self, k), lo=-BOARD_MISALIGNMENT_MAX_DEG,
                                       hi=BOARD_MISALIGNMENT_MAX_DEG, unit="deg"))
        for k in ("gyro_range", "accel_range"):
            _set(self, k, check_positive(f"{n}.{k}", getattr(self, k)))
        for k in ("gyro_scale_error", "accel_scale_error"):
            _set(self, k, check_number(f"{n}.{k}", getattr(self, k), lo=0.0, hi=0.1))
        check_int(f"{n}.bits", self.bits, lo=8, hi=32)

    @property
    def gyro_lsb(self) -> float:
        return self.gyro_range / 2 ** (self.bits - 1)

    @property
    def accel_lsb(self) -> float:
        return self.accel_range / 2 ** (self.bits - 1)

    @property
    def board_rotation(self) -> tuple[tuple[float, float, float], ...]:
        """The board's rotation from the body (v_body = R v_board), :func:`board_rotation`."""
        return board_rotation(self.board_roll_deg, self.board_pitch_deg)


@dataclass(frozen=True, eq=False)
class EncoderParams(_Validated):
    """The two joint encoders of each gimbal (docs/model.md 2.8): absolute magnetic encoders,
    14-bit (e.g. AMS AS5048A), sampled every period."""

    bits: int = 14
    noise_rad: float = 2e-4  # white, 1 sigma, before quantization

    def __post_init__(self) -> None:
        check_int("EncoderParams.bits", self.bits, lo=8, hi=24)
        _set(self, "noise_rad", check_nonnegative("EncoderParams.noise_rad", self.noise_rad))

    @property
    def lsb_rad(self) -> float:
        return 2.0 * math.pi / 2 ** self.bits


@dataclass(frozen=True, eq=False)
class EscParams(_Validated):
    """Each rotor's spin rate from its ESC's telemetry, every period."""

    noise_rad_s: float = 0.5  # 1 sigma

    def __post_init__(self) -> None:
        _set(self, "noise_rad_s", check_nonnegative("EscParams.noise_rad_s", self.noise_rad_s))


@dataclass(frozen=True, eq=False)
class VisionParams(_Validated):
    """External vision (motion capture): the base's pose at ``rate_hz``, delivered ``latency_s``
    after it was captured, with white noise (a Vicon/OptiTrack-class system)."""

    rate_hz: float = 100.0
    latency_s: float = 0.005
    pos_noise_m: float = 0.0005
    att_noise_rad: float = 0.1 * DEG

    def __post_init__(self) -> None:
        n = "VisionParams"
        _set(self, "rate_hz", check_number(f"{n}.rate_hz", self.rate_hz, lo=1.0, hi=1000.0, unit="Hz"))
        _set(self, "latency_s", check_number(f"{n}.latency_s", self.latency_s, lo=0.0, hi=0.05, unit="s"))
        _set(self, "pos_noise_m", check_positive(f"{n}.pos_noise_m", self.pos_noise_m))
        _set(self, "att_noise_rad", check_positive(f"{n}.att_noise_rad", self.att_noise_rad))


# 2-D Gaussian: CEP (50 % of fixes within) = 1.1774 sigma per axis; 95 % = 2.4477 sigma
CEP_PER_SIGMA = math.sqrt(2.0 * math.log(2.0))
R95_PER_SIGMA = math.sqrt(-2.0 * math.log(0.05))


@dataclass(frozen=True, eq=False)
class GnssParams(_Validated):
    """A GNSS receiver at the base's CM: position and velocity (world) at ``rate_hz``, delivered
    ``latency_s`` after the epoch. The position error is a slow first-order Gauss-Markov walk
    (multipath, atmosphere, satellite geometry; 1 sigma ``pos_gm_h_m`` / ``pos_gm_v_m``, correlation
    time ``pos_gm_tau_s``) plus a white part per epoch; the velocity's is white. Defaults:
    :meth:`standard` (docs/sensors.md cites the datasheets)."""

    rate_hz: float = 10.0
    latency_s: float = 0.05
    pos_gm_h_m: float = 1.26  # Gauss-Markov part, 1 sigma per horizontal axis
    pos_gm_v_m: float = 1.9
    pos_gm_tau_s: float = 120.0
    pos_white_h_m: float = 0.15  # epoch-to-epoch noise, 1 sigma per horizontal axis
    pos_white_v_m: float = 0.25
    vel_noise_m_s: float = 0.05  # 1 sigma per axis

    def __post_init__(self) -> None:
        n = "GnssParams"
        _set(self, "rate_hz", check_number(f"{n}.rate_hz", self.rate_hz, lo=1.0, hi=50.0, unit="Hz"))
        _set(self, "latency_s", check_number(f"{n}.latency_s", self.latency_s, lo=0.0, hi=0.06, unit="s"))
        _set(self, "pos_gm_tau_s", check_number(f"{n}.pos_gm_tau_s", self.pos_gm_tau_s, lo=1.0, hi=1e5, unit="s"))
        for k in ("pos_gm_h_m", "pos_gm_v_m", "pos_white_h_m", "pos_white_v_m", "vel_noise_m_s"):
            _set(self, k, check_number(f"{n}.{k}", getattr(self, k), lo=0.0, lo_open=True, hi=100.0))

    @classmethod
    def standard(cls) -> GnssParams:
        """u-blox NEO-M9N class: 1.5 m CEP horizontal, 0.05 m/s velocity."""
        return cls()

    @classmethod
    def rtk(cls) -> GnssParams:
        """u-blox ZED-F9P class with RTK corrections: 0.01 m + 1 ppm CEP horizontal (a 1 km baseline),
        0.01 m + 1 ppm vertical (1 sigma), 0.05 m/s velocity."""
        return cls(pos_gm_h_m=0.0085, pos_gm_v_m=0.009, pos_gm_tau_s=60.0, pos_white_h_m=0.004,
                   pos_white_v_m=0.006, vel_noise_m_s=0.05)

    @property
    def sigma_h_m(self) -> float:
        """The horizontal position error's 1 sigma per axis (both parts)."""
        return math.hypot(self.pos_gm_h_m, self.pos_white_h_m)

    @property
    def sigma_v_m(self) -> float:
        return math.hypot(self.pos_gm_v_m, self.pos_white_v_m)

    @property
    def cep_m(self) -> float:
        return CEP_PER_SIGMA * self.sigma_h_m

    @property
    def h95_m(self) -> float:
        """The stated 95 % horizontal accuracy: 95 % of fixes lie within this distance."""
        return R95_PER_SIGMA * self.sigma_h_m


@dataclass(frozen=True, eq=False)
class BaroParams(_Validated):
    """A barometer giving the height above the world origin at ``rate_hz``: a turn-on offset
    (weather, absolute accuracy), a slow random walk of it, white noise. Defaults: Bosch BMP390
    class (docs/sensors.md)."""

    rate_hz: float = 50.0
    noise_m: float = 0.10  # 1 sigma: the sensor's RMS noise plus prop wash
    turn_on_offset_m: float = 4.0  # 1 sigma (+-50 Pa absolute accuracy)
    offset_rw: float = 0.005  # m/sqrt(s) (a few cm per minute: temperature, weather)

    def __post_init__(self) -> None:
        n = "BaroParams"
        _set(self, "rate_hz", check_number(f"{n}.rate_hz", self.rate_hz, lo=1.0, hi=200.0, unit="Hz"))
        _set(self, "noise_m", check_positive(f"{n}.noise_m", self.noise_m))
        _set(self, "turn_on_offset_m", check_number(f"{n}.turn_on_offset_m", self.turn_on_offset_m, lo=0.0,
                                                    hi=1000.0, unit="m"))
        _set(self, "offset_rw", check_nonnegative(f"{n}.offset_rw", self.offset_rw))


@dataclass(frozen=True, eq=False)
class MagParams(_Validated):
    """A 3-axis magnetometer on the base, calibrated (hard and soft iron removed), at ``rate_hz``,
    reading the Earth's field at the home location (World Magnetic Model 2025, pygeomag) in gauss,
    with white noise. Defaults: ST IIS2MDC class (docs/sensors.md)."""

    rate_hz: float = 100.0
    noise_gauss: float = 0.003  # 1 sigma per axis (3 mG RMS)

    def __post_init__(self) -> None:
        _set(self, "rate_hz", check_number("MagParams.rate_hz", self.rate_hz, lo=1.0, hi=1000.0, unit="Hz"))
        _set(self, "noise_gauss", check_positive("MagParams.noise_gauss", self.noise_gauss))


@functools.cache
def earth_field_enu_gauss(lat_deg: float, lon_deg: float, alt_m: float, year: float) -> tuple[float, float, float]:
    """The Earth's magnetic field (east, north, up) [gauss] at a place and a decimal year: the World
    Magnetic Model 2025 (pygeomag, NOAA's coefficients; a dipole is 17 deg off in declination at
    PX4's Zurich home)."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=alt_m / 1000.0, time=year)
    return (r.y * 1e-5, r.x * 1e-5, -r.z * 1e-5)  # nT north/east/down -> gauss ENU


WMM_EPOCH_YEAR = 2026.0  # the date of the simulated field (fixed: runs must not depend on the day)


@dataclass(frozen=True, eq=False)
class SensorSuite(_Validated):
    """The vehicle's sensors and which of them fly (``profile``), with the noise seed."""

    profile: str = "indoor"
    imu: ImuParams = field(default_factory=ImuParams)
    encoders: EncoderParams = field(default_factory=EncoderParams)
    esc: EscParams = field(default_factory=EscParams)
    vision: VisionParams = field(default_factory=VisionParams)
    gnss: GnssParams = field(default_factory=GnssParams)
    baro: BaroParams = field(default_factory=BaroParams)
    mag: MagParams = field(default_factory=MagParams)
    home: HomePosition = field(default_factory=HomePosition)  # where the magnetic field is taken
    seed: int = 1

    def __post_init__(self) -> None:
        try:
            p = SensorProfile(self.profile)
        except ValueError:
            raise ParameterError(f"SensorSuite.profile: {self.profile!r} is not one of "
                                 f"{[m.value for m in SensorProfile]}") from None
        del p
        for k, t in (("imu", ImuParams), ("encoders", EncoderParams), ("esc", EscParams), ("vision", VisionParams),
                     ("gnss", GnssParams), ("baro", BaroParams), ("mag", MagParams), ("home", HomePosition)):
            if not isinstance(getattr(self, k), t):
                raise ParameterError(f"SensorSuite.{k}: expected {t.__name__}, got {type(getattr(self, k)).__name__}")
        check_int("SensorSuite.seed", self.seed, lo=0)

    @property
    def kind(self) -> SensorProfile:
        return SensorProfile(self.profile)

    @property
    def has_vision(self) -> bool:
        return self.kind == SensorProfile.INDOOR

    @property
    def has_gnss(self) -> bool:
        """GNSS, barometer and magnetometer fly (the outdoor profile)."""
        return self.kind == SensorProfile.OUTDOOR

    def field_enu_gauss(self) -> tuple[float, float, float]:
        h = self.home
        return earth_field_enu_gauss(h.lat_deg, h.lon_deg, h.alt_m, WMM_EPOCH_YEAR)


GNSS_PRESETS = {GnssKind.STANDARD: GnssParams.standard, GnssKind.RTK: GnssParams.rtk}


def sitl_suite(profile: str = SensorProfile.INDOOR.value, seed: int = 1, gnss: GnssParams | None = None,
               home: HomePosition | None = None) -> SensorSuite:
    """The SITL's sensors for a profile (``--sensors``): the indoor and outdoor IMU mounted with
    :data:`SITL_BOARD_MISALIGNMENT_DEG`; the truth profile (no sensors fly: the paper's) an ideal mount."""
    imu = ImuParams()
    if profile != SensorProfile.TRUTH.value:
        imu = ImuParams(board_roll_deg=SITL_BOARD_MISALIGNMENT_DEG[0], board_pitch_deg=SITL_BOARD_MISALIGNMENT_DEG[1])
    return SensorSuite(profile=profile, imu=imu, seed=seed, gnss=gnss or GnssParams.standard(),
                       home=home or HomePosition())


def suite_from_args(args, home: HomePosition | None = None) -> SensorSuite:
    """The SensorSuite the options name (ParameterError for a bad seed): :func:`sitl_suite`."""
    gnss = GNSS_PRESETS[GnssKind(getattr(args, "gnss", GnssKind.STANDARD.value))]()
    return sitl_suite(args.sensors, seed=args.sensor_seed, gnss=gnss, home=home)
