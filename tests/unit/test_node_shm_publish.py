"""Frames published from the node's shared-memory pool (issue 15, transport): byte-exact to
every subscriber (shared memory on and off), delivered as shared memory on this host, and a
frame decoded from one stays intact while the pool's buffers are reused (real sessions on
loopback); the pool's fallbacks to plain bytes are counted."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
from pydantic import BaseModel

from duav.runtime.node import Node
from duav.runtime.shmpool import ShmPool
from duav.runtime.spec import NodeRuntimeSpec
from duav.runtime.zsession import make_config, open_session
from schemas import Image, decode, encode
from schemas.layout import HEAD0
from tests.conftest import free_port

SHAPE = (720, 1280, 3)


class _Cfg(BaseModel):
    pass


class _Camera(Node):
    Config = _Cfg


def _frame(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, SHAPE, dtype=np.uint8)


def test_the_pool_copies_large_payloads_once_and_counts_what_it_cannot_take() -> None:
    pool = ShmPool(pool_bytes=4 * 2**20, min_bytes=1024)
    small = b"x" * 1023
    assert pool.payload(small) is small and pool.published == pool.fallbacks == 0
    data = bytes(np.random.default_rng(1).integers(0, 256, 2**20, dtype=np.uint8))
    held = [pool.payload(data) for _ in range(3)]  # buffers not yet put: still held
    assert all(type(b) is not bytes and bytes(b) == data for b in held)
    assert pool.published == 3
    # the fourth MiB: the pool is full of held buffers (and its bookkeeping) -> the bytes
    extra = [pool.payload(data) for _ in range(2)]
    assert any(b is data for b in extra) and pool.fallbacks >= 1
    too_big = b"y" * (4 * 2**20 + 1)
    before = pool.fallbacks
    assert pool.payload(too_big) is too_big and pool.fallbacks == before + 1
    del held, extra
    assert type(pool.payload(data)) is not bytes  # released buffers are collected


def test_frames_reach_every_subscriber_byte_exact_and_stay_intact_after_reuse() -> None:
    port = free_port()
    # A 2.7 MB frame without shared memory travels in ~42 fragments; Zenoh drops a message
    # whose fragment waits for room in the link's queue longer than 50 ms (a bulk frame is
    # dropped first by design).  On a slow machine the receiving session, in this process,
    # stalls that long (CI on 29f0106: one frame of 20 lost to the "off" subscriber); what
    # this test checks is the bytes, not the drop policy: the camera waits up to 5 s.
    cam_s = open_session("peer", [f"tcp/127.0.0.1:{port}"], [], {"transport": {"link": {
        "tx": {"queue": {"congestion_control": {"drop": {
            "max_wait_before_drop_fragments": 5_000_000}}}}}}})
    rx_on = zenoh.open(make_config("peer", [], [f"tcp/127.0.0.1:{port}"]))
    off = make_config("peer", [], [f"tcp/127.0.0.1:{port}"])
    off.insert_json5("transport/shared_memory/enabled", "false")
    rx_off = zenoh.open(off)
    key = f"shm{port}/camera/image"
    got: dict[str, list[tuple[bytes, bool]]] = {"on": [], "off": []}
    cond = threading.Condition()

    def on_sample(name: str, sample: zenoh.Sample) -> None:
        with cond:
            got[name].append((sample.payload.to_bytes(), sample.payload.as_shm() is not None))
            cond.notify_all()

    subs = [rx_on.declare_subscriber(key, lambda s: on_sample("on", s)),
            rx_off.declare_subscriber(key, lambda s: on_sample("off", s))]
    cam = _Camera(NodeRuntimeSpec(id="cam", prefix=f"shm{port}",
                                  outputs={"image": "camera/image"}, wait_start=False), cam_s)
    try:
        cam.advertise("image", priority="bulk")
        probe = Image(stamp_ns=1, data=np.zeros((2, 2, 3), np.uint8))
        deadline = time.monotonic() + 15
        while (not got["on"] or not got["off"]) and time.monotonic() < deadline:
            cam.publish("image", probe)  # until both subscriptions are matched
            time.sleep(0.05)
        assert got["on"] and got["off"], "subscribers never matched"
        with cond:
            got["on"].clear()
            got["off"].clear()
        n = 20  # 20 x 2.7 MB through a 32 MiB pool: its buffers are reused
        sent = []
        for i in range(n):
            msg = Image(stamp_ns=1000 + i, data=_frame(i))
            cam.publish("image", msg)
            sent.append(encode(msg, pub_ns=0))  # (publish set its seq)
            with cond:  # one frame at a time (bulk frames may be dropped under congestion)
                cond.wait_for(lambda i=i: len(got["on"]) > i and len(got["off"]) > i,
                              timeout=10)
        assert len(got["on"]) == n and len(got["off"]) == n
        first = decode(got["on"][0][0], Image)  # decoded before the pool reused its buffer
        for name in ("on", "off"):
            for i, (payload, _shm) in enumerate(got[name]):
                msg = decode(payload, Image)
                assert msg.stamp_ns == 1000 + i and np.array_equal(msg.data, _frame(i))
                # byte-exact but for the publish time (bytes 7-14 of the prefix)
                assert payload[:7] == sent[i][:7] and payload[HEAD0:] == sent[i][HEAD0:]
        assert all(shm for _, shm in got["on"])  # this host, shared memory on: zero-copy
        assert not any(shm for _, shm in got["off"])
        assert np.array_equal(first.data, _frame(0))
        assert cam._shm.published >= n and cam._shm.fallbacks == 0
    finally:
        for s in subs:
            s.undeclare()
        rx_on.close()
        rx_off.close()
        cam_s.close()


@pytest.mark.parametrize("bad", [(0, 1), (10, 11)])
def test_a_pool_smaller_than_its_threshold_is_refused(bad: tuple[int, int]) -> None:
    with pytest.raises(ValueError, match="min_bytes"):
        ShmPool(pool_bytes=bad[0], min_bytes=bad[1])
