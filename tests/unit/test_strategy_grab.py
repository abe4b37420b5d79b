"""Issue 11 item 2: an honest grab decision.

The grabber closes only when the predicted error at the grab time -- mean + 2 sigma, sigma
the RMS of the error from the estimate's covariance and the arm's own tracking error -- is
inside the grabber's tolerance (1 cm, 5 deg); otherwise the attempt is aborted and retried.
Judged against simulation truth: the strategy's SUCCESS agrees with truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.strategy import StrategyConfig, StrategyOperator
from duav.strategy.catch import CatchPlanner
from duav.strategy.closed_loop import gusting_hover, marker_pose, run_closed_loop
from duav.strategy.types import Estimate

TOL_M, TOL_RAD = 0.01, math.radians(5.0)


def _cov(sig_pos_m: float, sig_ang_rad: float = 0.005) -> np.ndarray:
    return np.diag([sig_ang_rad**2] * 3 + [sig_pos_m**2] * 3)


def _biased(offset_m: np.ndarray, cov: np.ndarray):
    """Estimate = truth + a constant offset, reported with covariance ``cov``."""
    def fn(t, g_T_m, v, g_T_h):
        T = np.array(g_T_m)
        T[:3, 3] += offset_m
        return {"g_T_m": T, "v_g": v, "cov": cov, "reliable": True, "vision_age_s": 0.05}
    return fn


def _truth_ok(err: tuple[float, float]) -> bool:
    return err[0] <= TOL_M and err[1] <= TOL_RAD


def test_too_uncertain_an_estimate_is_never_grabbed_attempts_abort_and_retry() -> None:
    cfg = StrategyConfig(max_catch_attempts=3)
    op = StrategyOperator(cfg)
    # sigma 4 mm per axis: RMS of the error norm 6.9 mm, 2 sigma = 13.9 mm > 1 cm
    log = run_closed_loop(op, gusting_hover([0.70, 0.0, 0.50], [0.005] * 3, [0.3] * 3,
                                            [0.0, 1.0, 2.0]), 40.0, cfg.g_T_spot(),
                          estimate_fn=_biased(np.zeros(3), _cov(0.004)))
    assert len(log.outcomes) == 3, log.events()
    for o in log.outcomes:
        assert not o.grabbed and not o.success
        assert o.reason.startswith("aborted before the grab"), o.reason
        assert o.sigma_pos_m > 0.0069
    assert op.counters.grabs_aborted == 3
    ev = log.events()
    assert ev[-1][1] == "idle" and "3 failed attempts, giving up" in ev[-1][2]
    assert sum(1 for e in ev if e[:2] == ("catch", "prey")) == 2  # retried in between


def test_strategy_verdict_agrees_with_truth_over_seeded_grabs() -> None:
    """Seeded estimators whose error matches the covariance they report: every grab the
    strategy declares a SUCCESS is within the tolerance against truth."""
    rng = np.random.default_rng(20261216)
    grabs, agree = 0, 0
    for k in range(12):
        # per axis; the largest near the edge: 2.5 (grab_sigma_k) x sqrt(3) x 2 mm = 8.7 mm
        sig = (0.001, 0.0015, 0.002)[k % 3]
        offset = sig * rng.standard_normal(3)
        amp = rng.uniform(0.003, 0.015, 3)
        cfg = StrategyConfig()
        op = StrategyOperator(cfg)
        log = run_closed_loop(
            op, gusting_hover([0.70, 0.0, 0.50], amp, rng.uniform(0.2, 0.4, 3),
                              rng.uniform(0, 6.28, 3)),
            25.0, cfg.g_T_spot(), arm_tau_s=0.03, estimate_fn=_biased(offset, _cov(sig)))
        for o, err in zip(log.outcomes, log.true_errors, strict=True):
            if o.grabbed:
                grabs += 1
                agree += int(o.success == _truth_ok(err))
    assert grabs >= 10
    assert agree / grabs >= 0.99, (agree, grabs)


def test_an_overconfident_estimator_is_caught_by_the_same_check() -> None:
    """The agreement test can fail: an estimate 9 mm off that claims 0.3 mm gets grabbed
    and truth disagrees (the strategy cannot know better than its estimator)."""
    cfg = StrategyConfig()
    op = StrategyOperator(cfg)
    log = run_closed_loop(op, gusting_hover([0.70, 0.0, 0.50], [0.003] * 3, [0.3] * 3,
                                            [0.0, 1.0, 2.0]), 25.0, cfg.g_T_spot(),
                          estimate_fn=_biased(np.array([0.0, 0.009, 0.006]), _cov(0.0003)))
    o, err = log.outcomes[0], log.true_errors[0]
    assert o.grabbed and o.success and not _truth_ok(err)


def _planner(cfg: StrategyConfig, sig: float, v_m: np.ndarray) -> tuple[CatchPlanner, int]:
    t0 = 10**12
    T = marker_pose([0.7, 0.0, 0.5])
    P = _cov(sig)
    est = Estimate(t0, T, v_m, P, True, 0.05, sig, 0.005)
    return CatchPlanner(cfg, est, t0), t0


def test_grab_prediction_moves_flange_and_marker_to_the_grab_time() -> None:
    cfg = StrategyConfig(grab_latency_s=0.1, arm_sigma_m=0.0, arm_sigma_rad=0.0,
                         grab_accel_mps2=0.0)
    c, t0 = _planner(cfg, 0.001, np.array([0.0, 0.02, 0.0]))
    g_T_h = c.saved.g_T_m @ np.diag([1.0, -1.0, -1.0, 1.0])  # docked now
    # the flange stands still, the marker moves 2 cm/s: 2 mm apart at the grab
    gp = c.grab_prediction(t0, g_T_h, t0, np.zeros(3), None)
    assert abs(gp.pos_err_m - 0.002) < 1e-9
    assert abs(gp.sigma_pos_m - math.sqrt(3) * 0.001) < 1e-9  # RMS of the error norm
    assert gp.ok  # 2 + 2 x 1.73 mm < 10 mm
    # moving with it: no error
    assert c.grab_prediction(t0, g_T_h, t0, np.array([0.0, 0.02, 0.0]), None).pos_err_m < 1e-9
    # a 4 mm sigma is refused even when the mean is perfect
    c4, _ = _planner(cfg, 0.004, np.zeros(3))
    gp4 = c4.grab_prediction(t0, g_T_h, t0, np.zeros(3), None)
    assert gp4.pos_err_m < 1e-9 and not gp4.ok
    # the arm's own tracking error counts
    cfg_arm = StrategyConfig(arm_sigma_m=0.003)
    ca, _ = _planner(cfg_arm, 0.0005, np.zeros(3))
    assert not ca.grab_prediction(t0, g_T_h, t0, np.zeros(3), None).ok


def test_an_old_estimate_cannot_make_a_grab_look_certain() -> None:
    """The real graph (kill-drone_sim-catch, seed 504): the IMU's simulator was killed in
    Catch, the fusion fell silent, and 0.3 s later the strategy grabbed on its last estimate
    ("3.0 mm + 2 x 2.6 mm") while truth was 17.7 mm off (the drone still decelerating). The
    estimate's covariance propagated to the grab now carries the unmodelled acceleration
    over the estimate's age (grab_accel_mps2): an old estimate is refused, a fresh one
    (the IMU's 5 ms) barely changes."""
    cfg = StrategyConfig(arm_sigma_m=0.0, arm_sigma_rad=0.0)
    c, t0 = _planner(cfg, 0.001, np.zeros(3))
    g_T_h = c.saved.g_T_m @ np.diag([1.0, -1.0, -1.0, 1.0])  # docked on the estimate
    fresh = c.grab_prediction(t0 + 5_000_000, g_T_h, t0 + 5_000_000, np.zeros(3), None)
    assert fresh.ok
    assert fresh.sigma_pos_m - math.sqrt(3) * 0.001 < 1e-5  # + 0.01 mm at most
    old = c.grab_prediction(t0 + 300_000_000, g_T_h, t0 + 300_000_000, np.zeros(3), None)
    assert old.pos_err_m < 1e-9 and not old.ok  # a perfect mean, but 45 mm of doubt
    assert old.sigma_pos_m >= 0.5 * 1.0 * 0.3**2
    # with a lower floor (0.25 m/s^2, tried on the graph and not kept) still refused
    c25, _ = _planner(StrategyConfig(arm_sigma_m=0.0, arm_sigma_rad=0.0,
                                     grab_accel_mps2=0.25), 0.001, np.zeros(3))
    old25 = c25.grab_prediction(t0 + 300_000_000, g_T_h, t0 + 300_000_000, np.zeros(3), None)
    assert not old25.ok and old25.sigma_pos_m >= 0.011
    # an oscillating drone's acceleration passes through zero; its RMS counts
    osc = c.grab_prediction(t0 + 100_000_000, g_T_h, t0 + 100_000_000, np.zeros(3),
                            np.zeros(3), 3.0)
    assert osc.sigma_pos_m >= 0.5 * 3.0 * 0.1**2 and not osc.ok
    # a measured acceleration above the floor counts as it is
    hard = c.grab_prediction(t0 + 100_000_000, g_T_h, t0 + 100_000_000, np.zeros(3),
                             np.array([0.0, 0.0, 4.0]))
    assert hard.sigma_pos_m >= 0.5 * 4.0 * 0.1**2


def test_the_operator_measures_the_rms_of_an_oscillating_acceleration() -> None:
    """A drone swinging at 0.5 Hz, 4 cm (a strong gust): its acceleration's RMS is
    A w^2 / sqrt(2) = 0.28 m/s^2, though the filtered acceleration passes through zero
    twice a period -- the grab's unmodelled motion is the RMS, not the momentary value."""
    from duav.strategy import StrategyOperator
    from duav.strategy.closed_loop import marker_pose

    op = StrategyOperator(StrategyConfig())
    amp, w = 0.04, 2 * math.pi * 0.5
    cov = np.diag([0.01**2] * 3 + [0.001**2] * 3)
    t0 = 10**12
    for k in range(1200):  # 6 s at the IMU's 200 Hz
        t = k * 0.005
        p = [0.7, amp * math.sin(w * t), 0.5]
        v = np.array([0.0, amp * w * math.cos(w * t), 0.0])
        op.on_estimate(t0 + k * 5_000_000, marker_pose(p), v, cov, True, 0.05)
    rms = math.sqrt(op._acc_ms)
    assert rms == pytest.approx(amp * w * w / math.sqrt(2), rel=0.2), rms
    assert rms > 0.25  # above a calm drone's floor: the oscillation's own size counts
