"""``python -m duav.security init|show``: credentials and certificates for a graph.

``init`` creates what is missing (passwords for every user the graph's ``security.roles``
name, the graph's CA, the router's certificate and one client certificate per user) in
the security directory (default ``$DUAV_SECURITY_DIR`` or ``~/.config/duav``); ``--force``
renews everything.  ``show`` prints which users exist and what to copy to a laptop.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from duav.security.credentials import CREDENTIALS, ensure, load_users, security_dir, tls_files
from duav.security.policy import SecurityError, SecuritySpec


def _spec(graph: str | None) -> SecuritySpec:
    if graph is None:
        return SecuritySpec(enabled=True)
    try:
        doc = yaml.safe_load(Path(graph).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SecurityError(f"{graph}: cannot read the graph: {exc}") from None
    try:
        return SecuritySpec.model_validate(doc.get("security") or {})
    except ValueError as exc:
        raise SecurityError(f"{graph}: field 'security': {exc}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.security",
                                 description="Credentials and certificates for duav graphs "
                                 "(see docs/security.md).")
    ap.add_argument("--dir", default=None,
                    help="security directory (default $DUAV_SECURITY_DIR or ~/.config/duav)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("init", help="create missing passwords and certificates")
    i.add_argument("--graph", default="graph.yaml" if Path("graph.yaml").exists() else None,
                   help="take the users from this graph's security.roles (default graph.yaml)")
    i.add_argument("--name", action="append", default=[], metavar="HOST",
                   help="a host name or address the router's certificate must be valid for "
                   "(repeatable; e.g. the robot's LAN address)")
    i.add_argument("--force", action="store_true",
                   help="renew every password and certificate (laptops need new copies)")
    s = sub.add_parser("show", help="list users and certificate files")
    s.add_argument("--graph", default="graph.yaml" if Path("graph.yaml").exists() else None)
    args = ap.parse_args(argv)
    try:
        spec = _spec(args.graph)
        d = security_dir(spec, args.dir)
        if args.cmd == "init":
            for line in ensure(spec, d, args.name, force=args.force).lines():
                print(line)
            print(f"roles: {', '.join(f'{k}={v.users}' for k, v in spec.roles.items())}")
            return 0
        users = load_users(d)
        if not users:
            print(f"no credentials in {d / CREDENTIALS}: run python -m duav.security init")
            return 1
        tf = tls_files(d)
        for user in users:
            role = spec.role_of(user) or "(no role in this graph)"
            cert = f"{tf.cert(user)}, {tf.key(user)}" if tf.have(user) else "no certificate"
            print(f"{user:<12} role {role:<10} {cert}")
        print(f"CA certificate: {tf.ca}  (a laptop needs it, its user's certificate and key, "
              "and its password)")
        return 0
    except SecurityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
