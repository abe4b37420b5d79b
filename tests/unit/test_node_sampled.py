"""Node.sample: the newest payload of a key, kept by the Zenoh thread (real sessions, loopback)."""

from __future__ import annotations

import time

from pydantic import BaseModel

from duav.runtime.node import Node
from duav.runtime.spec import NodeRuntimeSpec
from duav.runtime.zsession import open_session
from tests.conftest import free_port


class _Cfg(BaseModel):
    pass


class _Viewer(Node):
    Config = _Cfg


def _until(pred, timeout_s: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_sampled_input_keeps_the_newest_and_stops_when_closed() -> None:
    port = free_port()
    node_session = open_session("peer", [f"tcp/127.0.0.1:{port}"], [])
    pub_session = open_session("peer", [], [f"tcp/127.0.0.1:{port}"])
    try:
        node = _Viewer(NodeRuntimeSpec(id="v", prefix="ts", inputs={"x": "x/state"}),
                       node_session)
        slot = node.sample("x")
        assert node.sample("x") is slot  # already open: the same slot
        pub = pub_session.declare_publisher("ts/x/state")
        # Publish until the subscription is matched, then a burst: only the newest is kept.
        assert _until(lambda: (pub.put(b"probe"), slot.count > 0)[1])
        slot.take()
        for i in range(50):
            pub.put(f"m{i}".encode())
        assert _until(lambda: slot.count >= 51)
        assert slot.take() == b"m49"
        assert slot.take() is None  # nothing new since
        slot.close()
        n = slot.count
        for i in range(20):
            pub.put(f"late{i}".encode())
        time.sleep(0.3)  # nothing may arrive now: a bounded wait for an absence
        assert slot.count == n and slot.take() is None
        assert node.sample("x") is slot  # reopened: counting goes on
        assert _until(lambda: (pub.put(b"again"), slot.take() == b"again")[1])
        slot.close()
    finally:
        pub_session.close()
        node_session.close()
