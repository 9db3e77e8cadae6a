"""The sticks and the target to follow in: MANUAL_CONTROL becomes a MANUAL record, FOLLOW_TARGET a
TARGET record (tricopter_common.messages), as PX4's receiver reads them
(src/modules/mavlink/mavlink_receiver.cpp, handle_message_manual_control and _follow_target).

MANUAL_CONTROL, PX4's normalisation (its manual_control_setpoint): pitch = x / 1000, roll = y / 1000,
yaw = r / 1000 (each axis in [-1000, 1000]), throttle = z / 500 - 1 (z in [0, 1000], 500 centred:
PX4 keeps MAVLink's old throttle range); aux1..6 = aux / 1000 where ``enabled_extensions`` has
their bit (2..7) and the value is in [-1000, 1000]. An axis out of its range, INT16_MAX ("invalid"
in the spec) among them, is 0, as PX4 leaves it unset; so every value is in [-1, 1]. The buttons
are ``buttons | buttons2 << 16`` (PX4 passes on ``buttons`` only). PX4 takes a message whose
``target`` is this system or 0.

FOLLOW_TARGET: latitude and longitude (degE7) and altitude AMSL [m] to world ENU at the home
(gcs_bridge/ned.py); the velocity (NED -> ENU) only where ``est_capabilities`` has VEL (bit 1, the
spec's) and it is finite. PX4 uses the velocity whenever it is finite; MAVSDK's follow-me sets only
POS, so its velocities are not used here and the follower derives the target's velocity from its
positions. A position out of range or not finite is refused (PX4 takes anything).

Pure: a received message (pymavlink's, or anything with its fields) in, a record (a dict of the
kind's fields) or a :class:`Refused` out.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_bridge import ned
from tricopter_common.params import HomePosition

Record = dict[str, Any]  # MANUAL or TARGET fields, for messages.encode
TEXT_EVERY_S = 1.0  # a refused target's STATUSTEXT at most this often per sender (wall clock)
N_AUX = 6
AUX_FIRST_BIT = 2  # enabled_extensions: bit 0 pitch-only, bit 1 roll-only (not used), bits 2..7 aux1..6
AUX_LIMIT = 1000


@dataclass(frozen=True)
class Axis:
    """One stick: ``field`` of the MANUAL record from MANUAL_CONTROL's ``source``, taken when in
    [lo, hi] as ``source * scale + offset`` (else 0)."""

    field: str
    source: str
    lo: int
    hi: int
    scale: float
    offset: float = 0.0

    def of(self, m: Any) -> float:
        raw = int(getattr(m, self.source))
        return raw * self.scale + self.offset if self.lo <= raw <= self.hi else 0.0


AXES = (Axis("pitch", "x", -1000, 1000, 1e-3), Axis("roll", "y", -1000, 1000, 1e-3),
        Axis("throttle", "z", 0, 1000, 1.0 / 500.0, -1.0), Axis("yaw", "r", -1000, 1000, 1e-3))


class FollowCapability(enum.IntFlag):
    """FOLLOW_TARGET ``est_capabilities``: which of its fields hold data (the MAVLink spec)."""

    POS = 1
    VEL = 2
    ACCEL = 4
    ATT_RATES = 8


@dataclass(frozen=True)
class Refused:
    """Why a message is not taken: ``key`` (stable: counters) and the text for the sender (a
    STATUSTEXT, at most 50 characters)."""

    key: str
    text: str


def addressed_to(m: Any, sysid: int) -> bool:
    """A MANUAL_CONTROL for this system: its ``target``, or 0 (PX4 takes both)."""
    return int(m.target) in (0, sysid)


def manual(m: Any, link: int) -> Record:
    """The MANUAL record of a MANUAL_CONTROL that came on bridge link ``link`` (0 GCS, 1 API)."""
    rec: Record = {a.field: a.of(m) for a in AXES}
    enabled = int(getattr(m, "enabled_extensions", 0))
    aux, extensions = [0.0] * N_AUX, 0
    for i in range(N_AUX):
        raw = int(getattr(m, f"aux{i + 1}", 0))
        if enabled >> (AUX_FIRST_BIT + i) & 1 and -AUX_LIMIT <= raw <= AUX_LIMIT:
            aux[i], extensions = raw / AUX_LIMIT, extensions | 1 << i
    rec.update(aux=aux, extensions=extensions, buttons=(int(m.buttons) | int(getattr(m, "buttons2", 0)) << 16),
               link=min(link, 0xFF), sender=m.get_srcSystem() & 0xFF)
    return rec


def target(m: Any, home: HomePosition) -> Record | Refused:
    """The TARGET record of a FOLLOW_TARGET, or why it is refused."""
    lat, lon, alt = int(m.lat) * 1e-7, int(m.lon) * 1e-7, float(m.alt)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return Refused("bad_latlon", "follow target refused: lat/lon out of range")
    if not math.isfinite(alt):
        return Refused("bad_alt", "follow target refused: altitude not finite")
    rec: Record = {"pos_w": ned.global_to_local_enu(lat, lon, alt, home), "vel_w": np.zeros(3), "vel_valid": 0}
    vel = np.asarray(m.vel, dtype=float)
    if int(m.est_capabilities) & FollowCapability.VEL and np.all(np.isfinite(vel)):
        rec["vel_w"], rec["vel_valid"] = ned.ned_to_enu(vel), 1
    return rec
