"""Zenoh session configuration shared by the processes (the only Zenoh set-up code).

Default, on one machine with no configuration: the autopilot of vehicle N is that vehicle's
Zenoh router, listening on tcp/127.0.0.1:(7450 + N) (loopback only); the plant, the bridge and
tools are Zenoh clients connected to it; no multicast scouting; the low-latency unicast
transport. Why a router, and why the autopilot: peers in Zenoh 1.x do not forward for each
other, so a third process depends on gossip building direct links, which was the cause of
intermittent "not ready" starts here; and the autopilot is the vehicle's hub, as a flight
controller is: when the plant dies the autopilot still reaches the bridge and tools and reports
the failsafe; when the autopilot dies the vehicle is gone, which is what a ground station sees.
Clients wait for the router at start and reconnect when it restarts. Measured here: a
client-router round trip is no slower than a peer one (~200 us median on a loaded 2-core
machine, ~40-80 us quiet).

Everything is configurable (--zenoh-mode, --zenoh-listen, --zenoh-connect, or a JSON5 file) so
the same processes run in containers, across hosts, or behind a separate zenohd router.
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
    mode: str = "client"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    lowlatency: bool = True
    multicast: bool = False
    config_file: str | None = None
    connect_timeout_ms: int = 30000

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
            # wait (bounded) for the router at start instead of failing at once, and retry fast:
            # processes of one vehicle start in any order
            conf.insert_json5("connect/timeout_ms", json.dumps({"router": -1, "peer": -1, "client": self.connect_timeout_ms}))
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": 500,
                                                           "period_increase_factor": 1.5}))
        if self.lowlatency:
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")
        return conf


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=("router", "peer", "client"), default=None,
                   help="default: router for the autopilot, client for the others")
    g.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="listen endpoint (repeatable); autopilot default tcp/127.0.0.1:7450+id")
    g.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help="connect endpoint (repeatable), e.g. a zenohd router; others default to the autopilot's")
    g.add_argument("--zenoh-no-lowlatency", action="store_true", help="use the default (QoS) transport")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh JSON5 config (overrides the rest)")


def options_from_args(args: argparse.Namespace, vehicle_id: int, role: str) -> ZenohOptions:
    """Defaults: the autopilot is the router on its vehicle's endpoint; the others connect to it."""
    listen = args.zenoh_listen
    connect = args.zenoh_connect
    if listen is None and connect is None:
        if role == "autopilot":
            listen = [default_endpoint(vehicle_id)]
        else:
            connect = [default_endpoint(vehicle_id)]
    mode = args.zenoh_mode or ("router" if role == "autopilot" and not connect else "client")
    return ZenohOptions(mode=mode, listen=listen or [], connect=connect or [],
                        lowlatency=not args.zenoh_no_lowlatency, config_file=args.zenoh_config)
