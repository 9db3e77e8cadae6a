"""Fleets on two hosts and a ground side, over Zenoh routers with mutual TLS and access control.

Three network namespaces on one bridged LAN play the hosts (tests/netns.py): host A runs vehicles
110-112 (`tricopter-sitl --count 3`), host B vehicles 113-115, its router connected to A's over
TLS; the ground namespace runs a pymavlink ground station, which every host's bridges send to, and
the Zenoh swarm script (`python -m sitl.client`) with a ground certificate. Certificates come from
`tricopter-sitl certs`, as a user makes them. The refusals: a client without a certificate of the
deployment's CA cannot join; a ground client may publish commands but not the plant's, the
actuators' or the telemetry topics. At speed 0.5, which any machine keeps up with. Skipped, with
the reason, where network namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests import netns
from tricopter_common import topics

ROOT = Path(__file__).resolve().parents[1]
FLEETS = {"a": 110, "b": 113}  # each host's first vehicle id; three vehicles each
N = 3
IDS = list(range(110, 116))
PORT = 7447  # each router's TLS endpoint on its host's LAN address
MARKER = "not-from-a-ground-station"
pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def _stop(p: subprocess.Popen, grace_s: float = 30.0) -> None:
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(grace_s)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait()


def _run(lan: netns.Lan, host: str, argv: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    """A program in a host's namespace, to its end (bounded), in its own process group."""
    p = subprocess.Popen(lan.cmd(host, argv), cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        _stop(p, 2.0)
        stdout, stderr = p.communicate()
        raise AssertionError(f"{argv[:4]} did not end within {timeout_s} s: {stdout[-2000:]} {stderr[-2000:]}") from exc
    return subprocess.CompletedProcess(argv, p.returncode, stdout, stderr)


def _json(r: subprocess.CompletedProcess) -> list[dict]:
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"rc {r.returncode}: {r.stdout[-2000:]} {r.stderr[-3000:]}"
    return [json.loads(ln) for ln in lines]


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    why = netns.unavailable()
    if why:
        pytest.skip(why)
    d = tmp_path_factory.mktemp("hosts")
    lan = netns.Lan(["a", "b", "g"]).open()
    launchers: dict[str, subprocess.Popen] = {}
    outs = []
    try:
        certs = d / "certs"  # as a user makes them (docs/sitl.md)
        r = subprocess.run([sys.executable, "-m", "sitl.launcher", "certs", str(certs), "--host",
                            f"host-a={lan.addr('a')}", "--host", f"host-b={lan.addr('b')}", "--ground", "ground"],
                           cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        for h, first in FLEETS.items():
            argv = [sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(first), "--count", str(N),
                    "--speed", "0.5", "--log-dir", str(d / f"logs-{h}"), "--ready-timeout", "300",
                    "--gcs-host", lan.addr("g"), "--api-host", lan.addr("g"),
                    "--zenoh-listen", f"tls/{lan.addr(h)}:{PORT}", "--zenoh-tls", str(certs),
                    "--zenoh-tls-name", f"host-{h}"]
            if h == "b":
                argv += ["--zenoh-connect", f"tls/{lan.addr('a')}:{PORT}"]
            out = open(d / f"launcher-{h}.out", "wb")  # noqa: SIM115  (the launcher's output until teardown closes it)
            outs.append(out)
            launchers[h] = subprocess.Popen(lan.cmd(h, argv), cwd=ROOT, env=_env(), stdout=out,
                                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            start_new_session=True)
        deadline = time.monotonic() + 600  # a first start compiles the kernels (twice at once here)
        for h, p in launchers.items():
            f = d / f"launcher-{h}.out"
            for _ in range(6000):
                text = f.read_text()
                if "vehicle(s) running" in text:
                    break
                assert p.poll() is None and time.monotonic() < deadline, f"host {h}: {text[-3000:]}"
                time.sleep(0.1)
        yield lan, certs, d
    finally:
        for p in launchers.values():
            _stop(p)
        for out in outs:
            out.close()
        lan.close()


def test_the_ground_station_sees_every_vehicle_of_both_hosts(hosts):
    lan, certs, d = hosts
    r = _run(lan, "g", [sys.executable, "-m", "tests.ground_side", "gcs", "--sysids", "111-116",
                        "--timeout", "60"], 90)
    seen = _json(r)[-1]
    assert sorted(int(s) for s in seen["heartbeats"]) == [v + 1 for v in IDS], seen
    for v in IDS:  # each from its own host, answering the parameter read sent back to it
        host = "a" if v < FLEETS["b"] else "b"
        assert seen["heartbeats"][str(v + 1)].startswith(lan.addr(host) + ":"), seen
        assert str(v + 1) in seen["params"], seen


def test_a_swarm_script_on_the_ground_reads_every_vehicle_and_commands_one_on_the_other_host(hosts):
    lan, certs, d = hosts
    client = [sys.executable, "-m", "sitl.client", "--connect", f"tls/{lan.addr('a')}:{PORT}", "--tls", str(certs),
              "--tls-name", "ground", "--timeout", "60"]
    r = _run(lan, "g", client + ["--vehicles", "110-115", "status"], 120)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    for v in IDS:
        assert any(ln.startswith(f"vehicle {v}: IDLE disarmed position_m") for ln in lines), r.stdout
    # vehicle 114 flies on host B; the script reaches it through host A's router
    for action in (["arm"], ["takeoff", "1.5"]):
        r = _run(lan, "g", client + ["--vehicles", "114", *action], 180)
        assert r.returncode == 0 and f"vehicle 114: {action[0]}: ACCEPTED" in r.stdout, r.stdout + r.stderr
    deadline = time.monotonic() + 120
    for _ in range(200):
        r = _run(lan, "g", client + ["--vehicles", "113-115", "status"], 120)
        if "vehicle 114: HOLD armed" in r.stdout or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    lines = r.stdout.splitlines()
    assert any(ln.startswith("vehicle 114: HOLD armed") for ln in lines), r.stdout  # it took off and holds
    z = float(next(ln for ln in lines if ln.startswith("vehicle 114:")).split("position_m")[1].split()[2])
    assert z > 1.0, r.stdout
    assert any(ln.startswith("vehicle 113: IDLE disarmed") for ln in lines), r.stdout  # the others stay
    assert any(ln.startswith("vehicle 115: IDLE disarmed") for ln in lines), r.stdout


def test_a_client_without_a_certificate_of_the_deployment_cannot_join(hosts, tmp_path):
    lan, certs, d = hosts
    ep = ["--connect", f"tls/{lan.addr('a')}:{PORT}", "--timeout", "5"]
    join = [sys.executable, "-m", "tests.ground_side", "join", *ep]
    # the control: the ground certificate joins
    assert _json(_run(lan, "g", join + ["--tls", str(certs), "--tls-name", "ground"], 60))[-1]["joined"] is True
    # no certificate of its own (it trusts the CA, so it gets as far as the router's request for one)
    r = _json(_run(lan, "g", join + ["--tls", str(certs)], 60))[-1]
    assert r["joined"] is False, r
    # a certificate with the right name from another CA: made as a user would, with our CA's ca.pem beside it
    rogue = tmp_path / "rogue"
    subprocess.run([sys.executable, "-m", "sitl.certs", str(rogue), "--ground", "ground"], cwd=ROOT, env=_env(),
                   check=True, capture_output=True, timeout=60)
    shutil.copy(certs / "ca.pem", rogue / "ca.pem")
    shutil.copy(certs / "roles.json", rogue / "roles.json")
    r = _json(_run(lan, "g", join + ["--tls", str(rogue), "--tls-name", "ground"], 60))[-1]
    assert r["joined"] is False, r


def test_a_ground_client_may_publish_commands_but_not_the_vehicles_own_topics(hosts):
    lan, certs, d = hosts
    denied = ["tricopter/fleet/110/actuators", "tricopter/fleet/113/states", "tricopter/110/telemetry",
              "tricopter/113/plant_status", "tricopter/111/status"]
    allowed = topics.COMMAND.key(112)  # a malformed command: the autopilot refuses it (counted, logged)
    keys = [k for key in denied + [allowed] for k in ("--key", key)]
    obs = subprocess.Popen(lan.cmd("a", [sys.executable, "-m", "tests.ground_side", "observe", "--connect",
                                         "tcp/127.0.0.1:7560", "--marker", MARKER, "--until", allowed,
                                         "--timeout", "60", *keys]),
                           cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        assert obs.stdout.readline().strip() == json.dumps({"subscribed": True}), obs.stderr.read()[-2000:]
        # the ground client publishes the denied keys first in every round, then the allowed one
        r = _run(lan, "g", [sys.executable, "-m", "tests.ground_side", "inject", "--connect",
                            f"tls/{lan.addr('a')}:{PORT}", "--tls", str(certs), "--tls-name", "ground",
                            "--marker", MARKER, "--timeout", "3", *keys], 60)
        assert _json(r)[-1]["rounds"] >= 5
        stdout, stderr = obs.communicate(timeout=90)
    finally:
        _stop(obs, 5.0)
    seen = json.loads(stdout.strip().splitlines()[-1])
    assert seen["until_seen"] is True, (stdout, stderr[-2000:])
    assert seen["counts"][allowed] >= 1, seen
    assert all(seen["counts"][k] == 0 for k in denied), seen
