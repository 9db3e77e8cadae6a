"""MAV_CMD_INJECT_FAILURE (PX4's failure injection): MAVLink's failure unit, type and instance onto
the plant's faults (tricopter_common/faults.py). One table.

| unit | type | fault | param4 |
|---|---|---|---|
| SYSTEM_MOTOR (101), instance 1-3 | OFF | the rotor's thrust lost (fraction 0) | - |
| SYSTEM_MOTOR | WRONG | the rotor's thrust scaled | the fraction left, [0, 1] |
| SYSTEM_SERVO (102), instance 1-3: the VA's gimbal | STUCK | the gimbal jammed at its angles now | - |
| SYSTEM_SERVO | SLOW | a gimbal rate limit | the rate [rad/s], > 0 (default 1) |
| SYSTEM_SERVO | OFF | both gimbal motors give no torque (stuck at 0) | - |
| SENSOR_VIO (6) / GPS (4) / BARO (3) / MAG (2) | OFF | the sensor's samples stop | - |
| SYSTEM_BATTERY (100), instance 0 or 1 | OFF | the pack empty (its charge gone; not undone by OK) | - |
| any of these | OK | every fault cleared | - |

Any other combination, and instance 0 ("all") of a motor or servo, is UNSUPPORTED. The gate,
SYS_FAILURE_EN, is the autopilot's parameter: it answers DENIED while it is 0, before anything else.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import development as mavlink

from tricopter_common.faults import FaultKind, Sensor

A = mavlink
UNMAPPED = -1.0  # Command.INJECT_FAILURE p0 for a combination this vehicle cannot inject
SENSOR_UNITS = {A.FAILURE_UNIT_SENSOR_VIO: Sensor.VISION, A.FAILURE_UNIT_SENSOR_GPS: Sensor.GNSS,
                A.FAILURE_UNIT_SENSOR_BARO: Sensor.BARO, A.FAILURE_UNIT_SENSOR_MAG: Sensor.MAG}
ACTUATOR_UNITS = (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_UNIT_SYSTEM_SERVO)

# (unit, type) -> (FaultKind, value from param4, consecutive instances); instance: the VA (0-2)
_ACTUATOR = {
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_OFF): (FaultKind.ROTOR_THRUST, lambda _p4: 0.0, 1),
    (A.FAILURE_UNIT_SYSTEM_MOTOR, A.FAILURE_TYPE_WRONG): (FaultKind.ROTOR_THRUST, lambda p4: p4, 1),
    (A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_STUCK): (FaultKind.VA_JAM, lambda _p4: math.nan, 1),
    (A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_SLOW):
        (FaultKind.GIMBAL_RATE_LIMIT, lambda p4: p4 if math.isfinite(p4) and p4 > 0 else 1.0, 1),
    (A.FAILURE_UNIT_SYSTEM_SERVO, A.FAILURE_TYPE_OFF): (FaultKind.ACTUATOR_STUCK, lambda _p4: 0.0, 2),
}


def inject_params(unit: float, ftype: float, instance: float, param4: float) -> tuple[float, float, float, float]:
    """Command.INJECT_FAILURE's (kind, instance, value, count); kind UNMAPPED if not injectable."""
    no = (UNMAPPED, 0.0, math.nan, 1.0)
    if not all(math.isfinite(v) and v == int(v) for v in (unit, ftype, instance)):
        return no
    unit, ftype, instance = int(unit), int(ftype), int(instance)
    if ftype == A.FAILURE_TYPE_OK and (unit in ACTUATOR_UNITS or unit in SENSOR_UNITS):
        return (float(FaultKind.CLEAR), 0.0, math.nan, 1.0)
    if unit in SENSOR_UNITS:
        if ftype != A.FAILURE_TYPE_OFF:
            return no
        return (float(FaultKind.SENSOR_DROPOUT), float(SENSOR_UNITS[unit]), math.nan, 1.0)
    if unit == A.FAILURE_UNIT_SYSTEM_BATTERY:
        if ftype != A.FAILURE_TYPE_OFF or instance not in (0, 1):
            return no
        return (float(FaultKind.BATTERY_EMPTY), 0.0, math.nan, 1.0)
    entry = _ACTUATOR.get((unit, ftype))
    if entry is None or not 1 <= instance <= 3:
        return no
    kind, value, count = entry
    first = (instance - 1) * 3 if kind == FaultKind.ACTUATOR_STUCK else instance - 1  # the gimbal's two torques
    return (float(kind), float(first), float(value(param4)), float(count))
