"""The plant's JIT kernels (tricopter_common/jit.py), in load order."""

PLANT = ("tricopter_common.vec3", "plant.wind", "plant.dynamics", "plant.integrator")
