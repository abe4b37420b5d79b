"""Inline inputs: an idle node's Zenoh thread dispatches the message itself -- in order, never
concurrently with the event loop or another callback, errors re-raised by the loop, timers
set by an inline callback honoured (real sessions on loopback)."""

from __future__ import annotations

import threading
import time

import pytest
from pydantic import BaseModel

from duav.runtime.node import Node, Rx
from duav.runtime.spec import NodeRuntimeSpec
from duav.runtime.zsession import open_session
from tests.conftest import free_port


class _Cfg(BaseModel):
    pass


class _Sink(Node):
    Config = _Cfg
    N = 300

    def setup(self) -> None:
        self.seen: dict[str, list[int]] = {"fast": [], "slow": []}
        self.threads: set[int] = set()
        self.busy = False
        self.overlaps = 0
        self.timer_fired = threading.Event()
        self.subscribe("fast", None, lambda p, rx: self.on(p, rx, "fast"), inline=True)
        self.subscribe("slow", None, lambda p, rx: self.on(p, rx, "slow"))
        self.subscribe("boom", None, self.on_boom, inline=True)
        self.subscribe("later", None, self.on_later, inline=True)
        self.timer(0.05, lambda: self.on_tick())

    def on(self, payload: bytes, rx: Rx, name: str) -> None:
        if self.busy:
            self.overlaps += 1
        self.busy = True
        self.threads.add(threading.get_ident())
        time.sleep(0.0002)  # a window in which a concurrent dispatch would be seen
        self.seen[name].append(int(payload))
        self.busy = False
        if len(self.seen["fast"]) == self.N and len(self.seen["slow"]) == self.N:
            self.request_stop("all seen")

    def on_tick(self) -> None:
        if self.busy:
            self.overlaps += 1

    def on_later(self, payload: bytes, rx: Rx) -> None:
        self.call_at(time.monotonic_ns() + 20_000_000, self.timer_fired.set)

    def on_boom(self, payload: bytes, rx: Rx) -> None:
        raise RuntimeError("boom in an inline callback")


def _graph(port: int) -> tuple:
    node_s = open_session("peer", [f"tcp/127.0.0.1:{port}"], [])
    pub_s = open_session("peer", [], [f"tcp/127.0.0.1:{port}"])
    keys = {k: f"x/{k}" for k in ("fast", "slow", "boom", "later")}
    node = _Sink(NodeRuntimeSpec(id="sink", prefix=f"inl{port}", inputs=keys,
                                 wait_start=False), node_s)
    return node, node_s, pub_s


def _run_with(node: _Sink, feed) -> None:  # type: ignore[no-untyped-def]
    t = threading.Thread(target=feed, daemon=True)
    node.call_at(time.monotonic_ns() + 20_000_000_000, lambda: node.request_stop("timeout"))
    t.start()
    try:
        node.run()  # the main thread: signal handlers need it
    finally:
        t.join(10)


def test_inline_dispatch_keeps_order_and_excludes_the_loop() -> None:
    port = free_port()
    node, node_s, pub_s = _graph(port)
    loop_thread = threading.get_ident()

    def feed() -> None:
        fast = pub_s.declare_publisher(f"inl{port}/x/fast")
        slow = pub_s.declare_publisher(f"inl{port}/x/slow")
        later = pub_s.declare_publisher(f"inl{port}/x/later")
        deadline = time.monotonic() + 15
        while (not node._inputs or not node._token) and time.monotonic() < deadline:
            time.sleep(0.01)  # until setup() declared the subscribers
        time.sleep(0.3)
        later.put(b"0")
        for i in range(_Sink.N):
            if i % 25 == 0:  # let the node catch up and fall asleep: the inline path is free
                while (len(node.seen["fast"]) < i or len(node.seen["slow"]) < i) \
                        and time.monotonic() < deadline:
                    time.sleep(0.002)
                time.sleep(0.005)
            fast.put(str(i).encode())
            slow.put(str(i).encode())
        # nothing more to send; the node stops itself once all arrived

    try:
        _run_with(node, feed)
    finally:
        pub_s.close()
        node_s.close()
    assert node._stopping_reason == "all seen"
    assert node.seen["fast"] == list(range(_Sink.N))  # in order, none lost
    assert node.seen["slow"] == list(range(_Sink.N))
    assert node.overlaps == 0  # never two callbacks (or a timer) at once
    assert node.threads - {loop_thread}  # some were dispatched on a Zenoh thread
    assert node.timer_fired.is_set()  # a timer set inline was armed on the loop


