"""The graph's ``security:`` section and the Zenoh configuration it turns into.

Roles (fixed permissions; who holds them is declared in graph.yaml):

* **nodes** -- the graph's own node processes.  Each gets a fresh user and password
  for every run (never stored); it may publish only on its declared outputs (so only
  the strategy publishes ``arm/setpoint``), its ``events/<id>`` and ``health/<id>``,
  declare its liveliness token and queryables, and subscribe to anything.
* **monitor** -- read-only: subscribe, liveliness, read parameters (``params/<id>``).
* **operator** -- monitor + parameter changes (``config/<id>``) + strategy commands
  (``strategy/command``).
* **graph** -- the launcher of the same graph on another machine (router to router):
  it may publish the outputs of the nodes that do not run here.

Everything else is denied (``default_permission: deny``).  With security on, node
sessions are Zenoh *clients* of the launcher's router, so every message crosses the
router's access control -- peer-to-peer links between nodes would bypass it.

Facts this follows (measured on eclipse-zenoh 1.10, see docs/security.md): a query
needs ingress ``query`` from the querier, egress ``query`` to the queryable, ingress
``reply`` from it and egress ``reply`` to the querier; publishers need egress
``declare_subscriber`` or they go silent; a rule's key expression must cover the
requested one.  Denials are silent.

No Zenoh import here: the functions return plain dicts for :mod:`duav.runtime.zsession`.
"""

from __future__ import annotations

import ipaddress
import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

ROLE_KINDS = ("monitor", "operator", "graph")
RoleKind = Literal["monitor", "operator", "graph"]
_USER = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
NODE_USER_PREFIX = "node-"


class SecurityError(ValueError):
    """Security configuration, credentials or certificates are missing or invalid."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RoleSpec(_Strict):
    """Who holds a role: user names (user/password) and, over mutual TLS, the certificate
    common names that must go with them (default: the user names)."""

    users: list[str] = Field(min_length=1)
    cert_names: list[str] | None = None

    @field_validator("users", "cert_names")
    @classmethod
    def _names(cls, v: list[str] | None) -> list[str] | None:
        for name in v or []:
            if not _USER.match(name) or name.startswith(NODE_USER_PREFIX):
                raise ValueError(f"name {name!r} must be letters, digits, _ . - (at most 64) "
                                 f"and must not start with {NODE_USER_PREFIX!r} (node users)")
        return v

    @property
    def common_names(self) -> list[str]:
        return list(self.cert_names if self.cert_names is not None else self.users)


def _default_roles() -> dict[str, RoleSpec]:
    return {"monitor": RoleSpec(users=["monitor"]), "operator": RoleSpec(users=["operator"]),
            "graph": RoleSpec(users=["duav-graph"])}


class TlsSpec(_Strict):
    mtls: bool = Field(default=True, description="TLS clients must also present a certificate "
                       "signed by the graph's CA whose common name goes with their user")
    names: list[str] = Field(default_factory=list, description="extra DNS names / IP addresses "
                             "the router's certificate is valid for (its host name, its LAN "
                             "address); localhost, 127.0.0.1 and this host are always in")


class SecuritySpec(_Strict):
    """``security:`` in graph.yaml (absent: off)."""

    enabled: bool = False
    dir: str | None = Field(default=None, description="credentials and certificates "
                            "(default $DUAV_SECURITY_DIR or ~/.config/duav): outside the repo")
    roles: dict[RoleKind, RoleSpec] = Field(default_factory=_default_roles)
    tls: TlsSpec = Field(default_factory=TlsSpec)

    @model_validator(mode="after")
    def _all_roles(self) -> SecuritySpec:
        for kind, spec in _default_roles().items():
            self.roles.setdefault(kind, spec)  # type: ignore[index]
        seen: dict[str, str] = {}
        for kind, r in self.roles.items():
            for u in r.users:
                if u in seen:
                    raise ValueError(f"user {u!r} is in roles {seen[u]!r} and {kind!r}; "
                                     "a user holds one role")
                seen[u] = kind
        return self

    def users(self) -> list[str]:
        return [u for r in self.roles.values() for u in r.users]

    def role_of(self, user: str) -> str | None:
        for kind, r in self.roles.items():
            if user in r.users:
                return kind
        return None


# -- endpoints ----------------------------------------------------------------------------

def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a Zenoh endpoint such as ``tls/0.0.0.0:7448#iface=eth0``."""
    proto, _, rest = endpoint.partition("/")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return proto, host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    proto, host = endpoint_host(endpoint)
    if proto == "unixsock-stream":
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoints(listen: list[str], connect: list[str], source: str) -> None:
    """With security on: plain TCP only on loopback; every other listener is TLS, and so is
    every link to another machine's router (``zenoh.connect``), even on loopback."""
    for field, eps in (("zenoh.listen", listen), ("zenoh.connect", connect)):
        for e in eps:
            proto, _ = endpoint_host(e)
            if proto not in ("tcp", "tls", "unixsock-stream"):
                raise SecurityError(f"{source}: field '{field}' = {e!r}: with security on, "
                                    "allowed: tls/HOST:PORT, or tcp/127.0.0.1:PORT (loopback)")
            if field == "zenoh.connect" and proto != "tls":
                raise SecurityError(
                    f"{source}: field '{field}' = {e!r}: with security on, another machine's "
                    "router is reached over TLS only (it is recognised by its certificate): "
                    f"tls/{e.split('/', 1)[-1]} (see docs/security.md, two machines)")
            if proto == "tcp" and not is_loopback(e):
                raise SecurityError(
                    f"{source}: field '{field}' = {e!r}: with security on, plain TCP is only "
                    "for loopback (the robot's own nodes); use tls/"
                    f"{e.split('/', 1)[1]} for other machines (see docs/security.md)")


