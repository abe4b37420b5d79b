"""The default graph end to end: real processes on Zenoh, FRI over UDP, recorded to MCAP.

``python launcher.py graph.yaml`` must bring the arm from its start pose through the
mission (Spot -> Watch -> Stalk -> Prey -> Catch), catch the drone -- judged against
simulation truth in the recording, not on the strategy's word -- track it against truth,
command the (simulated) KRC in FRI command mode without tripping its safety, stop by
itself once docked (``stop_after_catch``) and leave a recording that the report reads.

On a loaded machine the mission may need a second attempt (a failed grab retreats and
preys again) or take longer: ``--duration`` is only an upper bound -- the launcher stops
at the catch -- so the test waits for the catch instead of for a fixed time.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from duav.bench.docking import analyse_graph_run
from duav.runtime.recording import RecordingStats, iter_recording, seq_losses
from schemas import SimArm, decode
from tests.conftest import REPO, free_port, run_launcher

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_default_graph_runs_the_mission(tmp_path: Path) -> None:
    rec = tmp_path / "mission.mcap"
    udp = free_port()
    r = run_launcher(
        str(REPO / "graph.yaml"), "--duration", "100", "--record", str(rec),
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--status-period", "5", "--quiet",
        "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
        "--set", f"fri.shm_name=duav_fri_test_{udp}",
        "--set", f"fri_bridge.shm_name=duav_fri_test_{udp}", timeout=200)
    assert r.returncode == 0, r.stderr[-4000:]
    assert "all 9 node(s) ready" in r.stderr
    # it ended by itself because the drone was docked, not at the duration bound
    assert "mission complete: 1 catch cycle(s) (caught and retreated)" in r.stderr, \
        r.stderr[-4000:]
    timeline = re.search(r"strategy timeline: (.*)", r.stderr)
    assert timeline, r.stderr[-3000:]
    reached = re.findall(r"(\w+)@", timeline.group(1))
    assert reached[:4] == ["spot", "watch", "stalk", "prey"], timeline.group(1)

    stats = RecordingStats()
    keys = {k for k, *_ in iter_recording(rec, None, stats)}
    assert not stats.truncated
    for k in ("imu", "sim/drone", "sim/arm", "camera/image", "vision/marker",
              "fusion/estimate", "arm/setpoint", "arm/state", "strategy/state"):
        assert f"duav/{k}" in keys, k
    run = analyse_graph_run(rec)
    # The recording holds every state of the live timeline and lost nothing: images travel
    # at bulk priority, so their congestion through the router cannot drop the small
    # messages behind them (it did, before: a 0.8 s Stalk state went missing).
    assert run["strategies"][:4] == ["spot", "watch", "stalk", "prey"], run["strategies"]
    lost = seq_losses(rec)
    assert not {k: n for k, n in lost.items() if n and not k.endswith("/image")}, lost
    n_img = sum(1 for _ in iter_recording(rec, ["duav/camera/image"]))
    assert lost["duav/camera/image"] <= 0.01 * n_img, (lost, n_img)  # bulk: dropped first
    assert "catch" in run["strategies"]
    # The catch against truth: the simulated flange on the simulated marker at the grab's
    # time, within the grabber's tolerance (1 cm, 5 deg), and the strategy said SUCCESS.
    grabs = [c for c in run["catches"] if c.get("success")]
    assert len(grabs) == 1, run["catches"]  # the graph stops after the first success
    g = grabs[0]
    assert g["truth_pos_err_m"] <= 0.01, run["catches"]
    assert np.degrees(g["truth_ang_err_rad"]) <= 5.0, run["catches"]
    assert run["caught"]
    # The image-to-setpoint path and the memory budget are reported by bench docking;
    # here: the whole graph stays far below 2 GB.
    assert run["rss_total_max_mb"] < 2048
    # The KRC never disengaged the drives, and the remote commanded it.
    last = None
    for _k, _l, _p, payload in iter_recording(rec, ["duav/sim/arm"]):
        last = decode(payload, SimArm)
    assert last is not None and last.counters["trips"] == 0
    assert run["fri_counters"]["rejected_setpoints"] == 0
    err = re.search(r"tracking error vs truth: median ([\d.]+) mm", r.stderr)
    assert err and float(err.group(1)) < 5.0, r.stderr[-2000:]
    assert np.isfinite(run["image_rx -> setpoint"]["p50"])
