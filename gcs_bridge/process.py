"""`tricopter-bridge`: MAVLink 2 (common dialect) to ground stations and APIs, Zenoh to the vehicles.

The only code that imports pymavlink. Its own process, so MAVLink parsing never takes time from
the autopilot's 1 kHz loop and a crashed link never takes the controller down.

Links (PX4 SITL conventions): the GCS link sends to UDP 14550 (host configurable) from local
port 18570+N; the API/offboard link sends to 14540+N from local port 14580+N. Each streams to its
destination and to every client heard from within 10 s (verified frames only), and answers a
request to whoever sent it. Vehicle N is MAVLink system N+1, component 1. One bridge process serves
a fleet (--count): each vehicle has its own sockets, links, Bridge core, tlog and signing key. Nothing is sent
(no HEARTBEAT) until the vehicle is ready: the autopilot's status, a plant state, all parameters.

Every vehicle timer (streams, the link status on the `link` topic) runs on simulated time from the
vehicle's telemetry, so --speed 10 changes nothing; when the simulation stalls (no plant), the
clock falls back to wall time so the vehicle keeps heart-beating and can report the failure.

This module is the CLI, the wiring and the loop; the logic is in gcs_bridge.core (the Bridge),
gcs_bridge.link, gcs_bridge.streams, gcs_bridge.commands and gcs_bridge.mission.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import queue
import select
import socket
import sys
import threading
import time
from pathlib import Path
from typing import cast

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import signing
from gcs_bridge.core import Bridge, BridgeConfig
from gcs_bridge.link import Addr, Link, Tlog, UdpEndpoint
from tricopter_common import storage, topics
from tricopter_common.params import HomePosition
from tricopter_common.runtime import StopFlag, add_fleet_args, fleet_ids, fleet_name, setup_logging, vehicle_log
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

ZENOH_PER_LOOP = 512  # Zenoh messages handled per loop, so a burst cannot starve the sockets
SELECT_S = 0.005  # the loop's wait for a datagram; streams are due at most every 20 ms


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "served")
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the GCS link sends (default 127.0.0.1)")
    p.add_argument("--gcs-port", type=int, default=14550)
    p.add_argument("--gcs-local-port", type=int, default=18570, help="local GCS-link port base (+ vehicle id)")
    p.add_argument("--api-host", default="127.0.0.1", help="where the API/offboard link sends")
    p.add_argument("--api-port", type=int, default=14540, help="API link port base (+ vehicle id)")
    p.add_argument("--api-local-port", type=int, default=14580, help="local API-link port base (+ vehicle id)")
    p.add_argument("--home", type=lambda s: tuple(float(v) for v in s.split(",")), default=None, metavar="LAT,LON,ALT")
    p.add_argument("--tlog", default=None, metavar="FILE",
                   help="one vehicle: write every MAVLink message in and out here")
    p.add_argument("--tlog-dir", default=None, metavar="DIR", help="a fleet: vehicle N's tlog is DIR/vehicle-N.tlog")
    p.add_argument("--log-root", default=None, metavar="ROOT",
                   help="the flight logs served by the log protocol: vehicle N's in ROOT/vehicle-N/log (default: the "
                        f"per-user data directory, {storage.data_dir()}; sitl/logger.py writes them)")
    p.add_argument("--heartbeat-mirror", default=None, metavar="HOST:PORT",
                   help="also send each GCS-link HEARTBEAT there, send-only (the container health check)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="one vehicle's MAVLink 2 signing key (64 hex digits, or a passphrase); SETUP_SIGNING "
                        "writes it here")
    p.add_argument("--signing-key-dir", default=None, metavar="DIR",
                   help="a fleet: vehicle N's key is DIR/vehicle-N.key (signing is on where it exists)")
    p.add_argument("--trusted-link", action="append", choices=("gcs", "api"), default=None,
                   help="a link that may set the signing key with SETUP_SIGNING (repeatable; default none)")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    args.ids = fleet_ids(p, args)
    if args.count > 1 and (args.tlog or args.signing_key_file):
        p.error("--tlog and --signing-key-file are one vehicle's: a fleet takes --tlog-dir and --signing-key-dir")
    return args


def _bind_host(remote_host: str) -> str:
    """Loopback when the link sends to loopback; otherwise every interface (a GCS on another host)."""
    return "127.0.0.1" if remote_host == "127.0.0.1" else "0.0.0.0"


def _mirror_address(spec: str) -> Addr:
    host, _, port = spec.rpartition(":")
    if not port.isdigit() or not host:
        raise OSError(f"--heartbeat-mirror: expected HOST:PORT, got {spec!r}")
    return host, int(port)


def _per_vehicle(path_or_dir: str | None, is_dir: bool, pattern: str, vid: int) -> str | None:
    if not path_or_dir:
        return None
    return str(Path(path_or_dir) / pattern.format(vid)) if is_dir else path_or_dir


class VehicleLinks:
    """One vehicle's side of the bridge: its two UDP endpoints, its links and its Bridge core."""

    def __init__(self, args: argparse.Namespace, vid: int, index: int) -> None:
        sysid = vid + 1
        self.vid = vid
        self.key_file = _per_vehicle(args.signing_key_file or args.signing_key_dir, bool(args.signing_key_dir),
                                     "vehicle-{}.key", vid)
        self.key = signing.load_key(self.key_file) if self.key_file else None  # no file: signing off
        self.mirror_addr = None
        if args.heartbeat_mirror:  # vehicle index i mirrors to PORT + i: one port each
            host, port = _mirror_address(args.heartbeat_mirror)
            self.mirror_addr = (host, port + index)
        self.gcs_ep = UdpEndpoint((_bind_host(args.gcs_host), args.gcs_local_port + vid))
        self.api_ep = UdpEndpoint((_bind_host(args.api_host), args.api_local_port + vid))
        self.tlog = Tlog(_per_vehicle(args.tlog or args.tlog_dir, bool(args.tlog_dir), "vehicle-{}.tlog", vid))
        trusted = set(args.trusted_link or ())
        self.links = [Link("gcs", sysid, (args.gcs_host, args.gcs_port), self.gcs_ep.sendto, tlog=self.tlog,
                           trusted="gcs" in trusted),
                      Link("api", sysid, (args.api_host, args.api_port + vid), self.api_ep.sendto, tlog=self.tlog,
                           trusted="api" in trusted)]
        self.mirror_sock = None
        self.mirror = None
        if self.mirror_addr is not None:  # send-only, unsigned: the health check only parses it
            self.mirror_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.mirror_sock.setblocking(False)
            mirror_mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
            sock, addr = self.mirror_sock, self.mirror_addr

            def mirror(m) -> None:
                with contextlib.suppress(OSError):  # no health check listening right now
                    sock.sendto(m.pack(mirror_mav), addr)

            self.mirror = mirror
        self.bridge: Bridge | None = None

    def start(self, args: argparse.Namespace, session, log) -> None:
        vid = self.vid
        pubs = {t.name: session.declare_publisher(t.key(vid))
                for t in (topics.COMMAND, topics.SETPOINT, topics.MISSION, topics.LINK, topics.EXT_VISION,
                          topics.MANUAL, topics.TARGET)}
        key_file = self.key_file
        self.bridge = Bridge(BridgeConfig(
            vehicle_id=vid, links=self.links, publish=lambda topic, data: pubs[topic.name].put(data),
            home=HomePosition(*args.home) if args.home else HomePosition(), signing_key=self.key,
            save_key=(lambda k: signing.save_key(key_file, k)) if key_file else None, mirror=self.mirror,
            # not the ids of a bridge that ran before, nor of another vehicle's
            first_request_id=((int(time.time()) % 100000) * 1000 + vid * 7919) % 2**31,
            flight_log_dir=storage.flight_log_dir(Path(args.log_root) if args.log_root else storage.data_dir(), vid),
            log=log))

    def close(self) -> None:
        self.gcs_ep.close()
        self.api_ep.close()
        if self.mirror_sock is not None:
            self.mirror_sock.close()
        self.tlog.close()


