"""`tricopter-bridge`: MAVLink 2 (common dialect) to ground stations and APIs, Zenoh to the vehicle.

The only code that imports pymavlink. Its own process, so MAVLink parsing never takes time from
the autopilot's 1 kHz loop and a crashed link never takes the controller down.

Links (PX4 SITL conventions): the GCS link sends to UDP 14550 (host configurable) from local
port 18570+N; the API/offboard link sends to 14540+N from local port 14580+N. Each streams to its
destination and to every client heard from within 10 s (verified frames only), and answers a
request to whoever sent it. Vehicle N is MAVLink system N+1, component 1. Nothing is sent
(no HEARTBEAT) until the vehicle is ready: the autopilot's status, a plant state, all parameters.

Every vehicle timer (streams, the link status on the `link` topic) runs on simulated time from the
vehicle's telemetry, so --speed 10 changes nothing; when the simulation stalls (no plant), the
clock falls back to wall time so the vehicle keeps heart-beating and can report the failure.

This module is the CLI, the wiring and the loop; the logic is in gcs_bridge.core (the Bridge),
gcs_bridge.link, gcs_bridge.streams, gcs_bridge.commands and gcs_bridge.mission.
"""

from __future__ import annotations

import argparse
import queue
import select
import socket
import sys
import time

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import signing
from gcs_bridge.core import Bridge, BridgeConfig
from gcs_bridge.link import Addr, Link, Tlog, UdpEndpoint
from tricopter_common import topics
from tricopter_common.params import HomePosition
from tricopter_common.runtime import StopFlag, setup_logging
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

ZENOH_PER_LOOP = 512  # Zenoh messages handled per loop, so a burst cannot starve the sockets
SELECT_S = 0.005  # the loop's wait for a datagram; streams are due at most every 20 ms


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle-id", type=int, default=0)
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the GCS link sends (default 127.0.0.1)")
    p.add_argument("--gcs-port", type=int, default=14550)
    p.add_argument("--gcs-local-port", type=int, default=18570, help="local GCS-link port base (+ vehicle id)")
    p.add_argument("--api-host", default="127.0.0.1", help="where the API/offboard link sends")
    p.add_argument("--api-port", type=int, default=14540, help="API link port base (+ vehicle id)")
    p.add_argument("--api-local-port", type=int, default=14580, help="local API-link port base (+ vehicle id)")
    p.add_argument("--home", type=lambda s: tuple(float(v) for v in s.split(",")), default=None, metavar="LAT,LON,ALT")
    p.add_argument("--tlog", default=None, metavar="FILE", help="write every MAVLink message in and out here")
    p.add_argument("--heartbeat-mirror", default=None, metavar="HOST:PORT",
                   help="also send each GCS-link HEARTBEAT there, send-only (the container health check)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing: the key (64 hex digits, or a passphrase); SETUP_SIGNING writes it here")
    p.add_argument("--trusted-link", action="append", choices=("gcs", "api"), default=None,
                   help="a link that may set the signing key with SETUP_SIGNING (repeatable; default none)")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    return p.parse_args(argv)


def _bind_host(remote_host: str) -> str:
    """Loopback when the link sends to loopback; otherwise every interface (a GCS on another host)."""
    return "127.0.0.1" if remote_host == "127.0.0.1" else "0.0.0.0"


def _mirror_address(spec: str) -> Addr:
    host, _, port = spec.rpartition(":")
    if not port.isdigit() or not host:
        raise OSError(f"--heartbeat-mirror: expected HOST:PORT, got {spec!r}")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    vid = args.vehicle_id
    sysid = vid + 1
    log = setup_logging(f"bridge[{vid}]", args.log_level)
    stop = StopFlag()
    try:
        key = signing.load_key(args.signing_key_file) if args.signing_key_file else None
        mirror_addr = _mirror_address(args.heartbeat_mirror) if args.heartbeat_mirror else None
        gcs_ep = UdpEndpoint((_bind_host(args.gcs_host), args.gcs_local_port + vid))
        api_ep = UdpEndpoint((_bind_host(args.api_host), args.api_local_port + vid))
    except (signing.SigningError, OSError) as exc:
        log.error("%s", exc)
        return 2
    tlog = Tlog(args.tlog)
    trusted = set(args.trusted_link or ())
    links = [Link("gcs", sysid, (args.gcs_host, args.gcs_port), gcs_ep.sendto, tlog=tlog, trusted="gcs" in trusted),
             Link("api", sysid, (args.api_host, args.api_port + vid), api_ep.sendto, tlog=tlog,
                  trusted="api" in trusted)]
    endpoints = {gcs_ep.sock: (gcs_ep, links[0]), api_ep.sock: (api_ep, links[1])}
    mirror = None
    mirror_sock = None
    if mirror_addr is not None:  # send-only, unsigned: the health check only parses it
        mirror_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mirror_sock.setblocking(False)
        mirror_mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)

        def mirror(m) -> None:
            try:
                mirror_sock.sendto(m.pack(mirror_mav), mirror_addr)
            except OSError:
                pass  # no health check listening right now

    session = open_session(options_from_args(args, vid, "bridge"), log, stop=lambda: bool(stop))
    if session is None:
        return 0
    pubs = {t.name: session.declare_publisher(t.key(vid)) for t in (topics.COMMAND, topics.SETPOINT, topics.MISSION,
                                                                   topics.LINK)}
    events: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()

    def queue_for(name: str):
        return lambda sample: events.put((name, sample.payload.to_bytes()))

    subs = [session.declare_subscriber(t.key(vid), queue_for(t.name))
            for t in (topics.TELEMETRY, topics.STATUS, topics.REPLY, topics.PARAM)]
    key_file = args.signing_key_file
    b = Bridge(BridgeConfig(
        vehicle_id=vid, links=links, publish=lambda topic, data: pubs[topic.name].put(data),
        home=HomePosition(*args.home) if args.home else HomePosition(), signing_key=key,
        save_key=(lambda k: signing.save_key(key_file, k)) if key_file else None, mirror=mirror,
        first_request_id=(int(time.time()) % 100000) * 1000,  # not the ids of a bridge that ran before
        log=log))
    log.info("vehicle %d = MAVLink system %d: GCS link -> %s:%d, API link -> %s:%d", vid, sysid, args.gcs_host,
             args.gcs_port, args.api_host, args.api_port + vid)
    try:
        while not stop:
            readable, _, _ = select.select(list(endpoints), [], [], SELECT_S)
            for s in readable:
                ep, link = endpoints[s]
                for data, addr in ep.read():
                    for m in link.receive(data, addr):
                        b.handle(link, m, addr)
            for _ in range(ZENOH_PER_LOOP):
                try:
                    b.on_zenoh(*events.get_nowait())
                except queue.Empty:
                    break
            b.tick()
    finally:
        log.info("stopping; counters %s, missions %s, zenoh drops %d, bad MAVLink %s, dropped for signing %s, "
                 "unknown ids %s, peers refused %s", b.counters, b.missions.counters, b.drops.total,
                 {lk.name: lk.rx_bad for lk in links}, {lk.name: lk.rx_unsigned for lk in links},
                 {lk.name: lk.rx_unknown for lk in links}, {lk.name: lk.peers.refused for lk in links})
        for sub in subs:
            sub.undeclare()
        session.close()
        gcs_ep.close()
        api_ep.close()
        if mirror_sock is not None:
            mirror_sock.close()
        tlog.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
