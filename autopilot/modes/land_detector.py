"""The land detector: where the lowest foot is, whether the vehicle rests on the ground, whether a
descent has touched it. Pure functions of the state; the flight manager keeps the timers.

PX4's stages, as this vehicle has them: "ground contact" (the descent slowed below
LND_CONTACT_SLOW x LND_SPEED, and either the lowest foot within LND_CONTACT_M of the ground or,
for LND_LOW_T_S, a commanded upward thrust below LND_LOW_THRUST of the weight, the mean descent
over that time slowed as well: PX4's ``MulticopterLandDetector`` low-thrust test, which needs no
altitude), then "landed" after LND_DET_T
at rest (:func:`at_rest`). Once a contact has idled the rotors, rest needs no altitude either
(:func:`still`, :func:`imu_at_rest`): a vehicle on idle rotors that is not falling is held up by the
ground. So a landing ends on an estimate whose height is off or drifting, as PX4's does without
position aiding. "On the ground" anywhere in the code means this detector's answer, never the
flight mode's.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tricopter_common import so3
from tricopter_common.layout import STATE

LND_CONTACT_M = 0.05  # the lowest foot this close to the ground: contact
LND_CONTACT_SLOW = 0.3  # ... while descending slower than this share of LND_SPEED
REST_V_M_S = 0.2  # at rest: slower than this
REST_W_RAD_S = 0.5  # ... and turning slower than this
LND_LOW_THRUST = 0.3  # PX4's LNDMC_LOW_T_THR: a commanded upward thrust below this share of the weight ...
LND_LOW_T_S = 0.3  # ... this long, the mean descent stopped: ground contact (PX4: 1/3 of LNDMC_TRIG_TIME)
IMU_REST_ACC_M_S2 = 0.5  # at rest by the IMU: the specific force this close to g (free fall on idle rotors: ~0) ...
EDGE_HOLD_TILT_DEG = 30.0  # on two rotors, the ground hold waits for the base to turn onto its feet
LIFTOFF_CLEAR_M = 0.5  # a lift-off flies level until the lowest foot is this high


def tilt_deg(R_wb: NDArray[np.float64]) -> float:
    """The angle between the body z axis and the vertical [deg]."""
    return math.degrees(math.acos(max(-1.0, min(1.0, R_wb[2, 2]))))


class LandDetector:
    """The ground at world height ``rest_z - rest_height`` under the vehicle; ``feet_b`` the points
    it stands on (body, one row each; None: the base's height alone, as if level)."""

    def __init__(self, feet_b: NDArray[np.float64] | None) -> None:
        # tuples: foot_height() runs every period in flight, where numpy's call overhead on six feet
        # (12 us) would be most of its cost
        self.feet_b = None if feet_b is None else tuple(
            tuple(float(c) for c in f) for f in np.array(feet_b, dtype=float).reshape(-1, 3))
        self._feet_min_z = 0.0 if self.feet_b is None else min(f[2] for f in self.feet_b)

    def foot_height(self, y: NDArray[np.float64], rest_z: float) -> float:
        """How far the lowest foot is above the ground [m]: the base's height above its rest height
        when level; on any attitude (a base on its edge, on two rotors) from the feet."""
        h = float(y[STATE.X][2] - rest_z)
        if self.feet_b is None:
            return h
        w, x, yq, z = y[STATE.Q].tolist()
        a, b, c = 2.0 * (x * z - w * yq), 2.0 * (yq * z + w * x), 1.0 - 2.0 * (x * x + yq * yq)  # R^T E3
        # the level rest puts the lowest foot (min z) on the ground
        return h + min(a * f[0] + b * f[1] + c * f[2] for f in self.feet_b) - self._feet_min_z

    def at_rest(self, y: NDArray[np.float64], rest_z: float) -> bool:
        """Resting on the ground: the lowest foot on it, not moving, not turning."""
        return (self.foot_height(y, rest_z) < LND_CONTACT_M and float(np.linalg.norm(y[STATE.V])) < REST_V_M_S
                and float(np.linalg.norm(y[STATE.W])) < REST_W_RAD_S)

    def contact(self, y: NDArray[np.float64], rest_z: float, lnd_speed: float) -> bool:
        """Ground contact: the lowest foot near the ground and the descent stopped."""
        return bool(self.foot_height(y, rest_z) < LND_CONTACT_M and y[STATE.V][2] > -LND_CONTACT_SLOW * lnd_speed)


def low_thrust(thrust_share: float) -> bool:
    """The controller commands less than LND_LOW_THRUST of the weight upward (``thrust_share``; NaN: not
    flying): in a landing's descent only the ground lets it (PX4's low-thrust test)."""
    return bool(thrust_share < LND_LOW_THRUST)


def descent_stopped(dz_m: float, dt_s: float, lnd_speed: float) -> bool:
    """Over a window of ``dt_s`` in which the height changed by ``dz_m``, the mean descent was slower than
    LND_CONTACT_SLOW x LND_SPEED (a mean: a base bouncing on its contact swings the velocity both ways)."""
    return dt_s > 0.0 and dz_m / dt_s > -LND_CONTACT_SLOW * lnd_speed


def still(y: NDArray[np.float64]) -> bool:
    """Not moving, not turning, by the estimate; at any height (on idle rotors: resting on something)."""
    return float(np.linalg.norm(y[STATE.V])) < REST_V_M_S and float(np.linalg.norm(y[STATE.W])) < REST_W_RAD_S


def imu_at_rest(imu: NDArray[np.float64], g: float) -> bool:
    """At rest by the IMU alone (gyro [rad/s] then accelerometer [m/s^2], body): not turning, and the
    specific force is g, which on idle rotors only a support gives (EKF2's at-rest test is of the same
    two); no estimate involved, so it holds when the estimate drifts."""
    w = float(np.linalg.norm(imu[0:3]))
    return w < REST_W_RAD_S and abs(float(np.linalg.norm(imu[3:6])) - g) < IMU_REST_ACC_M_S2


def on_feet(y: NDArray[np.float64]) -> bool:
    """Tilted less than EDGE_HOLD_TILT_DEG (a base on its edge has turned onto its feet)."""
    return tilt_deg(so3.quat_to_rot(y[STATE.Q])) < EDGE_HOLD_TILT_DEG
