"""Zenoh session configuration: the only place duav builds a ``zenoh.Config``.

Every session duav opens has multicast scouting off and explicit endpoints, so a
test or a robot never talks to a stranger on the network.  Roles:

* the launcher opens a **router** that listens on the graph's ``zenoh.listen``
  endpoints (and connects to ``zenoh.connect``: other machines' launchers);
* nodes open **peers** that connect to the launcher's endpoint and listen on
  ``zenoh.node_listen``, so that, through gossip, node-to-node traffic goes
  directly between the two processes (measured: 162-188 us round trip vs 268-346
  through a router);
* a laptop monitor opens a **client** connected to the robot's endpoint.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import zenoh

Mode = Literal["router", "peer", "client"]


class ZenohStartError(RuntimeError):
    """A session could not be opened (e.g. the listen port is in use)."""


def _leaves(d: Mapping[str, Any], path: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        p = f"{path}/{k}" if path else k
        if isinstance(v, Mapping) and v:
            out += _leaves(v, p)
        else:
            out.append((p, v))
    return out


#: Batches (<= 64 KiB each) a link may queue per priority before it drops (Zenoh's default
#: is 2 for every priority, its maximum 16).  A subscriber starved of CPU for a moment (the
#: recorder at the normal scheduler beneath the realtime pipeline) stops reading its link;
#: with 2 batches the router then drops the small state messages bound for it within
#: ~0.2 s, with 16 it rides out ~1.5 s of the default graph's ~600 KB/s of them.  Camera
#: images travel at their own priority (``bulk``, data_low) and keep the default: shedding
#: them is the recorder's job, counted (docs/reliability.md).
TX_QUEUE_BATCHES: dict[str, int] = {"data_high": 16, "data": 16}


def make_config(mode: Mode, listen: Sequence[str] = (), connect: Sequence[str] = (),
                extra: Mapping[str, Any] | None = None) -> zenoh.Config:
    """The session config; ``extra`` (nested dict, e.g. from :mod:`duav.security`) is
    inserted leaf by leaf on top: authentication, TLS, access control, timeouts."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode == "client":
        cfg.insert_json5("scouting/gossip/enabled", "false")
    for prio, n in TX_QUEUE_BATCHES.items():
        cfg.insert_json5(f"transport/link/tx/queue/size/{prio}", json.dumps(n))
    for path, value in _leaves(extra or {}):
        cfg.insert_json5(path, json.dumps(value))
    return cfg


def _tcp_reachable(endpoint: str, timeout_s: float = 1.0) -> bool:
    """Does anything accept TCP connections at a tcp/ or tls/ endpoint?"""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return False
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    host, _, port = addr.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def _refusal_hint(connect: Sequence[str], extra: Mapping[str, Any] | None) -> str:
    if not any(_tcp_reachable(e) for e in connect):
        return " -- nothing answers there (is the graph running? is the endpoint right?)"
    auth = dict(_leaves(extra or {}))
    user = auth.get("transport/auth/usrpwd/user")
    tls = any(e.startswith("tls/") for e in connect)
    if user is None:
        why = ("the router refused the session: it requires a user and password (its graph "
               "has security on); give --user and --password, or a credentials directory")
    else:
        why = (f"the router refused the session for user {user!r}: wrong user or password, "
               "or the router has no credentials (security off: connect without --user)")
    if tls:
        why += ("; over TLS also check the CA certificate (--ca), and for mutual TLS the "
                "client certificate and key (--cert/--key) signed by the graph's CA")
    return f" -- {why}"


def open_session(mode: Mode, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 extra: Mapping[str, Any] | None = None) -> zenoh.Session:
    """Open a session, turning Zenoh's errors into :class:`ZenohStartError` with the endpoints
    and, for a refused connection, what to check."""
    try:
        return zenoh.open(make_config(mode, listen, connect, extra))
    except zenoh.ZError as exc:
        text = str(exc)
        hint = ""
        if "Address already in use" in text:
            hint = (" -- the port is in use: another launcher (or graph) is running, or choose "
                    "another endpoint in the graph's zenoh.listen")
        elif "Unable to connect" in text and connect:
            hint = _refusal_hint(connect, extra)
        raise ZenohStartError(f"cannot open Zenoh {mode} (listen={list(listen)}, "
                              f"connect={list(connect)}): {text.split(' at ')[0]}{hint}") from None

