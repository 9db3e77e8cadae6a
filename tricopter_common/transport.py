"""Zenoh session configuration shared by the processes (the only Zenoh set-up code).

Default, on one machine with no configuration: the autopilot of vehicle N is that vehicle's
Zenoh router, listening on tcp/127.0.0.1:(7450 + N) (loopback only); the plant, the bridge and
tools are Zenoh clients connected to it; no multicast scouting; the low-latency unicast
transport. Why a router, and why the autopilot: peers in Zenoh 1.x do not forward for each
other, so a third process depends on gossip building direct links, which was the cause of
intermittent "not ready" starts here; and the autopilot is the vehicle's hub, as a flight
controller is: when the plant dies the autopilot still reaches the bridge and tools and reports
the failsafe; when the autopilot dies the vehicle is gone, which is what a ground station sees.
Clients wait for the router at start (``--router-wait``: 30 s by default; the launcher, which owns
the one ready timeout, passes 0, "until it is up") and reconnect when it restarts. Measured here: a
client-router round trip is no slower than a peer one (~200 us median on a loaded 2-core
machine, ~40-80 us quiet).

Everything is configurable (--zenoh-mode, --zenoh-listen, --zenoh-connect, or a JSON5 file) so
the same processes run in containers, across hosts, or behind a separate zenohd router.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: the launcher imports this module before numpy (the topic table)
    from tricopter_common.security import TlsIdentity

BASE_PORT = 7450
ATTEMPT_MS = 1000  # one attempt to reach the router; open_session() repeats them


def default_endpoint(vehicle_id: int) -> str:
    return f"tcp/127.0.0.1:{BASE_PORT + vehicle_id}"


@dataclasses.dataclass
class ZenohOptions:
    mode: str = "client"
    listen: list[str] = dataclasses.field(default_factory=list)
    connect: list[str] = dataclasses.field(default_factory=list)
    lowlatency: bool = True
    multicast: bool = False
    config_file: str | None = None
    connect_timeout_ms: int = 30000  # one zenoh.open; open_session() makes short attempts instead
    router_wait_s: float = 30.0  # open_session: how long to wait for the router (inf: until it is up)
    tls: TlsIdentity | None = None  # across hosts: mutual TLS with the deployment's certificates
    acl: bool = False  # a router across hosts: its access control, from the certificates' roles.json

    def build(self):
        import zenoh

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.config_file:
            return conf
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if not self.multicast:  # nothing to scout for: don't wait for it (a router waited 0.5 s to open)
            conf.insert_json5("scouting/delay", "0")
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
            # wait (bounded) for the router at start instead of failing at once, and retry fast:
            # processes of one vehicle start in any order
            conf.insert_json5("connect/timeout_ms",
                              json.dumps({"router": -1, "peer": -1, "client": self.connect_timeout_ms}))
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": 500,
                                                           "period_increase_factor": 1.5}))
        if self.tls is not None:
            from tricopter_common.security import access_control, tls_config

            conf.insert_json5("transport/link/tls", json.dumps(tls_config(self.tls)))
            if self.acl:
                conf.insert_json5("access_control", json.dumps(access_control(self.tls.roles())))
        if self.lowlatency:
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")
        return conf


def open_session(opts: ZenohOptions, log: logging.Logger | None = None,
                 stop: Callable[[], bool] = lambda: False):
    """zenoh.open, waiting for the router (attempts of ATTEMPT_MS) for up to ``opts.router_wait_s``
    or until ``stop()``; the attempts are short so that a signal is seen between them. Raises the
    last error when the wait is over (None if stopped)."""
    import zenoh

    attempt = dataclasses.replace(opts, connect_timeout_ms=ATTEMPT_MS)
    t0 = time.monotonic()
    said = False
    while True:
        try:
            return zenoh.open(attempt.build())
        except zenoh.ZError as exc:
            waited = time.monotonic() - t0
            if stop():
                return None
            if not opts.connect or waited > opts.router_wait_s:
                raise
            if not said and log is not None:
                log.info("waiting for the Zenoh router at %s (%s)", ", ".join(opts.connect), exc)
                said = True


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
    g.add_argument("--zenoh-tls", default=None, metavar="DIR",
                   help="across hosts: mutual TLS with the certificates of `tricopter-sitl certs` in DIR "
                        "(a router also enforces the access control of DIR/roles.json)")
    g.add_argument("--zenoh-tls-name", default=None, metavar="NAME",
                   help="with --zenoh-tls: whose certificate this is (DIR/NAME.pem and DIR/NAME.key)")
    g.add_argument("--router-wait", type=float, default=30.0, metavar="S",
                   help="wait up to S seconds for the Zenoh router at start (0: until it is up; default 30)")


def options_from_args(args: argparse.Namespace, vehicle_id: int, role: str, count: int = 1) -> ZenohOptions:
    """Defaults: the autopilot is the router, on the endpoint of every vehicle of its fleet
    (vehicle_id ... + count: a tool reaches any vehicle at its own endpoint, whichever process
    layout runs it); the others connect to the fleet's first one."""
    listen = args.zenoh_listen
    connect = args.zenoh_connect
    if listen is None and connect is None:
        if role == "autopilot":
            listen = [default_endpoint(v) for v in range(vehicle_id, vehicle_id + count)]
        else:
            connect = [default_endpoint(vehicle_id)]
    mode = args.zenoh_mode or ("router" if role == "autopilot" and not connect else "client")
    wait = getattr(args, "router_wait", 30.0)
    tls = tls_from_args(args)
    return ZenohOptions(mode=mode, listen=listen or [], connect=connect or [],
                        lowlatency=not args.zenoh_no_lowlatency, config_file=args.zenoh_config,
                        router_wait_s=math.inf if wait <= 0 else wait, tls=tls,
                        acl=tls is not None and mode == "router")


def tls_from_args(args: argparse.Namespace) -> TlsIdentity | None:
    """--zenoh-tls DIR --zenoh-tls-name NAME, checked (files present, roles readable) before Zenoh sees them."""
    d, name = getattr(args, "zenoh_tls", None), getattr(args, "zenoh_tls_name", None)
    if d is None and name is None:
        return None
    if d is None or name is None:
        raise SystemExit("error: --zenoh-tls and --zenoh-tls-name go together")
    from tricopter_common.security import SecurityError, TlsIdentity

    ident = TlsIdentity(Path(d), name)
    try:
        ident.check()
        ident.roles()
    except SecurityError as exc:
        raise SystemExit(f"error: {exc}") from exc
    return ident
