"""`tricopter-healthcheck`: exit 0 when the vehicle is alive on the wire, 1 when it is not.

Written for the container image's HEALTHCHECK (one image runs the plant, the autopilot or the
bridge; this finds which one runs in the container from /proc and checks that):

- bridge: a MAVLink HEARTBEAT from system N+1, component 1, with a valid checksum, must leave
  the bridge's own UDP ports (GCS link 18570+N, API link 14580+N, or what its command line says)
  within --timeout, with system status STANDBY or ACTIVE (BOOT: no vehicle data yet; CRITICAL:
  a failsafe or a stale state). The packets are observed, never sent: the bridge answers whoever
  last talked to it, so a probe that sent it a HEARTBEAT would redirect the link from the ground
  station to the probe. Observing needs CAP_NET_RAW (a packet socket, `--sniff`): the image
  gives it to one interpreter copy only (`/opt/venv/bin/python-netraw`), and the container needs
  the capability in its set (Docker's default; podman: `cap_add: [NET_RAW]`, as compose.yaml has).
- autopilot: its Zenoh router port is listening (/proc/net/tcp).
- plant: it has a TCP connection established to its Zenoh router.

`--listen [HOST:]PORT` instead waits for the HEARTBEAT where it arrives, on a UDP port of the
receiving side (for example the host's 14540 before a MAVSDK client takes it). Standard library
only, so it starts in a few tens of milliseconds.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import struct
import sys
import time

HEARTBEAT_ID, HEARTBEAT_CRC_EXTRA = 0, 50
STATUS_NAMES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL",
                6: "EMERGENCY", 7: "POWEROFF", 8: "FLIGHT_TERMINATION"}
HEALTHY = (3, 4)  # STANDBY, ACTIVE
ETH_P_ALL, ETH_P_IP = 0x0003, 0x0800  # outgoing packets reach ETH_P_ALL packet sockets only
PACKET_OUTGOING = 4
ROLES = (("bridge", ("tricopter-bridge", "gcs_bridge.process")),
         ("autopilot", ("tricopter-autopilot", "autopilot.process")),
         ("plant", ("tricopter-plant", "plant.process")))


def x25(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        t = (b ^ crc) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return crc


def heartbeats(buf: bytes):
    """(sysid, compid, system_status) of every valid HEARTBEAT frame (MAVLink 1 or 2) in a datagram;
    frames of other messages are skipped whole (their CRC extra is not needed here)."""
    i, n = 0, len(buf)
    while i + 8 <= n:
        if buf[i] == 0xFD and i + 12 <= n:  # MAVLink 2: 10-byte header, payload, CRC, optional signature
            ln = buf[i + 1]
            end = i + 12 + ln + (13 if buf[i + 2] & 1 else 0)
            msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            head, sysid, compid = i + 10, buf[i + 5], buf[i + 6]
        elif buf[i] == 0xFE:  # MAVLink 1: 6-byte header
            ln = buf[i + 1]
            end = i + 8 + ln
            msgid, head, sysid, compid = buf[i + 5], i + 6, buf[i + 3], buf[i + 4]
        else:
            i += 1
            continue
        if end > n:
            i += 1
            continue
        if msgid == HEARTBEAT_ID and ln <= 9:
            crc = struct.unpack_from("<H", buf, head + ln)[0]
            if x25(buf[i + 1:head + ln] + bytes([HEARTBEAT_CRC_EXTRA])) == crc:
                yield sysid, compid, buf[head:head + ln].ljust(9, b"\0")[7]
        i = end


def udp_payload(pkt: bytes) -> tuple[int, int, bytes] | None:
    """(source port, destination port, payload) of an unfragmented IPv4 UDP packet, else None."""
    if len(pkt) < 28 or pkt[0] >> 4 != 4 or pkt[9] != 17:
        return None
    if struct.unpack_from("!H", pkt, 6)[0] & 0x3FFF:  # a fragment (MF set or an offset)
        return None
    ihl = (pkt[0] & 0x0F) * 4
    sport, dport, ulen = struct.unpack_from("!HHH", pkt, ihl)
    return sport, dport, pkt[ihl + 8:ihl + ulen]


def wait_heartbeat(recv, sysid: int, timeout: float, any_status: bool) -> tuple[bool, str]:
    """recv(timeout) -> bytes (MAVLink bytes) or None; True once a fitting HEARTBEAT arrived."""
    deadline = time.monotonic() + timeout
    last = None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        data = recv(left)
        if data is None:
            continue
        for sid, cid, status in heartbeats(data):
            if sid != sysid or cid != 1:
                continue
            last = status
            if any_status or status in HEALTHY:
                return True, f"HEARTBEAT from system {sysid}, status {STATUS_NAMES.get(status, status)}"
    if last is not None:
        return False, (f"HEARTBEAT from system {sysid} with status {STATUS_NAMES.get(last, last)} "
                       f"(not STANDBY/ACTIVE) within {timeout:g} s")
    return False, f"no HEARTBEAT from system {sysid} within {timeout:g} s"


def sniff(ports: set[int], sysid: int, timeout: float, any_status: bool) -> tuple[bool, str]:
    try:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(ETH_P_ALL))
    except PermissionError:
        return False, "a packet socket needs CAP_NET_RAW (run with /opt/venv/bin/python-netraw; cap_add: [NET_RAW])"
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)

    def recv(left: float) -> bytes | None:
        if not select.select([s], [], [], left)[0]:
            return None
        data, addr = s.recvfrom(65536)
        if addr[1] != ETH_P_IP or addr[2] != PACKET_OUTGOING:  # IPv4, sent from this network namespace
            return None
        u = udp_payload(data)
        return u[2] if u and u[0] in ports else None

    try:
        ok, text = wait_heartbeat(recv, sysid, timeout, any_status)
    finally:
        s.close()
    return ok, text + f" (sent from UDP port {'/'.join(map(str, sorted(ports)))})"


def listen(addr: str, sysid: int, timeout: float, any_status: bool) -> tuple[bool, str]:
    host, _, port = addr.rpartition(":")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host or "0.0.0.0", int(port)))

    def recv(left: float) -> bytes | None:
        if not select.select([s], [], [], left)[0]:
            return None
        return s.recv(65536)

    try:
        ok, text = wait_heartbeat(recv, sysid, timeout, any_status)
    finally:
        s.close()
    return ok, text + f" (received on UDP {host or '0.0.0.0'}:{port})"


# --- which process runs here --------------------------------------------------------------------

def processes() -> list[list[str]]:
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                argv = fh.read().split(b"\0")
        except OSError:
            continue
        out.append([a.decode(errors="replace") for a in argv if a])
    return out


def find_role(procs: list[list[str]]) -> tuple[str, list[str]] | None:
    """The first SITL role found (bridge first) and its arguments after the program/module."""
    for role, names in ROLES:
        for argv in procs:
            for i, a in enumerate(argv[:3]):
                if os.path.basename(a) in names or a in names:
                    return role, argv[i + 1:]
    return None


def option(args: list[str], name: str, default: str | None = None, many: bool = False):
    vals = []
    for i, a in enumerate(args):
        if a == name and i + 1 < len(args):
            vals.append(args[i + 1])
        elif a.startswith(name + "="):
            vals.append(a[len(name) + 1:])
    if many:
        return vals
    return vals[-1] if vals else default


def tcp_sockets() -> list[tuple[int, int, int]]:
    """(local port, remote port, state) of every TCP socket of this network namespace."""
    out = []
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(path) as fh:
                next(fh)
                for line in fh:
                    f = line.split()
                    out.append((int(f[1].rsplit(":", 1)[1], 16), int(f[2].rsplit(":", 1)[1], 16), int(f[3], 16)))
        except (OSError, StopIteration):
            continue
    return out


def endpoint_ports(endpoints: list[str]) -> set[int]:
    ports = set()
    for e in endpoints:
        tail = e.rsplit(":", 1)[-1].split("#")[0]
        if tail.isdigit():
            ports.add(int(tail))
    return ports


def check_zenoh(role: str, args: list[str]) -> tuple[bool, str]:
    vid = int(option(args, "--vehicle-id", "0"))
    listen_, connect = option(args, "--zenoh-listen", many=True), option(args, "--zenoh-connect", many=True)
    socks = tcp_sockets()
    if role == "autopilot":
        ports = endpoint_ports(listen_) or ({7450 + vid} if not connect else set())
        up = sorted(p for p in ports if any(lp == p and st == 0x0A for lp, _, st in socks))  # LISTEN
        ok = bool(up)
        return ok, (f"autopilot {vid}: Zenoh listening on port {up[0]}" if ok
                    else f"autopilot {vid}: nothing listening on Zenoh port(s) {sorted(ports)}")
    ports = endpoint_ports(connect) or {7450 + vid}
    est = [rp for _, rp, st in socks if rp in ports and st == 0x01]  # ESTABLISHED
    return bool(est), (f"plant {vid}: connected to its Zenoh router (port {est[0]})" if est
                       else f"plant {vid}: no connection to its Zenoh router (port(s) {sorted(ports)})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tricopter-healthcheck", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle-id", type=int, default=None,
                   help="vehicle N, MAVLink system N+1 (default: from the bridge's command line, else 0)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a HEARTBEAT (default 3)")
    p.add_argument("--any-status", action="store_true", help="accept any system status (BOOT, CRITICAL...)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sniff", action="store_true", help="observe the bridge's outgoing packets (needs CAP_NET_RAW)")
    g.add_argument("--listen", metavar="[HOST:]PORT", help="receive the HEARTBEAT on this UDP port")
    p.add_argument("--ports", default=None, help="with --sniff: the bridge's source ports, comma separated "
                                                 "(default: from its command line, else 18570+N,14580+N)")
    a = p.parse_args(argv)
    if a.listen:
        ok, text = listen(a.listen, (a.vehicle_id or 0) + 1, a.timeout, a.any_status)
    else:
        found = find_role(processes())
        if found is None and not a.sniff:
            print("unhealthy: no tricopter-bridge, -autopilot or -plant process in this container")
            return 1
        role, args = found if found else ("bridge", [])
        if role != "bridge" and not a.sniff:
            ok, text = check_zenoh(role, args)
        else:
            vid = a.vehicle_id if a.vehicle_id is not None else int(option(args, "--vehicle-id", "0"))
            if a.ports:
                ports = {int(v) for v in a.ports.split(",")}
            else:
                ports = {int(option(args, "--gcs-local-port", "18570")) + vid,
                         int(option(args, "--api-local-port", "14580")) + vid}
            ok, text = sniff(ports, vid + 1, a.timeout, a.any_status)
    print(("healthy: " if ok else "unhealthy: ") + text, flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
