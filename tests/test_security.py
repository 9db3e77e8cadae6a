"""The pure parts of a deployment over several hosts: the routers' access control, the
certificates' names, the swarm script's vehicle lists and the TLS options' checks."""

from __future__ import annotations

import argparse
import json

import pytest

from sitl import certs
from sitl.client import parse_ids
from tricopter_common import security, topics
from tricopter_common.transport import tls_from_args

ROLES = {"hosts": ["host-a", "host-b"], "ground": ["gcs-1"]}


def _policy_keys(acl: dict, subject: str, message: str, flow: str) -> list[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    keys = []
    for pol in acl["policies"]:
        if subject in pol["subjects"]:
            for rid in pol["rules"]:
                r = rules[rid]
                if message in r["messages"] and flow in r["flows"] and r["permission"] == "allow":
                    keys += r["key_exprs"]
    return keys


def test_a_ground_client_may_publish_exactly_the_ground_topics_and_read_no_fleet_exchange():
    acl = security.access_control(ROLES)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    published = _policy_keys(acl, "ground", "put", "ingress")
    ground = (topics.SETPOINT, topics.MANUAL, topics.TARGET, topics.COMMAND, topics.MISSION, topics.EXT_VISION)
    assert sorted(published) == sorted(f"tricopter/*/in/{t.name}" for t in ground)
    assert {t for t in topics.TOPICS if t.ground} == set(ground)
    readable = ["tricopter/*/*", "tricopter/*/in/*"]
    assert _policy_keys(acl, "ground", "declare_subscriber", "ingress") == readable
    assert _policy_keys(acl, "ground", "put", "egress") == readable
    # the fleet exchange has one more chunk than `tricopter/*/*` matches, and no `in` chunk
    assert topics.STATES.key(3).count("/") == 3 and "tricopter/*/*".count("/") == 2
    assert topics.STATES.key(3).split("/")[2] != "in"
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["ground"]["cert_common_names"] == ["gcs-1"]
    assert subjects["hosts"]["cert_common_names"] == ["host-a", "host-b"]
    assert all(s.get("link_protocols", ["tls"]) == ["tls"] for s in acl["subjects"] if s["id"] != "local")
    assert _policy_keys(acl, "hosts", "put", "ingress") == ["**"]
    assert _policy_keys(acl, "local", "put", "ingress") == ["**"]


def test_no_roles_no_remote_subjects():
    acl = security.access_control({"hosts": [], "ground": []})
    assert [s["id"] for s in acl["subjects"]] == ["local"]


def test_host_names_and_addresses_become_subject_alt_names():
    assert certs.parse_host("host-a=10.0.0.1,sim-a.lan") == ("host-a", ["DNS:host-a", "IP:10.0.0.1", "DNS:sim-a.lan"])
    assert certs.parse_host("h=::1") == ("h", ["DNS:h", "IP:::1"])
    for bad in ("-a=1.2.3.4", "a b", "a=bad_name", ""):
        with pytest.raises(certs.CertError):
            certs.parse_host(bad)


def test_certs_refuses_a_name_given_twice(tmp_path):
    with pytest.raises(certs.CertError, match="twice"):
        certs.make(tmp_path, ["x=10.0.0.1"], ["x"])


def test_the_swarm_scripts_vehicle_lists():
    assert parse_ids("0-5") == [0, 1, 2, 3, 4, 5]
    assert parse_ids("1,3,7") == [1, 3, 7]
    assert parse_ids("2") == [2]
    for bad in ("1,1", "-1", "x", "3-1"):
        with pytest.raises(ValueError):
            parse_ids(bad)


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"zenoh_tls": None, "zenoh_tls_name": None, **kw})


def test_tls_options_are_checked_before_zenoh_sees_them(tmp_path):
    assert tls_from_args(_args()) is None
    with pytest.raises(SystemExit, match="go together"):
        tls_from_args(_args(zenoh_tls=str(tmp_path)))
    with pytest.raises(SystemExit, match="ca.pem is missing"):
        tls_from_args(_args(zenoh_tls=str(tmp_path), zenoh_tls_name="host-a"))
    for f in ("ca.pem", "host-a.pem", "host-a.key"):
        (tmp_path / f).write_text("x")
    with pytest.raises(SystemExit, match="roles"):
        tls_from_args(_args(zenoh_tls=str(tmp_path), zenoh_tls_name="host-a"))
    (tmp_path / "roles.json").write_text(json.dumps(ROLES))
    ident = tls_from_args(_args(zenoh_tls=str(tmp_path), zenoh_tls_name="host-a"))
    assert ident.cert == tmp_path / "host-a.pem" and ident.roles() == ROLES
    conf = security.tls_config(ident)
    assert conf["enable_mtls"] is True and conf["verify_name_on_connect"] is True


def test_a_vehicles_ground_inputs_share_one_key_expression_and_nothing_else_does():
    """One subscriber (topics.inbound_key) takes every input of a vehicle in the order sent."""
    for t in topics.TOPICS:
        key = t.key(7)
        under = key.startswith("tricopter/7/in/")
        assert under == (t.ground and not t.fleet), key
        if under:
            assert topics.inbound_topic(key) is t and key.count("/") == topics.inbound_key(7).count("/")
    with pytest.raises(KeyError):
        topics.inbound_topic("tricopter/7/in/nonsense")

