"""A node's drain at its stop: the messages that already arrived are dispatched within the
drain's time; in its last quarter (at least 1 s, at most half) the camera frames still
queued are shed, so every small
message is dispatched (a recorder far behind at its stop gave up with hundreds of small
messages unrecorded behind its frames).  A real session on loopback."""

from __future__ import annotations

import time

from pydantic import BaseModel

from duav.runtime.node import Node, Rx
from duav.runtime.spec import NodeRuntimeSpec
from duav.runtime.zsession import open_session
from tests.conftest import free_port

BULK = 1000
FRAME_COST_S = 0.02


class _Cfg(BaseModel):
    pass


class _Slow(Node):
    """Records what it is given; a frame costs 20 ms (an encode)."""

    Config = _Cfg

    def setup(self) -> None:
        pass

    def on(self, payload: bytes, rx: Rx) -> None:
        if len(payload) >= BULK:
            time.sleep(FRAME_COST_S)
        self.got.append(payload)


def _node() -> tuple[_Slow, object]:
    s = open_session("peer", [f"tcp/127.0.0.1:{free_port()}"], [])
    node = _Slow(NodeRuntimeSpec(id="rec", prefix="drain", inputs={"in": "x"},
                                 wait_start=False), s)
    node.got = []
    return node, s


def _queue(node: _Slow, n: int, bulk: int | None) -> tuple[list[bytes], list[bytes]]:
    node.subscribe("in", None, node.on, max_queue=16384, max_queue_bytes=2**30,
                   bulk_bytes=bulk)
    inp = node._inputs["in"]
    small, frames = [], []
    for i in range(n):  # a frame every 4th message, as a recorder's backlog
        p = i.to_bytes(4, "big") + bytes(BULK if i % 4 == 0 else 20)
        (frames if i % 4 == 0 else small).append(p)
        if inp.put((p, i, "drain/x")):
            node._q.put(("msg", inp))
    return small, frames


def test_a_drain_near_its_end_sheds_frames_and_keeps_every_small_message() -> None:
    node, s = _node()
    try:
        small, frames = _queue(node, 400, BULK)  # 100 frames: 2 s of work, 0.5 s to drain
        t0 = time.monotonic()
        node._drain(t0 + 0.5)
        took = time.monotonic() - t0
    finally:
        s.close()  # type: ignore[attr-defined]
    got_small = [p for p in node.got if len(p) < BULK]
    got_frames = [p for p in node.got if len(p) >= BULK]
    assert got_small == small  # every one, in order
    shed = node.counters["shed_at_stop"]
    assert 0 < len(got_frames) < len(frames) and len(got_frames) + shed == len(frames)
    assert got_frames == frames[:len(got_frames)]  # the oldest frames were recorded
    assert node._inputs["in"].shed == shed and took < 0.5 + 2 * FRAME_COST_S


def test_without_bulk_the_drain_keeps_the_order_and_ends_at_its_deadline() -> None:
    node, s = _node()
    try:
        small, frames = _queue(node, 400, None)
        t0 = time.monotonic()
        node._drain(t0 + 0.5)
        took = time.monotonic() - t0
    finally:
        s.close()  # type: ignore[attr-defined]
    assert "shed_at_stop" not in node.counters
    sent = sorted(small + frames)  # the index leads each payload: arrival order
    n = len(node.got)
    assert 0 < n < 400 and node.got == sent[:n]  # the oldest first, nothing skipped
    assert took < 0.5 + 2 * FRAME_COST_S
