"""Flight modes: the transition table (table.py), the land detector (land_detector.py), the offboard
contract (offboard.py), the sticks (sticks.py), orbit (orbit.py), follow-me (follow.py) and the
flight manager that runs them (manager.py)."""

from autopilot.modes.land_detector import LND_CONTACT_M, LND_CONTACT_SLOW, tilt_deg
from autopilot.modes.manager import (
    ACTIONS,
    FORCE_FRESH_S,
    GUARD_CHECKS,
    STEPS,
    FlightManager,
    Output,
    OutputKind,
    level_with_yaw,
)
from autopilot.modes.offboard import SP_FRESH_S
from autopilot.modes.table import (
    AIRBORNE,
    ANY_MODE,
    COMMAND_TRIGGERS,
    FAILSAFE_TRIGGERS,
    GROUND_MODES,
    MODE_TRIGGERS,
    TRANSITION_OF,
    TRANSITIONS,
    Act,
    Args,
    Guard,
    Transition,
    Trigger,
    command_args,
    transitions_markdown,
)

__all__ = ["ACTIONS", "AIRBORNE", "ANY_MODE", "COMMAND_TRIGGERS", "FAILSAFE_TRIGGERS", "FORCE_FRESH_S", "GROUND_MODES",
           "GUARD_CHECKS", "LND_CONTACT_M", "LND_CONTACT_SLOW", "MODE_TRIGGERS", "SP_FRESH_S", "STEPS", "TRANSITIONS",
           "TRANSITION_OF", "Act", "Args", "FlightManager", "Guard", "Output", "OutputKind", "Transition", "Trigger",
           "command_args", "level_with_yaw", "tilt_deg", "transitions_markdown"]
