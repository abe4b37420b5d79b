"""Security configuration: endpoints, access-control rules, credentials and certificates
(no Zenoh here; tests/integration/test_security.py runs real sessions)."""

from __future__ import annotations

import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from duav.runtime.graph import GraphError, parse_graph
from duav.security.credentials import ensure, load_users, tls_files
from duav.security.launch import client_config, plan
from duav.security.policy import (
    ROUTER_CN,
    SecurityError,
    SecuritySpec,
    build_acl,
    check_endpoints,
)
from tests.conftest import REPO


@pytest.mark.parametrize("ep", ["tcp/0.0.0.0:7447", "tcp/192.168.1.10:7447", "udp/0.0.0.0:1"])
def test_plain_tcp_off_loopback_is_refused(ep: str) -> None:
    with pytest.raises(SecurityError) as e:
        check_endpoints(["tcp/127.0.0.1:7447", ep], [], "g.yaml")
    msg = str(e.value)
    assert "g.yaml" in msg and "zenoh.listen" in msg and ep in msg and "tls/" in msg


def test_loopback_tcp_and_tls_anywhere_are_allowed() -> None:
    check_endpoints(["tcp/127.0.0.1:7447", "tcp/localhost:1", "tcp/[::1]:2",
                     "tls/0.0.0.0:7448"], ["tls/robot-pc:7448"], "g.yaml")


