"""Faults the plant can be given, on simulated time: one vehicle's actuator and sensor faults. Pure.

- ROTOR_THRUST (rotor 0-2, value: the thrust fraction left, [0, 1]): the rotor's thrust, and its
  propeller torque b_T f_i with it, scaled (0: lost).
- VA_JAM (VA 0-2; value, value2: the joint angles theta_1, theta_2 [rad], NaN: as now): the
  gimbal's joints lock there. A stiff joint brake holds the
  gimbal frame to the base, the motors' torques about its axes are lost, the rotor spins on.
- GIMBAL_RATE_LIMIT (VA 0-2, value: the largest rate [rad/s], > 0): a brake on the gimbal's rate
  relative to the base above it.
- ACTUATOR_STUCK (torque 0-8, VA i axis k at 3i+k; value: the torque [N m], NaN: the one applied
  now): that torque is held whatever the command.
- SENSOR_DROPOUT (a Sensor): its samples stop (vision, GNSS, barometer, magnetometer).
- CLEAR: every fault cleared.

The jam's brake is a PD on the gimbal frame's attitude error at 60 Hz, critically damped, on the
VA's transverse inertia about its pivot, evaluated once a control period (a zero-order hold at
1 kHz: 0.38 rad per period, well inside stability). It acts through the gimbal's torque input,
so the plant's gimbal torque limit bounds it (0.14 rad of deflection at 0.5 N m).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tricopter_common import gimbal, so3
from tricopter_common.faults import SENSOR_NEW, Fault, FaultKind, Sensor
from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.params import VehicleParams

__all__ = ["Fault", "FaultKind", "Sensor", "VehicleFaults"]

JAM_HZ = 60.0
RATE_BRAKE_TAU_S = 0.005


class VehicleFaults:
    """One vehicle's active faults: they change its torques (:meth:`torques`), its rotors' thrust
    fractions (``rotor_k``, for the plant kernel) and its readings (:meth:`readings`)."""

    def __init__(self, vehicle: VehicleParams) -> None:
        j_t = float(vehicle.J_p[0, 0] + vehicle.m_p * vehicle.d ** 2)  # transverse inertia about the pivot
        w_n = 2.0 * math.pi * JAM_HZ
        self._kp, self._kd = j_t * w_n * w_n, 2.0 * j_t * w_n
        self._c_rate = j_t / RATE_BRAKE_TAU_S
        self.rotor_k = np.ones(N_VA)
        self._clear()

    def _clear(self) -> None:
        self.rotor_k[:] = 1.0  # in place: a fleet's row of thrust fractions may be this array
        self.jam_G: list[NDArray[np.float64] | None] = [None] * N_VA  # gimbal frames held (VA -> base)
        self.rate_limit = np.full(N_VA, math.inf)
        self.stuck = np.full(3 * N_VA, math.nan)
        self.dropped: set[Sensor] = set()
        self.active: list[Fault] = []

    @property
    def any(self) -> bool:
        return bool(self.active)

    def apply(self, f: Fault, y: NDArray[np.float64], u_now: NDArray[np.float64]) -> None:
        """Make fault f active, given the state and the torques applied now."""
        k, i = f.kind, f.instance
        if k == FaultKind.CLEAR:
            self._clear()
            return
        if k == FaultKind.ROTOR_THRUST:
            self.rotor_k[i] = f.value
        elif k == FaultKind.VA_JAM:
            if math.isnan(f.value) or math.isnan(f.value2):
                th1, th2, _ = gimbal.joint_angles(so3.quat_to_rot(y[va_q(i)]))
            self.jam_G[i] = gimbal.gimbal_frame(th1 if math.isnan(f.value) else f.value,
                                                th2 if math.isnan(f.value2) else f.value2)
        elif k == FaultKind.GIMBAL_RATE_LIMIT:
            self.rate_limit[i] = f.value
        elif k == FaultKind.ACTUATOR_STUCK:
            self.stuck[i] = float(u_now[i]) if math.isnan(f.value) else f.value
        elif k == FaultKind.SENSOR_DROPOUT:
            self.dropped.add(Sensor(i))
        self.active.append(f)

    def torques(self, y: NDArray[np.float64], u: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """The torques the faulty actuators apply for the commanded u (about the gimbal axes), into out."""
        out[:] = u
        w_b = y[STATE.W]
        for i in range(N_VA):
            G_hold, lim = self.jam_G[i], self.rate_limit[i]
            if G_hold is None and not math.isfinite(lim):
                continue
            Qi = so3.quat_to_rot(y[va_q(i)])
            phi = gimbal.joint_angles(Qi)[2]
            G = Qi @ so3.rot_z(-phi)
            w_rel_g = so3.rot_z(phi) @ (y[va_w(i)] - Qi.T @ w_b)  # the VA's rate relative to the base, in G
            if G_hold is not None:
                e = so3.vee(G_hold.T @ G - G.T @ G_hold)  # small-angle attitude error of G from G_hold
                out[3 * i] = -self._kp * e[0] - self._kd * w_rel_g[0]
                out[3 * i + 1] = -self._kp * e[1] - self._kd * w_rel_g[1]
            else:
                r = math.hypot(w_rel_g[0], w_rel_g[1])
                if r > lim:
                    over = (r - lim) / r
                    out[3 * i] -= self._c_rate * over * w_rel_g[0]
                    out[3 * i + 1] -= self._c_rate * over * w_rel_g[1]
        held = ~np.isnan(self.stuck)
        if held.any():
            out[held] = self.stuck[held]

    def readings(self, r: NDArray[np.float64]) -> None:
        """Drop the samples of the sensors that are out (in place)."""
        for s in self.dropped:
            r[SENSOR_NEW[s]] = 0.0

