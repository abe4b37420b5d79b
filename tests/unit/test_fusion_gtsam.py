"""GTSAM fusion, EKF and vision-only on seeded simulated data with known truth."""

import numpy as np
import pytest

from duav.fusion import FusionConfig, make_estimator
from duav.fusion.gtsam_fusion import GtsamFusion
from duav.fusion.simdata import Scenario, occlusion_errors, run, tracking_mask
from duav.geometry import inv, log_so3
from duav.sim.drone import DroneConfig, DroneSim
from duav.sim.imu import ImuConfig


def _rmse(rec, sc):
    m = tracking_mask(rec, sc)
    return float(np.sqrt(np.mean(np.sum(rec.err_p[m] ** 2, axis=1))))


def _scenario(motion="hover", seed=0, **kw):
    kw.setdefault("duration_s", 10.0)
    return Scenario(drone=DroneConfig(motion=motion, seed=seed, y_move_hold_s=1.5),
                    imu=ImuConfig(seed=seed), seed=seed, **kw)


def test_transform_chain_uses_exposure_time_arm_pose():
    sc = _scenario(arm_moving=True, arm_amplitude_m=0.15, arm_period_s=1.0)
    f = GtsamFusion(FusionConfig())
    drone = DroneSim(sc.drone, sc.t0_ns)
    for k in range(1000):
        t = k * 0.002
        f.on_arm_state(sc.t0_ns + int(t * 1e9), sc.g_T_h(t))
    t_exp = 1.2345
    e_ns = sc.t0_ns + int(t_exp * 1e9)
    truth = drone.truth(e_ns)
    c_T_m = inv(sc.g_T_h(t_exp) @ sc.h_T_c) @ truth.g_T_m
    lifted = f._lift(e_ns, c_T_m, np.eye(6) * 1e-6)
    # arm pose interpolated between 2 ms samples: geodesic vs true path differs by ~1e-6
    assert np.linalg.norm(lifted.g_T_i[:3, 3] - truth.g_T_i[:3, 3]) < 2e-5
    assert np.linalg.norm(log_so3(lifted.g_T_i[:3, :3].T @ truth.g_T_i[:3, :3])) < 1e-4
    # and the latest arm pose would have been wrong by centimetres
    wrong = sc.g_T_h(1.998) @ sc.h_T_c @ c_T_m
    assert np.linalg.norm(wrong[:3, 3] - truth.g_T_m[:3, 3]) > 0.02


@pytest.mark.parametrize("motion", ["hover", "y_move"])
def test_gtsam_converges_to_truth(motion):
    sc = _scenario(motion, arm_moving=True)
    rec = run(make_estimator(FusionConfig()), sc)
    assert _rmse(rec, sc) < 2.5e-3
    m = tracking_mask(rec, sc)
    assert np.degrees(np.sqrt(np.mean(rec.err_r[m] ** 2))) < 0.3
    assert rec.reliable[m].all()
    inside = np.abs(rec.err_p[m]) < 2 * rec.sig_p[m]
    assert 0.85 < inside.mean() <= 1.0


def test_occlusion_error_grows_but_stays_bounded():
    sc = _scenario("hover", duration_s=13.0, occlusions=[(6.0, 3.0)])
    rec = run(make_estimator(FusionConfig()), sc)
    errs = occlusion_errors(rec, sc, at_s=(1.0, 2.0, 3.0))
    assert errs[1.0][0] < 0.01 and errs[2.0][0] < 0.03 and errs[3.0][0] < 0.08
    after = (rec.t_s > 11.5)
    assert np.max(np.linalg.norm(rec.err_p[after], axis=1)) < 0.005  # recovered


def test_late_and_out_of_order_vision():
    sc = _scenario("y_move")
    held = []

    def swap(kind, payload):  # deliver every 4th vision result after the next one
        if kind != "vision":
            return [(kind, payload)]
        if payload[0] // 33_333_333 % 4 == 1 and not held:
            held.append(payload)
            return []
        out = [(kind, payload)] + [("vision", held.pop())] if held else [(kind, payload)]
        return out

    f = make_estimator(FusionConfig())
    rec = run(f, sc, inject=swap)
    assert rec.counters["vision_out_of_order"] > 20
    assert rec.counters["vision_fused"] > 250
    assert _rmse(rec, sc) < 2.5e-3