# -- access control -----------------------------------------------------------------------

def _rule(rid: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": sorted(set(keys))}


ROUTER_CN = "duav-router"  # the common name of every launcher router's TLS certificate


def build_acl(prefix: str, node_outputs: dict[str, list[str]], spec: SecuritySpec,
              remote: dict[str, list[str]], mtls: bool,
              upstream: bool = False) -> dict[str, Any]:
    """The router's ``access_control`` section (default deny).

    Parameters
    ----------
    prefix : the graph's key prefix.
    node_outputs : node id -> the keys (relative to the prefix) it may publish; the node
        authenticates as ``node-<id>``.
    spec : the security section (who holds which role).
    remote : node id -> output keys of the graph's nodes that run on other machines; the
        other machines' launchers may publish exactly these (and those nodes'
        ``events/<id>``, ``health/<id>``).
    mtls : TLS clients present certificates: a role's TLS subject then needs both its
        user and one of its certificate names.
    upstream : this router connects to another machine's router (``zenoh.connect``).
        User/password authenticates only the side that opens a link, so that router is
        known here by the certificate it presents as a TLS server (common name
        :data:`ROUTER_CN`, signed by the graph's CA): the subject ``router_upstream``.
    """
    p = prefix
    every = [f"{p}/**"]
    rules = [
        _rule("observe_in", ["declare_subscriber", "declare_liveliness_subscriber",
                             "liveliness_query"], "ingress", every),
        _rule("observe_out", ["put", "delete", "liveliness_token"], "egress", every),
        _rule("read_params_in", ["query"], "ingress", [f"{p}/params/*"]),
        _rule("read_params_out", ["reply"], "egress", [f"{p}/params/*"]),
        _rule("operate_in", ["query"], "ingress", [f"{p}/config/*", f"{p}/strategy/command"]),
        _rule("operate_out", ["reply"], "egress", [f"{p}/config/*", f"{p}/strategy/command"]),
        # Nodes answer queries and announce themselves; their publishers need to hear of
        # subscribers (egress declare_subscriber) or they go silent.
        _rule("serve_in", ["declare_queryable", "reply"], "ingress", every),
        _rule("serve_out", ["declare_subscriber", "query"], "egress", every),
        _rule("alive_in", ["liveliness_token"], "ingress", [f"{p}/alive/**"]),
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    node_rules = ["observe_in", "observe_out", "read_params_in", "read_params_out",
                  "serve_in", "serve_out", "alive_in"]
    for node_id, outs in sorted(node_outputs.items()):
        keys = [f"{p}/{k}" for k in outs] + [f"{p}/events/{node_id}", f"{p}/health/{node_id}"]
        rid = f"publish_{node_id}"
        rules.append(_rule(rid, ["put", "delete"], "ingress", keys))
        subjects.append({"id": f"node_{node_id}", "usernames": [NODE_USER_PREFIX + node_id]})
        policies.append({"rules": [*node_rules, rid], "subjects": [f"node_{node_id}"]})

    def role_subjects(kind: str) -> list[str]:
        r = spec.roles[kind]  # type: ignore[index]
        ids = [f"{kind}_local"]
        # Plain TCP is bound to loopback only (check_endpoints), so "tcp" means this machine.
        subjects.append({"id": f"{kind}_local", "usernames": list(r.users),
                         "link_protocols": ["tcp", "unixsock-stream"]})
        tls: dict[str, Any] = {"id": f"{kind}_tls", "usernames": list(r.users),
                               "link_protocols": ["tls"]}
        if mtls:
            tls["cert_common_names"] = r.common_names
        subjects.append(tls)
        ids.append(f"{kind}_tls")
        return ids

    mon, op, gr = role_subjects("monitor"), role_subjects("operator"), role_subjects("graph")
    policies.append({"rules": ["observe_in", "observe_out", "read_params_in",
                               "read_params_out"], "subjects": mon + op})
    policies.append({"rules": ["operate_in", "operate_out"], "subjects": op})
    # Router to router (the graph split over machines): each side's router lets the other
    # publish only the outputs of the nodes that run there, announce their liveliness
    # and queryables, and forward the queries its own monitors and operators were allowed
    # (that router's access control checked their role).
    if upstream:
        subjects.append({"id": "router_upstream", "cert_common_names": [ROUTER_CN],
                         "link_protocols": ["tls"]})
        gr = [*gr, "router_upstream"]
    link_rules = ["observe_in", "observe_out", "read_params_in", "read_params_out",
                  "operate_in", "operate_out", "serve_in", "serve_out", "alive_in"]
    if remote:
        rules.append(_rule("publish_remote", ["put", "delete"], "ingress",
                           [f"{p}/{k}" for outs in remote.values() for k in outs]
                           + [f"{p}/{kind}/{n}" for n in remote for kind in
                              ("events", "health")]))
        link_rules.append("publish_remote")
    # Without it the other side never learns of this side's queryables (parameters and
    # commands of the nodes here could not be reached from there).
    rules.append(_rule("link_out", ["declare_queryable"], "egress", every))
    link_rules.append("link_out")
    if remote or upstream:
        policies.append({"rules": link_rules, "subjects": gr})
    else:  # the whole graph runs here: another launcher may only watch
        policies.append({"rules": ["observe_in", "observe_out"], "subjects": gr})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# -- session configurations ---------------------------------------------------------------

CONNECT_TIMEOUT_MS = 5000


def usrpwd(user: str | None = None, password: str | None = None,
           dictionary_file: str | None = None) -> dict[str, Any]:
    auth: dict[str, Any] = {}
    if user is not None:
        auth["user"] = user
        auth["password"] = password or ""
    if dictionary_file is not None:
        auth["dictionary_file"] = dictionary_file
    return {"transport": {"auth": {"usrpwd": auth}}} if auth else {}


def tls_section(ca: str | None = None, listen_cert: str | None = None,
                listen_key: str | None = None, connect_cert: str | None = None,
                connect_key: str | None = None, mtls: bool = False) -> dict[str, Any]:
    tls: dict[str, Any] = {}
    if ca:
        tls["root_ca_certificate"] = ca
    if listen_cert and listen_key:
        tls["listen_certificate"] = listen_cert
        tls["listen_private_key"] = listen_key
    if connect_cert and connect_key:
        tls["connect_certificate"] = connect_cert
        tls["connect_private_key"] = connect_key
    if mtls:
        tls["enable_mtls"] = True
    return {"transport": {"link": {"tls": tls}}} if tls else {}


def merge(*parts: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge config dicts (later wins on leaves)."""
    out: dict[str, Any] = {}
    for part in parts:
        for k, v in part.items():
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                out[k] = merge(out[k], v)
            else:
                out[k] = v
    return out


def fail_fast(timeout_ms: int = CONNECT_TIMEOUT_MS) -> dict[str, Any]:
    """A refused or unreachable connect fails after ``timeout_ms`` instead of retrying
    forever (Zenoh says nothing more specific about a refused authentication)."""
    return {"connect": {"timeout_ms": timeout_ms, "exit_on_failure": True}}
