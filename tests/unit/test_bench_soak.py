"""The soak's per-window figures from a known snapshot: catches against truth, FRI misses per
minute, memory slope, recorder losses, timing percentiles."""

from __future__ import annotations

import json
import math
from pathlib import Path

from duav.bench.soak import _recorder_frames, _window_row


def test_window_row_from_known_samples() -> None:
    health = {
        # 1 MB/min growth over the window, sampled once a second
        "fusion": [(float(t), 100.0 + t / 60.0, 0, {}, {}) for t in range(0, 300)],
        "vision": [(float(t), 80.0, 0, {}, {}) for t in range(0, 300)],
        # 30 misses in the 299 s between the first and the last sample
        "krc_sim": [(float(t), 50.0, 0, {"missed": 10 + t // 10}, {}) for t in range(0, 300)],
        "recorder": [(299.0, 60.0, 3, {"path": "", "messages": 1234}, {})],
    }
    memory = {  # (t, rss, anon, shmem): vision's resident memory climbs 2 MB/min while it
        # reads a publisher's shared-memory pool; its own memory is flat
        "fusion": [(float(t), 100.0 + t / 60.0, 60.0 + t / 60.0, 0.0) for t in range(0, 300)],
        "vision": [(float(t), 80.0 + t / 30.0, 50.0, 20.0 + t / 30.0) for t in range(0, 300)],
        "krc_sim": [(float(t), 50.0, 0.0, 0.0) for t in range(0, 300)],  # old code: no split
    }
    snap = {
        "health": health, "memory": memory,
        # the processes' proportional sizes: one sample misses vision (restarting): not summed
        "pss": [(10.0, {"fusion": 70.0, "vision": 90.0, "krc_sim": 30.0, "recorder": 40.0,
                        "launcher": 20.0}),
                (20.0, {"fusion": 72.0, "krc_sim": 30.0, "recorder": 40.0}),
                (30.0, {"fusion": 74.0, "vision": 90.0, "krc_sim": 30.0, "recorder": 40.0,
                        "launcher": 20.0}),
                (400.0, {"fusion": 1e3, "vision": 1e3, "krc_sim": 1e3, "recorder": 1e3})],
        "attempts": [{"t_s": 10.0, "success": True, "truth_success": True},
                     {"t_s": 40.0, "success": True, "truth_success": False},  # a false grab
                     {"t_s": 70.0, "success": False, "truth_success": False},
                     {"t_s": 100.0, "success": True, "truth_success": True},
                     {"t_s": 400.0, "success": True, "truth_success": True}],  # next window
        "cycles": [{"end_s": 20.0, "cycle_s": 20.0}, {"end_s": 110.0, "cycle_s": 90.0}],
        "vision_ms": [(float(t), float(t % 10), 1.0) for t in range(300)],
        "fusion_ms": [(float(t), 2.0) for t in range(300)],
        "seq_gaps": {"vision/marker": 2},
    }
    floor = {"stats": {"missed": 3, "sent": 20000}, "duration": 20.0}
    row = _window_row(snap, 0.0, 300.0, floor, {})
    assert (row["attempts"], row["caught"], row["failed"], row["false_grabs"]) == (4, 2, 2, 1)
    assert row["catch_%"] == 50.0 and row["cycles"] == 2 and row["cycle_s_p50"] == 55.0
    assert math.isclose(row["fri_miss_per_min"], 29 / (299 / 60.0), rel_tol=1e-9)
    assert row["floor_miss_per_min"] == 9.0
    fus, vis = row["_memory"]["fusion"], row["_memory"]["vision"]
    assert math.isclose(fus["slope_mb_per_min"], 1.0, rel_tol=1e-6)
    assert math.isclose(fus["anon_slope_mb_per_min"], 1.0, rel_tol=1e-6)
    assert math.isclose(vis["slope_mb_per_min"], 2.0, rel_tol=1e-6)
    assert abs(vis["anon_slope_mb_per_min"]) < 1e-9 and vis["anon_max_mb"] == 50.0
    assert math.isclose(vis["shmem_max_mb"], 20.0 + 299 / 30.0)
    assert "anon_mean_mb" not in row["_memory"]["krc_sim"]  # 0: not reported
    assert row["rss_slope_max_mb_min"] == vis["slope_mb_per_min"]
    assert math.isclose(row["anon_total_mb"], fus["anon_mean_mb"] + 50.0)
    assert row["pss_total_mb"] == 252.0 and row["pss_total_max_mb"] == 254.0
    assert row["rec_lost"] == 3 and row["rec_msgs"] == 1234 and row["seq_gaps"] == 2
    assert row["vision_ms_p50"] == 4.5 and row["fusion_ms_p99"] == 2.0


def test_recorder_frames_raw_and_shed_per_window_and_in_total(tmp_path: Path) -> None:
    """Camera frames the recorder stored raw (behind) and shed, per window from its health
    (counters since its start) and in total from its counts file."""
    rec = [(100.0, 60.0, 0, {"path": "", "messages": 10, "degraded_frames": 4,
                             "shed_frames": 0}, {}),
           (299.0, 60.0, 0, {"path": "", "messages": 20, "degraded_frames": 9,
                             "shed_frames": 1}, {}),
           (599.0, 60.0, 0, {"path": "", "messages": 30, "degraded_frames": 9,
                             "shed_frames": 3}, {})]
    snap = {"health": {"recorder": rec}, "attempts": [], "cycles": [], "vision_ms": [],
            "fusion_ms": [], "seq_gaps": {}}
    prev: dict = {}
    w0 = _window_row(snap, 0.0, 300.0, None, prev)
    w1 = _window_row(snap, 300.0, 600.0, None, prev)
    assert (w0["rec_frames_raw"], w0["rec_frames_shed"]) == (9, 1)
    assert (w1["rec_frames_raw"], w1["rec_frames_shed"]) == (0, 2)
    path = tmp_path / "r.mcap"
    Path(str(path) + ".counts.json").write_text(json.dumps(
        {"counts": {}, "degraded": {"duav/camera/image": 9}, "shed_frames": 3,
         "backlog_mb_max": 41.5}))
    assert _recorder_frames(path) == {"degraded": {"duav/camera/image": 9}, "shed": 3,
                                      "backlog_mb_max": 41.5}
    assert _recorder_frames(tmp_path / "none.mcap") == {}
