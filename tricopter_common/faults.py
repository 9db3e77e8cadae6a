"""The faults a plant can be given (the schema the autopilot, the bridge and the plant share):
what each kind means is in plant/faults.py, which applies them."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from tricopter_common.layout import N_VA, READING
from tricopter_common.params import ParameterError


class FaultKind(enum.IntEnum):
    CLEAR = 0
    ROTOR_THRUST = 1
    VA_JAM = 2
    GIMBAL_RATE_LIMIT = 3
    ACTUATOR_STUCK = 4
    SENSOR_DROPOUT = 5
    BATTERY_EMPTY = 6  # the pack's charge gone (MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SYSTEM_BATTERY)
    BATTERY_SIM = 7  # not a fault: PX4 SITL's SIM_BAT_DRAIN (value, s) and SIM_BAT_MIN_PCT (value2, %)


class Sensor(enum.IntEnum):
    """The sensors a dropout can stop: those whose samples come and go (a NEW flag)."""

    VISION = 0
    GNSS = 1
    BARO = 2
    MAG = 3


SENSOR_NEW = {Sensor.VISION: READING.VIS_NEW, Sensor.GNSS: READING.GNSS_NEW, Sensor.BARO: READING.BARO_NEW,
              Sensor.MAG: READING.MAG_NEW}
_INSTANCES = {FaultKind.CLEAR: 1, FaultKind.ROTOR_THRUST: N_VA, FaultKind.VA_JAM: N_VA,
              FaultKind.GIMBAL_RATE_LIMIT: N_VA, FaultKind.ACTUATOR_STUCK: 3 * N_VA,
              FaultKind.SENSOR_DROPOUT: len(Sensor), FaultKind.BATTERY_EMPTY: 1, FaultKind.BATTERY_SIM: 1}


@dataclass(frozen=True)
class Fault:
    """A fault to apply at simulated time t_ns (0: at once)."""

    kind: FaultKind
    instance: int = 0
    value: float = math.nan
    t_ns: int = 0
    value2: float = math.nan  # VA_JAM: (value, value2) the joint angles (theta_1, theta_2) [rad], NaN: as now

    def __post_init__(self) -> None:
        try:
            kind = FaultKind(self.kind)
        except ValueError:
            raise ParameterError(f"fault kind {self.kind!r} is not one of {[k.name for k in FaultKind]}") from None
        object.__setattr__(self, "kind", kind)
        n = _INSTANCES[kind]
        if isinstance(self.instance, bool) or not isinstance(self.instance, (int, np.integer)) \
                or not 0 <= self.instance < n:
            raise ParameterError(f"fault {kind.name}: instance {self.instance!r} outside 0..{n - 1}")
        v = float(self.value)
        if kind == FaultKind.ROTOR_THRUST and not 0.0 <= v <= 1.0:
            raise ParameterError(f"fault ROTOR_THRUST: thrust fraction {self.value!r} outside [0, 1]")
        if kind == FaultKind.GIMBAL_RATE_LIMIT and not (math.isfinite(v) and v > 0.0):
            raise ParameterError(f"fault GIMBAL_RATE_LIMIT: rate {self.value!r} rad/s must be finite and > 0")
        if kind == FaultKind.ACTUATOR_STUCK and math.isinf(v):
            raise ParameterError(f"fault ACTUATOR_STUCK: torque {self.value!r} must be finite (NaN: as now)")
        if kind == FaultKind.VA_JAM and (math.isinf(v) or math.isinf(float(self.value2))):
            raise ParameterError(f"fault VA_JAM: joint angles {self.value!r}, {self.value2!r} must be finite "
                                 "(NaN: as now)")
        if kind == FaultKind.BATTERY_SIM and not (math.isfinite(v) and v >= 0.0
                                                  and 0.0 <= float(self.value2) <= 100.0):
            raise ParameterError(f"BATTERY_SIM: drain {self.value!r} s must be finite and >= 0, the floor "
                                 f"{self.value2!r} % within [0, 100]")
        if isinstance(self.t_ns, bool) or not isinstance(self.t_ns, (int, np.integer)) or self.t_ns < 0:
            raise ParameterError(f"fault t_ns {self.t_ns!r} must be an int >= 0")

    def describe(self) -> str:
        k, i, v = self.kind, self.instance, self.value
        return {
            FaultKind.CLEAR: "faults cleared",
            FaultKind.ROTOR_THRUST: f"rotor {i + 1} thrust x{v:.2f}",
            FaultKind.VA_JAM: f"VA {i + 1} jammed" + (
                "" if math.isnan(v) else f" at {math.degrees(v):.0f}, {math.degrees(self.value2):.0f} deg"),
            FaultKind.GIMBAL_RATE_LIMIT: f"VA {i + 1} gimbal rate limit {v:g} rad/s",
            FaultKind.ACTUATOR_STUCK: f"torque {i} stuck" + ("" if math.isnan(v) else f" at {v:g} N m"),
            FaultKind.SENSOR_DROPOUT: f"{Sensor(i).name.lower()} dropout",
            FaultKind.BATTERY_EMPTY: "battery empty",
            FaultKind.BATTERY_SIM: f"battery simulation: drain {v:g} s, floor {self.value2:g} %",
        }[k]




def profile_sensors(suite) -> tuple[Sensor, ...]:
    """The sensors of a SensorSuite's profile that a dropout can stop."""
    if suite.has_gnss:
        return (Sensor.GNSS, Sensor.BARO, Sensor.MAG)
    return (Sensor.VISION,)
