"""Zenoh session configuration shared by the processes (the only Zenoh set-up code).

Default: peer mode on loopback, no multicast scouting, the plant of vehicle N listening on
tcp/127.0.0.1:(7450 + N) and the other processes connecting to it, with the low-latency unicast
transport (measured here: ~36 us median round trip vs ~180 us with multicast discovery).
Endpoints, mode (peer/client) and a router are configurable so the same processes run in
containers or across hosts; a full Zenoh JSON5 config file can be given instead.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

BASE_PORT = 7450


def default_endpoint(vehicle_id: int) -> str:
    return f"tcp/127.0.0.1:{BASE_PORT + vehicle_id}"


@dataclass
class ZenohOptions:
    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    lowlatency: bool = True
    multicast: bool = False
    config_file: str | None = None

    def build(self):
        import zenoh

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.config_file:
            return conf
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.lowlatency:
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")
        return conf


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer")
    g.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="listen endpoint (repeatable); plant default tcp/127.0.0.1:7450+id")
    g.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help="connect endpoint (repeatable), e.g. a router; others default to the plant's")
    g.add_argument("--zenoh-no-lowlatency", action="store_true", help="use the default (QoS) transport")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh JSON5 config (overrides the rest)")


def options_from_args(args: argparse.Namespace, vehicle_id: int, role: str) -> ZenohOptions:
    """The plant listens on its vehicle's endpoint; the other roles connect to it (defaults)."""
    listen = args.zenoh_listen
    connect = args.zenoh_connect
    if listen is None and connect is None:
        if role == "plant":
            listen = [default_endpoint(vehicle_id)]
        else:
            connect = [default_endpoint(vehicle_id)]
    return ZenohOptions(mode=args.zenoh_mode, listen=listen or [], connect=connect or [],
                        lowlatency=not args.zenoh_no_lowlatency, config_file=args.zenoh_config)
