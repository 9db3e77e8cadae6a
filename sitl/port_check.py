"""Before the launcher starts anything: are the ports its processes will take free, and if not, who holds them.

A second `tricopter-sitl` for a vehicle that runs already would otherwise print the other instance's
readiness (read from its processes over Zenoh), then fail in a traceback of the new router ("Address already
in use"). Each check binds the port as its process will (TCP for the fleet's Zenoh router, UDP for each
bridge's two links, TCP for the live view) and releases it; the owner of a taken port is found from
/proc/net/{tcp,udp} and /proc/PID/fd (Linux; elsewhere the message has no owner). A port taken between
this check and the process's bind is the process's own error, as before.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from tricopter_common.transport import BASE_PORT

GCS_LOCAL_PORT, API_LOCAL_PORT = 18570, 14580  # gcs_bridge/process.py's --gcs-local-port / --api-local-port


@dataclass(frozen=True)
class Port:
    proto: str  # "tcp" or "udp"
    host: str
    port: int
    what: str  # whose it is, for the message: "vehicle 0's Zenoh router"


def vehicle_ports(fleets: dict[int, list[int]], bridge: bool) -> list[Port]:
    """The ports of these fleets (first id -> members): each fleet's router, each vehicle's bridge links."""
    out = [Port("tcp", "127.0.0.1", BASE_PORT + first, f"vehicle {first}'s Zenoh router") for first in fleets]
    if bridge:
        for members in fleets.values():
            for v in members:
                out += [Port("udp", "127.0.0.1", GCS_LOCAL_PORT + v, f"vehicle {v}'s GCS link"),
                        Port("udp", "127.0.0.1", API_LOCAL_PORT + v, f"vehicle {v}'s API link")]
    return out


def bind_error(p: Port) -> OSError | None:
    """The error binding p gives (None: free). No SO_REUSEADDR for UDP: the bridge sets it, and with it on
    both sides Linux would let a second socket share the port."""
    fam = socket.AF_INET6 if ":" in p.host else socket.AF_INET
    kind = socket.SOCK_STREAM if p.proto == "tcp" else socket.SOCK_DGRAM
    try:
        with socket.socket(fam, kind) as s:
            if p.proto == "tcp":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers bind (TIME_WAIT is no owner)
            s.bind((p.host, p.port))
    except OSError as exc:
        return exc
    return None


def _inodes(proto: str, port: int, proc: Path) -> set[str]:
    """Socket inodes bound to ``port`` in /proc/net/{proto,proto6} (TCP: listening ones)."""
    out = set()
    for name in (proto, proto + "6"):
        try:
            lines = (proc / "net" / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and int(f[1].rsplit(":", 1)[1], 16) == port and (proto != "tcp" or f[3] == "0A"):
                out.add(f[9])
    return out


def owner(p: Port, proc: Path = Path("/proc")) -> str:
    """'pid N (its command line)' of the process holding p, '' if not found."""
    inodes = _inodes(p.proto, p.port, proc)
    if not inodes:
        return ""
    want = {f"socket:[{i}]" for i in inodes}
    for pid in (d for d in os.listdir(proc) if d.isdigit()):
        try:
            fds = os.listdir(proc / pid / "fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(proc / pid / "fd" / fd) in want:
                    argv = (proc / pid / "cmdline").read_bytes().split(b"\0")
                    cmd = " ".join(a.decode(errors="replace") for a in argv if a)
                    return f"pid {pid} ({cmd[:160]})"
            except OSError:
                continue
    return ""


def taken(ports: Iterable[Port]) -> list[tuple[Port, str]]:
    """(port, why) of each port that cannot be bound: the error and its owner, when found."""
    out = []
    for p in ports:
        exc = bind_error(p)
        if exc is not None:
            who = owner(p)
            out.append((p, f"{exc.strerror or exc}" + (f", held by {who}" if who else "")))
    return out


def running_vehicle_message(problems: list[tuple[Port, str]], first_free_hint: int | None) -> str:
    """The launcher's error for taken vehicle ports: which, held by whom, and what to do."""
    lines = [f"{p.proto}/{p.host}:{p.port} ({p.what}) is taken: {why}" for p, why in problems]
    hint = f" (e.g. --vehicle-id {first_free_hint})" if first_free_hint is not None else ""
    return ("a vehicle with these ids seems to be running already:\n  " + "\n  ".join(lines)
            + f"\nstop it first, or start this one with another --vehicle-id{hint}")


def view_port_problem(host: str, port: int) -> str:
    """Why the live view could not listen on host:port ('' if it can): checked before anything starts,
    since the view starts only once the vehicles are ready and its failure then would stop them all."""
    if not 0 < port < 65536:
        return "not a port (1-65535)"
    exc = bind_error(Port("tcp", host, port, "the live view"))
    if exc is not None:
        who = owner(Port("tcp", host, port, "the live view"))
        return (f"cannot listen on {host}:{port} ({exc.strerror or exc}"
                + (f", held by {who}" if who else "") + "): another live view? pick another PORT")
    return ""
