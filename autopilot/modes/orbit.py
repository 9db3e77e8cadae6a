"""ORBIT: circle a centre (MAV_CMD_DO_ORBIT), PX4's FlightTaskOrbit as this vehicle flies it.

Each control period, from the reference's own position (not the measured one, so the circle is
smooth): the velocity is the tangential speed along the circle plus a radial correction
(``K_RADIAL`` per second of the radius error), with the centripetal acceleration as feed-forward;
the height is the centre's. The speed is capped so the centripetal acceleration stays within
A_CENTRIPETAL_MAX (PX4: v^2 <= 2 r... its ``_acceleration_max``) and REF_A_MAX / 2.

The heading (:class:`OrbitYaw`, PX4's ORBIT_YAW_BEHAVIOUR) turns about world up at the circle's
rate plus a correction toward the heading asked for; the tilt the vehicle had when the orbit began
is kept (a holonomic vehicle may circle rolled or upside down). HOLD_INITIAL_HEADING keeps the
whole attitude, UNCONTROLLED lets the heading stay, RC_CONTROLLED takes the yaw stick's rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.flight_reference import AttitudeDemand
from autopilot.velocity_path import Demand
from tricopter_common.messages import OrbitYaw

Array = NDArray[np.float64]
K_RADIAL = 1.0  # [1/s] the radial correction (PX4's)
K_HEADING = 2.0  # [1/s] the heading correction toward the yaw behaviour's heading
A_CENTRIPETAL_MAX = 2.0  # [m/s^2]
RADIUS_MIN_M = 1.0  # PX4's
DEFAULT_RADIUS_M = 1.0  # a first orbit with no radius
DEFAULT_SPEED_M_S = 1.0


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class Orbit:
    """The circle: centre (world ENU), radius (> 0 clockwise seen from above), tangential speed, heading."""

    centre_w: Array
    radius_m: float
    speed_m_s: float
    yaw: OrbitYaw

    @property
    def clockwise(self) -> bool:
        return self.radius_m > 0

    def capped_speed(self, a_max: float) -> float:
        r = abs(self.radius_m)
        return min(abs(self.speed_m_s), math.sqrt(min(A_CENTRIPETAL_MAX, 0.5 * a_max) * r))

    def command(self, x_ref_w: Array, heading_rad: float, a_max: float,
                yaw_stick_rate: float = 0.0) -> tuple[Demand, AttitudeDemand]:
        """The demand this period, from the reference's position and heading."""
        c = self.centre_w
        dx, dy = float(x_ref_w[0] - c[0]), float(x_ref_w[1] - c[1])
        d = math.hypot(dx, dy)
        ux, uy = (dx / d, dy / d) if d > 1e-6 else (1.0, 0.0)
        r = abs(self.radius_m)
        v = self.capped_speed(a_max)
        # clockwise seen from above (ENU z up): the tangent is the radial unit turned by -90 deg
        tx, ty = (uy, -ux) if self.clockwise else (-uy, ux)
        e = r - d
        vx, vy = v * tx + K_RADIAL * e * ux, v * ty + K_RADIAL * e * uy
        ac = v * v / r if d > 1e-6 else 0.0
        demand = Demand(pos_w=(math.nan, math.nan, float(c[2])), vel_w=(vx, vy, math.nan),
                        acc_w=(-ac * ux, -ac * uy, math.nan))
        omega = (-v / r) if self.clockwise else (v / r)  # the circle's rate about up
        yb = self.yaw
        if yb is OrbitYaw.HOLD_INITIAL_HEADING:
            return demand, AttitudeDemand()  # the attitude as it was: a plan holds it
        if yb is OrbitYaw.UNCONTROLLED:
            return demand, AttitudeDemand.rates()
        if yb is OrbitYaw.RC_CONTROLLED:
            return demand, AttitudeDemand.rates(w_w=(0.0, 0.0, yaw_stick_rate))
        want = math.atan2(-uy, -ux) if yb is OrbitYaw.HOLD_FRONT_TO_CIRCLE_CENTER else math.atan2(ty, tx)
        rate = omega + K_HEADING * wrap_pi(want - heading_rad)
        return demand, AttitudeDemand.rates(w_w=(0.0, 0.0, rate))

    def status(self) -> tuple[Array, float, float]:
        """(centre, radius, speed) for ORBIT_EXECUTION_STATUS."""
        return self.centre_w.copy(), self.radius_m, self.speed_m_s


def orbit_refusal(radius_m: float, r_max: float) -> str:
    """'' if the radius can be flown (PX4: 1 m to MC_ORBIT_RAD_MAX), else why not."""
    if not math.isfinite(radius_m):
        return "radius not finite"
    if not RADIUS_MIN_M <= abs(radius_m) <= r_max:
        return f"radius {abs(radius_m):g} m outside {RADIUS_MIN_M:g} m .. MC_ORBIT_RAD_MAX"
    return ""


def new_orbit(previous: Orbit | None, args: tuple[float, ...], here_w: Array, default_yaw: int) -> Orbit:
    """The orbit a DO_ORBIT asks for: (radius, speed, yaw behaviour, centre x, y, z); NaN keeps the
    current orbit's value, or PX4's default (the radius 1 m, the speed 1 m/s, MC_ORBIT_YAW_MOD, the
    centre here)."""
    r, v, yb, cx, cy, cz = args
    prev_c = previous.centre_w if previous is not None else here_w
    radius = r if math.isfinite(r) and r != 0.0 else (previous.radius_m if previous else DEFAULT_RADIUS_M)
    speed = abs(v) if math.isfinite(v) else (previous.speed_m_s if previous else DEFAULT_SPEED_M_S)
    if math.isfinite(yb) and int(yb) != OrbitYaw.UNCHANGED:
        yaw = OrbitYaw(int(yb))
    else:
        yaw = previous.yaw if previous else OrbitYaw(default_yaw)
    centre = np.array([cx if math.isfinite(cx) else prev_c[0], cy if math.isfinite(cy) else prev_c[1],
                       cz if math.isfinite(cz) else (prev_c[2] if previous else here_w[2])])
    return Orbit(centre, radius, speed, yaw)
