"""The soak benchmark for one catch cycle on the real graph (its CI version).

``python -m duav.bench soak --cycles 1``: the default graph through the launcher (its own
Zenoh, FRI UDP and shared-memory names), a read-only observer with the monitor's
credentials, windows of 15 s.  Checks every figure the soak reports is there and true:
the catch judged against truth (the simulated grabber holds the drone), FRI misses beside a
floor measured in the same run, each node's memory, the recording with nothing lost, vision
and fusion timing.
"""

from __future__ import annotations

import argparse
import math

import pytest

from duav.bench import soak
from duav.runtime.graph import load_graph
from tests.conftest import REPO

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_soak_one_cycle_reports_every_figure() -> None:
    args = argparse.Namespace(
        minutes=1.5, window_min=0.25, floor_s=3.0, cycles=1, graph=str(REPO / "graph.yaml"),
        keep_recording=False, inprocess=0, smoke=False,
        # the drone arrives at once (as in test_mission_repeat_graph): one cycle in ~20 s
        set=["drone_sim.drone.waypoints=[[0, 1.0, 0.05, 0.5], [3, 0.76, 0.0, 0.45]]",
             "strategy.release_after_s=0.5"])
    r = soak.run(args)
    tail = "\n".join(r["launcher_tail"])
    assert r["launcher_exit"] == 0, tail
    assert "mission complete: 1 catch cycle(s)" in tail, tail
    t = r["total"]
    assert t["cycles"] == 1 and t["attempts"] >= 1, (r["attempts"], tail)
    # judged on truth: the cycle's grab held the drone (SimDrone.attached, not the belief)
    assert r["cycles"][0]["truth_caught"], r["attempts"]
    assert t["caught"] >= 1 and all("truth_success" in a for a in r["attempts"])
    rows = r["windows"]
    assert rows and all(math.isfinite(w["loadavg_1m"]) for w in rows)
    # FRI: the graph's misses per minute beside the floor measured in the same window (the
    # first window may be all start-up: no health yet)
    both = [w for w in rows if math.isfinite(w["fri_miss_per_min"])
            and math.isfinite(w["floor_miss_per_min"])]
    assert both, rows
    assert all("stats" in f for f in r["floors"]), r["floors"]
    # memory of every node of the graph, with a slope where the window is long enough
    nodes = {n.id for n in load_graph(REPO / "graph.yaml").nodes if n.enabled and n.id != "fri"}
    seen = set().union(*(w["_memory"] for w in rows))
    assert nodes <= seen, nodes - seen
    assert all(v["mean_mb"] > 10 for w in rows for v in w["_memory"].values())
    # the recording: live figures, nothing small lost (sequence gaps seen by the observer;
    # the recorder's own drops are the camera frames it sheds first when the bench's floor
    # loop takes the CPU -- bulk, by design, counted in rec_lost -- and any small message it
    # dropped would show as a gap in the recording, checked below)
    assert rows[-1]["rec_msgs"] > 1000 and rows[-1]["rec_mb"] > 1, rows[-1]
    assert sum(w["seq_gaps"] for w in rows) == 0
    # the recording has no gap in any publisher's sequence (camera frames: below)
    assert r["published_vs_recorded"], r
    gaps = r["recording_seq_losses"]
    assert not {k: n for k, n in gaps.items() if n and not k.endswith("/image")}, gaps
    # camera frames are bulk: shed by the recorder's queue first, or dropped by the links'
    # bulk priority, when the recorder falls behind -- here while the bench's floor loop
    # (SCHED_FIFO 70/80 on both cores) starves it: 11 of 204 once on an idle machine, 2 in
    # transport another time.  By design; a recorder that keeps fewer than 85 % of them is
    # broken (the 30-minute soak's 77 % at load 16-26 is reported as not met, issue 17)
    n_img = r["published_vs_recorded"]["camera/image"]["recorded"]
    assert gaps["duav/camera/image"] <= 0.15 * (n_img + gaps["duav/camera/image"]), gaps
    assert any(math.isfinite(w["vision_ms_p50"]) for w in rows)
    assert any(math.isfinite(w["fusion_ms_p50"]) for w in rows)
    # the trends over the windows: FRI against its floor, every node's memory after the
    # first window (warm-up; one cycle may end within it)
    tr = r["trends"]
    after = set().union(*(w["_memory"] for w in rows[1:])) if len(rows) > 1 else set()
    assert isinstance(tr["fri_growing"], bool) and set(tr["memory"]) == after, tr
    # last: the recorder, started first and stopped last, has every message each node
    # published up to its last health (the final one, sent at its stop).  Before the
    # recorder started first, the first 1-2 arm/state (250 Hz) of a run were published
    # before its subscription existed (seq 3 was the first recorded).
    lost = {k: v for k, v in r["published_vs_recorded"].items() if v["lost_at_least"] > 0
            and not k.endswith("image")}
    assert not lost, lost
