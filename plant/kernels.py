"""The plant's JIT kernels (tricopter_common/jit.py), in load order."""

PLANT = ("tricopter_common.vec3", "plant.wind", "plant.dynamics", "plant.integrator")
SENSORS = ("tricopter_common.vec3", "plant.sensor_models")  # the sensor models (--sensors indoor)
