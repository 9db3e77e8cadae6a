"""The VA's gimbal mount: where its outer joint's axis points in the base frame (docs/model.md 2.8).

Plain constants, without numba: the kernels (``tricopter_common.vec3``) and the numpy side
(``tricopter_common.gimbal``, which the MAVLink bridge uses) read them from here, so the bridge
never imports the JIT.

The mount M = R_z(az) R_y(-el): the outer joint's axis a = M e_x, at azimuth az and elevation el,
chosen so that no thrust direction the vehicle flies comes near the lock (docs/model.md 2.8):
69 deg from +-y (rolled 90 deg), 52 from +-x, 45 from +-z (upright, upside down), and >= 12.7 deg
over all of Section V's recovery.
"""

from __future__ import annotations

import math

GIMBAL_AZ_RAD = math.radians(30.0)
GIMBAL_EL_RAD = math.radians(45.0)
OUTER_AXIS = (math.cos(GIMBAL_EL_RAD) * math.cos(GIMBAL_AZ_RAD), math.cos(GIMBAL_EL_RAD) * math.sin(GIMBAL_AZ_RAD),
              math.sin(GIMBAL_EL_RAD))
# M as a quaternion (w, x, y, z): (cos az/2, 0, 0, sin az/2) (x) (cos el/2, 0, -sin el/2, 0)
_ca, _sa, _ce, _se = (math.cos(0.5 * GIMBAL_AZ_RAD), math.sin(0.5 * GIMBAL_AZ_RAD), math.cos(0.5 * GIMBAL_EL_RAD),
                      math.sin(0.5 * GIMBAL_EL_RAD))
GIMBAL_MOUNT_Q = (_ca * _ce, _sa * _se, -_ca * _se, _sa * _ce)
