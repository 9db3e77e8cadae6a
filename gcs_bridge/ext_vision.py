"""External vision from MAVLink (PX4's "EV fusion"): VISION_POSITION_ESTIMATE (#102) and ODOMETRY
(#331) from a GCS or a companion's motion-capture bridge, checked and turned into the EXT_VISION
message the autopilot hands to its estimator (EKF_EV_SRC says whether it does). Pure: a message
and the bridge's simulated time in, a pose in the internal frames or a refusal out; every frame
change is gcs_bridge.ned's.

What is taken, as PX4's mavlink_receiver does:

- VISION_POSITION_ESTIMATE: x, y, z in LOCAL_NED, roll, pitch, yaw (ZYX, body FRD in NED), the
  covariance (upper-right triangle of x, y, z, roll, pitch, yaw).
- ODOMETRY: frame_id LOCAL_NED or LOCAL_FRD (taken as aligned with LOCAL_NED: the estimator has no
  heading offset between the two; PX4 estimates one), x, y, z, q (w, x, y, z: body FRD -> frame),
  pose_covariance. Its twist (velocity, rates) is not fused. estimator_type VISION, VIO, MOCAP or
  UNKNOWN (an AUTOPILOT or GNSS odometry, e.g. a vehicle's own ODOMETRY looped back by a router, is
  not vision); quality -1 (the sender says it failed) is refused.

The 1-sigma sent on are the square roots of the largest position and the largest attitude
variance on the covariance's diagonal; a covariance marked unknown (NaN first entry) or all zero
(what a sender that fills nothing sends, and VISION_POSITION_ESTIMATE without its extension)
leaves them NaN, which means the estimator's default. A negative or non-finite variance refuses
the message.

Capture time (the vehicle's simulated time): the message's own timestamp (usec, time_usec) when it
is a plausible time on the vehicle's clock, within the last CAPTURE_WINDOW_S of the simulated time
the bridge knows (the client took it from the vehicle's messages: time_boot_ms, time_usec,
TIMESYNC); otherwise (0, a UNIX time, a clock of its own) the arrival time at the bridge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from tricopter_common import so3
from tricopter_common.messages import EvSource

A = mavlink
CAPTURE_WINDOW_S = 0.5  # a timestamp this far behind the bridge's simulated time is the vehicle's clock
CAPTURE_AHEAD_S = 1e-3  # and this far ahead (rounding of the client's us)
POS_MAX_M = 1e4  # farther from the origin: out of range (the local frame's flat-earth map is km-scale)
Q_NORM_TOL = 1e-3  # |q| within this of 1, as attitude setpoints
EULER_MAX_RAD = 2.0 * math.pi
ODOMETRY_FRAMES = (A.MAV_FRAME_LOCAL_NED, A.MAV_FRAME_LOCAL_FRD)
VISION_ESTIMATORS = (A.MAV_ESTIMATOR_TYPE_UNKNOWN, A.MAV_ESTIMATOR_TYPE_VISION, A.MAV_ESTIMATOR_TYPE_VIO,
                     A.MAV_ESTIMATOR_TYPE_MOCAP)
QUALITY_FAILED = -1


class EvRefused(ValueError):
    """An external pose is refused; ``reason`` is a short stable key for counting."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class ExtPose:
    """A checked external pose in the internal frames."""

    t_capture_s: float  # the vehicle's simulated time
    stamped: bool  # the message's own timestamp was used (else the arrival time)
    pos_w: NDArray[np.float64]  # world ENU [m]
    q_wb: NDArray[np.float64]  # (w, x, y, z), body FLU -> world ENU
    pos_sigma_m: float  # NaN: not given
    att_sigma_rad: float  # NaN: not given
    source: EvSource

    def record(self) -> dict:
        """The EXT_VISION payload's fields (its header's t_ns is the capture time)."""
        return {"pos_w": self.pos_w, "q_wb": self.q_wb, "pos_sigma_m": self.pos_sigma_m,
                "att_sigma_rad": self.att_sigma_rad, "source": int(self.source)}


