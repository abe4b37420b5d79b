"""A deliberately slow subscriber under a 720p/30 Hz + 500 Hz IMU load: its memory stays
bounded (keep_last holds one frame, other inputs their configured bound) and every message
is either handled or counted as a drop in its health.

Real processes and real Zenoh on loopback: a load generator node, the slow node, a client
session reading the slow node's health.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest

from schemas import Health, decode
from tests.conftest import FIXTURE_NODES, LauncherProc, client_session, write_graph

pytestmark = pytest.mark.integration

FRAME_MB = 1280 * 720 * 3 / 2**20  # 2.6 MiB


def test_slow_subscriber_memory_bounded_and_drops_counted(
        tmp_path: Path, port: int, launcher_proc: list[LauncherProc]) -> None:
    published = {"image": 90, "frames": 90, "imu": 1500}
    nodes = [
        {"id": "gen", "run": str(FIXTURE_NODES / "loadgen.py"),
         "outputs": {"image": "camera/image", "imu": "imu", "arm": "arm/state"},
         "params": {"duration_s": 3.0, "image_hz": 30, "imu_hz": 500, "arm_hz": 10,
                    "start_delay_s": 1.5}},
        {"id": "sink", "run": str(FIXTURE_NODES / "slowsink.py"),
         "inputs": {"image": "camera/image", "frames": "camera/image", "imu": "imu"},
         "params": {"image_work_s": 0.2, "frames_max_bytes": 16 * 2**20, "imu_max_queue": 50}},
    ]
    g = write_graph(tmp_path / "g.yaml", nodes, port)
    lp = LauncherProc(str(g), "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=40)
    s = client_session(port)
    last: list[Health] = []
    settled = threading.Event()

    def on_health(sample: Any) -> None:
        h = decode(sample.payload.to_bytes(), Health)
        last.append(h)
        if all(h.counts.get(f"in.{k}", 0) + h.drops.get(k, 0) >= n
               for k, n in published.items()):
            settled.set()

    sub = s.declare_subscriber("t/health/sink", on_health)
    try:
        lp.wait_for("loadgen done", timeout=60)
        assert settled.wait(30), (last[-1] if last else None, lp.output)
    finally:
        sub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output
    h = last[-1]
    for k, n in published.items():
        # Every message is accounted for: handled or dropped, and the slow node dropped some.
        assert h.counts[f"in.{k}"] + h.drops[k] == n, (k, h.counts, h.drops)
        assert h.drops[k] > 0, (k, h.drops)
        assert f"{k}.seq_gap" not in h.drops, h.drops  # our drops are not upstream losses
    assert h.counts["queue_max.image"] == 1
    assert h.counts["overflow.frames"] == h.drops["frames"]
    assert h.counts["overflow.imu"] == h.drops["imu"] and h.counts["queue_max.imu"] == 50
    assert h.counts["queue_max.frames"] <= 16 / FRAME_MB + 1
    # Resident growth: the 16 MiB bound plus Zenoh's receive buffers, frames being decoded
    # and malloc slack measured ~60 MiB; unbounded (frames_max_bytes=2**40) 47 frames waited
    # and it grew 165 MiB.
    grown = max(x.extra["rss_max_mb"] for x in last) - h.extra["rss0_mb"]
    assert grown < 100, grown
    assert "drops=" in lp.output  # the launcher's summary shows them too
    # its health splits resident memory: its own (anonymous) and shared-memory pages
    assert 0.0 < h.rss_anon_mb < h.rss_mb and h.rss_shmem_mb >= 0.0, h
    assert h.rss_anon_mb + h.rss_shmem_mb <= h.rss_mb + 1e-6, h
