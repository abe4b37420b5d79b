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
from collections.abc import Sequence
from typing import Literal

import zenoh

Mode = Literal["router", "peer", "client"]


class ZenohStartError(RuntimeError):
    """A session could not be opened (e.g. the listen port is in use)."""


def make_config(mode: Mode, listen: Sequence[str] = (),
                connect: Sequence[str] = ()) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode == "client":
        cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg


def open_session(mode: Mode, listen: Sequence[str] = (),
                 connect: Sequence[str] = ()) -> zenoh.Session:
    """Open a session, turning Zenoh's errors into :class:`ZenohStartError` with the endpoints."""
    try:
        return zenoh.open(make_config(mode, listen, connect))
    except zenoh.ZError as exc:
        text = str(exc)
        hint = ""
        if "Address already in use" in text:
            hint = (" -- the port is in use: another launcher (or graph) is running, or choose "
                    "another endpoint in the graph's zenoh.listen")
        raise ZenohStartError(f"cannot open Zenoh {mode} (listen={list(listen)}, "
                              f"connect={list(connect)}){hint}: {text.split(' at ')[0]}") from None

