"""Only our own processes on the bus across hosts: Zenoh's TLS with mutual authentication, and
the routers' access control (the one place where both are configured).

On one host nothing here is used: every endpoint is on loopback. Across hosts, each fleet's
router (its autopilot) listens on a ``tls/`` endpoint and connects to the other hosts' routers
with its host certificate, made by ``tricopter-sitl certs`` (:mod:`sitl.certs`) with every other
certificate of the deployment from one CA. A peer without a certificate of that CA cannot open
a link. Once in, who may do what follows from ``roles.json`` and the topic table:

- the host's own processes on loopback, and the other hosts' routers: everything;
- a ground client (a ground station's bridge, a swarm script): it may subscribe to every
  vehicle's own topics and publish only what a ground station may (the topics marked ``ground``:
  setpoints, commands, missions), never the plant's, the autopilot's or the 1 kHz fleet exchange;
- anyone else: nothing (the default is deny).
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass
from pathlib import Path

from tricopter_common import topics

ROLES_FILE = "roles.json"
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


class SecurityError(ValueError):
    """Missing or inconsistent certificate files."""


@dataclass(frozen=True)
class TlsIdentity:
    """One party's files in a certificates directory: the CA, its certificate and its key."""

    dir: Path
    name: str

    @property
    def ca(self) -> Path:
        return self.dir / "ca.pem"

    @property
    def cert(self) -> Path:
        return self.dir / f"{self.name}.pem"

    @property
    def key(self) -> Path:
        return self.dir / f"{self.name}.key"

    def check(self) -> None:
        for f in (self.ca, self.cert, self.key):
            if not f.is_file():
                raise SecurityError(f"{f} is missing (make it with `tricopter-sitl certs {self.dir} ...`)")

    def roles(self) -> dict[str, list[str]]:
        f = self.dir / ROLES_FILE
        try:
            roles = json.loads(f.read_text())
            hosts, ground = list(roles["hosts"]), list(roles["ground"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SecurityError(f"{f}: not a roles file of `tricopter-sitl certs` ({exc})") from exc
        return {"hosts": hosts, "ground": ground}


def tls_config(ident: TlsIdentity) -> dict:
    """``transport/link/tls``: mutual authentication against the deployment's CA, on both the
    listening and the connecting side (a router does both), verifying the server's name."""
    ident.check()
    return {"root_ca_certificate": str(ident.ca), "enable_mtls": True,
            "listen_certificate": str(ident.cert), "listen_private_key": str(ident.key),
            "connect_certificate": str(ident.cert), "connect_private_key": str(ident.key),
            "verify_name_on_connect": True}


def loopback_interfaces() -> list[str]:
    names = [n for _, n in socket.if_nameindex() if n.startswith("lo")]
    return names or ["lo"]


def ground_publish_keys() -> list[str]:
    return [t.key("*") for t in topics.TOPICS if t.ground and not t.fleet]


def ground_read_keys() -> list[str]:
    """Every vehicle's own topics (``tricopter/<id>/<name>``, its inputs ``tricopter/<id>/in/<name>``), not
    the fleet exchange."""
    return [f"{topics.PREFIX}/*/*", f"{topics.PREFIX}/*/{topics.INBOUND}/*"]


def access_control(roles: dict[str, list[str]]) -> dict:
    """The routers' ``access_control`` section (Zenoh 1.x ACL), default deny."""
    rules = [
        {"id": "all", "messages": ALL_MESSAGES, "flows": ["ingress", "egress"], "permission": "allow",
         "key_exprs": ["**"]},
        {"id": "ground-publish", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": ground_publish_keys()},
        {"id": "ground-subscribe", "messages": ["declare_subscriber"], "flows": ["ingress", "egress"],
         "permission": "allow", "key_exprs": ground_read_keys()},
        {"id": "ground-receive", "messages": ["put"], "flows": ["egress"], "permission": "allow",
         "key_exprs": ground_read_keys()},
    ]
    subjects = [{"id": "local", "interfaces": loopback_interfaces()}]
    policies = [{"id": "local", "rules": ["all"], "subjects": ["local"]}]
    if roles["hosts"]:
        subjects.append({"id": "hosts", "cert_common_names": roles["hosts"], "link_protocols": ["tls"]})
        policies.append({"id": "hosts", "rules": ["all"], "subjects": ["hosts"]})
    if roles["ground"]:
        subjects.append({"id": "ground", "cert_common_names": roles["ground"], "link_protocols": ["tls"]})
        policies.append({"id": "ground", "rules": ["ground-publish", "ground-subscribe", "ground-receive"],
                         "subjects": ["ground"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
