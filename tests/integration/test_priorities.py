"""Bulk images cannot crowd out the small messages behind them (real Zenoh, router on TCP).

Every message of a graph with security on crosses the router.  A Zenoh link keeps one queue
per priority and drops, under congestion, only within the congested queue -- so the node
runtime sends camera images at ``bulk`` priority and everything else above it
(``duav.runtime.node.PRIORITIES``).  Here a publisher process floods 2.7 MB images as fast as
it can beside a 500 Hz stream of small messages, through a router, to a subscriber that
takes 30 ms per image: images must be dropped (the link is congested), small messages not --
while the same flood with images at the small messages' priority loses small messages.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time

import pytest

from duav.runtime.node import PRIORITIES
from duav.runtime.zsession import open_session
from tests.conftest import free_port

pytestmark = pytest.mark.integration

FLOOD_S = 3.0
PUBLISHER = textwrap.dedent("""
    import struct, sys, time
    from duav.runtime.node import PRIORITIES
    from duav.runtime.zsession import open_session
    port, img_prio, flood_s = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    s = open_session("client", connect=[f"tcp/127.0.0.1:{port}"])
    img = s.declare_publisher("t/image", priority=PRIORITIES[img_prio])
    small = s.declare_publisher("t/small", priority=PRIORITIES["data"])
    deadline = time.monotonic() + 10.0  # the routes to the subscriber exist (bounded)
    while not (img.matching_status.matching and small.matching_status.matching):
        assert time.monotonic() < deadline, "no route to the subscriber"
        time.sleep(0.01)
    print("ready", flush=True)
    sys.stdin.readline()
    frame = bytearray(1280 * 720 * 3)
    t0 = time.monotonic(); n_small = n_img = 0
    while time.monotonic() - t0 < flood_s:
        struct.pack_into(">I", frame, 0, n_img); img.put(bytes(frame)); n_img += 1
        while n_small < (time.monotonic() - t0) * 500:
            small.put(struct.pack(">I", n_small)); n_small += 1
    print(n_small, n_img, flush=True)
    sys.stdin.readline()  # the subscriber has what it will get: close the link only then
    s.close()
""")


def _flood(img_priority: str) -> tuple[int, int, int, int]:
    """``(small sent, small received, images sent, images received)``."""
    port = free_port()
    router = open_session("router", listen=[f"tcp/127.0.0.1:{port}"])
    sub = open_session("client", connect=[f"tcp/127.0.0.1:{port}"])
    got = {"small": set(), "image": 0}
    lock = threading.Lock()

    def on_small(sample: object) -> None:
        with lock:
            got["small"].add(int.from_bytes(sample.payload.to_bytes()[:4], "big"))  # type: ignore[attr-defined]

    def on_image(_sample: object) -> None:
        time.sleep(0.03)  # a slow consumer: the router's queue towards it fills
        with lock:
            got["image"] += 1

    subs = [sub.declare_subscriber("t/small", on_small),
            sub.declare_subscriber("t/image", on_image)]
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(port), img_priority,
                            str(FLOOD_S)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                           text=True)
    try:
        assert pub.stdout is not None and pub.stdin is not None
        assert pub.stdout.readline().strip() == "ready"  # it sees the subscriber's routes
        pub.stdin.write("go\n")
        pub.stdin.flush()
        n_small, n_img = (int(x) for x in pub.stdout.readline().split())
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # bounded: the tail still in flight
            with lock:
                if len(got["small"]) >= n_small:
                    break
            time.sleep(0.05)
        pub.stdin.write("bye\n")
        pub.stdin.flush()
        pub.wait(timeout=30)
    finally:
        pub.kill()
        for s in subs:
            s.undeclare()
        sub.close()
        router.close()
    with lock:
        return n_small, len(got["small"]), n_img, got["image"]


def test_congested_images_at_bulk_priority_drop_no_small_message() -> None:
    n_small, got_small, n_img, got_img = _flood("bulk")
    assert n_small > 1000 and n_img > 20, (n_small, n_img)
    assert got_img < n_img, "no image was dropped: the link was not congested, nothing tested"
    assert got_small == n_small, f"{n_small - got_small} of {n_small} small messages lost"


def test_the_same_flood_at_one_priority_loses_small_messages() -> None:
    # the baseline: images and small messages share the data queue, and the drops hit both
    n_small, got_small, n_img, got_img = _flood("data")
    assert got_img < n_img, "no image was dropped: the link was not congested, nothing tested"
    assert got_small < n_small, (n_small, got_small)


def test_priorities_name_distinct_zenoh_priorities_in_order() -> None:
    # control above data above bulk (a lower Zenoh priority value is served first)
    assert int(PRIORITIES["control"]) < int(PRIORITIES["data"]) < int(PRIORITIES["bulk"])
