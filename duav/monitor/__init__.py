"""``python -m duav.monitor``: watch a running graph from a laptop (:mod:`duav.monitor.app`).

A client app: its transport is :class:`duav.runtime.client.ClientSession` (only
:mod:`duav.runtime` imports Zenoh).
"""

from duav.monitor.app import main

__all__ = ["main"]
