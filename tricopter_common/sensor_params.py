"""The sensors' parameters: rates, noise, biases, limits (docs/sensors.md cites the parts).

The plant's sensor models (plant/sensors.py) take them as truth; the estimator
(autopilot/estimator.py) takes its noise model from the same numbers. Every field is validated
on construction with the checks of :mod:`tricopter_common.params` (a bad value raises
ParameterError naming it).

Profiles (``--sensors``): ``indoor`` (IMU, motion-capture vision, joint encoders, ESC telemetry),
``truth`` (the plant's state itself, the paper's assumption of Section III); ``outdoor`` (GNSS,
barometer, magnetometer instead of vision) is declared and refused until its models exist.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from tricopter_common.params import (
    ParameterError,
    _set,
    _Validated,
    check_array,
    check_int,
    check_nonnegative,
    check_number,
    check_positive,
)
from tricopter_common.sensor_profile import SensorProfile, add_sensor_args  # noqa: F401  (re-exported)

DEG = math.pi / 180.0
G0 = 9.80665  # m/s^2 per g, for datasheet figures in g


def _check_all_nonnegative(obj, prefix: str, skip: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        if f.name not in skip and isinstance(getattr(obj, f.name), (int, float)) and not isinstance(
                getattr(obj, f.name), bool):
            _set(obj, f.name, check_nonnegative(f"{prefix}.{f.name}", getattr(obj, f.name)))


@dataclass(frozen=True, eq=False)
class ImuParams(_Validated):
    """A 6-axis MEMS IMU on the base, sampled every control period. Defaults: TDK ICM-42688-P
    (gyro +-2000 dps, accel +-16 g, 16-bit) where its datasheet gives a figure, typical
    consumer-MEMS values for the bias random walks it does not give (docs/sensors.md)."""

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

    def __post_init__(self) -> None:
        n = "ImuParams"
        _set(self, "lever_arm_b_m", tuple(check_array(f"{n}.lever_arm_b_m", self.lever_arm_b_m, (3,), lo=-0.5,
                                                      hi=0.5)))
        _check_all_nonnegative(self, n, skip=("bits",))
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


@dataclass(frozen=True, eq=False)
class SensorSuite(_Validated):
    """The vehicle's sensors and which of them fly (``profile``), with the noise seed."""

    profile: str = "indoor"
    imu: ImuParams = field(default_factory=ImuParams)
    encoders: EncoderParams = field(default_factory=EncoderParams)
    esc: EscParams = field(default_factory=EscParams)
    vision: VisionParams = field(default_factory=VisionParams)
    seed: int = 1

    def __post_init__(self) -> None:
        try:
            p = SensorProfile(self.profile)
        except ValueError:
            raise ParameterError(f"SensorSuite.profile: {self.profile!r} is not one of "
                                 f"{[m.value for m in SensorProfile]}") from None
        if p == SensorProfile.OUTDOOR:
            raise ParameterError("SensorSuite.profile: 'outdoor' (GNSS, barometer, magnetometer) is not built yet; "
                                 "use 'indoor' or 'truth'")
        for k, t in (("imu", ImuParams), ("encoders", EncoderParams), ("esc", EscParams), ("vision", VisionParams)):
            if not isinstance(getattr(self, k), t):
                raise ParameterError(f"SensorSuite.{k}: expected {t.__name__}, got {type(getattr(self, k)).__name__}")
        check_int("SensorSuite.seed", self.seed, lo=0)

    @property
    def kind(self) -> SensorProfile:
        return SensorProfile(self.profile)


def suite_from_args(args) -> SensorSuite:
    """The SensorSuite the options name (ParameterError for a profile not built or a bad seed)."""
    return SensorSuite(profile=args.sensors, seed=args.sensor_seed)
