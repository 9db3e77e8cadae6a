"""The vectoring apparatus as a two-axis gimbal carrying a spinning rotor (docs/model.md, 2.8).

The paper models each VA as a rigid body rotating freely relative to the base: ``Q_i`` (VA ->
base) includes the rotor's spin phase. A real VA is a gimbal with two joints and a motor, so

    Q_i = M R_x(theta_1) R_y(theta_2) R_z(phi),    M = R_z(az) R_y(-el)  (gimbal_mount.GIMBAL_AZ_RAD, _EL_RAD)

- the outer joint turns about the axis a = M e_x (theta_1, encoder 1);
- the inner joint about the outer frame's y axis (theta_2, encoder 2);
- the rotor spins about the inner frame's z axis (phi; the ESC measures its rate, not phi).

``G_i = M R_x(theta_1) R_y(theta_2)`` is the gimbal frame: the VA's frame without the spin
phase, which is what the joint encoders give. Its third axis is the thrust direction
q_i = Q_i e3. The gimbal locks at theta_2 = +-90 deg (the thrust along +-a, where the outer
joint's axis and the spin axis coincide).

The controller of Section III is equivariant under the spin phase (docs/model.md, 2.8): given
``Q_i R_z(a)`` and ``R_z(-a) m_omega_i`` for any ``a``, it returns ``R_z(-a) u_i``, the same
physical torque. So it runs on ``G_i`` and the VA's angular velocity in ``G_i`` (measurable:
encoders, their rates, the ESC and the gyro). Its torques are about the gimbal frame's axes
(what the gimbal's motors apply): the controller turns its own into that frame, and the plant
turns them into its VA frame at every derivative evaluation (``vec3.spin_phase``, ``to_gimbal``,
``from_gimbal``: the kernels of the same geometry).

Numpy level, for the plant's sensor models, the estimator's set-up and the tests.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tricopter_common import so3
from tricopter_common.gimbal_mount import GIMBAL_AZ_RAD, GIMBAL_EL_RAD, OUTER_AXIS

Array = NDArray[np.float64]
MOUNT = so3.rot_z(GIMBAL_AZ_RAD) @ so3.rot_y(-GIMBAL_EL_RAD)  # M: the gimbal's mount (its x axis: the outer joint's)
A_OUTER = np.array(OUTER_AXIS)


def gimbal_frame(theta_1: float, theta_2: float) -> Array:
    """G_i = M R_x(theta_1) R_y(theta_2): the gimbal frame -> base."""
    return MOUNT @ so3.rot_x(theta_1) @ so3.rot_y(theta_2)


def joint_angles(R_bi: Array) -> tuple[float, float, float]:
    """(theta_1, theta_2, phi) [rad] of a VA attitude R_bi = Q_i (VA -> base): the two encoder
    angles and the spin phase. At the lock (q_i = +-a) theta_1 is undefined: 0 then, and phi
    takes the whole rotation about the spin axis."""
    q = MOUNT.T @ R_bi[:, 2]  # in the mount frame: (sin t2, -sin t1 cos t2, cos t1 cos t2)
    theta_2 = math.asin(max(-1.0, min(1.0, float(q[0]))))
    theta_1 = math.atan2(-float(q[1]), float(q[2])) if math.hypot(q[1], q[2]) > 1e-12 else 0.0
    Rz = gimbal_frame(theta_1, theta_2).T @ R_bi
    return theta_1, theta_2, math.atan2(float(Rz[1, 0]), float(Rz[0, 0]))


def joint_rates(R_bi: Array, m_omega: Array, omega_b: Array) -> tuple[float, float, float]:
    """(theta_1', theta_2', phi') [rad/s] of a VA in state (Q_i = R_bi, m_omega: its absolute
    angular velocity in I_i) on a base turning at omega_b (I_b): the encoders' rates and the spin
    rate relative to the inner frame (what the ESC measures). Singular at the lock."""
    theta_1, theta_2, phi = joint_angles(R_bi)
    G = gimbal_frame(theta_1, theta_2)
    # the VA's angular velocity relative to the base, in the gimbal frame:
    # R_y(theta_2)^T e_x theta_1' + e_y theta_2' + e_z phi' = (c2 theta_1', theta_2', s2 theta_1' + phi')
    w = so3.rot_z(phi) @ m_omega - G.T @ omega_b
    th1_dot = w[0] / math.cos(theta_2)
    return th1_dot, float(w[1]), float(w[2] - th1_dot * math.sin(theta_2))


def va_from_joints(theta_1: float, theta_2: float, theta_1_dot: float, theta_2_dot: float, spin_rad_s: float,
                   omega_b: Array) -> tuple[Array, Array]:
    """What the controller needs of a VA, from what can be measured: (G_i as a quaternion, the
    VA's absolute angular velocity in G_i). The inverse of :func:`joint_angles` and
    :func:`joint_rates` up to the spin phase."""
    G = gimbal_frame(theta_1, theta_2)
    c2, s2 = math.cos(theta_2), math.sin(theta_2)
    w_rel = np.array([c2 * theta_1_dot, theta_2_dot, s2 * theta_1_dot + spin_rad_s])
    return so3.rot_to_quat(G), G.T @ np.asarray(omega_b, dtype=float) + w_rel


def lock_margin_deg(R_bi: Array) -> float:
    """How far the thrust axis is from the gimbal lock (+-a, the outer joint's axis) [deg]."""
    return math.degrees(math.acos(min(1.0, abs(float(A_OUTER @ R_bi[:, 2])))))
