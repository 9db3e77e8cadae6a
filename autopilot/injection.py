"""Failure injection requests (Command.INJECT_FAILURE, which the bridge maps from MAVLink's
MAV_CMD_INJECT_FAILURE) checked into the faults the plant is sent. Pure.

The gate (SYS_FAILURE_EN) is the core's; this says whether a request can be carried out here:
a kind the plant knows, an instance it has, a sensor this vehicle flies on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tricopter_common.faults import Fault, FaultKind, Sensor
from tricopter_common.params import ParameterError


@dataclass(frozen=True)
class InjectionRequest:
    faults: tuple[Fault, ...]

    def describe(self) -> str:
        return ", ".join(f.describe() for f in self.faults)


def refuse_injection(p: tuple[float, ...], sensors: frozenset[int]) -> tuple[str, InjectionRequest | None]:
    """('', the request) or (why not, None) for a command's params: p0 FaultKind (-1: the bridge
    could not map it), p1 instance, p2 value, p3 consecutive instances (NaN: 1)."""
    if not (math.isfinite(p[0]) and p[0] >= 0 and p[0] == int(p[0])):
        return "failure unit/type not supported", None
    try:
        kind = FaultKind(int(p[0]))
    except ValueError:
        return f"fault kind {p[0]:g} unknown", None
    if kind == FaultKind.BATTERY_SIM:
        return "the battery's simulation settings are parameters (SIM_BAT_*), not a failure", None
    count = 1 if math.isnan(p[3]) else p[3]
    if not (math.isfinite(p[1]) and p[1] == int(p[1]) and math.isfinite(count) and count == int(count)
            and 1 <= count <= 9):
        return "bad instance or count", None
    first = int(p[1])
    if kind == FaultKind.SENSOR_DROPOUT and first not in sensors:
        name = Sensor(first).name.lower() if first in set(Sensor) else str(first)
        return f"no {name} on this vehicle", None
    try:
        faults = tuple(Fault(kind, first + k, p[2]) for k in range(int(count)))
    except ParameterError as exc:
        return str(exc)[:60], None
    return "", InjectionRequest(faults)
