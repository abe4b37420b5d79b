"""Catch (thesis 2.2.1) beyond the thesis: moving and gusting targets caught within 1 cm of
simulation truth in an in-process closed loop; timeouts and aborts reported as failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.strategy import Strategy, StrategyConfig, StrategyOperator, catch_error
from duav.strategy.closed_loop import (
    constant_velocity,
    gusting_hover,
    marker_pose,
    run_closed_loop,
)

COV = np.diag([0.01**2] * 3 + [0.001**2] * 3)  # a fused estimate close in: ~1 mm
SCENE_TOL_M = 0.01  # the thesis's magnetic grabber (shared scene conventions)


def _run(marker, cfg: StrategyConfig, arm_tau_s: float = 0.0, duration_s: float = 20.0,
         **kw):
    op = StrategyOperator(cfg)
    return op, run_closed_loop(op, marker, duration_s, cfg.g_T_spot(), arm_tau_s=arm_tau_s,
                               **kw)


@pytest.mark.parametrize("aim", ["saved", "tracked"])
@pytest.mark.parametrize("arm_tau_s", [0.0, 0.05])
@pytest.mark.parametrize("v_g", [(0.0, 0.0, 0.0), (0.0, 0.02, 0.0), (-0.005, 0.03, 0.01)])
def test_catch_constant_velocity_target_within_1cm_of_truth(aim, arm_tau_s, v_g) -> None:
    p0 = np.array([0.72, -0.15 if v_g[1] else 0.0, 0.48])
    cfg = StrategyConfig(catch_aim=aim)
    _, log = _run(constant_velocity(p0, np.array(v_g)), cfg, arm_tau_s)
    assert len(log.outcomes) == 1, log.events()
    o = log.outcomes[0]
    assert o.success, o.reason
    pos, ang = log.true_errors[0]
    assert pos <= SCENE_TOL_M and ang <= cfg.grab_tol_rad
    assert o.duration_s < 2.0  # "approached fast"
    assert log.events()[-1][:2] == ("catch", "idle")


def _imu_after_vision_loss(bias_mps2: float, min_dist_m: float, h_T_c: np.ndarray):
    """Estimate model of the fusion node: vision fails when the camera is closer than
    ``min_dist_m`` (thesis: < 20 cm); from then on the estimate is IMU-propagated and drifts
    as 0.5 * bias * t^2; vision_age_s grows accordingly."""
    state: dict[str, float | None] = {"lost_t": None}

    def fn(t, g_T_m, v, g_T_h):
        cam = (g_T_h @ h_T_c)[:3, 3]
        if state["lost_t"] is None and np.linalg.norm(cam - g_T_m[:3, 3]) < min_dist_m:
            state["lost_t"] = t
        T = np.array(g_T_m)
        age = 0.05
        if state["lost_t"] is not None:
            dt = t - state["lost_t"]
            T[:3, 3] += 0.5 * bias_mps2 * dt**2 * np.array([0.0, 1.0, 0.0])
            age += dt
        return {"g_T_m": T, "v_g": v, "cov": COV, "reliable": True, "vision_age_s": age}

    return fn


GUST = gusting_hover([0.70, 0.0, 0.50], [0.01, 0.02, 0.015], [0.3, 0.4, 0.25], [0.0, 1.0, 2.0])


@pytest.mark.parametrize("min_vision_dist_m", [0.0, 0.20])
@pytest.mark.parametrize("arm_tau_s", [0.0, 0.05])
def test_catch_gusting_hover_tracked_with_imu_only_close_in(arm_tau_s: float,
                                                            min_vision_dist_m: float) -> None:
    # vision fails below 20 cm (thesis) whatever the strategy's own rule says; the operator
    # knows its arm's lag (a first-order lag of tau lags a ramp by tau)
    cfg = StrategyConfig(catch_aim="tracked", catch_min_vision_dist_m=min_vision_dist_m,
                         arm_lag_s=arm_tau_s)
    _, log = _run(GUST, cfg, arm_tau_s, duration_s=30.0,
                  estimate_fn=_imu_after_vision_loss(0.05, 0.20, cfg.h_T_c()))
    assert len(log.outcomes) == 1, log.events()
    assert log.outcomes[0].success, log.outcomes[0].reason
    pos, ang = log.true_errors[0]
    assert pos <= SCENE_TOL_M and ang <= cfg.grab_tol_rad


def test_saved_mode_refuses_to_catch_an_unpredictable_gusting_target() -> None:
    """With the thesis's saved pose the whole approach is blind: the acceleration check keeps
    the machine in Prey instead of attempting a catch it would miss."""
    cfg = StrategyConfig(catch_aim="saved")
    strong = gusting_hover([0.70, 0.0, 0.50], [0.02, 0.04, 0.03], [0.5, 0.6, 0.4], [0, 1, 2])
    _, log = _run(strong, cfg, duration_s=12.0)
    assert "prey" in log.strategies()
    assert "catch" not in log.strategies()
    # the same operator catches the same hover without the gust
    _, calm = _run(constant_velocity(np.array([0.70, 0.0, 0.50]), np.zeros(3)), cfg,
                   duration_s=12.0)
    assert "catch" in calm.strategies() and calm.outcomes[0].success


def test_catch_relies_on_prediction_not_on_new_vision_in_saved_mode() -> None:
    """Thesis: the last known pose is saved, new measurements are disregarded.  A wild
    estimate during the approach does not move the aim."""
    cfg = StrategyConfig(catch_aim="saved")
    state = {"in_catch": False}
    op = StrategyOperator(cfg)

    def est(t, g_T_m, v, g_T_h):
        T = np.array(g_T_m)
        if op.strategy is Strategy.CATCH:
            state["in_catch"] = True
            T[:3, 3] += [0.0, 0.1, 0.0]  # vision below 20 cm: garbage
        return {"g_T_m": T, "v_g": v, "cov": COV, "reliable": True, "vision_age_s": 0.05}

    log = run_closed_loop(op, constant_velocity(np.array([0.7, 0.0, 0.5]), np.zeros(3)), 20.0,
                          cfg.g_T_spot(), estimate_fn=est)
    assert state["in_catch"]
    assert log.true_errors and log.true_errors[0][0] <= SCENE_TOL_M
    # judged against the (garbage) latest estimate, the operator reports the disagreement
    assert not log.outcomes[0].success and log.outcomes[0].reference == "estimate"
    assert log.outputs[-1].counters.catch_estimates_ignored > 0


def _drive_to_catch(cfg: StrategyConfig, p: np.ndarray):
    op = StrategyOperator(cfg)
    op.request({"cmd": "start"})
    g_T_h = cfg.g_T_spot()
    now = 1_000_000_000_000
    for _ in range(2000):
        now += 10_000_000
        op.on_arm_state(now, g_T_h)
        op.on_estimate(now, marker_pose(p), np.zeros(3), COV, True, 0.05)
        out = op.step(now)
        if out.g_T_s is not None:
            g_T_h = np.array(out.g_T_s)
        if out.strategy is Strategy.CATCH:
            return op, g_T_h, now
    raise AssertionError("catch not reached in 20 s")


def test_catch_timeout_is_a_failure_then_retreat_then_idle() -> None:
    cfg = StrategyConfig(catch_timeout_s=1.0, retreat_timeout_s=0.5, after_failed_catch="idle")
    p = np.array([0.7, 0.0, 0.5])
    op, g_T_h, now = _drive_to_catch(cfg, p)
    outcome = None
    events = []
    for _ in range(400):  # the arm is stuck: it never follows the setpoints
        now += 10_000_000
        op.on_arm_state(now, g_T_h)
        op.on_estimate(now, marker_pose(p), np.zeros(3), COV, True, 0.05)
        out = op.step(now)
        events += out.events
        outcome = outcome or out.catch_outcome
        if out.strategy is Strategy.IDLE:
            break
    assert outcome is not None and not outcome.success
    assert outcome.reason.startswith("timeout")
    assert outcome.duration_s == pytest.approx(1.0, abs=0.02)
    assert outcome.pos_err_m == pytest.approx(catch_error(g_T_h, marker_pose(p))[0], abs=1e-9)
    assert [(e.from_strategy, e.to_strategy) for e in events] == [(Strategy.CATCH, Strategy.IDLE)]
    assert "failure" in events[0].reason and "retreat timed out" in events[0].reason
    assert op.counters.catches_failure == 1 and op.counters.catches_success == 0


def test_catch_aim_leaving_the_space_aborts() -> None:
    cfg = StrategyConfig(catch_aim="tracked", catch_gate_m=1.0)
    p = np.array([0.7, 0.0, 0.5])
    op, g_T_h, now = _drive_to_catch(cfg, p)
    outcome = None
    for _ in range(100):  # the drone is blown away from the arm; the arm is stuck
        now += 10_000_000
        p = p + np.array([0.004, 0.0, 0.0])
        op.on_arm_state(now, g_T_h)
        op.on_estimate(now, marker_pose(p), np.array([0.4, 0.0, 0.0]), COV, True, 0.05)
        out = op.step(now)
        outcome = outcome or out.catch_outcome
        if outcome:
            break
    assert outcome is not None and not outcome.success
    assert "left the reachable space" in outcome.reason


def test_predicted_aim_leads_a_moving_marker() -> None:
    cfg = StrategyConfig()
    p = np.array([0.7, -0.1, 0.5])
    op, g_T_h, now = _drive_to_catch(cfg, p)
    c = op._catch
    assert c is not None
    # replace the saved estimate's velocity: aim must lead the marker by v * tau
    v = np.array([0.0, 0.05, 0.0])
    object.__setattr__(c.saved, "v_g", v)
    aim, g_T_m_now = c.aim(now, g_T_h)
    dist = np.linalg.norm(g_T_h[:3, 3] - g_T_m_now[:3, 3])
    tau = dist / cfg.v_max_catch_mps + 1.0 / cfg.k_p_catch + cfg.arm_lag_s
    assert cfg.arm_lag_s > 0.0
    np.testing.assert_allclose(aim[:3, 3] - g_T_m_now[:3, 3], v * tau, atol=1e-9)
    assert math.isclose(catch_error(aim, g_T_m_now)[1], 0.0, abs_tol=1e-6)


def _stuck_arm_attempts(cfg: StrategyConfig, max_steps: int):
    """Drive to Catch, then keep the arm stuck so every attempt times out."""
    p = np.array([0.7, 0.0, 0.5])
    op, g_T_h, now = _drive_to_catch(cfg, p)
    outcomes, events = [], []
    for _ in range(max_steps):
        now += 10_000_000
        op.on_arm_state(now, g_T_h)
        op.on_estimate(now, marker_pose(p), np.zeros(3), COV, True, 0.05)
        out = op.step(now)
        events += out.events
        if out.catch_outcome is not None:
            outcomes.append(out.catch_outcome)
        if out.g_T_s is not None and op.strategy is not Strategy.CATCH:
            g_T_h = np.array(out.g_T_s)  # the arm follows outside Catch (Prey re-settles)
        if out.strategy is Strategy.IDLE:
            break
    return op, outcomes, [(e.from_strategy.value, e.to_strategy.value, e.reason)
                          for e in events]


def test_failed_catch_retreats_then_prey_then_catches_again() -> None:
    cfg = StrategyConfig(catch_timeout_s=0.5, retreat_timeout_s=0.3, max_catch_attempts=3)
    op, outcomes, events = _stuck_arm_attempts(cfg, 3000)
    # three timed-out attempts, each followed by a retreat and a new Prey -> Catch
    assert len(outcomes) == 3 and not any(o.success for o in outcomes)
    assert all(o.reason.startswith("timeout") for o in outcomes)
    assert [e[:2] for e in events] == [("catch", "prey"), ("prey", "catch"),
                                       ("catch", "prey"), ("prey", "catch"),
                                       ("catch", "idle")], events
    assert "attempt 1 of 3 failed, prey again" in events[0][2]
    assert "attempt 2 of 3 failed, prey again" in events[2][2]
    assert "3 failed attempts, giving up" in events[4][2]
    assert op.counters.catches_failure == 3 and op.counters.catches_success == 0
    # a user start resets the count of failed attempts
    assert op.request({"cmd": "start"})[0] and op._catch_failures == 0


def test_failed_catch_then_spot_is_configurable() -> None:
    cfg = StrategyConfig(catch_timeout_s=0.5, retreat_timeout_s=0.3, after_failed_catch="spot")
    _, outcomes, events = _stuck_arm_attempts(cfg, 200)
    assert len(outcomes) == 1 and not outcomes[0].success
    assert events[0][:2] == ("catch", "spot")