def _vehicle_links(args: argparse.Namespace, ids: list[int], log) -> list[VehicleLinks] | None:
    """Every vehicle's sockets, links and key; None (said in the log, what was opened closed) if one
    cannot have them."""
    vehicles: list[VehicleLinks] = []
    try:
        for i, v in enumerate(ids):
            vehicles.append(VehicleLinks(args, v, i))
    except (signing.SigningError, OSError) as exc:
        log.error("%s", exc)
        for vl in vehicles:
            vl.close()
        return None
    return vehicles


def _serve_once(endpoints: dict, events: queue.SimpleQueue, bridges: list[Bridge], zenoh_max: int) -> None:
    """One turn of the loop: the datagrams that came (SELECT_S at most to wait for one), up to
    zenoh_max of the Zenoh samples queued, and a tick of every bridge."""
    readable, _, _ = select.select(list(endpoints), [], [], SELECT_S)
    for s in readable:
        ep, link, b = endpoints[s]
        for data, addr in ep.read():
            for m in link.receive(data, addr):
                b.handle(link, m, addr)
    for _ in range(zenoh_max):
        try:
            i, name, payload = events.get_nowait()
        except queue.Empty:
            break
        bridges[i].on_zenoh(name, payload)
    for b in bridges:
        b.tick()


