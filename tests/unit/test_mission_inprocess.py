"""The whole mission in one process on a simulated clock: known truth for the whole chain.

Drone + IMU model → renderer (150 ms delivery) → detector → GTSAM fusion → strategy →
FRI remote ⇄ KRC simulator through the real FRI 1.0 datagrams.  The catch is judged
against simulation truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from duav.sim.drone import DroneConfig
from duav.sim.mission import MissionConfig, run_mission


def test_default_mission_docks_a_gusting_drone() -> None:
    res = run_mission(MissionConfig(seed=1, duration_s=25.0))
    strategies = [t[2] for t in res.transitions]
    assert strategies[:5] == ["spot", "watch", "stalk", "prey", "catch"], res.transitions
    assert res.success, res.catches
    first = res.catches[0]
    assert first["grabbed"] and first["truth_ok"]  # 1 cm, 5 deg against truth
    # the aim is the estimate of now (IMU-propagated after vision is lost), not a stale
    # constant-velocity extrapolation: at the grab it is within a few mm of truth
    assert first["ref_vs_truth_m"] < 0.003
    assert first["duration_s"] < 1.5  # a short lunge from Prey, no long exponential tail
    assert 8.0 < res.time_to_catch_s < 25.0  # the drone only arrives after 12 s of approach
    assert float(np.median(res.tracking_err_mm)) < 2.0  # estimate of now vs truth, tracking
    assert res.fri["trips"] == 0 and res.fri["missed"] == 0  # the KRC never disengaged
    assert res.vision["ok"] > 200


def test_same_seed_same_mission() -> None:
    a = run_mission(MissionConfig(seed=3, duration_s=6.0))
    b = run_mission(MissionConfig(seed=3, duration_s=6.0))
    assert a.transitions == b.transitions
    assert a.tracking_err_mm == b.tracking_err_mm


def test_slow_jittery_camera_docks_without_retuning() -> None:
    """Issue 11 item 3: a 400 ms camera with +-30 ms jitter (frames out of order), the
    default parameters: docked, and the strategy's verdict agrees with truth."""
    res = run_mission(MissionConfig(seed=2, duration_s=30.0, camera_delay_s=0.40,
                                    camera_jitter_s=0.03))
    assert res.success, (res.transitions, res.catches)
    assert res.grabs and not res.disagreements, res.catches


def test_lost_track_is_reacquired_when_the_drone_moves_while_occluded() -> None:
    """Issue 11 item 4: the marker is occluded for 2 s while the drone makes the thesis
    Y move (20 cm) in Prey.  The lost track aims at the fusion's IMU-propagated estimate,
    backs off and searches: re-acquired within 3 s, never back to Spot."""
    hover = DroneConfig(motion="waypoints", seed=1, gust_bandwidth_hz=0.5,
                        waypoints=[(0, 1.30, 0.12, 0.52), (4, 1.30, 0.12, 0.52),
                                   (9, 0.76, 0.0, 0.45)],
                        gust_amplitude_m=0.004, overlay=("y_move",), overlay_start_s=None,
                        y_move_hold_s=0.5, y_move_distance_m=0.2)
    res = run_mission(MissionConfig(seed=1, duration_s=11.0, drone=hover,
                                    overlay_on_prey=True, occlusions_s=[(6.5, 8.5)]))
    assert [t[2] for t in res.transitions][:4] == ["spot", "watch", "stalk", "prey"]
    assert "spot" not in [t[2] for t in res.transitions][1:]
    assert res.losses and all(x["reacquired"] and x["lost_for_s"] < 3.0 for x in res.losses)
    assert any(m[2].startswith("reacquire") for m in res.methods)
    assert res.strategy_counters["tracks_reacquired"] == res.strategy_counters["tracks_lost"]


@pytest.mark.parametrize("seed", [308, 320])
def test_the_docking_bench_occlusion_is_reacquired_within_3_s(seed: int) -> None:
    """The docking bench's ``occluded_2s_during_y_move`` on development seeds where the
    re-acquisition took the whole 3 s lost timeout (back to Spot): the fusion's gate
    rejected the reappearing marker after its 2 s coast (test_fusion_reacquire)."""
    from duav.bench.docking import condition_config

    cfg = condition_config("occluded_2s_during_y_move", seed, baseline=False)
    res = run_mission(cfg.model_copy(update={"duration_s": 11.0}))
    assert res.losses, res.transitions
    assert all(x["reacquired"] and x["lost_for_s"] < 3.0 for x in res.losses), res.losses
    assert "spot" not in [t[2] for t in res.transitions][1:], res.transitions