def _allowed(acl: dict, subject_ids: set[str], message: str, flow: str) -> set[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    keys: set[str] = set()
    for pol in acl["policies"]:
        if not subject_ids & set(pol["subjects"]):
            continue
        for rid in pol["rules"]:
            r = rules[rid]
            if message in r["messages"] and flow in r["flows"]:
                keys |= set(r["key_exprs"])
    return keys


def test_acl_only_the_strategy_publishes_setpoints_and_only_operators_change() -> None:
    spec = SecuritySpec(enabled=True)
    acl = build_acl("duav", {"strategy": ["arm/setpoint", "strategy/state"],
                             "fri_bridge": ["arm/state"]}, spec, {}, mtls=True)
    assert acl["default_permission"] == "deny"
    puts = {s: _allowed(acl, {s}, "put", "ingress")
            for s in ("node_strategy", "node_fri_bridge", "monitor_local", "monitor_tls",
                      "operator_local", "operator_tls", "graph_local", "graph_tls")}
    assert "duav/arm/setpoint" in puts["node_strategy"]
    assert [s for s, k in puts.items() if "duav/arm/setpoint" in k] == ["node_strategy"]
    assert not puts["monitor_local"] and not puts["operator_tls"] and not puts["graph_tls"]
    # The whole graph runs here: another launcher (graph role) may only watch.
    assert not _allowed(acl, {"graph_local", "graph_tls"}, "query", "ingress")
    for s in ("monitor_local", "monitor_tls"):
        assert _allowed(acl, {s}, "query", "ingress") == {"duav/params/*"}
    assert _allowed(acl, {"operator_tls"}, "query", "ingress") == {
        "duav/params/*", "duav/config/*", "duav/strategy/command"}
    # Over TLS a role needs its user AND one of its certificate names.
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["operator_tls"]["cert_common_names"] == ["operator"]
    assert subj["operator_tls"]["usernames"] == ["operator"]
    assert subj["operator_local"]["link_protocols"] == ["tcp", "unixsock-stream"]


def test_acl_graph_role_publishes_the_other_machines_outputs() -> None:
    acl = build_acl("p", {"a": ["a/x"]}, SecuritySpec(enabled=True), {"b": ["b/y"]},
                    mtls=False)
    assert _allowed(acl, {"graph_tls"}, "put", "ingress") == {
        "p/b/y", "p/events/b", "p/health/b"}
    assert "cert_common_names" not in {k for s in acl["subjects"] for k in s}
    assert "router_upstream" not in {s["id"] for s in acl["subjects"]}
    # Queries its monitors and operators were allowed are forwarded; the queryables of
    # this side's nodes are announced to it.
    assert _allowed(acl, {"graph_tls"}, "query", "ingress") == {
        "p/params/*", "p/config/*", "p/strategy/command"}
    assert _allowed(acl, {"graph_tls"}, "declare_queryable", "egress") == {"p/**"}
    assert not _allowed(acl, {"monitor_tls", "operator_tls"}, "declare_queryable", "egress")


def test_acl_knows_the_upstream_router_by_its_certificate() -> None:
    """User/password authenticates only the side that opens a link: the launcher that
    connects to another machine's router recognises it by its TLS server certificate."""
    acl = build_acl("p", {"a": ["a/x"]}, SecuritySpec(enabled=True), {"b": ["b/y", "b/z"]},
                    mtls=True, upstream=True)
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["router_upstream"] == {"id": "router_upstream",
                                       "cert_common_names": [ROUTER_CN],
                                       "link_protocols": ["tls"]}
    puts = _allowed(acl, {"router_upstream"}, "put", "ingress")
    assert puts == {"p/b/y", "p/b/z", "p/events/b", "p/health/b"}  # never this side's a/x
    assert _allowed(acl, {"router_upstream"}, "put", "egress") == {"p/**"}


def test_a_link_to_another_router_must_be_tls() -> None:
    with pytest.raises(SecurityError, match=r"'zenoh.connect' = 'tcp/127.0.0.1:7447'.*TLS"):
        check_endpoints(["tcp/127.0.0.1:7448"], ["tcp/127.0.0.1:7447"], "g.yaml")


def test_graph_security_section_is_validated() -> None:
    base = {"name": "g", "nodes": [{"id": "a", "run": "ticker"}]}
    g = parse_graph({**base, "security": {"enabled": True}}, "g.yaml")
    assert g.security.enabled and set(g.security.roles) == {"monitor", "operator", "graph"}
    assert not parse_graph(base, "g.yaml").security.enabled
    with pytest.raises(GraphError, match=r"g.yaml: graph: field 'security.tls.mlts'"):
        parse_graph({**base, "security": {"tls": {"mlts": True}}}, "g.yaml")
    with pytest.raises(GraphError, match="a user holds one role"):
        parse_graph({**base, "security": {"roles": {"monitor": {"users": ["x"]},
                                                   "operator": {"users": ["x"]}}}}, "g.yaml")
    with pytest.raises(GraphError, match="node users"):
        parse_graph({**base, "security": {"roles": {"monitor": {"users": ["node-a"]}}}},
                    "g.yaml")


def test_ensure_creates_private_credentials_and_a_working_ca(tmp_path: Path) -> None:
    spec = SecuritySpec(enabled=True)
    rep = ensure(spec, tmp_path / "sec", ["robot-pc", "10.0.0.5"])
    assert set(rep.created_users) == {"monitor", "operator", "duav-graph"}
    users = load_users(tmp_path / "sec")
    assert len(set(users.values())) == 3 and all(len(p) >= 20 for p in users.values())
    for f in [tmp_path / "sec" / "credentials.yaml", *(tmp_path / "sec" / "tls").iterdir()]:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    assert stat.S_IMODE((tmp_path / "sec").stat().st_mode) == 0o700
    tf = tls_files(tmp_path / "sec")
    ca = x509.load_pem_x509_certificate(tf.ca.read_bytes())
    router = x509.load_pem_x509_certificate(tf.cert("router").read_bytes())
    router.verify_directly_issued_by(ca)
    # Another machine's launcher recognises this router by that name (router_upstream).
    assert router.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ROUTER_CN
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "robot-pc" in names.get_values_for_type(x509.DNSName)
    assert "10.0.0.5" in [str(a) for a in names.get_values_for_type(x509.IPAddress)]
    op = x509.load_pem_x509_certificate(tf.cert("operator").read_bytes())
    op.verify_directly_issued_by(ca)
    assert op.subject.rfc4514_string().startswith("O=duav,CN=operator") or \
        "CN=operator" in op.subject.rfc4514_string()
    # A second run keeps everything.
    again = ensure(spec, tmp_path / "sec")
    assert not again.created_users and not again.created_certs
    assert load_users(tmp_path / "sec") == users


def test_plan_gives_each_node_its_own_credentials_and_forgets_the_dictionary(
        tmp_path: Path) -> None:
    spec = SecuritySpec(enabled=True)
    p = plan(spec, "duav", "g.yaml", {"a": ["a/x"], "b": []}, {}, ["tcp/127.0.0.1:1"], [],
             str(tmp_path))
    dict_file = Path(p.router["transport"]["auth"]["usrpwd"]["dictionary_file"])
    lines = dict_file.read_text().splitlines()
    assert {ln.split(":")[0] for ln in lines} == {"monitor", "operator", "duav-graph",
                                                   "node-a", "node-b"}
    a = p.nodes["a"]["transport"]["auth"]["usrpwd"]
    assert a["user"] == "node-a" and f"node-a:{a['password']}" in lines
    assert p.nodes["a"]["transport"]["auth"]["usrpwd"]["password"] != \
        p.nodes["b"]["transport"]["auth"]["usrpwd"]["password"]
    assert p.router["access_control"]["default_permission"] == "deny"
    assert "tls" not in p.router["transport"].get("link", {})
    p.forget_dictionary()
    assert not dict_file.exists()
    with pytest.raises(SecurityError, match="plain TCP is only"):
        plan(spec, "duav", "g.yaml", {}, {}, ["tcp/0.0.0.0:1"], [], str(tmp_path))


def test_a_second_host_with_a_copy_keeps_the_graphs_ca(tmp_path: Path) -> None:
    """The robot PC gets the security directory without the CA's key: its launcher must
    not make a CA of its own (the main PC would no longer trust its certificate), and a
    missing certificate is named."""
    spec = SecuritySpec(enabled=True)
    ensure(spec, tmp_path / "main")
    copy = tmp_path / "robot"
    shutil.copytree(tmp_path / "main", copy)
    tf = tls_files(copy)
    tf.ca_key.unlink()
    ca_before = tf.ca.read_bytes()
    p = plan(spec, "duav", "g.yaml", {"a": []}, {"b": ["b/y"]}, ["tcp/127.0.0.1:1"],
             ["tls/main-pc:7448"], str(copy))
    p.forget_dictionary()
    assert tf.ca.read_bytes() == ca_before and not tf.ca_key.exists()
    assert any("no certificate issued on this machine" in n for n in p.notes)
    tls = p.router["transport"]["link"]["tls"]
    assert tls["connect_certificate"] == str(tf.cert("duav-graph"))
    assert p.router["transport"]["auth"]["usrpwd"]["user"] == "duav-graph"
    tf.cert("duav-graph").unlink()
    with pytest.raises(SecurityError, match=r"TLS needs .*duav-graph.pem: copy them"):
        plan(spec, "duav", "g.yaml", {"a": []}, {}, ["tcp/127.0.0.1:1"],
             ["tls/main-pc:7448"], str(copy))


def test_client_config_needs_cert_and_key_together() -> None:
    with pytest.raises(SecurityError, match="both --cert and --key"):
        client_config("operator", "pw", "ca.pem", "c.pem", None)
    c = client_config("operator", "pw", "ca.pem", "c.pem", "k.pem")
    assert c["transport"]["link"]["tls"]["enable_mtls"] is True


def test_cli_init_and_launcher_refuse_open_tcp(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "duav.security", "--dir", str(tmp_path / "s"),
                        "init", "--graph", str(REPO / "graph.yaml")], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0 and "created passwords for" in r.stdout, r.stderr
    assert set(load_users(tmp_path / "s")) == {"monitor", "operator", "duav-graph"}
    r = subprocess.run([sys.executable, str(REPO / "launcher.py"), str(REPO / "graph.yaml"),
                        "--check", "--listen", "tcp/0.0.0.0:7447"], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "plain TCP is only for loopback" in r.stderr
