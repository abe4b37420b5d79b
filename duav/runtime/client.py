"""A small Zenoh client for tools outside the graph (benchmarks, test harnesses).

Tools may not import Zenoh themselves (only ``duav.runtime`` does); this client gives
them what they need: raw subscriptions on graph keys and parameter changes through a
node's ``<prefix>/config/<node>`` queryable.  Multicast scouting stays off: the
client connects to the launcher's router endpoint only.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

from duav.runtime.monitor import _query_config
from duav.runtime.zsession import open_session


class GraphClient:
    """A client session on a running graph (``connect``: the launcher's endpoints)."""

    def __init__(self, connect: list[str], prefix: str = "duav", user: str | None = None,
                 password: str | None = None) -> None:
        """``user``/``password``: authenticate (a graph with security on)."""
        from duav.security.launch import client_config

        self.prefix = prefix
        self.session = open_session("client", (), connect,
                                    client_config(user, password) if user else None)
        self._subs: list[Any] = []

    def subscribe(self, key_rel: str, callback: Callable[[str, bytes, int], None]) -> None:
        """``callback(key, payload, recv_ns)`` on a Zenoh thread for every sample."""

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

        self._subs.append(self.session.declare_subscriber(f"{self.prefix}/{key_rel}",
                                                          on_sample))

    def set_params(self, node: str, update: dict[str, Any], timeout_s: float = 3.0
                   ) -> dict[str, Any]:
        """Change some of ``node``'s params; returns the node's reply (``ok``, ``reason``)."""
        replies = _query_config(self.session, self.prefix, node,
                                json.dumps(update).encode(), timeout_s)
        if not replies:
            return {"ok": False, "reason": f"no reply from {node}"}
        r = replies[0][1]
        return r if isinstance(r, dict) else {"ok": False, "reason": r}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
