"""Client sessions for apps and tools outside the graph (the monitor, benchmarks, tests).

Only ``duav.runtime`` imports Zenoh.  :class:`ClientSession` gives a client app what it
needs of a session -- subscriptions on keys and on liveliness tokens, queries, the alive
tokens -- as plain bytes, keys and callbacks; :class:`GraphClient` adds a graph's prefix
and parameter changes through a node's ``<prefix>/config/<node>`` queryable.  Multicast
scouting stays off: a client connects to the endpoints it is given only.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from duav.runtime.zsession import ZenohStartError, open_session

__all__ = ["ClientSession", "GraphClient", "Reply", "ZenohStartError", "query_params"]


@dataclass(frozen=True)
class Reply:
    """One reply to a query: ``ok`` and its payload, or an error reply and its text."""

    ok: bool
    payload: bytes


class _Handle:
    """A declared subscription; :meth:`undeclare` ends it."""

    def __init__(self, decl: Any) -> None:
        self._decl = decl

    def undeclare(self) -> None:
        self._decl.undeclare()


class ClientSession:
    """A Zenoh client session seen as bytes and callbacks (see the module docstring)."""

    def __init__(self, session: Any) -> None:
        self._s = session

    @classmethod
    def open(cls, connect: list[str], extra: dict[str, Any] | None = None) -> ClientSession:
        """A client session to ``connect`` (``extra``: security config); raises
        :class:`ZenohStartError` when it cannot be opened."""
        return cls(open_session("client", connect=connect, extra=extra))

    @property
    def session(self) -> Any:
        """The Zenoh session itself, for a node run in a client process (the laptop view)."""
        return self._s

    def subscribe(self, key: str, callback: Callable[[str, bytes, int], None]) -> _Handle:
        """``callback(key, payload, recv_ns)`` on a Zenoh thread for every sample on
        ``key`` (a key expression)."""

        def on_sample(s: Any) -> None:
            callback(str(s.key_expr), s.payload.to_bytes(), time.time_ns())

        return _Handle(self._s.declare_subscriber(key, on_sample))

    def subscribe_alive(self, key: str, callback: Callable[[str, bool], None],
                        history: bool = True) -> _Handle:
        """``callback(token key, alive)`` for every liveliness token on ``key`` appearing
        (True) or going (False); ``history``: the tokens already there, too."""

        def on_token(s: Any) -> None:
            callback(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)

        return _Handle(self._s.liveliness().declare_subscriber(key, on_token,
                                                               history=history))

    def query(self, key: str, payload: bytes | None = None, timeout_s: float = 3.0
              ) -> list[Reply]:
        """Every reply to a query on ``key`` within ``timeout_s`` (none: nobody answered,
        or the router dropped the query)."""
        kw: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            kw["payload"] = payload
        return [Reply(True, r.ok.payload.to_bytes()) if r.ok is not None
                else Reply(False, r.err.payload.to_bytes()) for r in self._s.get(key, **kw)]

    def alive(self, key: str, timeout_s: float = 2.0) -> list[str]:
        """The keys of the liveliness tokens on ``key`` now."""
        return [str(r.ok.key_expr) for r in self._s.liveliness().get(key, timeout=timeout_s)
                if r.ok is not None]

    def close(self) -> None:
        self._s.close()


def query_params(session: ClientSession, prefix: str, node: str, payload: bytes | None,
                 timeout_s: float, family: str = "config"
                 ) -> list[tuple[str, dict[str, Any] | str]]:
    """(node, reply dict or error text) for each reply on ``<prefix>/<family>/<node>``
    (``config``: read or change; ``params``: read only)."""
    out: list[tuple[str, dict[str, Any] | str]] = []
    for r in session.query(f"{prefix}/{family}/{node}", payload, timeout_s):
        if not r.ok:
            out.append((node, f"error reply: {r.payload.decode(errors='replace')}"))
            continue
        try:
            doc = json.loads(r.payload)
        except ValueError as exc:
            out.append((node, f"unreadable reply: {exc}"))
            continue
        out.append((node, doc if isinstance(doc, dict) else f"unexpected reply {doc!r}"))
    return out


class GraphClient:
    """A client session on a running graph (``connect``: the launcher's endpoints)."""

    def __init__(self, connect: list[str], prefix: str = "duav", user: str | None = None,
                 password: str | None = None) -> None:
        """``user``/``password``: authenticate (a graph with security on)."""
        from duav.security.launch import client_config

        self.prefix = prefix
        self.session = ClientSession.open(connect,
                                          client_config(user, password) if user else None)
        self._subs: list[_Handle] = []

    def subscribe(self, key_rel: str, callback: Callable[[str, bytes, int], None]) -> None:
        """``callback(key, payload, recv_ns)`` on a Zenoh thread for every sample."""
        self._subs.append(self.session.subscribe(f"{self.prefix}/{key_rel}", callback))

    def set_params(self, node: str, update: dict[str, Any], timeout_s: float = 3.0
                   ) -> dict[str, Any]:
        """Change some of ``node``'s params; returns the node's reply (``ok``, ``reason``)."""
        replies = query_params(self.session, self.prefix, node,
                               json.dumps(update).encode(), timeout_s)
        if not replies:
            return {"ok": False, "reason": f"no reply from {node}"}
        r = replies[0][1]
        return r if isinstance(r, dict) else {"ok": False, "reason": r}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
