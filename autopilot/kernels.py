"""The autopilot's JIT kernels (tricopter_common/jit.py), in load order.

HOLD answers states on the ground (disarmed, or armed at idle): with it loaded the vehicle can
arm. FLIGHT is pose control and the reference planner: it is needed from the first takeoff on,
and on a first start it is compiled in a child process while HOLD already serves (docs/sitl.md
"Cold start").
"""

HOLD = ("tricopter_common.vec3", "autopilot.vectoring")
FLIGHT = ("autopilot.pose", "autopilot.allocation", "autopilot.two_rotor", "autopilot.controller",
          "autopilot.reference")
ALL = HOLD + FLIGHT
# flying on sensors (--sensors indoor): the estimator, loaded with the ground kernels when needed;
# outdoors (--sensors outdoor) its GNSS, barometer and magnetometer code too (the jit variant)
# (kalman first: it calls no vec3, so a first start's autopilot compiles it while the plant compiles vec3)
ESTIMATOR = ("autopilot.kalman", "tricopter_common.vec3", "autopilot.estimator")
ESTIMATOR_OUTDOOR = (*ESTIMATOR, "autopilot.estimator:outdoor")


def estimator_kernels(outdoor: bool) -> tuple[str, ...]:
    """The estimator's kernels for a sensor suite with GNSS (outdoor) or without."""
    return ESTIMATOR_OUTDOOR if outdoor else ESTIMATOR