def _log_counters(vl: VehicleLinks, log) -> None:
    b, links = vl.bridge, vl.links
    assert b is not None  # logged once the vehicle started
    log.info("vehicle %d stopping; counters %s, missions %s, logs %s, zenoh drops %d, bad MAVLink %s, "
             "dropped for signing %s, unknown ids %s, peers refused %s", vl.vid, b.counters,
             b.missions.counters, b.logs.counters, b.drops.total, {lk.name: lk.rx_bad for lk in links},
             {lk.name: lk.rx_unsigned for lk in links},
             {lk.name: lk.rx_unknown for lk in links}, {lk.name: lk.peers.refused for lk in links})


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    first, n = ids[0], len(ids)
    log = setup_logging(fleet_name("bridge", ids), args.log_level)
    # the attitude streams' so3.rot_to_quat imports scipy.spatial on its first call (0.4-1 s): done here,
    # on a thread of its own while the vehicle boots, not on the loop at the first ATTITUDE_TARGET
    # (a stall there let the offboard and force setpoints it forwards go stale)
    threading.Thread(target=importlib.import_module, args=("scipy.spatial.transform",), name="scipy-import",
                     daemon=True).start()
    stop = StopFlag()
    vehicles = _vehicle_links(args, ids, log)
    if vehicles is None:
        return 2
    session = open_session(options_from_args(args, first, "bridge"), log, stop=lambda: bool(stop))
    if session is None:
        return 0
    events: queue.SimpleQueue[tuple[int, str, bytes]] = queue.SimpleQueue()

    def queue_for(i: int, name: str):
        return lambda sample: events.put((i, name, sample.payload.to_bytes()))

    subs = []
    endpoints = {}
    for i, vl in enumerate(vehicles):
        vl.start(args, session, vehicle_log(log, vl.vid, n))
        subs += [session.declare_subscriber(t.key(vl.vid), queue_for(i, t.name))
                 for t in (topics.TELEMETRY, topics.ESTIMATE, topics.EST_STATUS, topics.STATUS, topics.REPLY,
                           topics.PARAM, topics.LISTS)]
        endpoints[vl.gcs_ep.sock] = (vl.gcs_ep, vl.links[0], vl.bridge)
        endpoints[vl.api_ep.sock] = (vl.api_ep, vl.links[1], vl.bridge)
        log.info("vehicle %d = MAVLink system %d: GCS link -> %s:%d, API link -> %s:%d", vl.vid, vl.vid + 1,
                 args.gcs_host, args.gcs_port, args.api_host, args.api_port + vl.vid)
    bridges = cast(list[Bridge], [vl.bridge for vl in vehicles])  # every vehicle started above
    try:
        while not stop:
            _serve_once(endpoints, events, bridges, ZENOH_PER_LOOP * n)
    finally:
        for vl in vehicles:
            cast(Bridge, vl.bridge).logs.close()  # every vehicle started
            _log_counters(vl, log)
        for sub in subs:
            sub.undeclare()
        session.close()
        for vl in vehicles:
            vl.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
