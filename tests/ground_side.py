"""The programs the test of a deployment over several hosts (tests/test_hosts.py) runs inside its
network namespaces, each printing one JSON line of what it saw:

    python -m tests.ground_side gcs --sysids 111-116 --timeout S
        a pymavlink ground station on UDP 14550 (where every host's bridges send): the heartbeats of
        every system, then one parameter read from each, answered to it over the same link;
    python -m tests.ground_side observe --connect EP --marker M --key K ... --until KEY --timeout S
        a host-side Zenoh client: counts, per key, the samples whose payload is the marker, and ends
        when it has seen one on --until;
    python -m tests.ground_side inject --connect EP --tls DIR --tls-name N --marker M --key K ... --timeout S
        a ground client that publishes the marker on each key, in order, every 0.2 s;
    python -m tests.ground_side join --connect EP --tls DIR [--tls-name N] --timeout S
        does a Zenoh session open (with that certificate, or none but the CA)?

Every loop is bounded by its timeout.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time


def out(d: dict) -> None:
    print(json.dumps(d), flush=True)


def ids(spec: str) -> list[int]:
    a, _, b = spec.partition("-")
    return list(range(int(a), int(b or a) + 1))


def gcs(args: argparse.Namespace) -> int:
    from pymavlink.dialects.v20 import common

    want = set(ids(args.sysids))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("0.0.0.0", 14550))
    sock.settimeout(0.2)
    mav = common.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    seen: dict[int, str] = {}  # sysid -> the address it sends from
    params: dict[int, float] = {}
    asked: dict[int, float] = {}
    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline and (set(seen) != want or set(params) != want):
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            data, addr = b"", None
        for m in mav.parse_buffer(data) or []:
            s = m.get_srcSystem()
            if m.get_type() == "HEARTBEAT" and s in want and m.system_status != common.MAV_STATE_BOOT:
                seen.setdefault(s, f"{addr[0]}:{addr[1]}")
            elif m.get_type() == "PARAM_VALUE" and s in want and m.param_id == "COM_OF_LOSS_T":
                params[s] = m.param_value
        now = time.monotonic()
        for s, a in seen.items():  # ask each system once a second until it answers
            if s not in params and now - asked.get(s, -1e9) > 1.0:
                host, port = a.split(":")
                sock.sendto(mav.param_request_read_encode(s, 1, b"COM_OF_LOSS_T", -1).pack(mav), (host, int(port)))
                asked[s] = now
    out({"heartbeats": {str(s): a for s, a in sorted(seen.items())},
         "params": {str(s): v for s, v in sorted(params.items())}})
    return 0


def _options(args: argparse.Namespace, timeout_s: float):
    from tricopter_common.transport import ZenohOptions, tls_from_args

    return ZenohOptions(connect=args.connect, router_wait_s=timeout_s, connect_timeout_ms=int(timeout_s * 1000),
                        tls=tls_from_args(args) if args.zenoh_tls_name else None)


def observe(args: argparse.Namespace) -> int:
    import threading

    from tricopter_common.transport import open_session

    s = open_session(_options(args, args.timeout))
    marker = args.marker.encode()
    counts = {k: 0 for k in args.key}
    done = threading.Event()
    lock = threading.Lock()

    def on(sample) -> None:
        if sample.payload.to_bytes() == marker:
            with lock:
                counts[str(sample.key_expr)] = counts.get(str(sample.key_expr), 0) + 1
            if str(sample.key_expr) == args.until:
                done.set()

    subs = [s.declare_subscriber(k, on) for k in args.key]
    out({"subscribed": True})
    done.wait(args.timeout)
    time.sleep(0.5)  # what the same round sent after --until
    with lock:
        out({"counts": counts, "until_seen": done.is_set()})
    for sub in subs:
        sub.undeclare()
    s.close()
    return 0


def inject(args: argparse.Namespace) -> int:
    from tricopter_common.transport import open_session

    s = open_session(_options(args, args.timeout))
    out({"joined": True})
    deadline = time.monotonic() + args.timeout
    n = 0
    while time.monotonic() < deadline:
        for k in args.key:
            s.put(k, args.marker.encode())
        n += 1
        time.sleep(0.2)
    out({"rounds": n})
    s.close()
    return 0


def join(args: argparse.Namespace) -> int:
    import zenoh

    from tricopter_common.transport import ZenohOptions

    if args.zenoh_tls_name:  # with that certificate
        opts = _options(args, args.timeout)
        conf = opts.build()
    else:  # trusting the CA but presenting no certificate of its own
        conf = ZenohOptions(connect=args.connect, connect_timeout_ms=int(args.timeout * 1000)).build()
        conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": os.path.join(args.zenoh_tls,
                                                                                                "ca.pem")}))
    try:
        s = zenoh.open(conf)
    except zenoh.ZError as exc:
        out({"joined": False, "error": str(exc)[:300]})
        return 0
    out({"joined": True})
    s.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.ground_side")
    sub = p.add_subparsers(dest="what", required=True)
    g = sub.add_parser("gcs")
    g.add_argument("--sysids", required=True)
    g.add_argument("--timeout", type=float, default=60)
    for name in ("observe", "inject", "join"):
        q = sub.add_parser(name)
        q.add_argument("--connect", action="append", required=True)
        q.add_argument("--tls", dest="zenoh_tls", default=None)
        q.add_argument("--tls-name", dest="zenoh_tls_name", default=None)
        q.add_argument("--timeout", type=float, default=20)
        if name != "join":
            q.add_argument("--marker", required=True)
            q.add_argument("--key", action="append", required=True)
        if name == "observe":
            q.add_argument("--until", required=True)
    args = p.parse_args(argv)
    return {"gcs": gcs, "observe": observe, "inject": inject, "join": join}[args.what](args)


if __name__ == "__main__":
    # os._exit: a Zenoh session's threads can hold up the interpreter's exit
    rc = main()
    sys.stdout.flush()
    os._exit(rc)
