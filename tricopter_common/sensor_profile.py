"""Which sensors the autopilot flies on, and the options that say so (no numpy: the processes
parse their arguments before their heavy imports)."""

from __future__ import annotations

import enum


class SensorProfile(enum.Enum):
    """truth: the plant's state (the paper's assumption, Section III); indoor: IMU, motion capture,
    joint encoders, ESC through the estimator; outdoor: GNSS, barometer, magnetometer instead of
    vision."""

    TRUTH = "truth"
    INDOOR = "indoor"
    OUTDOOR = "outdoor"


class GnssKind(enum.Enum):
    """The outdoor profile's receiver: standard (u-blox M9N class, metres), rtk (ZED-F9P class, cm)."""

    STANDARD = "standard"
    RTK = "rtk"


def add_sensor_args(p, default: str = SensorProfile.TRUTH.value) -> None:
    """``--sensors`` and ``--sensor-seed`` (the plant's and the autopilot's: they must agree)."""
    p.add_argument("--sensors", choices=[m.value for m in SensorProfile], default=default,
                   help="what the autopilot flies on: truth (the plant's state, the paper's assumption), indoor "
                        "(IMU, motion capture, joint encoders, ESC through the estimator), outdoor (IMU, GNSS, "
                        f"barometer, magnetometer, joint encoders, ESC); default {default}")
    p.add_argument("--gnss", choices=[m.value for m in GnssKind], default=GnssKind.STANDARD.value,
                   help="outdoor: the GNSS receiver, standard (u-blox M9N class: 1.5 m CEP) or rtk (ZED-F9P "
                        "class: 1 cm); default standard")
    p.add_argument("--sensor-seed", type=int, default=1, help="the sensors' noise seed (vehicle N: seed + N)")
