"""When is a vehicle ready, and what is it waiting for: the launcher's view of a start (pure).

Fed with the decoded STATUS (autopilot), PLANT_STATUS and LINK_STATUS (bridge) messages of each
vehicle; no clock of its own (the caller passes wall times) and no transport.

A vehicle is *ready* (to arm) when its autopilot has its ground kernels and a fresh plant state,
and, when it has a bridge, the bridge heart-beats (it does so only once it has the vehicle's
state and whole parameter list). Its *flight kernels* (pose control, planner) may still be
compiling then, on a first start; a takeoff waits for them (docs/sitl.md "Cold start").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from tricopter_common.messages import Kernels, PlantMode

FRESH_STATE_S = 0.5


@dataclass
class VehicleStart:
    vid: int
    bridge: bool
    plant_booting: bool = True
    plant_done: int = 0
    plant_total: int = 0
    plant_seen: bool = False
    plant_compiling: bool = False  # loading its kernels means compiling them (a first start)
    ap_seen: bool = False
    ap_kernels: Kernels = Kernels(0)
    ap_done: int = 0
    ap_total: int = 0
    state_age_s: float = math.inf
    state_seen: bool = False
    link_ready: bool = False
    ready_at: float | None = None
    flight_at: float | None = None

    def flight_compiling(self) -> bool:
        """Its flight kernels are being compiled (a first start), not just loaded."""
        return Kernels.FLIGHT not in self.ap_kernels and Kernels.COMPILING in self.ap_kernels

    def ready(self) -> bool:
        return (Kernels.HOLD in self.ap_kernels and self.state_seen and self.state_age_s < FRESH_STATE_S
                and (self.link_ready or not self.bridge))

    def waiting_for(self) -> str:
        """What the vehicle waits for, in words."""
        if not self.ap_seen:
            return "the autopilot (its Zenoh router)"
        if not (self.plant_seen or self.state_seen):
            return "the plant"
        if self.plant_seen and self.plant_booting:
            return f"the plant's kernels ({self.plant_done}/{self.plant_total})"
        if Kernels.HOLD not in self.ap_kernels:
            return f"the autopilot's kernels ({self.ap_done}/{self.ap_total})"
        if not (self.state_seen and self.state_age_s < FRESH_STATE_S):
            return "plant states at the autopilot"
        if self.bridge and not self.link_ready:
            return "the MAVLink bridge (the vehicle's parameters)"
        return "nothing"


@dataclass
class Readiness:
    """Every vehicle's start; ``changed`` is True when anything moved since it was last cleared."""

    vehicles: dict[int, VehicleStart] = field(default_factory=dict)
    changed: bool = False

    @classmethod
    def of(cls, vids: list[int], bridge: bool) -> Readiness:
        return cls({v: VehicleStart(v, bridge) for v in vids})

    def _set(self, v: VehicleStart, **kw) -> None:
        for k, val in kw.items():
            if getattr(v, k) != val:
                setattr(v, k, val)
                self.changed = True

    def on_status(self, vid: int, rec: dict, now: float) -> None:
        v = self.vehicles.get(vid)
        if v is None:
            return
        self._set(v, ap_seen=True, ap_kernels=Kernels(int(rec["kernels"])), ap_done=int(rec["kernels_done"]),
                  ap_total=int(rec["kernels_total"]))
        v.state_age_s = float(rec["state_age_s"])
        if math.isfinite(v.state_age_s):
            self._set(v, state_seen=True)
        self._stamp(v, now)

    def on_plant_status(self, vid: int, rec: dict, now: float) -> None:
        v = self.vehicles.get(vid)
        if v is None:
            return
        booting = int(rec["mode"]) == PlantMode.BOOTING
        self._set(v, plant_seen=True, plant_booting=booting, plant_done=int(rec["kernels_done"]),
                  plant_total=int(rec["kernels_total"]),
                  plant_compiling=booting and b"compiling" in bytes(rec.get("text", b"")))
        self._stamp(v, now)

    def on_link(self, vid: int, rec: dict, now: float) -> None:
        v = self.vehicles.get(vid)
        if v is None:
            return
        self._set(v, link_ready=bool(rec["ready"]))
        self._stamp(v, now)

    def _stamp(self, v: VehicleStart, now: float) -> None:
        if v.ready_at is None and v.ready():
            v.ready_at = now
            self.changed = True
        if v.flight_at is None and Kernels.FLIGHT in v.ap_kernels:
            v.flight_at = now
            self.changed = True

    def all_ready(self) -> bool:
        return all(v.ready_at is not None for v in self.vehicles.values())

    def kernels_left(self) -> bool:
        """Is a vehicle compiling (a first start) the kernels it needs to be ready?"""
        return any(v.ready_at is None and ((v.plant_booting and v.plant_compiling)
                                           or (Kernels.HOLD not in v.ap_kernels and Kernels.COMPILING in v.ap_kernels))
                   for v in self.vehicles.values())

    def progress_line(self) -> str:
        """The kernel counts of the vehicles still loading them."""
        return "; ".join(f"vehicle {v.vid}: plant {v.plant_done}/{v.plant_total}, autopilot {v.ap_done}/{v.ap_total}"
                         for v in self.vehicles.values() if v.ready_at is None)

    def waiting_line(self) -> str:
        """What the vehicles still starting wait for."""
        return "; ".join(f"vehicle {v.vid}: {v.waiting_for()}" for v in self.vehicles.values() if v.ready_at is None)
