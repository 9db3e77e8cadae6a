"""The topic table: Zenoh key expressions per vehicle, who publishes them, and at what rate.

Every key lives under ``tricopter/<vehicle id>/``, so several vehicles share one Zenoh network.
"""

from __future__ import annotations

from dataclasses import dataclass

from tricopter_common.messages import Kind

PREFIX = "tricopter"


@dataclass(frozen=True)
class Topic:
    name: str
    kind: Kind
    publisher: str
    subscribers: str
    rate: str

    def key(self, vehicle_id: int) -> str:
        return f"{PREFIX}/{vehicle_id}/{self.name}"


STATE = Topic("state", Kind.STATE, "plant", "autopilot", "every control period (1 kHz)")
ACTUATOR = Topic("actuator", Kind.ACTUATOR, "autopilot", "plant", "every control period (1 kHz), one per state")
TELEMETRY = Topic("telemetry", Kind.STATE, "plant", "bridge, tools", "50 Hz (every 20th state)")
SETPOINT = Topic("setpoint", Kind.SETPOINT, "bridge, API clients", "autopilot", "as sent (offboard: >= 2 Hz)")
COMMAND = Topic("command", Kind.COMMAND, "bridge, CLI, tests", "autopilot", "on event")
REPLY = Topic("reply", Kind.REPLY, "autopilot", "bridge, CLI, tests", "one per command")
STATUS = Topic("status", Kind.STATUS, "autopilot", "bridge, plant, tools", "10 Hz and on change")
PARAM = Topic("param", Kind.PARAM, "autopilot", "bridge, tools", "on PARAM_GET/SET/LIST")
MISSION = Topic("mission", Kind.MISSION_ITEM, "bridge", "autopilot", "on upload (then a MISSION_SET command)")
PLANT_STATUS = Topic("plant_status", Kind.PLANT_STATUS, "plant", "bridge, launcher, tools", "2 Hz and on change")
LINK = Topic("link", Kind.LINK_STATUS, "bridge", "autopilot, launcher, tools", "10 Hz of simulated time")

TOPICS = (STATE, ACTUATOR, TELEMETRY, SETPOINT, COMMAND, REPLY, STATUS, PARAM, MISSION, PLANT_STATUS, LINK)
TELEMETRY_DECIMATION = 20


def table_markdown() -> str:
    rows = ["| key | message | publisher | subscribers | rate |", "|---|---|---|---|---|"]
    rows += [f"| `{PREFIX}/<id>/{t.name}` | {t.kind.name} | {t.publisher} | {t.subscribers} | {t.rate} |"
             for t in TOPICS]
    return "\n".join(rows)
