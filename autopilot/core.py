"""The autopilot's pure core: a state in, actuator torques out; commands, setpoints, failsafes.

No clock (the caller gives the simulated time of each state and the wall-clock age of the last
one), no transport. :class:`autopilot.node.AutopilotNode` puts it between the Zenoh messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.config import ControllerGains
from autopilot.controller import TricopterController
from autopilot.failsafe import Failsafe, FailsafeMonitor, Situation
from autopilot.modes import FlightManager
from autopilot.params import SPECS, ParamStore
from tricopter_common.messages import Command, LandedState, Result, Severity
from tricopter_common.params import ParameterError, VehicleParams


def gains_from(params: ParamStore) -> ControllerGains:
    p = params
    return ControllerGains(K_Q=(p["ATT_KQ_X"], p["ATT_KQ_Y"], p["ATT_KQ_Z"]),
                           K_omega=(p["ATT_KW_X"], p["ATT_KW_Y"], p["ATT_KW_Z"]), k_x=p["POS_KX"],
                           k_v=p["POS_KV"], gamma=p["VA_GAMMA"], Lambda=p["VA_LAMBDA"], eta=p["VA_ETA"])


@dataclass
class LinkHealth:
    """The bridge's latest link status: a GCS heartbeat ``gcs_age_s`` old at simulated time ``t_s``."""

    t_s: float
    gcs_heard: bool
    gcs_age_s: float

    def age_at(self, t: float) -> float | None:
        """The GCS heartbeat's age at simulated time t (None: no GCS heard yet); it grows on when the
        bridge's messages stop, so a dead bridge is a lost link too."""
        if not self.gcs_heard:
            return None
        return self.gcs_age_s + max(0.0, t - self.t_s)


class Autopilot:
    """State in, actuator torques out; parameter and flight commands; the failsafes."""

    def __init__(self, model: VehicleParams, params: ParamStore, rate_hz: float, rest_height_m: float) -> None:
        self.params = params
        self.ctl = TricopterController(model, gains_from(params), rate_hz)
        self.fm = FlightManager(params, model.spin_sign, rest_height_m, model=model)
        self.failsafes = FailsafeMonitor(params)
        self.link: LinkHealth | None = None
        self._pver = params.version
        self.t = 0.0
        self.y: NDArray[np.float64] | None = None
        # flying on sensors: simulated seconds since the estimator last fused an aiding sample (or
        # started), set by the node before each state; None flying on the truth (no such failsafe)
        self.aid_age_s: float | None = None

    def on_state(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        self.t, self.y = t, y
        if self.params.version != self._pver:
            self._pver = self.params.version
            self.ctl.set_gains(gains_from(self.params))
        sp_age = self.fm.setpoint_age(t)
        dl_age = self.link.age_at(t) if self.link else None
        ekf_age = self.aid_age_s
        # nothing active and no input ever heard (a scripted flight on the truth): nothing can fire or clear
        if self.failsafes.active or sp_age is not None or dl_age is not None or ekf_age is not None:
            self._failsafes({Failsafe.OFFBOARD_LOSS: sp_age, Failsafe.DATALINK_LOSS: dl_age,
                             Failsafe.ESTIMATOR: ekf_age})
        out = self.fm.update(t, y)
        if out.kind == "hold":
            return self.ctl.hold_vas(y, out.spin_rad_s)
        return self.ctl.update(y, out.ref)

    def on_link(self, t_s: float, gcs_heard: bool, gcs_age_s: float) -> None:
        """The bridge's link status, made at simulated time t_s."""
        self.link = LinkHealth(t_s, gcs_heard, gcs_age_s)

    def state_age(self, age_wall_s: float | None) -> None:
        """Wall seconds since the last plant state (None: none yet); the state-loss failsafe."""
        if not self.failsafes.active and (age_wall_s is None or not age_wall_s > self.params["COM_STATE_TO"]):
            return  # FailsafeMonitor.quiet() of this one age, without its dict: called every loop
        self._failsafes({Failsafe.STATE_LOSS: age_wall_s})

    def _failsafes(self, ages: dict[Failsafe, float | None]) -> None:
        if self.failsafes.quiet(ages):  # the usual case, every period: nothing can change
            return
        fm = self.fm
        s = Situation(fm.armed, fm.landed not in (LandedState.ON_GROUND, LandedState.UNDEFINED), fm.mode, ages)
        fired, cleared = self.failsafes.update(s)
        for d in fired:
            fm.apply_failsafe(d)
        for f in Failsafe if cleared else ():
            if cleared & f:
                fm.event(f"failsafe cleared: {f.name.lower().replace('_', ' ')} over", Severity.NOTICE)

    def command(self, cmd: int, p: tuple[float, ...], name: str, state_age_s: float = 0.0) -> tuple[Result, str, float]:
        """(result, text, value). Parameter commands here; flight commands to the FlightManager.

        state_age_s: wall time since the last plant state; arming with a stale state is refused."""
        if cmd == Command.PARAM_SET:
            try:
                v = self.params.set(name, p[0])
                return Result.ACCEPTED, name, v
            except ParameterError as exc:
                return Result.DENIED, str(exc), self.params.values.get(name, math.nan)
        if cmd == Command.PARAM_GET:
            try:
                return Result.ACCEPTED, name, self.params.get(name)
            except ParameterError as exc:
                return Result.DENIED, str(exc), math.nan
        if cmd == Command.PARAM_LIST:
            return Result.ACCEPTED, f"{len(SPECS)} parameters", float(len(SPECS))
        if self.y is None and cmd == Command.MISSION_SET:  # an upload needs no vehicle state
            r, text = self.fm.mission.commit(self.fm, int(p[0]), int(p[1])) if all(map(math.isfinite, p[:2])) \
                else (Result.DENIED, "mission set: mission id and count needed")
            return r, text, math.nan
        if self.y is None:
            return Result.TEMPORARILY_REJECTED, "no plant state yet", math.nan
        if cmd == Command.ARM and state_age_s > self.params["COM_STATE_TO"] and not p[0] == 1.0:
            return Result.TEMPORARILY_REJECTED, f"arming refused: state stale ({state_age_s:.2f} s)", math.nan
        r, text = self.fm.command(cmd, p, self.t, self.y)
        return r, text, math.nan
