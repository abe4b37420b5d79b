"""The fast IMU-rate path of GtsamFusion gives the estimates of its plain form (issue 15).

``GtsamFusion._predict_now`` (floats for the midpoints, the 9-state preintegration, the
reliability terms snapshotted by ``update``) against ``ReferenceGtsamFusion`` (the path as
it was written before: combined preintegration, per-sample arrays, status and reliability
recomputed per sample), both fed the same seeded known-truth stream: a Y move with an
occlusion the estimate coasts through, one long enough to be lost and re-initialised, a
short IMU gap and one long enough to reset the buffer.  Every estimate must agree to 1e-12
(in practice they are bit-identical) and track the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.fusion import FusionConfig
from duav.fusion.core import Estimate
from duav.fusion.gtsam_fusion import GtsamFusion
from duav.fusion.reference import ReferenceGtsamFusion
from duav.fusion.simdata import Scenario
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig

T0_NS = Scenario().t0_ns
GAPS_S = ((4.0, 4.1), (15.4, 16.1))  # IMU samples dropped: a counted gap, a buffer reset


def _events() -> list:
    sc = Scenario(drone=DroneConfig(motion="y_move", seed=11), imu=ImuConfig(seed=11), seed=11,
                  duration_s=19.0, occlusions=[(5.0, 1.5), (8.0, 6.0)])
    out = []
    for _arr, kind, pl in sc.events():
        if kind == "imu":
            t = (pl[0].stamp_ns - T0_NS) * 1e-9
            if any(a <= t < b for a, b in GAPS_S):
                continue
        out.append((kind, pl))
    return out


@pytest.fixture(scope="module")
def events() -> list:
    return _events()


def _run(f, events: list) -> tuple[list[tuple[int, Estimate | None, np.ndarray]], dict]:
    """Every on_imu result with the truth g_T_m of its sample; update after each vision."""
    out = []
    for kind, pl in events:
        if kind == "arm":
            f.on_arm_state(*pl)
        elif kind == "imu":
            s, truth = pl
            out.append((s.stamp_ns, f.on_imu(s.stamp_ns, s.accel_i, s.gyro_i, s.q_w_i),
                        truth.g_T_m))
        else:
            f.on_vision(*pl)
            f.update()
    return out, dict(f.counters)


_ARRAYS = ("g_T_m", "v_g", "omega_i", "accel_bias_i", "gyro_bias_i", "pose_cov", "vel_cov",
           "m_T_i")
_SCALARS = ("vision_age_s", "success_rate")
_EXACT = ("stamp_ns", "reliable", "status", "estimator")


def _mismatches(ref: list, fast: list, tol: float = 1e-12) -> list[str]:
    """Where the two runs differ (empty: the same estimates to ``tol``, relative to 1)."""
    if len(ref) != len(fast):
        return [f"{len(ref)} vs {len(fast)} samples"]
    bad: list[str] = []
    for (t, er, _), (_t, ef, _) in zip(ref, fast, strict=True):
        if (er is None) != (ef is None):
            bad.append(f"{t}: estimate {er is not None} vs {ef is not None}")
            continue
        if er is None:
            continue
        for k in _EXACT:
            if getattr(er, k) != getattr(ef, k):
                bad.append(f"{t}: {k} {getattr(er, k)!r} vs {getattr(ef, k)!r}")
        for k in _ARRAYS + _SCALARS:
            a, b = np.asarray(getattr(er, k), float), np.asarray(getattr(ef, k), float)
            if a.shape != b.shape or not np.array_equal(np.isfinite(a), np.isfinite(b)):
                bad.append(f"{t}: {k} shape/finiteness")
                continue
            m = np.isfinite(a)
            if np.any(np.abs(a[m] - b[m]) > tol * np.maximum(1.0, np.abs(a[m]))):
                bad.append(f"{t}: {k} differs by {np.max(np.abs(a[m] - b[m])):.3g}")
    return bad


def test_fast_path_gives_the_reference_estimates_and_tracks_the_truth(events) -> None:
    ref, c_ref = _run(ReferenceGtsamFusion(FusionConfig()), events)
    fast, c_fast = _run(GtsamFusion(FusionConfig()), events)
    # the stream exercised every branch of the IMU path's output
    assert c_ref["lost"] >= 1 and c_ref["init"] >= 2 and c_ref["imu_gap"] == 2, c_ref
    assert c_ref["imu_gap_reset"] == 1 and c_ref["reinit"] >= 1, c_ref
    statuses = {e.status for _, e, _ in ref if e is not None}
    assert {"tracking", "coasting", "lost"} <= statuses, statuses
    reliable = [e.reliable for _, e, _ in ref if e is not None]
    assert any(reliable) and not all(reliable)
    assert c_fast == c_ref
    bad = _mismatches(ref, fast)
    assert not bad, bad[:10]
    # known truth: while tracking the marker position is within millimetres
    err = [float(np.linalg.norm(e.g_T_m[:3, 3] - g_T_m[:3, 3])) for _, e, g_T_m in fast
           if e is not None and e.status == "tracking" and e.reliable]
    assert len(err) > 1000
    assert math.sqrt(float(np.mean(np.square(err)))) < 0.004


class _StaleSnapshot(GtsamFusion):
    """The bug the snapshot invites: status/reliability terms not refreshed by update."""

    def _refresh_output(self) -> None:
        if not hasattr(self, "_out_ok"):
            super()._refresh_output()


def test_the_comparison_catches_a_stale_snapshot_and_a_perturbed_sample(events) -> None:
    ref, _ = _run(ReferenceGtsamFusion(FusionConfig()), events[:900])
    stale, _ = _run(_StaleSnapshot(FusionConfig()), events[:900])
    assert any("status" in m or "reliable" in m or "success_rate" in m
               for m in _mismatches(ref, stale))
    # one accelerometer sample off by 1e-9 m/s^2 must show in the estimates after it
    k = next(i for i, (kind, _) in enumerate(events) if kind == "imu" and i > 600)
    s, truth = events[k][1]
    nudged = list(events[:900])
    nudged[k] = ("imu", (type(s)(**{**vars(s), "accel_i": s.accel_i + 1e-9}), truth))
    other, _ = _run(GtsamFusion(FusionConfig()), nudged)
    assert _mismatches(ref, other, tol=1e-15)
