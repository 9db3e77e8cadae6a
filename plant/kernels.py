"""The plant's JIT kernels (tricopter_common/jit.py), in load order."""

PLANT = ("tricopter_common.vec3", "plant.wind", "plant.dynamics", "plant.integrator")
SENSORS = ("tricopter_common.vec3", "plant.sensor_models")  # the sensor models (--sensors indoor)
SENSORS_OUTDOOR = (*SENSORS, "plant.sensor_models:outdoor")  # with GNSS, barometer, magnetometer (jit variant)


def sensor_kernels(outdoor: bool) -> tuple[str, ...]:
    """The sensor models' kernels for a suite with GNSS (outdoor) or without."""
    return SENSORS_OUTDOOR if outdoor else SENSORS