def capture_time(usec: int, now_s: float) -> tuple[float, bool]:
    """(capture time [s of simulated time], whether the timestamp was used): the rule above."""
    t = usec * 1e-6
    if now_s - CAPTURE_WINDOW_S <= t <= now_s + CAPTURE_AHEAD_S:
        return t, True
    return now_s, False


def sigmas_from_covariance(urt) -> tuple[float, float]:
    """(position, attitude) 1-sigma from a 21-float pose covariance (NaN: not given)."""
    c = np.asarray(urt, dtype=float)
    if c.size == 0 or math.isnan(c[0]):
        return math.nan, math.nan
    d = ned.urt_diagonal(c)
    if not np.all(np.isfinite(d)) or np.any(d < 0.0):
        raise EvRefused("bad_covariance", f"diagonal {np.array2string(d, precision=3)}")
    pos, att = float(d[:3].max()), float(d[3:].max())
    return (math.sqrt(pos) if pos > 0 else math.nan), (math.sqrt(att) if att > 0 else math.nan)


def _position(x: float, y: float, z: float) -> NDArray[np.float64]:
    p_ned = np.array([x, y, z], dtype=float)
    if not np.all(np.isfinite(p_ned)):
        raise EvRefused("non_finite", "position")
    if float(np.linalg.norm(p_ned)) > POS_MAX_M:
        raise EvRefused("out_of_range", f"position {np.linalg.norm(p_ned):.0f} m from the origin")
    return ned.ned_to_enu(p_ned)


def from_vision_position_estimate(m, now_s: float) -> ExtPose:
    """VISION_POSITION_ESTIMATE -> ExtPose; raises EvRefused."""
    euler = (float(m.roll), float(m.pitch), float(m.yaw))
    pos_w = _position(m.x, m.y, m.z)
    if not all(math.isfinite(a) for a in euler):
        raise EvRefused("non_finite", "roll, pitch, yaw")
    if any(abs(a) > EULER_MAX_RAD for a in euler):
        raise EvRefused("out_of_range", f"roll, pitch, yaw {euler}")
    R_enu_flu = ned.R_ned_frd_to_enu_flu(ned.from_euler_ned_frd(*euler))
    pos_sigma, att_sigma = sigmas_from_covariance(m.covariance)
    t, stamped = capture_time(int(m.usec), now_s)
    return ExtPose(t, stamped, pos_w, so3.rot_to_quat(R_enu_flu), pos_sigma, att_sigma,
                   EvSource.VISION_POSITION_ESTIMATE)


def from_odometry(m, now_s: float) -> ExtPose:
    """ODOMETRY -> ExtPose; raises EvRefused."""
    if m.frame_id not in ODOMETRY_FRAMES:
        raise EvRefused("unsupported_frame", f"frame_id {m.frame_id} (LOCAL_NED or LOCAL_FRD)")
    if m.estimator_type not in VISION_ESTIMATORS:
        raise EvRefused("not_vision", f"estimator_type {m.estimator_type}")
    if getattr(m, "quality", 0) == QUALITY_FAILED:
        raise EvRefused("quality_failed", "quality -1")
    pos_w = _position(m.x, m.y, m.z)
    q = np.array(m.q, dtype=float)
    if not np.all(np.isfinite(q)):
        raise EvRefused("non_finite", "quaternion")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > Q_NORM_TOL:
        raise EvRefused("bad_quaternion", f"|q| = {n:.4f}")
    pos_sigma, att_sigma = sigmas_from_covariance(m.pose_covariance)
    t, stamped = capture_time(int(m.time_usec), now_s)
    return ExtPose(t, stamped, pos_w, ned.quat_ned_frd_to_enu_flu(q / n), pos_sigma, att_sigma, EvSource.ODOMETRY)


DECODERS = {"VISION_POSITION_ESTIMATE": from_vision_position_estimate, "ODOMETRY": from_odometry}
