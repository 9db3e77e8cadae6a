"""The topic table: Zenoh key expressions per vehicle, who publishes them, and at what rate.

Every vehicle's keys live under ``tricopter/<vehicle id>/``, so several vehicles share one Zenoh
network. What a ground station may publish (the inputs of a vehicle's autopilot: commands, setpoints,
sticks, mission items, ...) lives under ``tricopter/<vehicle id>/in/``, so that the autopilot takes it
with one subscriber, in the order it was sent: a setpoint sent just before the command that needs it
(MAVSDK's offboard start) arrives first. Separate subscribers would each run their callback in a thread
of their own (zenoh-python's default), and the order between them would be lost. The 1 kHz exchange
between a fleet's plant and autopilot (one message per period for all its vehicles) lives under
``tricopter/fleet/<first vehicle id>/``.
"""

from __future__ import annotations

from dataclasses import dataclass

from tricopter_common.messages import Kind

PREFIX = "tricopter"
INBOUND = "in"  # the chunk under which a vehicle's ground inputs live


@dataclass(frozen=True)
class Topic:
    name: str
    kind: Kind
    publisher: str
    subscribers: str
    rate: str

    fleet: bool = False  # keyed by the fleet's first vehicle id
    ground: bool = False  # a ground station may publish it (the routers' access control across hosts)

    def key(self, vehicle_id: int | str) -> str:
        """The key of vehicle ``vehicle_id`` (a fleet topic: of the fleet whose first vehicle it is), or of
        a key expression's wildcard (``"*"``)."""
        return self._key(str(vehicle_id))

    def pattern(self) -> str:
        return self._key("<first id>" if self.fleet else "<id>")

    def _key(self, vehicle: str) -> str:
        if self.fleet:
            return f"{PREFIX}/fleet/{vehicle}/{self.name}"
        return f"{PREFIX}/{vehicle}/{INBOUND}/{self.name}" if self.ground else f"{PREFIX}/{vehicle}/{self.name}"


STATES = Topic("states", Kind.STATES, "plant", "autopilot", "every control period (1 kHz): the fleet's states",
               fleet=True)
SENSORS = Topic("sensors", Kind.READINGS, "plant", "autopilot",
                "every control period (1 kHz), instead of STATES when flying on sensors: the fleet's readings",
                fleet=True)
ACTUATORS = Topic("actuators", Kind.ACTUATORS, "autopilot", "plant",
                  "every control period (1 kHz), one per STATES or SENSORS: the fleet's commands", fleet=True)
TELEMETRY = Topic("telemetry", Kind.STATE, "plant", "bridge, tools (never the autopilot)",
                  "50 Hz (every 20th state): the truth")
ESTIMATE = Topic("estimate", Kind.STATE, "autopilot", "bridge, tools",
                 "50 Hz when flying on sensors: the autopilot's state estimate")
EST_STATUS = Topic("est_status", Kind.EST_STATUS, "autopilot", "bridge, tools",
                   "50 Hz when flying on sensors, with each estimate: IMU sample, sigmas, counters, health")
EXT_VISION = Topic("ext_vision", Kind.EXT_VISION, "bridge, API clients", "autopilot",
                   "as sent (MAVLink VISION_POSITION_ESTIMATE, ODOMETRY): an external pose", ground=True)
SETPOINT = Topic("setpoint", Kind.SETPOINT, "bridge, API clients", "autopilot", "as sent (offboard: >= 2 Hz)",
                 ground=True)
MANUAL = Topic("manual", Kind.MANUAL, "bridge", "autopilot",
               "as sent (MAVLink MANUAL_CONTROL, 10-50 Hz): the sticks, PX4's normalisation", ground=True)
TARGET = Topic("target", Kind.TARGET, "bridge", "autopilot",
               "as sent (MAVLink FOLLOW_TARGET, ~1 Hz): the target to follow, world ENU", ground=True)
COMMAND = Topic("command", Kind.COMMAND, "bridge, CLI, tests", "autopilot", "on event", ground=True)
REPLY = Topic("reply", Kind.REPLY, "autopilot", "bridge, CLI, tests", "one per command")
STATUS = Topic("status", Kind.STATUS, "autopilot", "bridge, plant, tools", "10 Hz and on change")
PARAM = Topic("param", Kind.PARAM, "autopilot", "bridge, tools", "on PARAM_GET/SET/LIST")
MISSION = Topic("mission", Kind.MISSION_ITEM, "bridge", "autopilot", "on upload (then a MISSION_SET command)",
                ground=True)
LISTS = Topic("lists", Kind.MISSION_ITEM, "autopilot", "bridge",
              "on a commit, at start and on LIST_GET: the lists in force, each item as it was uploaded")
VIEW = Topic("view", Kind.VIEW, "autopilot", "viewer, flight logger",
             "50 Hz of simulated time (every 20th state): the reference, the VA references, the commands")
PLANT_STATUS = Topic("plant_status", Kind.PLANT_STATUS, "plant", "bridge, launcher, tools", "2 Hz and on change")
LINK = Topic("link", Kind.LINK_STATUS, "bridge", "autopilot, launcher, tools", "10 Hz of simulated time")
BATTERY = Topic("battery", Kind.BATTERY, "plant", "autopilot", "10 Hz of simulated time (with a battery model)")
FAULT = Topic("fault", Kind.FAULT, "autopilot", "plant",
              "on an accepted MAV_CMD_INJECT_FAILURE (SYS_FAILURE_EN 1): a fault, on simulated time")

TOPICS = (STATES, SENSORS, ACTUATORS, TELEMETRY, ESTIMATE, EST_STATUS, EXT_VISION, SETPOINT, MANUAL, TARGET, COMMAND,
          REPLY, STATUS, PARAM, MISSION, LISTS, VIEW, PLANT_STATUS, LINK, BATTERY, FAULT)
TELEMETRY_DECIMATION = 20
INBOUND_TOPICS = {t.name: t for t in TOPICS if t.ground}


def inbound_key(vehicle_id: int) -> str:
    """The key expression of all of vehicle ``vehicle_id``'s ground inputs (one subscriber, in order)."""
    return f"{PREFIX}/{vehicle_id}/{INBOUND}/*"


def inbound_topic(key: str) -> Topic:
    """The ground-input topic of a key under :func:`inbound_key` (KeyError for any other)."""
    return INBOUND_TOPICS[key.rsplit("/", 1)[-1]]


def table_markdown() -> str:
    rows = ["| key | message | publisher | subscribers | rate | a ground client may publish |",
            "|---|---|---|---|---|---|"]
    rows += [f"| `{t.pattern()}` | {t.kind.name} | {t.publisher} | {t.subscribers} | {t.rate} | "
             f"{'yes' if t.ground else 'no'} |" for t in TOPICS]
    return "\n".join(rows)
