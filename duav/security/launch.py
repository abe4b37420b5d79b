"""What the launcher needs from a graph's ``security:`` section: session configs.

:func:`plan` checks the endpoints, creates missing credentials and certificates (first
run), gives each node of this run a fresh user and password, and returns the router's
and every node's extra Zenoh configuration.  The router's user/password dictionary is
written to a private temporary file that :meth:`SessionPlan.forget_dictionary` deletes
once the router is open (Zenoh reads it when the session opens).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from duav.security.credentials import (
    dictionary_text,
    ensure,
    load_users,
    new_password,
    security_dir,
    tls_files,
    write_private,
)
from duav.security.policy import (
    NODE_USER_PREFIX,
    SecurityError,
    SecuritySpec,
    build_acl,
    check_endpoints,
    fail_fast,
    merge,
    tls_section,
    usrpwd,
)


@dataclass
class SessionPlan:
    router: dict[str, Any]
    nodes: dict[str, dict[str, Any]]
    directory: Path
    notes: list[str] = field(default_factory=list)
    _tmp: Path | None = None

    def forget_dictionary(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def plan(spec: SecuritySpec, prefix: str, source: str, here: dict[str, list[str]],
         elsewhere: dict[str, list[str]], listen: list[str], connect: list[str],
         directory: str | None = None) -> SessionPlan:
    """Session configs for one launcher.

    Parameters
    ----------
    here : node id -> output keys (relative) of the nodes this launcher starts.
    elsewhere : the same for the graph's nodes that run on other machines.
    listen, connect : the router's endpoints (``connect``: other machines' launchers).
    """
    check_endpoints(listen, connect, source)
    d = security_dir(spec, directory)
    report = ensure(spec, d)
    notes = [ln for ln in report.lines()
             if report.created_users or report.created_certs or report.no_ca_key]
    users = load_users(d)
    missing = [u for u in spec.users() if u not in users]
    if missing:
        raise SecurityError(f"{d}: no password for {missing}; run python -m duav.security init")
    tf = tls_files(d)
    mtls = spec.tls.mtls
    uses_tls = [e for e in [*listen, *connect] if e.startswith("tls/")]
    graph_user = spec.roles["graph"].users[0]
    listen_tls = any(e.startswith("tls/") for e in listen)
    connect_tls = any(e.startswith("tls/") for e in connect)
    need = [tf.ca] if uses_tls else []
    if listen_tls:
        need += [tf.cert("router"), tf.key("router")]
    if connect_tls and mtls:
        need += [tf.cert(graph_user), tf.key(graph_user)]
    lacking = [str(f) for f in need if not f.exists()]
    if lacking:
        raise SecurityError(f"{source}: TLS needs {', '.join(lacking)}: copy them from "
                            "the machine where python -m duav.security init made the "
                            "graph's CA (see docs/security.md, two machines)")
    node_pw = {NODE_USER_PREFIX + n: new_password() for n in here}
    tmp = Path(tempfile.mkdtemp(prefix="duav-sec-"))
    dict_file = tmp / "usrpwd.txt"
    write_private(dict_file, dictionary_text({**users, **node_pw}).encode())
    parts: list[dict[str, Any]] = [usrpwd(dictionary_file=str(dict_file))]
    if connect:  # another machine's router checks us as its "graph" role
        parts.append(usrpwd(graph_user, users[graph_user]))
        parts.append(fail_fast())
    if uses_tls:
        parts.append(tls_section(
            ca=str(tf.ca),
            listen_cert=str(tf.cert("router")) if listen_tls else None,
            listen_key=str(tf.key("router")) if listen_tls else None,
            connect_cert=str(tf.cert(graph_user)) if connect_tls and mtls else None,
            connect_key=str(tf.key(graph_user)) if connect_tls and mtls else None,
            mtls=mtls))
    parts.append({"access_control": build_acl(prefix, here, spec, elsewhere, mtls,
                                              upstream=bool(connect))})
    # Nodes connect to a router that is already up: a generous timeout for loaded machines.
    nodes = {n: merge(usrpwd(NODE_USER_PREFIX + n, pw), fail_fast(15_000))
             for n, pw in ((k[len(NODE_USER_PREFIX):], v) for k, v in node_pw.items())}
    return SessionPlan(merge(*parts), nodes, d, notes, tmp)


def client_config(user: str | None, password: str | None, ca: str | None = None,
                  cert: str | None = None, key: str | None = None) -> dict[str, Any]:
    """A client's extra config: credentials, TLS trust and (mutual TLS) its certificate."""
    if (cert is None) != (key is None):
        raise SecurityError("a client certificate needs both --cert and --key")
    parts = [fail_fast()]
    if user is not None:
        parts.append(usrpwd(user, password or ""))
    if ca or cert:
        parts.append(tls_section(ca=ca, connect_cert=cert, connect_key=key,
                                 mtls=cert is not None))
    return merge(*parts)
