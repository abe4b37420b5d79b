"""The whole mission in one process on a simulated clock: known truth for the whole chain.

Drone + IMU model → renderer (150 ms delivery) → detector → GTSAM fusion → strategy →
FRI remote ⇄ KRC simulator through the real FRI 1.0 datagrams.  The catch is judged
against simulation truth.
"""

from __future__ import annotations

import numpy as np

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
