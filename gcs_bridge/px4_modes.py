"""Flight modes as MAVLink shows them: PX4's custom-mode layout (main << 16 | sub << 24).

MAVSDK decodes and sets modes this way for every autopilot that is not ArduPilot, and
QGroundControl's generic plugin shows them; docs/mavlink.md has the table.
"""

from __future__ import annotations

from dataclasses import dataclass

from tricopter_common.messages import FlightMode

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND, SUB_FOLLOW_TARGET = 1, 2, 3, 4, 5, 6, 8
SUB_POSCTL, SUB_POSCTL_ORBIT, SUB_POSCTL_SLOW = 0, 1, 2  # PX4_CUSTOM_SUB_MODE_POSCTL

TO_PX4: dict[FlightMode, tuple[int, int]] = {
    FlightMode.IDLE: (MAIN_AUTO, SUB_READY),
    FlightMode.TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF),
    FlightMode.HOLD: (MAIN_AUTO, SUB_LOITER),
    FlightMode.OFFBOARD: (MAIN_OFFBOARD, 0),
    FlightMode.LAND: (MAIN_AUTO, SUB_LAND),
    FlightMode.RETURN: (MAIN_AUTO, SUB_RTL),
    FlightMode.MISSION: (MAIN_AUTO, SUB_MISSION),
    FlightMode.TRAJECTORY: (MAIN_AUTO, SUB_MISSION),
    FlightMode.POSCTL: (MAIN_POSCTL, SUB_POSCTL),
    FlightMode.ALTCTL: (MAIN_ALTCTL, 0),
    FlightMode.ORBIT: (MAIN_POSCTL, SUB_POSCTL_ORBIT),
    FlightMode.FOLLOW: (MAIN_AUTO, SUB_FOLLOW_TARGET),
}
assert set(TO_PX4) == set(FlightMode), "every mode shows as a custom mode"

ANY_SUB = -1
# What a DO_SET_MODE (main, sub) selects, as PX4's commander reads it (Commander.cpp, DO_SET_MODE);
# (main, ANY_SUB): whatever the sub-mode. PX4 takes every POSCTL sub-mode but SLOW as POSCTL, ORBIT's
# too: orbit is entered by MAV_CMD_DO_ORBIT (or the standard mode ORBIT), never by its custom mode.
# None: a mode PX4 has and this vehicle has not (POSCTL.SLOW), refused.
FROM_PX4: dict[tuple[int, int], FlightMode | None] = {
    (MAIN_ALTCTL, ANY_SUB): FlightMode.ALTCTL,
    (MAIN_POSCTL, ANY_SUB): FlightMode.POSCTL,
    (MAIN_POSCTL, SUB_POSCTL_SLOW): None,
    (MAIN_OFFBOARD, ANY_SUB): FlightMode.OFFBOARD,
    (MAIN_AUTO, SUB_TAKEOFF): FlightMode.TAKEOFF,
    (MAIN_AUTO, SUB_LOITER): FlightMode.HOLD,
    (MAIN_AUTO, SUB_MISSION): FlightMode.MISSION,
    (MAIN_AUTO, SUB_RTL): FlightMode.RETURN,
    (MAIN_AUTO, SUB_LAND): FlightMode.LAND,
    (MAIN_AUTO, SUB_FOLLOW_TARGET): FlightMode.FOLLOW,
}


def custom_mode(mode: FlightMode) -> int:
    main, sub = TO_PX4[mode]
    return (main << 16) | (sub << 24)


def from_px4(main: int, sub: int) -> FlightMode | None:
    """The flight mode a DO_SET_MODE (p2 main, p3 sub) asks for; None if this vehicle has none."""
    if (main, sub) in FROM_PX4:
        return FROM_PX4[(main, sub)]
    return FROM_PX4.get((main, ANY_SUB))


# --- MAVLink standard modes (AVAILABLE_MODES, CURRENT_MODE, MAV_CMD_DO_SET_STANDARD_MODE) -------------
# MAV_STANDARD_MODE values; the development dialect has them, the numbers are the spec's.
STD_NON_STANDARD, STD_POSITION_HOLD, STD_ORBIT, STD_CRUISE, STD_ALTITUDE_HOLD = 0, 1, 2, 3, 4
STD_SAFE_RECOVERY, STD_MISSION, STD_LAND, STD_TAKEOFF = 5, 6, 7, 8
PROP_NOT_USER_SELECTABLE = 2  # MAV_MODE_PROPERTY_NOT_USER_SELECTABLE


@dataclass(frozen=True)
class AvailableMode:
    mode: FlightMode
    standard: int
    name: str
    properties: int = 0


# Every mode the vehicle has, in AVAILABLE_MODES order (index = position + 1), with PX4's standard
# modes for a multicopter (src/lib/modes/standard_modes.hpp): POSCTL is POSITION_HOLD, ALTCTL
# ALTITUDE_HOLD, ORBIT ORBIT, RTL SAFE_RECOVERY; HOLD (AUTO.LOITER), follow-target and offboard have
# none. The names are PX4's (src/lib/modes/ui.hpp), sent for the non-standard ones only.
AVAILABLE: tuple[AvailableMode, ...] = (
    AvailableMode(FlightMode.POSCTL, STD_POSITION_HOLD, "Position"),
    AvailableMode(FlightMode.ALTCTL, STD_ALTITUDE_HOLD, "Altitude"),
    AvailableMode(FlightMode.HOLD, STD_NON_STANDARD, "Hold"),
    AvailableMode(FlightMode.TAKEOFF, STD_TAKEOFF, "Takeoff"),
    AvailableMode(FlightMode.LAND, STD_LAND, "Land"),
    AvailableMode(FlightMode.RETURN, STD_SAFE_RECOVERY, "Return"),
    AvailableMode(FlightMode.MISSION, STD_MISSION, "Mission"),
    AvailableMode(FlightMode.ORBIT, STD_ORBIT, "Orbit"),
    AvailableMode(FlightMode.FOLLOW, STD_NON_STANDARD, "Follow Target"),
    AvailableMode(FlightMode.OFFBOARD, STD_NON_STANDARD, "Offboard"),
    AvailableMode(FlightMode.IDLE, STD_NON_STANDARD, "Ready", PROP_NOT_USER_SELECTABLE),
)
_STANDARD = [a.standard for a in AVAILABLE if a.standard != STD_NON_STANDARD]
assert len(set(_STANDARD)) == len(_STANDARD), "a standard mode selects one flight mode"


def standard_mode(mode: FlightMode) -> int:
    """The MAV_STANDARD_MODE of a flight mode (0: none)."""
    return next((a.standard for a in AVAILABLE if a.mode == mode), STD_NON_STANDARD)


def from_standard(std: int) -> FlightMode | None:
    """The flight mode a DO_SET_STANDARD_MODE asks for; None if this vehicle has none."""
    if std == STD_NON_STANDARD:
        return None
    return next((a.mode for a in AVAILABLE if a.standard == std), None)
