"""The autopilot's run-time parameters: gains, reference limits, timeouts and failsafe settings.

One registry (name <= 16 characters, the MAVLink limit), range-checked sets that leave the old
value in place and say why, and atomic persistence (write a temp file, fsync, rename), so a crash
never leaves a half-written file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    unit: str
    doc: str
    integer: bool = False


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
    ParamSpec("NAV_ACC_RAD", 0.5, 0.05, 100.0, "m", "mission: waypoint acceptance radius when the item gives none"),
    # failsafes and timeouts (simulated time unless noted)
    ParamSpec("COM_STATE_TO", 0.5, 0.05, 10.0, "s", "plant state loss timeout (wall clock)"),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "s", "offboard setpoint loss timeout"),
    ParamSpec("COM_OBL_ACT", 0, 0, 2, "-", "offboard loss action: 0 hold, 1 land, 2 return", True),
    ParamSpec("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS link loss timeout (used by the bridge)"),
    ParamSpec("COM_DL_ACT", 2, 0, 2, "-", "GCS link loss action: 0 hold, 1 land, 2 return", True),
)
BY_NAME = {s.name: s for s in SPECS}
assert all(len(s.name) <= 16 for s in SPECS)


class ParamError(ValueError):
    pass


class ParamStore:
    """Current values, range-checked, optionally persisted to a JSON file."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.values: dict[str, float] = {s.name: float(s.default) for s in SPECS}
        self.path = Path(path) if path else None
        self.version = 0  # bumped on every accepted change
        if self.path and self.path.exists():
            self._load()

    def _load(self) -> None:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ParamError(f"parameter file {self.path}: unreadable ({exc})") from exc
        for name, value in data.items():
            if name in BY_NAME:
                self.check(name, value)
                self.values[name] = float(value)

    def check(self, name: str, value: float) -> float:
        spec = BY_NAME.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{name}: not a number ({value!r})") from None
        if not math.isfinite(v):
            raise ParamError(f"{name}: must be finite, got {v}")
        if not spec.lo <= v <= spec.hi:
            raise ParamError(f"{name}: {v:g} outside [{spec.lo:g}, {spec.hi:g}] {spec.unit}")
        if spec.integer and v != round(v):
            raise ParamError(f"{name}: must be an integer, got {v:g}")
        return v

    def set(self, name: str, value: float) -> float:
        """Set and persist; on error raises ParamError and leaves everything unchanged."""
        v = self.check(name, value)
        self.values[name] = v
        self.version += 1
        if self.path:
            self.save()
        return v

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def save(self) -> None:
        assert self.path is not None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".params-", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(self.values, fh, indent=1, sort_keys=True)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
