"""A force + attitude setpoint from pymavlink (docs/mavlink.md "Force + attitude").

SET_ATTITUDE_TARGET's ``thrust_body`` extension and its type-mask bit THRUST_BODY_SET (32) are in
the MAVLink spec but not in pymavlink 2.4.50's dialects, which cannot encode them. This frames the
message by hand, signed when ``mav`` signs, so a pymavlink script can command a body force::

    from pymavlink import mavutil
    from sitl.force_setpoint import set_attitude_target_force

    m = mavutil.mavlink_connection("udpin:127.0.0.1:14540")
    m.wait_heartbeat()
    # level, heading north, 1.2 x the hover force up (FRD: -z); 1 is the rotors' largest total force
    m.write(set_attitude_target_force(m.mav, m.target_system, (1, 0, 0, 0), (0.0, 0.0, -0.47)))

MAVSDK sends the same message with its MavlinkDirect plugin (its dialect has the field).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from gcs_bridge.link import raw_v2_frame

SET_ATTITUDE_TARGET_ID, SET_ATTITUDE_TARGET_CRC_EXTRA = 82, 49
THRUST_BODY_SET = 32  # ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET
RATES_IGNORED = 0b111  # body roll, pitch and yaw rates


def set_attitude_target_force(mav, target_system: int, q_ned_frd: Sequence[float],
                              thrust_body_frd: Sequence[float], target_component: int = 1,
                              time_boot_ms: int = 0) -> bytes:
    """The frame of a SET_ATTITUDE_TARGET with attitude ``q_ned_frd`` (w, x, y, z: FRD body in
    NED) and ``thrust_body_frd`` (body FRD, each in [-1, 1], 1 the rotors' largest total force),
    body rates ignored. ``mav``: the sender's pymavlink ``MAVLink`` object (its ids, sequence and
    signing)."""
    if len(q_ned_frd) != 4 or len(thrust_body_frd) != 3:
        raise ValueError("q_ned_frd has 4 components and thrust_body_frd 3")
    mask = RATES_IGNORED | THRUST_BODY_SET
    payload = struct.pack("<I4f4f3B3f", time_boot_ms & 0xFFFFFFFF, *map(float, q_ned_frd), 0.0, 0.0, 0.0, 0.0,
                          target_system, target_component, mask, *map(float, thrust_body_frd))
    return raw_v2_frame(mav, SET_ATTITUDE_TARGET_ID, SET_ATTITUDE_TARGET_CRC_EXTRA, payload)