def test_straddling_sample_split_is_exact():
    f = GtsamFusion(FusionConfig())
    rng = np.random.default_rng(0)
    t0 = 10**12
    for k in range(50):
        f.on_imu(t0 + k * 5_000_000, np.array([0, 0, 9.8]) + rng.normal(0, 0.3, 3),
                 rng.normal(0, 0.2, 3))
    n = len(f._imu_t)
    ta, te, tb = t0 + 12_000_000, t0 + 101_700_000, t0 + 200_300_000  # between samples
    segs = list(f._segments(ta, te, n))
    assert sum(s[2] for s in segs) == pytest.approx((te - ta) * 1e-9, abs=1e-15)
    assert segs[-1][3] == te
    import gtsam
    b = gtsam.imuBias.ConstantBias()
    whole = f._preintegrate(ta, tb, n, b)
    p1, p2 = f._preintegrate(ta, te, n, b), f._preintegrate(te, tb, n, b)
    nav0 = gtsam.NavState(gtsam.Pose3(), np.array([0.1, 0.0, 0.0]))
    two = p2.predict(p1.predict(nav0, b), b)
    one = whole.predict(nav0, b)
    # split at the exposure == one integration (up to the 2nd-order rotation coupling)
    assert np.allclose(two.pose().matrix(), one.pose().matrix(), atol=1e-5)
    assert np.allclose(two.velocity(), one.velocity(), atol=5e-5)
    # control: dropping the straddling part (stopping at the sample before) is visibly off
    p1s = f._preintegrate(ta, t0 + 100_000_000, n, b)
    short = p2.predict(p1s.predict(nav0, b), b)
    assert not np.allclose(short.velocity(), one.velocity(), atol=2e-4)


def test_bad_inputs_counted_no_crash_no_jump():
    sc = _scenario("hover", duration_s=12.0)
    t0 = sc.t0_ns

    def bad(kind, payload):
        if kind == "imu":
            s, truth = payload
            t = (s.stamp_ns - t0) * 1e-9
            k = round(t * 200)
            if k % 97 == 0:  # NaN sample
                s2 = type(s)(s.stamp_ns, s.accel_i * np.nan, s.gyro_i, s.q_w_i)
                return [(kind, (s2, truth))]
            if k % 89 == 0:  # duplicate and backwards stamps
                s_back = type(s)(s.stamp_ns - 7_000_000, s.accel_i, s.gyro_i, s.q_w_i)
                return [(kind, payload), (kind, payload), (kind, (s_back, truth))]
            if 6.0 <= t < 6.08:  # short gap (bridged)
                return []
        if kind == "vision":
            e = (payload[0] - t0) * 1e-9
            if payload[1] and 4.0 <= e < 4.05:  # a pose 30 cm off
                T = payload[2].copy()
                T[0, 3] += 0.3
                return [(kind, (payload[0], True, T, payload[3], ""))]
            if payload[1] and 5.0 <= e < 5.04:  # garbage covariance
                return [(kind, (payload[0], True, payload[2], -np.eye(6), ""))]
        if kind == "arm":
            t = (payload[0] - t0) * 1e-9
            if 8.0 <= t < 8.2:  # arm-state history hole
                return []
        return [(kind, payload)]

    f = make_estimator(FusionConfig())
    rec = run(f, sc, inject=bad)
    c = rec.counters
    for key in ("imu_nonfinite", "imu_duplicate", "imu_backwards", "imu_gap", "vision_gated",
                "vision_invalid", "arm_history_missing"):
        assert c[key] > 0, key
    assert c["imu_gap_reset"] == 0 and c["reinit"] == 0
    m = rec.t_s > 3.0
    assert np.max(np.linalg.norm(rec.err_p[m], axis=1)) < 0.01
    steps = np.linalg.norm(np.diff(rec.err_p[m], axis=0), axis=1)
    assert steps.max() < 0.003  # no jump in the output
    assert _rmse(rec, sc) < 2.5e-3


def test_long_imu_gap_reinitialises_cleanly():
    sc = _scenario("hover", duration_s=10.0)
    t0 = sc.t0_ns

    def gap(kind, payload):
        if kind == "imu" and 5.0 <= (payload[0].stamp_ns - t0) * 1e-9 < 5.8:
            return []
        return [(kind, payload)]

    f = make_estimator(FusionConfig())
    rec = run(f, sc, inject=gap)
    assert rec.counters["imu_gap_reset"] == 1 and rec.counters["init"] == 2
    after = rec.t_s > 7.5
    assert np.max(np.linalg.norm(rec.err_p[after], axis=1)) < 0.005


