"""Flight modes as MAVLink shows them: PX4's custom-mode layout (main << 16 | sub << 24).

MAVSDK decodes and sets modes this way for every autopilot that is not ArduPilot, and
QGroundControl's generic plugin shows them; docs/mavlink.md has the table.
"""

from __future__ import annotations

from dataclasses import dataclass

from tricopter_common.messages import FlightMode

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

TO_PX4: dict[FlightMode, tuple[int, int]] = {
    FlightMode.IDLE: (MAIN_AUTO, SUB_READY),
    FlightMode.TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF),
    FlightMode.HOLD: (MAIN_AUTO, SUB_LOITER),
    FlightMode.OFFBOARD: (MAIN_OFFBOARD, 0),
    FlightMode.LAND: (MAIN_AUTO, SUB_LAND),
    FlightMode.RETURN: (MAIN_AUTO, SUB_RTL),
    FlightMode.MISSION: (MAIN_AUTO, SUB_MISSION),
    FlightMode.TRAJECTORY: (MAIN_AUTO, SUB_MISSION),
}


def custom_mode(mode: FlightMode) -> int:
    main, sub = TO_PX4[mode]
    return (main << 16) | (sub << 24)


def from_px4(main: int, sub: int) -> FlightMode | None:
    """The flight mode a DO_SET_MODE (p2 main, p3 sub) asks for; None if this vehicle has none."""
    if main == MAIN_OFFBOARD:
        return FlightMode.OFFBOARD
    if main == MAIN_AUTO:
        return {SUB_TAKEOFF: FlightMode.TAKEOFF, SUB_LOITER: FlightMode.HOLD, SUB_MISSION: FlightMode.MISSION,
                SUB_RTL: FlightMode.RETURN, SUB_LAND: FlightMode.LAND}.get(sub)
    if main == MAIN_POSCTL:  # position control without sticks: hold
        return FlightMode.HOLD
    return None


# --- MAVLink standard modes (AVAILABLE_MODES, CURRENT_MODE, MAV_CMD_DO_SET_STANDARD_MODE) -------------
# MAV_STANDARD_MODE values; the development dialect has them, the numbers are the spec's.
STD_NON_STANDARD, STD_POSITION_HOLD, STD_SAFE_RECOVERY, STD_MISSION, STD_LAND, STD_TAKEOFF = 0, 1, 5, 6, 7, 8
PROP_NOT_USER_SELECTABLE = 2  # MAV_MODE_PROPERTY_NOT_USER_SELECTABLE


@dataclass(frozen=True)
class AvailableMode:
    mode: FlightMode
    standard: int
    name: str
    properties: int = 0


# Every mode the vehicle has, in AVAILABLE_MODES order (index = position + 1). Return is the
# standard SAFE_RECOVERY (PX4 maps its RTL there too); offboard has no standard mode.
AVAILABLE: tuple[AvailableMode, ...] = (
    AvailableMode(FlightMode.HOLD, STD_POSITION_HOLD, "Hold"),
    AvailableMode(FlightMode.TAKEOFF, STD_TAKEOFF, "Takeoff"),
    AvailableMode(FlightMode.LAND, STD_LAND, "Land"),
    AvailableMode(FlightMode.RETURN, STD_SAFE_RECOVERY, "Return"),
    AvailableMode(FlightMode.MISSION, STD_MISSION, "Mission"),
    AvailableMode(FlightMode.OFFBOARD, STD_NON_STANDARD, "Offboard"),
    AvailableMode(FlightMode.IDLE, STD_NON_STANDARD, "Ready", PROP_NOT_USER_SELECTABLE),
)


def standard_mode(mode: FlightMode) -> int:
    """The MAV_STANDARD_MODE of a flight mode (0: none)."""
    return next((a.standard for a in AVAILABLE if a.mode == mode), STD_NON_STANDARD)


def from_standard(std: int) -> FlightMode | None:
    """The flight mode a DO_SET_STANDARD_MODE asks for; None if this vehicle has none."""
    if std == STD_NON_STANDARD:
        return None
    return next((a.mode for a in AVAILABLE if a.standard == std), None)
