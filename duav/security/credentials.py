"""Credentials and certificates on disk, outside the repository.

Layout of the security directory (default ``$DUAV_SECURITY_DIR`` or ``~/.config/duav``)::

    credentials.yaml        users: {monitor: PASSWORD, operator: PASSWORD, duav-graph: ...}
    tls/ca.pem, ca-key.pem  the graph's own certificate authority
    tls/router.pem, router-key.pem      the launcher's router (TLS listeners)
    tls/<user>.pem, <user>-key.pem      a client certificate per role user (mutual TLS)

Everything is created by ``python -m duav.security init`` -- or by the launcher on the
first run of a graph with security on.  Files are private to the user (0600, 0700).
"""

from __future__ import annotations

import os
import secrets
import socket
from dataclasses import dataclass
from pathlib import Path

import yaml

from duav.security.policy import ROUTER_CN, SecurityError, SecuritySpec

ENV_DIR = "DUAV_SECURITY_DIR"
CREDENTIALS = "credentials.yaml"


def security_dir(spec: SecuritySpec | None = None, override: str | None = None) -> Path:
    """Where credentials live: ``override``, else $DUAV_SECURITY_DIR, else the graph's
    ``security.dir``, else ~/.config/duav."""
    raw = override or os.environ.get(ENV_DIR) or (spec.dir if spec else None)
    if raw:
        return Path(raw).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "duav"


def new_password() -> str:
    return secrets.token_urlsafe(18)


def _private_dir(p: Path) -> None:
    p.mkdir(parents=True, exist_ok=True)
    os.chmod(p, 0o700)


def write_private(path: Path, data: bytes) -> None:
    """Write a file only its owner can read (created 0600, never world-readable)."""
    _private_dir(path.parent)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def load_users(d: Path) -> dict[str, str]:
    """user -> password from ``<d>/credentials.yaml`` ({} if the file does not exist)."""
    path = d / CREDENTIALS
    if not path.exists():
        return {}
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SecurityError(f"{path}: cannot read credentials: {exc}") from None
    users = doc.get("users") if isinstance(doc, dict) else None
    if not isinstance(users, dict) or not all(
            isinstance(k, str) and isinstance(v, str) and v for k, v in users.items()):
        raise SecurityError(f"{path}: field 'users' must map each user name to a non-empty "
                            "password string (recreate with python -m duav.security init)")
    return dict(users)


def save_users(d: Path, users: dict[str, str]) -> None:
    text = ("# duav credentials (python -m duav.security init). Private: never commit it;\n"
            "# give a laptop only the user it needs (see docs/security.md).\n"
            + yaml.safe_dump({"users": users}, sort_keys=True))
    write_private(d / CREDENTIALS, text.encode())


@dataclass(frozen=True)
class TlsFiles:
    """Paths of the certificate files in a security directory."""

    root: Path

    @property
    def ca(self) -> Path:
        return self.root / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca-key.pem"

    def cert(self, name: str) -> Path:
        return self.root / f"{name}.pem"

    def key(self, name: str) -> Path:
        return self.root / f"{name}-key.pem"

    def have(self, name: str) -> bool:
        return self.cert(name).exists() and self.key(name).exists()


def tls_files(d: Path) -> TlsFiles:
    return TlsFiles(d / "tls")


@dataclass
class InitReport:
    directory: Path
    created_users: list[str]
    created_certs: list[str]
    no_ca_key: bool = False  # a copy without the CA's key: certificates are issued elsewhere

    def lines(self) -> list[str]:
        out = []
        if self.no_ca_key:
            out.append(f"{tls_files(self.directory).ca_key} is not here (a copy from the "
                       "machine that holds the CA): no certificate issued on this machine")
        if self.created_users:
            out.append(f"created passwords for {', '.join(self.created_users)} in "
                       f"{self.directory / CREDENTIALS}")
        if self.created_certs:
            out.append(f"created certificates {', '.join(self.created_certs)} in "
                       f"{tls_files(self.directory).root}")
        if not out:
            out.append(f"credentials and certificates in {self.directory} are complete")
        return out


def ensure(spec: SecuritySpec, d: Path, extra_names: list[str] | None = None,
           force: bool = False) -> InitReport:
    """Create every missing password and certificate for ``spec`` in ``d``.

    Existing passwords and certificates are kept unless ``force`` (then all are renewed,
    which invalidates copies on laptops).  ``extra_names`` are added to the router's
    certificate (host names, addresses).
    """
    from duav.security import certs  # cryptography is imported only when needed

    users = {} if force else load_users(d)
    created = [u for u in spec.users() if u not in users]
    for u in created:
        users[u] = new_password()
    if created:
        save_users(d, users)
    tf = tls_files(d)
    made: list[str] = []
    if not force and tf.ca.exists() and not tf.ca_key.exists():
        # A second launcher host or a laptop got a copy without the CA's key: a new CA
        # here would no longer trust the other machines' certificates.
        return InitReport(d, created, made, no_ca_key=True)
    if force or not (tf.ca.exists() and tf.ca_key.exists()):
        ca_cert, ca_key = certs.make_ca("duav graph CA")
        write_private(tf.ca, ca_cert)
        write_private(tf.ca_key, ca_key)
        made.append("ca")
        force = True  # a new CA: every certificate is reissued
    names = sorted({"localhost", "127.0.0.1", "::1", socket.gethostname(),
                    *spec.tls.names, *(extra_names or [])})
    if force or not tf.have("router"):
        cert, key = certs.issue(tf.ca.read_bytes(), tf.ca_key.read_bytes(), ROUTER_CN,
                                names, server=True)
        write_private(tf.cert("router"), cert)
        write_private(tf.key("router"), key)
        made.append("router")
    for kind, role in spec.roles.items():
        for user, cn in zip(role.users, role.common_names, strict=False):
            if force or not tf.have(user):
                # The graph role is another machine's router: it serves and connects.
                cert, key = certs.issue(tf.ca.read_bytes(), tf.ca_key.read_bytes(), cn,
                                        names if kind == "graph" else [],
                                        server=kind == "graph")
                write_private(tf.cert(user), cert)
                write_private(tf.key(user), key)
                made.append(user)
    return InitReport(d, created, made)


def dictionary_text(users: dict[str, str]) -> str:
    """The router's usrpwd dictionary: one ``user:password`` per line."""
    for u, pw in users.items():
        if ":" in u or "\n" in u or "\n" in pw:
            raise SecurityError(f"user {u!r}: names and passwords may not contain ':' or "
                                "newlines")
    return "".join(f"{u}:{pw}\n" for u, pw in users.items())
