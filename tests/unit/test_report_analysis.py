"""The report's numbers on synthetic data with known answers (duav.report.analysis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.geometry import R_from_rpy, exp_se3, make_T
from duav.report import analysis as an


def trapezoid(t: np.ndarray, acc: float, t_start: float = 1.0,
              phase_s: float = 1.0) -> np.ndarray:
    """1-D position: accelerate ``acc`` for phase_s, cruise phase_s, decelerate phase_s."""
    v = acc * phase_s
    tau = t - t_start
    p = np.zeros_like(t)
    a1 = (tau > 0) & (tau <= phase_s)
    p[a1] = 0.5 * acc * tau[a1] ** 2
    p1 = 0.5 * acc * phase_s**2
    c = (tau > phase_s) & (tau <= 2 * phase_s)
    p[c] = p1 + v * (tau[c] - phase_s)
    p2 = p1 + v * phase_s
    d = (tau > 2 * phase_s) & (tau <= 3 * phase_s)
    td = tau[d] - 2 * phase_s
    p[d] = p2 + v * td - 0.5 * acc * td**2
    p[tau > 3 * phase_s] = p2 + p1
    return p


def test_position_sigma_rotates_translation_block() -> None:
    T = make_T(R_from_rpy(0.0, 0.0, math.pi / 2), np.array([0.5, -0.2, 0.7]))
    cov = np.diag([0.3, 0.3, 0.3, 0.002**2, 0.010**2, 0.003**2])  # big rotation block: unused
    np.testing.assert_allclose(an.position_sigma_g(T, cov), [0.010, 0.002, 0.003], atol=1e-12)
    stacked = an.position_sigma_g(np.stack([T, np.eye(4)]), np.stack([cov, cov]))
    np.testing.assert_allclose(stacked[1], [0.002, 0.010, 0.003], atol=1e-12)


def test_position_sigma_matches_sampled_right_perturbation() -> None:
    rng = np.random.default_rng(7)
    T = make_T(R_from_rpy(0.4, -0.3, 1.1), np.array([0.8, 0.1, 0.4]))
    L = rng.normal(size=(6, 6)) * 1e-3
    cov = L @ L.T + np.diag([1e-6] * 3 + [4e-6] * 3)
    xi = rng.multivariate_normal(np.zeros(6), cov, size=20_000)
    p = np.array([(T @ exp_se3(x))[:3, 3] for x in xi])
    np.testing.assert_allclose(an.position_sigma_g(T, cov), p.std(axis=0), rtol=0.03)


def test_ramp_speed_exact_with_jittered_stamps() -> None:
    rng = np.random.default_rng(3)
    t = np.sort(np.arange(0, 4, 0.005) + rng.uniform(-0.002, 0.002, 800))
    v = np.array([0.12, -0.05, 0.02])
    p = np.array([0.5, 0.1, 0.3]) + t[:, None] * v
    k = an.kinematics(t, p, rate_hz=100, smooth_s=0.05)
    np.testing.assert_allclose(k.speed, np.linalg.norm(v), rtol=1e-9)
    assert np.max(k.acc) < 1e-8
    assert k.t_v[0] >= t[0] and k.t_v[-1] <= t[-1]


def test_parabola_acceleration_exact() -> None:
    t = np.arange(0, 3, 0.002)
    p = np.stack([0.5 * 0.7 * t**2, np.zeros_like(t), 0.1 * t], axis=1)
    k = an.kinematics(t, p, rate_hz=200, smooth_s=0.04)
    np.testing.assert_allclose(k.a[:, 0], 0.7, atol=1e-7)
    np.testing.assert_allclose(k.v[:, 0], 0.7 * k.t_v, atol=1e-7)


@pytest.mark.parametrize("acc", [0.4, 0.15])
def test_motion_metrics_trapezoid_against_moving_marker(acc: float) -> None:
    """Table 4.1 numbers of a known profile: vmax = acc*1s, amax = acc, rel = vmax + 0.1."""
    t = np.arange(0, 6, 0.005)
    p_arm = np.stack([np.full_like(t, 0.6), trapezoid(t, acc), np.full_like(t, 0.4)], axis=1)
    tm = np.arange(0, 6, 0.01)
    ym = -0.1 * np.clip(tm - 1.5, 0, 2.0)  # -0.1 m/s from 1.5 to 3.5 s (covers the cruise)
    p_m = np.stack([np.full_like(tm, 0.8), ym, np.full_like(tm, 0.4)], axis=1)
    m = an.motion_metrics(t, p_arm, tm, p_m, rate_hz=100, smooth_s=0.05)
    assert m.max_arm_speed_mps == pytest.approx(acc, abs=1e-6)
    assert 2.0 <= m.t_max_arm_speed_s <= 3.0
    assert m.max_arm_acc_mps2 == pytest.approx(acc, abs=1e-6)
    assert m.max_rel_speed_mps == pytest.approx(acc + 0.1, abs=1e-6)
    assert 2.0 <= m.t_max_rel_speed_s <= 3.0
    same = an.motion_metrics(t, p_arm, t, p_arm)
    assert same.max_rel_speed_mps == pytest.approx(0.0, abs=1e-9)
    alone = an.motion_metrics(t, p_arm)
    assert math.isnan(alone.max_rel_speed_mps)


def test_smoothing_bounds_a_velocity_step() -> None:
    """A step of dv in velocity (a corner in position) shows as ~dv / window, not infinity."""
    t = np.arange(0, 2, 0.001)
    p = np.stack([np.where(t > 1, 0.3 * (t - 1), 0.0), 0 * t, 0 * t], axis=1)
    k = an.kinematics(t, p, rate_hz=100, smooth_s=0.1)
    assert np.max(k.speed) == pytest.approx(0.3, abs=1e-9)
    assert 0.3 / 0.3 < np.max(k.acc) <= 0.3 / 0.1 + 1e-9


def test_motion_onset() -> None:
    t = np.arange(0, 4, 0.01)
    p = np.stack([0 * t, 0.2 * np.clip(t - 1.3, 0, None), 0 * t], axis=1)
    assert an.motion_onset(t, p, speed_mps=0.05) == pytest.approx(1.3, abs=0.06)
    assert an.motion_onset(t, np.zeros((len(t), 3))) is None


def test_estimate_error_known_offsets() -> None:
    t_tr = np.arange(0, 5, 0.01)
    p_tr = np.stack([0.1 * t_tr, np.sin(t_tr), np.full_like(t_tr, 0.5)], axis=1)
    t = np.arange(0.5, 4.5, 0.02)
    truth = np.stack([0.1 * t, np.interp(t, t_tr, np.sin(t_tr)), np.full_like(t, 0.5)], axis=1)
    p = truth + [0.002, -0.005, 0.0]
    sigma = np.tile([0.010, 0.002, 0.003], (len(t), 1))
    ex, ey, ez = an.estimate_error(t, p, sigma, t_tr, p_tr)
    assert ex.rms_m == pytest.approx(0.002, abs=1e-9) and ex.within_2sigma == 1.0
    assert ey.mean_m == pytest.approx(-0.005, abs=1e-9) and ey.within_2sigma == 0.0
    assert ez.max_abs_m == pytest.approx(0.0, abs=1e-12) and ez.n == len(t)
    mask = t < 2.0
    assert an.estimate_error(t, p, sigma, t_tr, p_tr, mask)[0].n == int(mask.sum())
    outside = an.estimate_error(t + 10, p, sigma, t_tr, p_tr)  # no truth overlap
    assert outside[0].n == 0 and math.isnan(outside[0].rms_m)


def test_vision_timeline_counts() -> None:
    i = np.arange(60)
    t = i / 10
    ok = ~(((i >= 20) & (i < 25)) | np.isin(i, [40, 41]))
    reasons = ["occluded" if 20 <= k < 25 else "blur" if k in (40, 41) else "" for k in i]
    vt = an.vision_timeline(t, ok, reasons, bin_s=1.0)
    assert vt.total_ok == 53 and vt.total_fail == {"blur": 2, "occluded": 5}
    assert list(vt.ok) == [10, 10, 5, 10, 8, 10]
    assert list(vt.failures["occluded"]) == [0, 0, 5, 0, 0, 0]
    assert vt.success_rate == pytest.approx(53 / 60)
    unknown = an.vision_timeline(t[:3], np.array([True, False, False]), ["", "", "x"])
    assert unknown.total_fail == {"unknown": 1, "x": 1}
    with pytest.raises(ValueError):
        an.vision_timeline(t, ok, reasons, bin_s=0)


def test_strategy_segments_collapse_repeats() -> None:
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    s = ["idle", "idle", "watch", "watch", "stalk", "watch"]
    r = ["", "", "marker seen", "marker seen", "reliable", "lost"]
    segs = an.strategy_segments(t, s, r, t_end=4.0)
    assert [(g.start_s, g.end_s, g.strategy, g.reason) for g in segs] == [
        (0.0, 1.0, "idle", ""), (1.0, 2.0, "watch", "marker seen"),
        (2.0, 2.5, "stalk", "reliable"), (2.5, 4.0, "watch", "lost")]
    assert an.strategy_segments(np.zeros(0), [], [], 1.0) == []


def test_stage_latencies_ordered_and_end_to_end() -> None:
    base = 10**18
    ms = 1_000_000
    traces = [{"estimate": base + 150 * ms, "exposure": base, "image": base + 10 * ms,
               "detection": base + 30 * ms}]
    traces.append({"exposure": base + 33 * ms, "image": base + 45 * ms})
    traces.append({"exposure": base})  # nothing to difference
    lat = an.stage_latencies(traces)
    assert set(lat) == {"exposure -> image", "image -> detection", "detection -> estimate",
                        "exposure -> estimate"}
    np.testing.assert_allclose(lat["exposure -> image"], [10, 12])
    np.testing.assert_allclose(lat["detection -> estimate"], [120])
    np.testing.assert_allclose(lat["exposure -> estimate"], [150])
    odd = an.stage_latencies([{"exposure": base, "zz_custom": base + 5 * ms}])
    assert list(odd) == ["exposure -> zz_custom"]


def test_stage_latencies_place_the_nodes_receipts_in_the_pipeline() -> None:
    """A setpoint's trace as the nodes stamp it (receipts included): every hop in order, no
    negative pair (a receipt sorted after the setpoint gave "setpoint -> image_rx" < 0)."""
    ms = 1_000_000
    t = {"exposure": 0, "image": 150, "image_rx": 151, "detection": 156, "fusion_rx": 157,
         "estimate": 160, "estimate_rx": 161, "setpoint": 163}
    lat = an.stage_latencies([{k: v * ms for k, v in t.items()}])
    keys = list(t)
    assert set(lat) == {f"{a} -> {b}" for a, b in zip(keys[:-1], keys[1:], strict=True)} | {
        "exposure -> setpoint"}
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        np.testing.assert_allclose(lat[f"{a} -> {b}"], [t[b] - t[a]])


def test_stage_latencies_count_each_result_once() -> None:
    """Estimates coasting on one old frame count that frame once, at its first estimate."""
    ms = 1_000_000
    rng = np.random.default_rng(7)
    traces, truth = [], []
    for f in range(20):  # a frame every 33 ms, detected 5 ms later, 40 estimates per frame
        t_det = f * 33 * ms + 5 * ms
        first_est = t_det + int(rng.integers(1, 4)) * ms
        truth.append((first_est - t_det) / ms)
        for j in range(40):  # the coasting ones grow older and older
            traces.append({"detection": t_det, "estimate": first_est + j * 5 * ms})
    rng.shuffle(traces)  # arrival order must not matter
    lat = an.stage_latencies(traces)
    np.testing.assert_allclose(np.sort(lat["detection -> estimate"]), np.sort(truth))
    assert lat["detection -> estimate"].max() < 4  # not the 200 ms age of a coasting estimate


def test_summary_histogram_memory() -> None:
    s = an.summarize(np.array([1.0, 2.0, 3.0, np.nan, 100.0]))
    assert s.n == 4 and s.max == 100.0 and s.p50 == pytest.approx(2.5)
    assert an.summarize(np.zeros(0)).n == 0
    edges, counts, other = an.histogram_from_counts({"100": 5, "0": 10, "50": 100, "over": 1})
    assert list(edges[:3]) == [0, 50, 100] and list(counts) == [10, 100, 5, 1]
    assert other == ["over"] and math.isnan(edges[3])
    t = np.arange(0, 120, 1.0)
    tr = an.memory_trend("x", t, 50 + t / 60 * 3.0)
    assert tr.slope_mb_per_min == pytest.approx(3.0) and tr.start_mb == 50.0
    assert an.memory_trend("y", np.zeros(0), np.zeros(0)).n == 0


def test_bad_input_is_rejected_or_skipped() -> None:
    with pytest.raises(ValueError):
        an.resample_uniform(np.arange(3.0), np.zeros((3, 3)), 0.0)
    t = np.array([0.0, 0.01, 0.01, np.nan, 0.03, 0.04])
    p = np.array([[0.0], [0.01], [0.01], [5.0], [np.nan], [0.04]])
    tu, pu = an.resample_uniform(t, p, 100.0)
    np.testing.assert_allclose(pu[:, 0], tu, atol=1e-12)  # NaN rows and duplicates dropped
    k = an.kinematics(np.array([0.0, 0.01]), np.zeros((2, 3)))
    assert k.v.shape == (0, 3)
    assert math.isnan(an.motion_metrics(np.array([0.0]), np.zeros((1, 3))).max_arm_speed_mps)
