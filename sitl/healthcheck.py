"""`tricopter-healthcheck`: exit 0 when the vehicle is alive on the wire, 1 when it is not.

Written for the container image's HEALTHCHECK (one image runs the plant, the autopilot or the
bridge; this finds which one runs in the container from /proc and checks that):

- bridge: a MAVLink HEARTBEAT from system N+1, component 1, with system status STANDBY or ACTIVE
  (BOOT: no vehicle data yet; CRITICAL: a failsafe, a stale state, or no autopilot), within
  --timeout. The bridge sends a copy of every GCS-link HEARTBEAT to its --heartbeat-mirror
  address (send-only; the compose files and the image's default command give 127.0.0.1:14599),
  where this listens. Nothing is sent to the bridge (listening is all it takes), so no
  capability is needed (cap_drop: ALL works).
- autopilot: its Zenoh router port is listening (/proc/net/tcp).
- plant, logger: it has a TCP connection established to its Zenoh router.
- view: that, and its WebSocket port (--view-port, default 8765) is listening.

`--listen [HOST:]PORT` waits for the HEARTBEAT on any UDP port, for example the host's 14540
before a MAVSDK client takes it. Frames are parsed by pymavlink.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import time

STATUS_NAMES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL",
                6: "EMERGENCY", 7: "POWEROFF", 8: "FLIGHT_TERMINATION"}
HEALTHY = (3, 4)  # STANDBY, ACTIVE
ROLES = (("bridge", ("tricopter-bridge", "gcs_bridge.process")),
         ("autopilot", ("tricopter-autopilot", "autopilot.process")),
         ("plant", ("tricopter-plant", "plant.process")),
         ("view", ("tricopter-view", "sitl.view.process")),
         ("logger", ("tricopter-logger", "sitl.logger")))
VIEW_PORT = 8765  # sitl/view/process.py's default (not imported: that module is the view's own)


def listen(addr: str, sysid: int, timeout: float, any_status: bool) -> tuple[bool, str]:
    """Wait on UDP [HOST:]PORT for a HEARTBEAT of system sysid, component 1 (healthy status)."""
    from pymavlink.dialects.v20 import common as mavlink  # a signed HEARTBEAT parses too (no key: not checked)

    host, _, port = addr.rpartition(":")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host or "0.0.0.0", int(port)))
    except OSError as exc:
        s.close()
        return False, f"cannot listen on UDP {addr}: {exc}"
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + timeout
    last = None
    try:
        for _ in range(100000):  # bounded; the deadline ends it first
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([s], [], [], left)[0]:
                break
            for m in parser.parse_buffer(s.recv(65536)) or []:
                if m.get_type() != "HEARTBEAT" or m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
                    continue
                last = m.system_status
                if any_status or last in HEALTHY:
                    return True, (f"HEARTBEAT from system {sysid}, status {STATUS_NAMES.get(last, last)} "
                                  f"(on UDP {addr})")
    finally:
        s.close()
    if last is not None:
        return False, (f"HEARTBEAT from system {sysid} with status {STATUS_NAMES.get(last, last)} "
                       f"(not STANDBY/ACTIVE) within {timeout:g} s (on UDP {addr})")
    return False, f"no HEARTBEAT from system {sysid} within {timeout:g} s (on UDP {addr})"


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
    if not est:
        return False, f"{role} {vid}: no connection to its Zenoh router (port(s) {sorted(ports)})"
    text = f"{role} {vid}: connected to its Zenoh router (port {est[0]})"
    if role == "view":
        ws = int(option(args, "--view-port", str(VIEW_PORT)))
        if not any(lp == ws and st == 0x0A for lp, _, st in socks):
            return False, f"view: connected to its Zenoh router, but nothing listens on its WebSocket port {ws}"
        text += f", WebSocket listening on port {ws}"
    return True, text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tricopter-healthcheck", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle-id", type=int, default=None,
                   help="vehicle N, MAVLink system N+1 (default: from the bridge's command line, else 0)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a HEARTBEAT (default 3)")
    p.add_argument("--any-status", action="store_true", help="accept any system status (BOOT, CRITICAL...)")
    p.add_argument("--listen", metavar="[HOST:]PORT",
                   help="receive the HEARTBEAT on this UDP port (default: the bridge's --heartbeat-mirror)")
    a = p.parse_args(argv)
    if a.listen:
        ok, text = listen(a.listen, (a.vehicle_id or 0) + 1, a.timeout, a.any_status)
    else:
        found = find_role(processes())
        if found is None:
            print("unhealthy: no tricopter-bridge, -autopilot, -plant, -view or -logger process in this container")
            return 1
        role, args = found
        if role != "bridge":
            ok, text = check_zenoh(role, args)
        else:
            vid = a.vehicle_id if a.vehicle_id is not None else int(option(args, "--vehicle-id", "0"))
            mirror = option(args, "--heartbeat-mirror")
            if mirror is None:
                ok, text = False, "the bridge runs without --heartbeat-mirror: nothing to check"
            else:
                ok, text = listen(mirror, vid + 1, a.timeout, a.any_status)
    print(("healthy: " if ok else "unhealthy: ") + text, flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
