"""`tricopter-sitl certs`: the certificates of a deployment over several hosts.

    tricopter-sitl certs DIR --host host-a=10.0.0.1 --host host-b=10.0.0.2,sim-b.lan --ground ground

makes, in DIR:

- ``ca.pem`` and ``ca.key``: the deployment's own certificate authority (keep ``ca.key`` off the
  hosts: it is needed only to make more certificates);
- ``<name>.pem`` and ``<name>.key`` for each host (a fleet's router: its certificate names the
  host's addresses, which the routers and ground clients that connect to it verify) and for each
  ground client (a ground station or a swarm script: named by its common name only);
- ``roles.json``: which names are hosts and which are ground clients. The routers build their
  Zenoh access control from it (:mod:`tricopter_common.security`), so a new ground client means a
  new ``certs`` run (``--keep`` keeps the CA and the existing certificates) and a router restart.

The keys are ECDSA P-256, the certificates X.509 v3 signed by the CA (what rustls, Zenoh's TLS,
accepts). It runs the ``openssl`` command-line tool, which every Linux host has, rather than
adding a Python crypto dependency for a one-off command.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.-]{0,62}$")
CA_DAYS = 3650
LEAF_DAYS = 825
ROLES_FILE = "roles.json"


class CertError(ValueError):
    """A name or address that a certificate cannot carry, or an openssl failure."""


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed (apt install openssl)")
    r = subprocess.run([exe, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {r.stderr.strip()}")


def _check_name(name: str) -> str:
    if not NAME.match(name):
        raise CertError(f"not a usable certificate name: {name!r} (letters, digits, '.' and '-')")
    return name


def parse_host(spec: str) -> tuple[str, list[str]]:
    """``name=addr,addr`` -> (name, subjectAltName entries): IP addresses and DNS names."""
    name, _, rest = spec.partition("=")
    sans = [f"DNS:{_check_name(name)}"]
    for a in filter(None, rest.split(",")):
        try:
            sans.append(f"IP:{ipaddress.ip_address(a)}")
        except ValueError:
            sans.append(f"DNS:{_check_name(a)}")
    return name, sans


def make_ca(d: Path) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", str(d / "ca.key"), "-out", str(d / "ca.pem"), "-days", str(CA_DAYS),
             "-subj", "/CN=tricopter-sitl CA", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def make_leaf(d: Path, name: str, sans: list[str]) -> None:
    """A certificate for both ends of a TLS link (a router listens and connects with the same one)."""
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-keyout", str(d / f"{name}.key"), "-out", str(csr), "-subj", f"/CN={name}")
        lines = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature",
                 "extendedKeyUsage=serverAuth,clientAuth"]
        if sans:
            lines.append("subjectAltName=" + ",".join(sans))
        ext.write_text("\n".join(lines) + "\n")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(d / "ca.pem"), "-CAkey", str(d / "ca.key"),
                 "-set_serial", str(int.from_bytes(os.urandom(8), "big") >> 1), "-days", str(LEAF_DAYS),
                 "-out", str(d / f"{name}.pem"), "-extfile", str(ext))
    (d / f"{name}.key").chmod(0o600)


def make(d: Path, hosts: list[str], ground: list[str], keep: bool = False) -> dict[str, list[str]]:
    """Make the CA (unless ``keep`` and it exists), the certificates and ``roles.json``; returns the roles."""
    d.mkdir(parents=True, exist_ok=True)
    roles: dict[str, list[str]] = {"hosts": [], "ground": []}
    if keep and (d / ROLES_FILE).exists():
        roles = json.loads((d / ROLES_FILE).read_text())
    if not (keep and (d / "ca.pem").exists()):
        make_ca(d)
        (d / "ca.key").chmod(0o600)
    parsed = [parse_host(h) for h in hosts]
    names = [n for n, _ in parsed] + [_check_name(g) for g in ground]
    if len(set(names)) != len(names):
        raise CertError(f"a name is given twice: {names}")
    for name, sans in parsed:
        make_leaf(d, name, sans)
        roles["hosts"] = sorted(set(roles["hosts"]) | {name})
    for name in ground:
        make_leaf(d, name, [])
        roles["ground"] = sorted(set(roles["ground"]) | {name})
    if set(roles["hosts"]) & set(roles["ground"]):
        raise CertError(f"a name is both a host and a ground client: {set(roles['hosts']) & set(roles['ground'])}")
    (d / ROLES_FILE).write_text(json.dumps(roles, indent=2) + "\n")
    return roles


def build_parser(p: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = p or argparse.ArgumentParser(prog="tricopter-sitl certs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", help="where to write them")
    p.add_argument("--host", action="append", default=[], metavar="NAME=ADDR[,ADDR]",
                   help="a host running a fleet, with the addresses other hosts and ground clients reach it at")
    p.add_argument("--ground", action="append", default=[], metavar="NAME",
                   help="a ground client (ground station, swarm script): may publish setpoints, commands, missions")
    p.add_argument("--keep", action="store_true", help="keep the existing CA and roles; add these certificates")
    return p


def run(args: argparse.Namespace) -> int:
    if not args.host and not args.ground:
        print("tricopter-sitl certs: error: give at least one --host or --ground", file=sys.stderr)
        return 2
    try:
        roles = make(Path(args.dir), args.host, args.ground, keep=args.keep)
    except CertError as exc:
        print(f"tricopter-sitl certs: error: {exc}", file=sys.stderr)
        return 1
    print(f"certificates in {args.dir}: hosts {', '.join(roles['hosts']) or '-'}; "
          f"ground {', '.join(roles['ground']) or '-'}. Copy ca.pem, roles.json and each one's <name>.pem and "
          f"<name>.key to it; keep ca.key apart.")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