def test_no_usable_frame_for_longer_than_the_imu_buffer_reinitialises():
    """No usable frame for longer than the IMU buffer, though too few failures to be 'lost'
    (a restarted camera or KRC: a few failed detections, then nothing; the arm moving): the
    newest keyframe can no longer be bridged by the IMU, so the smoother re-initialises
    from the next poses instead of refusing every frame for good ('vision_no_imu')."""
    sc = _scenario("hover", duration_s=15.0)
    t0 = sc.t0_ns
    cfg = FusionConfig()
    n = [0]

    def outage(kind, payload):
        if kind == "vision" and 5.0 <= (payload[0] - t0) * 1e-9 < 5.0 + cfg.imu_buffer_s + 1.5:
            n[0] += 1  # one failed detection in three frames, the rest never arrive
            return [] if n[0] % 3 else [(kind, (payload[0], False, None, None, "dot_count"))]
        return [(kind, payload)]

    rec = run(make_estimator(cfg), sc, inject=outage)
    assert rec.counters["lost"] == 0 and rec.counters["reinit_stale"] == 1, rec.counters
    t = rec.t_s
    back = t > 5.0 + cfg.imu_buffer_s + 1.5 + 2.5
    assert rec.reliable[back].all()
    assert np.max(np.linalg.norm(rec.err_p[back], axis=1)) < 0.005


def test_lost_after_long_failure_then_recovers():
    sc = _scenario("hover", duration_s=16.0, occlusions=[(5.0, 4.5)])
    rec = run(make_estimator(FusionConfig()), sc)
    assert rec.counters["lost"] == 1
    t = rec.t_s
    assert not rec.reliable[(t > 8.5) & (t < 9.5)].any()
    assert rec.reliable[t > 13.0].all()
    assert np.max(np.linalg.norm(rec.err_p[t > 12.0], axis=1)) < 0.005


@pytest.mark.parametrize("estimator,bound", [("ekf", 6e-3), ("vision_only", 6e-3)])
def test_baselines_same_api(estimator, bound):
    sc = _scenario("hover")
    f = make_estimator(FusionConfig(estimator=estimator))
    rec = run(f, sc)
    assert _rmse(rec, sc) < bound
    assert rec.counters["vision_fused"] > 250
    assert set(rec.status) <= {"init", "tracking", "coasting", "lost"}


def test_gtsam_beats_ekf_in_occlusion():
    sc = _scenario("hover", duration_s=12.0, occlusions=[(6.0, 2.0)])
    g = occlusion_errors(run(make_estimator(FusionConfig()), sc), sc, at_s=(2.0,))[2.0][0]
    e = occlusion_errors(run(make_estimator(FusionConfig(estimator="ekf")), sc), sc,
                         at_s=(2.0,))[2.0][0]
    assert g < 0.5 * e


def _hold_back_every(nth: int):
    """An ``inject`` that delivers every nth frame one frame late (out of order)."""
    state = {"n": 0, "held": None}

    def inject(kind, payload):
        if kind != "vision":
            return [(kind, payload)]
        state["n"] += 1
        out = [(kind, payload)]
        if state["held"] is not None:
            out.append(("vision", state["held"]))
            state["held"] = None
        elif state["n"] % nth == 0:
            state["held"] = payload
            return []
        return out

    return inject


def test_smoother_compaction_keeps_memory_flat_and_the_estimate_unchanged():
    """iSAM2 never frees a marginalised factor's slot; the rebuild from the live factors
    bounds the slots, keeps late frames insertable mid-chain and changes the estimate by
    far less than its own error."""
    sc = _scenario("hover", seed=3, duration_s=8.0, arm_moving=True)
    plain = GtsamFusion(FusionConfig(compact_slots=10**9))
    compact = GtsamFusion(FusionConfig(compact_slots=150))
    rec_p = run(plain, sc, inject=_hold_back_every(7))
    rec_c = run(compact, sc, inject=_hold_back_every(7))
    assert compact.counters["smoother_compactions"] >= 2
    assert compact.counters["vision_out_of_order"] > 20
    assert compact.counters["vision_fused"] == plain.counters["vision_fused"]
    assert compact._smoother.getFactors().size() < 150 + 40
    assert plain._smoother.getFactors().size() > 450
    n = min(len(rec_p.t_s), len(rec_c.t_s))
    assert np.array_equal(rec_p.t_s[:n], rec_c.t_s[:n])
    m = tracking_mask(rec_c, sc)[:n]
    diff = np.linalg.norm(rec_p.err_p[:n] - rec_c.err_p[:n], axis=1)[m]
    assert float(np.max(diff)) < 5e-4
    assert _rmse(rec_c, sc) < 2.5e-3
