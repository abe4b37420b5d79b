"""The bridge side of the FRI shared memory: every record read, latency histogram, heartbeat."""

from __future__ import annotations

import os

import numpy as np

from duav.fri.bridge import ArmRing, arm_state_fields
from duav.fri.shm import ARM_INDEX, FriShm, new_arm_values


def test_ring_reads_every_record_and_maps_fields() -> None:
    shm = FriShm.create(f"duav_test_bridge_{os.getpid()}", capacity=64)
    try:
        ring = ArmRing(shm)
        assert not ring.poll(1_000, 0.5)  # nothing written yet: not alive
        v = new_arm_values()
        lat = ARM_INDEX["latency_us"]
        pose = ARM_INDEX["msr_g_T_h"]
        for i in range(200):  # more than the ring holds between polls is counted as lost
            v[lat] = 10.0 + (i % 10) * 10.0  # 10..100 us
            v[pose] = [1, 0, 0, 0.1 * i, 0, 1, 0, 0.2, 0, 0, 1, 0.3]
            v[ARM_INDEX["quality"]] = 3
            v[ARM_INDEX["remote_state"]] = 4
            v[ARM_INDEX["stamp_ns"]] = 1_000 + i
            shm.write_arm_state(v)
            if i % 20 == 19:
                assert ring.poll(2_000 + i, 0.5)
        assert ring.records == 200 and ring.lost == 0
        assert 40.0 <= ring.percentile_us(50) <= 70.0
        assert ring.percentile_us(99) >= 100.0
        f = arm_state_fields(ring.latest, ring)
        np.testing.assert_allclose(f["g_T_h"][:3, 3], [19.9, 0.2, 0.3])
        assert f["remote_state"] == "CMD" and f["quality"] == 3
        assert f["reply_latency_us"]["last"] == 100.0
        # No new record for longer than the timeout: the heartbeat is stale.
        assert not ring.poll(2_000 + 10**9, 0.5)
    finally:
        shm.close()
