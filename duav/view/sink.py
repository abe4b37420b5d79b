"""The Foxglove channels of the view, in one Foxglove SDK context (no transport of duav's own).

A :class:`FoxgloveChannels` declares every channel of :data:`duav.view.convert.TOPICS` at once
(a viewer sees them all at connect, before data flows) in its own ``foxglove.Context``; the
SDK's WebSocket server (:func:`start_server`) or MCAP writer (:func:`open_mcap`) attached to
that context receives what is logged.  Protobuf channels carry ``foxglove.messages``
objects, JSON channels dicts with the JSON schema of the topic.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import foxglove
from foxglove import channels as fg_channels

from duav.view.convert import TOPICS


class ViewServerError(ValueError):
    """The live view cannot start as configured (e.g. a public address without TLS)."""


class FoxgloveChannels:
    """Every channel of the view in one context; :meth:`log` routes ``(topic, msg)`` pairs."""

    def __init__(self, context: foxglove.Context | None = None) -> None:
        self.context = context or foxglove.Context()
        self._ch: dict[str, Any] = {}
        for topic, kind in TOPICS.items():
            if isinstance(kind, dict):
                self._ch[topic] = foxglove.Channel(topic, schema=kind, message_encoding="json",
                                                   context=self.context)
            else:
                cls = getattr(fg_channels, f"{kind.__name__}Channel")
                self._ch[topic] = cls(topic, context=self.context)
        self.counts: dict[str, int] = dict.fromkeys(TOPICS, 0)

    def wanted(self, topic: str) -> bool:
        """True if a sink (a subscribed viewer, an MCAP file) takes ``topic`` now."""
        return bool(self._ch[topic].has_sinks())

    def any_wanted(self) -> bool:
        return any(ch.has_sinks() for ch in self._ch.values())

    def log(self, items: Iterable[tuple[str, Any]], log_time_ns: int | None = None) -> None:
        for topic, msg in items:
            self._ch[topic].log(msg, log_time=log_time_ns)
            self.counts[topic] += 1

    def close(self) -> None:
        for ch in self._ch.values():
            ch.close()


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return all(ipaddress.ip_address(a[4][0]).is_loopback
                       for a in socket.getaddrinfo(host, None))
        except OSError:
            return False


def start_server(chans: FoxgloveChannels, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "duav", tls_cert: str | None = None,
                 tls_key: str | None = None) -> Any:
    """Serve the channels over the Foxglove WebSocket protocol (read-only: no client publish,
    parameters or services).  A non-loopback ``host`` needs ``tls_cert`` and ``tls_key``
    (PEM files): the view then only accepts ``wss://``."""
    if (tls_cert is None) != (tls_key is None):
        raise ViewServerError("tls_cert and tls_key go together (both PEM files, or neither)")
    if not _is_loopback(host) and tls_cert is None:
        raise ViewServerError(f"host {host!r} is not loopback: give tls_cert and tls_key (PEM) "
                              "so the view is served over wss://, or keep 127.0.0.1 and "
                              "tunnel (ssh -L 8765:127.0.0.1:8765 robot)")
    cert = Path(tls_cert).read_bytes() if tls_cert else None
    key = Path(tls_key).read_bytes() if tls_key else None
    return foxglove.start_server(name=name, host=host, port=port, capabilities=[],
                                 context=chans.context, tls_cert=cert, tls_key=key)


def open_mcap(chans_context: foxglove.Context, path: str | Path) -> Any:
    """An MCAP writer on ``chans_context`` (open it *before* creating the channels)."""
    return foxglove.open_mcap(str(path), allow_overwrite=True, context=chans_context)