def test_an_error_in_an_inline_callback_stops_the_node_and_is_raised() -> None:
    port = free_port()
    node, node_s, pub_s = _graph(port)

    def feed() -> None:
        boom = pub_s.declare_publisher(f"inl{port}/x/boom")
        deadline = time.monotonic() + 10
        while not node._token and time.monotonic() < deadline:
            time.sleep(0.01)
        while not node.stopping and time.monotonic() < deadline:
            boom.put(b"1")  # until the subscription is matched and the callback ran
            time.sleep(0.05)

    try:
        with pytest.raises(RuntimeError, match="boom in an inline callback"):
            _run_with(node, feed)
    finally:
        pub_s.close()
        node_s.close()


def test_keep_last_inputs_cannot_be_inline() -> None:
    session = open_session("peer", [], [])
    try:
        node = _Sink(NodeRuntimeSpec(id="s", prefix="kl", inputs={"i": "x/i"}), session)
        with pytest.raises(ValueError, match="keep_last"):
            node.subscribe("i", None, lambda p, rx: None, keep_last=True, inline=True)
    finally:
        session.close()


class _Auto(Node):
    """Inputs with the default ``inline=None``: ``quick`` (a quick callback), ``slow`` (always
    over the budget), ``mixed`` (quick but for the payload ``slow``), ``frame`` (keep_last) and
    ``big`` (quick, payloads over ``INLINE_MAX_BYTES``)."""

    Config = _Cfg
    INLINE_BUDGET_S = 0.02  # generous: a quick callback preempted on a loaded machine stays in
    SLOW_S = 0.05

    def setup(self) -> None:
        self.on_thread: dict[str, list[tuple[bytes, int]]] = {
            k: [] for k in ("quick", "slow", "mixed", "frame", "big")}
        for k in self.on_thread:
            self.subscribe(k, None, lambda p, rx, k=k: self.on(k, p), keep_last=k == "frame")

    def on(self, name: str, payload: bytes) -> None:
        self.on_thread[name].append((payload, threading.get_ident()))
        if name == "slow" or payload == b"slow":
            time.sleep(self.SLOW_S)


def test_inputs_go_inline_while_their_callbacks_are_quick_and_back_to_the_loop_when_slow(
        ) -> None:
    port = free_port()
    node_s = open_session("peer", [f"tcp/127.0.0.1:{port}"], [])
    pub_s = open_session("peer", [], [f"tcp/127.0.0.1:{port}"])
    names = ("quick", "slow", "mixed", "frame", "big")
    node = _Auto(NodeRuntimeSpec(id="auto", prefix=f"aut{port}",
                                 inputs={k: f"x/{k}" for k in names}, wait_start=False), node_s)
    loop_thread = threading.get_ident()
    n = 3 * _Auto.INLINE_AFTER
    plan = [("quick", b"q")] * n + [("slow", b"s")] * n + [("frame", b"f")] * n \
        + [("mixed", b"q")] * n + [("mixed", b"slow")] + [("mixed", b"q")] * n \
        + [("big", b"b" * (_Auto.INLINE_MAX_BYTES + 1))] * n

    def feed() -> None:
        pubs = {k: pub_s.declare_publisher(f"aut{port}/x/{k}") for k in names}
        deadline = time.monotonic() + 15
        while not node._token and time.monotonic() < deadline:
            time.sleep(0.01)
        for k in names:  # until every subscription is matched (a probe each, counted)
            while not node.on_thread[k] and time.monotonic() < deadline:
                pubs[k].put(b"probe")
                time.sleep(0.05)
        for k in names:
            node.on_thread[k].clear()
        for k, p in plan:  # one at a time, the loop idle again before the next
            before = len(node.on_thread[k])
            pubs[k].put(p)
            while len(node.on_thread[k]) == before and time.monotonic() < deadline:
                time.sleep(0.001)
            time.sleep(0.005)
        node.request_stop("fed")

    try:
        _run_with(node, feed)
    finally:
        pub_s.close()
        node_s.close()
    assert node._stopping_reason == "fed"
    inl = {k: [t != loop_thread for _p, t in v] for k, v in node.on_thread.items()}
    assert all(len(v) == n for k, v in inl.items() if k != "mixed"), inl
    assert any(inl["quick"]) and inl["quick"][-1], inl  # quick: inline once warmed up
    assert not any(inl["slow"]) and not any(inl["frame"]), inl  # slow, keep_last: the loop
    assert not any(inl["big"]), inl  # big payloads: the loop, however quick
    slow_at = [p for p, _t in node.on_thread["mixed"]].index(b"slow")
    assert any(inl["mixed"][:slow_at]), inl
    # after a slow callback, the next INLINE_AFTER messages go to the loop, then inline again
    assert not any(inl["mixed"][slow_at + 1:slow_at + 1 + _Auto.INLINE_AFTER]), inl
    assert inl["mixed"][-1], inl
    counts = {k: i.inline_count for k, i in node._inputs.items()}
    assert counts["slow"] == counts["frame"] == counts["big"] == 0
    assert counts["quick"] == sum(inl["quick"])
