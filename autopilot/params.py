"""The autopilot's run-time parameters: gains, reference limits, timeouts and failsafe settings.

One registry (name <= 16 characters, the MAVLink limit), range-checked sets that leave the old
value in place and say why, and atomic persistence (write a temp file, fsync, rename), so a crash
never leaves a half-written file.

The checks are tricopter_common.params' (:func:`check_number`), the same as the vehicle's and
the plant's configuration, and so is the error, :class:`ParameterError`; SPECS stays here, as it
is the autopilot's own list.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tricopter_common.params import (
    ParameterError,
    check_finite,
    check_name,
    check_number,
    fmt_value,
    parse_number,
)
from tricopter_common.storage import write_json_atomic

# ParameterError is re-exported: the callers of ParamStore catch what it raises from one import.
__all__ = ["BY_NAME", "SPECS", "EvSrc", "ParamSpec", "ParamStore", "ParameterError"]

MAVLINK_NAME_MAX = 16  # PARAM_VALUE.param_id is char[16]


class EvSrc(enum.IntEnum):
    """EKF_EV_SRC: where the estimator's external vision comes from (PX4's EV fusion)."""

    SIMULATED = 0  # the plant's simulated motion capture (the READING's VIS_* fields)
    MAVLINK = 1  # VISION_POSITION_ESTIMATE / ODOMETRY from a GCS or companion (the ext_vision topic)
    BOTH = 2


@dataclass(frozen=True)
class ParamSpec:
    """One MAVLink-visible parameter: its range [lo, hi] (closed), unit and meaning."""

    name: str
    default: float
    lo: float
    hi: float
    unit: str
    doc: str
    integer: bool = False
    choices: frozenset[int] | None = None  # an integer parameter's valid values, if not all of [lo, hi]

    def __post_init__(self) -> None:
        # a bad entry in SPECS fails at import, not at the first PARAM_SET (and not only without -O)
        if not 0 < len(self.name) <= MAVLINK_NAME_MAX:
            raise ParameterError(f"{self.name!r}: a MAVLink parameter name has 1 to {MAVLINK_NAME_MAX} characters")
        check_number(f"{self.name}.hi", self.hi, lo=check_finite(f"{self.name}.lo", self.lo))
        if self.choices is not None and not (self.integer and all(self.lo <= c <= self.hi for c in self.choices)):
            raise ParameterError(f"{self.name}: choices must be integers within [lo, hi]")
        self.check(self.default)

    def check(self, value: Any) -> float:
        """value as a float if it is valid for this parameter; else ParameterError saying why."""
        return self._in_choices(check_number(self.name, value, **self.limits))

    def parse(self, text: str) -> float:
        """:meth:`check` for a value given as text (``--param NAME=VALUE``)."""
        return self._in_choices(parse_number(self.name, text, **self.limits))

    def _in_choices(self, v: float) -> float:
        if self.choices is not None and int(v) not in self.choices:
            raise ParameterError(f"{self.name}: {int(v)} is not one of {', '.join(map(str, sorted(self.choices)))}"
                                 " on this vehicle")
        return v

    @property
    def limits(self) -> dict[str, Any]:
        """The keyword arguments of tricopter_common.params.check_number for this parameter."""
        return {"lo": self.lo, "hi": self.hi, "integer": self.integer, "unit": self.unit}


SPECS: tuple[ParamSpec, ...] = (
    # pose gains (9), printed Section V values (docs/model.md "Gains")
    ParamSpec("ATT_KQ_X", 2.1938, 0.01, 50.0, "N m", "attitude gain K_Q, body x"),
    ParamSpec("ATT_KQ_Y", 2.2607, 0.01, 50.0, "N m", "attitude gain K_Q, body y"),
    ParamSpec("ATT_KQ_Z", 3.6840, 0.01, 50.0, "N m", "attitude gain K_Q, body z"),
    ParamSpec("ATT_KW_X", 0.4241, 0.001, 10.0, "N m s", "rate gain K_omega, body x"),
    ParamSpec("ATT_KW_Y", 0.4371, 0.001, 10.0, "N m s", "rate gain K_omega, body y"),
    ParamSpec("ATT_KW_Z", 0.7122, 0.001, 10.0, "N m s", "rate gain K_omega, body z"),
    ParamSpec("POS_KX", 100.0, 0.1, 1000.0, "1/s^2", "position gain k_x"),
    ParamSpec("POS_KV", 20.0, 0.1, 200.0, "1/s", "velocity gain k_v"),
    # vectoring (16)-(18)
    ParamSpec("VA_GAMMA", 144.0, 1.0, 2000.0, "1/s", "sliding-surface gain gamma"),
    ParamSpec("VA_LAMBDA", 360000.0, 100.0, 1e7, "-", "sliding-surface Lambda"),
    ParamSpec("VA_ETA", 1200.0, 1.0, 1e5, "-", "sliding-surface eta"),
    # smooth references
    ParamSpec("REF_V_MAX", 2.0, 0.1, 10.0, "m/s", "reference speed limit"),
    ParamSpec("REF_A_MAX", 2.0, 0.1, 8.0, "m/s^2", "reference acceleration limit"),
    ParamSpec("REF_J_MAX", 8.0, 0.5, 50.0, "m/s^3", "reference jerk limit"),
    ParamSpec("REF_W_MAX", 1.0, 0.05, 4.0, "rad/s", "reference body-rate limit"),
    ParamSpec("REF_WDOT_MAX", 2.0, 0.05, 10.0, "rad/s^2", "reference angular-acceleration limit"),
    # flight
    ParamSpec("TKO_HEIGHT", 2.0, 0.3, 100.0, "m", "default takeoff height above home"),
    ParamSpec("LND_SPEED", 0.5, 0.1, 2.0, "m/s", "landing descent speed"),
    ParamSpec("LND_DET_T", 1.0, 0.2, 5.0, "s", "time at rest on the ground before touchdown is declared"),
    ParamSpec("IDLE_SPIN", 40.0, 10.0, 100.0, "rad/s", "propeller speed when armed on the ground"),
    ParamSpec("ARM_TILT_MAX", 30.0, 5.0, 90.0, "deg", "largest tilt at which arming is allowed"),
    ParamSpec("SP_POS_MAX", 1000.0, 1.0, 1e5, "m", "setpoint envelope: largest distance from home"),
    ParamSpec("SP_ALT_MIN", -1.0, -100.0, 0.0, "m", "setpoint envelope: lowest height above home"),
    # feasibility (autopilot/feasibility.py, docs/feasibility.md)
    ParamSpec("MOT_W_MAX", 170.0, 30.0, 1000.0, "rad/s", "rotor spin limit the feasibility check assumes"),
    ParamSpec("FEAS_MARGIN", 0.05, 0.0, 0.9, "-", "least thrust margin a setpoint must leave (1 - |F_i| / F_max)"),
    ParamSpec("NAV_ACC_RAD", 0.5, 0.05, 100.0, "m", "mission: waypoint acceptance radius when the item gives none"),
    # failsafes and timeouts (simulated time unless noted)
    ParamSpec("COM_STATE_TO", 0.5, 0.05, 10.0, "s", "plant state loss timeout (wall clock)"),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "s", "offboard setpoint loss timeout"),
    ParamSpec("COM_OBL_RC_ACT", 0, 0, 7, "-", "offboard loss action (PX4's): 0 position, 1 altitude, 3 return, "
              "4 land, 5 hold, 7 disarm", True, frozenset({0, 1, 3, 4, 5, 7})),
    ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", "armed on the ground without a takeoff: disarm after "
              "(< 0: never)"),
    ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "landed outside a landing mode: disarm after (<= 0: never)"),
    # the sticks (MANUAL_CONTROL): PX4's parameters and defaults (docs/mavlink.md "Sticks")
    ParamSpec("COM_RC_IN_MODE", 3, 0, 8, "-", "stick source: 0 RC (none here), 1 MAVLink, 2 RC or MAVLink, "
              "3 the first kept, 4 off, 5-8 link priorities", True),
    ParamSpec("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "manual control loss timeout"),
    ParamSpec("NAV_RCL_ACT", 2, 1, 6, "-", "manual control loss action: 1 hold, 2 return, 3 land, 6 disarm", True,
              frozenset({1, 2, 3, 6})),
    ParamSpec("COM_RCL_EXCEPT", 0, 0, 31, "-", "modes that ignore a manual control loss: 1 mission, 2 auto modes, "
              "4 offboard", True),
    ParamSpec("MPC_HOLD_DZ", 0.1, 0.0, 1.0, "-", "stick deadzone"),
    ParamSpec("MPC_XY_MAN_EXPO", 0.6, 0.0, 1.0, "-", "horizontal stick expo"),
    ParamSpec("MPC_Z_MAN_EXPO", 0.6, 0.0, 1.0, "-", "throttle stick expo"),
    ParamSpec("MPC_YAW_EXPO", 0.6, 0.0, 1.0, "-", "yaw stick expo"),
    ParamSpec("MPC_VEL_MANUAL", 10.0, 0.1, 20.0, "m/s", "horizontal speed at full stick (within REF_V_MAX)"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.1, 8.0, "m/s", "climb rate at full stick (within REF_V_MAX)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 4.0, "m/s", "descent rate at full stick (within REF_V_MAX)"),
    ParamSpec("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "yaw rate at full stick (within REF_W_MAX)"),
    ParamSpec("MPC_MAN_TILT_MAX", 35.0, 1.0, 70.0, "deg", "ALTCTL: the tilt whose acceleration full stick asks for"),
    ParamSpec("MAN_ATT_SW", 1, 0, 22, "-", "sticks to attitude while held: 0 off, 1-16 button N, 17-22 aux N-16",
              True),
    ParamSpec("MAN_ATT_MAX", 90.0, 5.0, 180.0, "deg", "attitude sticks: roll and pitch at full stick"),
    ParamSpec("MPC_XY_CRUISE", 5.0, 0.1, 20.0, "m/s", "auto modes' speed (within REF_V_MAX)"),
    # orbit and follow-me: PX4's
    ParamSpec("MC_ORBIT_RAD_MAX", 1000.0, 1.0, 10000.0, "m", "largest orbit radius"),
    ParamSpec("MC_ORBIT_YAW_MOD", 0, 0, 4, "-", "orbit heading: 0 to the centre, 1 initial, 2 free, 3 tangent, "
              "4 yaw stick", True),
    ParamSpec("FLW_TGT_HT", 8.0, 8.0, 100.0, "m", "follow-me: height above the target (or home)"),
    ParamSpec("FLW_TGT_DST", 8.0, 1.0, 100.0, "m", "follow-me: horizontal distance to the target"),
    ParamSpec("FLW_TGT_FA", 180.0, -180.0, 180.0, "deg", "follow-me: angle from the target's course, clockwise"),
    ParamSpec("FLW_TGT_ALT_M", 0, 0, 2, "-", "follow-me height: 0 above home, 1 above terrain (flat here), "
              "2 above the target", True),
    ParamSpec("FLW_TGT_MAX_VEL", 5.0, 0.0, 20.0, "m/s", "follow-me: largest speed around the target"),
    ParamSpec("FLW_TGT_RS", 0.1, 0.0, 1.0, "-", "follow-me: smoothing of the target (0 none, 1 most)"),
    ParamSpec("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS link loss timeout (used by the bridge)"),
    ParamSpec("COM_DL_ACT", 2, 0, 2, "-", "GCS link loss action: 0 hold, 1 land, 2 return", True),
    ParamSpec("COM_EKF_TO", 0.5, 0.05, 10.0, "s", "estimator failsafe: timeout without a fused aiding sample"),
    ParamSpec("COM_EKF_ACT", 1, 0, 3, "-", "estimator failsafe action: 0 hold, 1 land, 2 return, 3 disarm", True),
    ParamSpec("COM_ACT_FAIL_ACT", 1, 0, 3, "-", "actuator failure action: 0 hold, 1 land, 2 return, 3 disarm", True),
    # actuator fault detection (autopilot/fault_detect.py) and failure injection (docs/faults.md)
    ParamSpec("FD_TIME", 0.1, 0.01, 2.0, "s", "how long a mismatch must last to be an actuator fault"),
    ParamSpec("FD_VA_ERR", 5.0, 0.5, 90.0, "deg", "a VA's pointing error that is a mismatch (jammed)"),
    ParamSpec("FD_ROT_LOSS", 0.25, 0.05, 1.0, "-", "a rotor's estimated thrust loss that is a mismatch"),
    ParamSpec("SYS_FAILURE_EN", 0, 0, 1, "-", "failure injection (MAV_CMD_INJECT_FAILURE): 0 refused, 1 on", True),
    # the battery (autopilot/battery.py), PX4's names, values and ranges
    ParamSpec("BAT_LOW_THR", 0.15, 0.12, 0.5, "-", "low battery: warn below this remaining fraction; arming "
              "refused below it"),
    ParamSpec("BAT_CRIT_THR", 0.07, 0.05, 0.25, "-", "critical battery: COM_LOW_BAT_ACT below this remaining fraction"),
    ParamSpec("BAT_EMERGEN_THR", 0.05, 0.03, 0.1, "-", "emergency battery: COM_LOW_BAT_ACT below this remaining "
              "fraction"),
    ParamSpec("COM_LOW_BAT_ACT", 0, 0, 3, "-", "battery action: 0 warn, 1 return (critical and emergency), 2 land, "
              "3 return at critical, land at emergency", True),
    ParamSpec("SIM_BAT_DRAIN", 0.0, 0.0, 86400.0, "s", "simulated pack: a drain of its whole capacity in this time, "
              "added to the physics' while the rotors spin (0: the physics alone)"),
    ParamSpec("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "simulated pack: the remaining charge does not fall below "
              "this (PX4 SITL's floor; 0: down to empty)"),
    # the estimator (flying on sensors)
    ParamSpec("RTL_TYPE", 0, 0, 1, "-", "RETURN goes to: 0 the nearest of home and the rally points, "
              "1 the nearest rally point (home if none)", True),
    # the geofence (autopilot/geofence.py): PX4's GF_* and a box fence from parameters alone (a lab's walls)
    ParamSpec("GF_ACTION", 2, 0, 5, "-", "geofence breach action (PX4's): 0 none, 1 warning, 2 hold, 3 return, "
              "5 land", True, frozenset({0, 1, 2, 3, 5})),
    ParamSpec("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "geofence: largest horizontal distance from home (0: off)"),
    ParamSpec("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "geofence: largest height above home (0: off)"),
    ParamSpec("GF_PREDICT", 1, 0, 1, "-", "geofence: 1 breach where braking would stop the vehicle, 0 where it is",
              True),
    ParamSpec("GF_BOX_EN", 0, 0, 1, "-", "box fence (walls, floor and ceiling, relative to home): 0 off, 1 on", True),
    ParamSpec("GF_BOX_X_MIN", -5.0, -1000.0, 1000.0, "m", "box fence: least x (east) from home"),
    ParamSpec("GF_BOX_X_MAX", 5.0, -1000.0, 1000.0, "m", "box fence: largest x (east) from home"),
    ParamSpec("GF_BOX_Y_MIN", -5.0, -1000.0, 1000.0, "m", "box fence: least y (north) from home"),
    ParamSpec("GF_BOX_Y_MAX", 5.0, -1000.0, 1000.0, "m", "box fence: largest y (north) from home"),
    ParamSpec("GF_BOX_Z_MIN", -1.0, -1000.0, 1000.0, "m", "box fence: floor, height above home"),
    ParamSpec("GF_BOX_Z_MAX", 3.0, -1000.0, 1000.0, "m", "box fence: ceiling, height above home"),
    # the gyro calibration's results (MAV_CMD_PREFLIGHT_CALIBRATION, autopilot/calibration.py), PX4's names
    ParamSpec("CAL_GYRO0_ID", 0, 0, 2**31 - 1, "-", "the calibrated gyro's device id (0: not calibrated)", True),
    ParamSpec("CAL_GYRO0_XOFF", 0.0, -1.0, 1.0, "rad/s", "gyro bias, body x (taken off its samples when calibrated)"),
    ParamSpec("CAL_GYRO0_YOFF", 0.0, -1.0, 1.0, "rad/s", "gyro bias, body y (taken off its samples when calibrated)"),
    ParamSpec("CAL_GYRO0_ZOFF", 0.0, -1.0, 1.0, "rad/s", "gyro bias, body z (taken off its samples when calibrated)"),
    ParamSpec("SENS_BOARD_X_OFF", 0.0, -180.0, 180.0, "deg", "board (IMU) rotation offset, roll (level calibration)"),
    ParamSpec("SENS_BOARD_Y_OFF", 0.0, -180.0, 180.0, "deg", "board (IMU) rotation offset, pitch (level calibration)"),
    ParamSpec("SENS_BOARD_Z_OFF", 0.0, -180.0, 180.0, "deg", "board (IMU) rotation offset, yaw"),
    ParamSpec("EKF_EV_SRC", 0, 0, 2, "-", "external vision source: 0 simulated, 1 MAVLink, 2 both", True),
)
BY_NAME = {s.name: s for s in SPECS}
# parameters that were renamed: a file of an older version is read with the new name and value
RENAMED: dict[str, tuple[str, dict[float, float]]] = {
    "COM_OBL_ACT": ("COM_OBL_RC_ACT", {0.0: 5.0, 1.0: 4.0, 2.0: 3.0}),  # hold, land, return in PX4's values
}


# the parameters that must agree with one another: (names, the check on all the values: '' or why not).
# A value is refused if it breaks one of these, as a value out of its range is (ParamStore.set).
CROSS_CHECKS: tuple[tuple[tuple[str, ...], Callable[[dict[str, float]], str]], ...] = tuple(
    ((lo, hi), lambda v, lo=lo, hi=hi: "" if v[lo] < v[hi] else f"{lo} {fmt_value(v[lo])} must be below "
     f"{hi} {fmt_value(v[hi])}")
    for lo, hi in (("GF_BOX_X_MIN", "GF_BOX_X_MAX"), ("GF_BOX_Y_MIN", "GF_BOX_Y_MAX"),
                   ("GF_BOX_Z_MIN", "GF_BOX_Z_MAX")))


def cross_check(values: dict[str, float], changed: tuple[str, ...] | None = None) -> str:
    """'' if the values agree (:data:`CROSS_CHECKS` involving ``changed``, None: all), else why not."""
    for names, check in CROSS_CHECKS:
        if changed is None or any(n in names for n in changed):
            why = check(values)
            if why:
                return why
    return ""


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json keeps the last of two equal keys silently; in a hand-edited file either may be the meant one
    seen: dict[str, Any] = {}
    for k, v in pairs:
        if k in seen:
            raise ValueError(f"{k!r} appears twice")
        seen[k] = v
    return seen


class ParamStore:
    """Current values, range-checked, optionally persisted to a JSON file.

    Every way in checks through the same :meth:`ParamSpec.check`: :meth:`set` (PARAM_SET,
    ``--param``) and the file read at start. A refused value changes nothing, in memory or on
    disk; a file with anything wrong in it is refused whole, with every problem and its path in
    the error, and left as it is, so that a mistyped edit is neither half-applied nor, at the next
    save, overwritten.
    """

    def __init__(self, path: str | Path | None = None) -> None:
        self.values: dict[str, float] = {s.name: float(s.default) for s in SPECS}
        self.path = Path(path) if path else None
        self.version = 0  # bumped on every accepted change
        self._changed: list[str] = []
        if self.path:
            self.values.update(self._read(self.path))

    @staticmethod
    def _read(path: Path) -> dict[str, float]:
        """The valid values in the file ({} if there is no file yet); else ParameterError."""
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"parameter file {path}: unreadable ({exc})") from exc
        try:
            data = json.loads(text, object_pairs_hook=_no_duplicates)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError, a duplicate, absurd nesting
            raise ParameterError(f"parameter file {path}: not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise ParameterError(f"parameter file {path}: expected a JSON object of NAME: value, "
                                 f"got {type(data).__name__}")
        values, problems = {}, []
        for name, value in data.items():
            if name in RENAMED and RENAMED[name][0] not in data:
                new, mapping = RENAMED[name]
                name, value = new, mapping.get(value, value) if isinstance(value, (int, float)) else value
            try:
                values[name] = BY_NAME[check_name(name, BY_NAME)].check(value)
            except ParameterError as exc:
                problems.append(str(exc))
        why = cross_check({**{s.name: float(s.default) for s in SPECS}, **values}) if not problems else ""
        if why:
            problems.append(why)
        if problems:
            raise ParameterError(f"parameter file {path}: {'; '.join(problems)} "
                                 "(nothing loaded; the file is left as it is)")
        return values

    def spec(self, name: str) -> ParamSpec:
        """The parameter's spec; ParameterError if there is none of that name."""
        return BY_NAME[check_name(name, BY_NAME)]

    def check(self, name: str, value: float | str) -> float:
        """The value set would store, or ParameterError; text (``--param NAME=VALUE``) is parsed first."""
        spec = self.spec(name)
        return spec.parse(value) if isinstance(value, str) else spec.check(value)

    def set(self, name: str, value: float | str) -> float:
        """Set and persist; on error raises ParameterError and leaves everything unchanged."""
        v = self.check(name, value)
        name = self.spec(name).name
        why = cross_check({**self.values, name: v}, (name,))
        if why:
            raise ParameterError(f"{name}: {fmt_value(v)} refused: {why}; it stays {fmt_value(self.values[name])}")
        if self.path:  # saved first: a value the file cannot keep is refused, not lost at the next start
            old = self.values[name]
            try:
                self._write({**self.values, name: v})
            except OSError as exc:
                raise ParameterError(f"{name}: not saved to {self.path} ({exc}); it stays {fmt_value(old)}") from exc
        self.values[name] = v
        self.version += 1
        self._changed.append(name)
        return v

    def take_changed(self) -> list[str]:
        """The names set since the last call (in order, repeats kept), for whoever reports changes.
        Asked every control period: nothing is allocated when nothing changed."""
        if not self._changed:
            return self._changed
        out, self._changed = self._changed, []
        return out

    def get(self, name: str) -> float:
        """The current value; ParameterError for an unknown name."""
        return self.values[self.spec(name).name]

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def save(self) -> None:
        """Write the current values to the file (atomically)."""
        assert self.path is not None
        self._write(self.values)

    def _write(self, values: dict[str, float]) -> None:
        assert self.path is not None
        write_json_atomic(self.path, values, sort_keys=True)
