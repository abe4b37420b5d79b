"""Seeded property tests of the per-cycle safety limiter (plain floats)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.fri.limiter import (
    CartesianLimiter,
    JointLimiter,
    LimiterConfig,
    TargetCheck,
    rot_delta,
    rot_exp,
    rot_log,
)
from duav.geometry import exp_so3, log_so3


def pose12(R: np.ndarray, p: np.ndarray) -> list[float]:
    return [float(x) for x in np.hstack([R, p.reshape(3, 1)]).ravel()]


def start_pose() -> list[float]:
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    return pose12(R, np.array([0.40, 0.0, 0.60]))


def test_rot_helpers_match_geometry() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        w = rng.normal(size=3)
        w *= rng.uniform(0, math.pi - 1e-4) / np.linalg.norm(w)
        R = exp_so3(w)
        np.testing.assert_allclose(np.array(rot_exp(*w)).reshape(3, 3), R, atol=1e-12)
        np.testing.assert_allclose(rot_log([float(x) for x in R.ravel()]), log_so3(R),
                                   atol=1e-6)
    # near pi
    w = np.array([0.0, 0.0, math.pi - 1e-5])
    np.testing.assert_allclose(rot_log(list(exp_so3(w).ravel())), w, atol=1e-4)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_step_never_exceeds_velocity_and_acceleration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = LimiterConfig()
    lim = CartesianLimiter(cfg)
    lim.reset(start_pose())
    dt = 0.001
    prev = list(lim.cmd)
    prev_v = np.zeros(3)
    prev_w = np.zeros(3)
    target = start_pose()
    for i in range(3000):
        if i % 200 == 0:  # a new random target within the rejection bounds
            R0 = np.array(start_pose()).reshape(3, 4)[:, :3]
            R = exp_so3(rng.normal(size=3) * 0.4) @ R0
            p = np.array([0.40, 0.0, 0.60]) + rng.uniform(-0.25, 0.25, 3)
            cand = pose12(R, p)
            if lim.check_target(cand) == TargetCheck.OK:
                target = cand
        c = lim.step(target, dt)
        dp = np.array([c[3] - prev[3], c[7] - prev[7], c[11] - prev[11]])
        v = dp / dt
        w = np.array(rot_delta(c, prev)) / dt
        assert np.linalg.norm(v) <= cfg.max_lin_vel_m_s * (1 + 1e-9)
        assert np.linalg.norm(v - prev_v) <= cfg.max_lin_acc_m_s2 * dt * (1 + 1e-6) + 1e-9
        assert np.linalg.norm(w) <= cfg.max_ang_vel_rad_s * (1 + 1e-6)
        assert np.linalg.norm(w - prev_w) <= cfg.max_ang_acc_rad_s2 * dt * (1 + 1e-3) + 1e-6
        R = np.array(c).reshape(3, 4)[:, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        prev, prev_v, prev_w = list(c), v, w


def test_converges_onto_target() -> None:
    cfg = LimiterConfig()
    lim = CartesianLimiter(cfg)
    lim.reset(start_pose())
    R0 = np.array(start_pose()).reshape(3, 4)[:, :3]
    target = pose12(exp_so3(np.array([0.0, 0.0, 0.5])) @ R0, np.array([0.55, 0.1, 0.5]))
    assert lim.check_target(target) == TargetCheck.OK
    for _ in range(3000):  # 3 s; 0.2 m at 0.5 m/s and 0.5 rad at 1 rad/s need < 1 s
        lim.step(target, 0.001)
    c = lim.cmd
    assert abs(c[3] - 0.55) < 1e-4 and abs(c[7] - 0.1) < 1e-4 and abs(c[11] - 0.5) < 1e-4
    assert np.linalg.norm(rot_delta(target, c)) < 1e-4
    assert np.linalg.norm(lim.lin_vel) < 1e-3


def test_workspace_sphere_and_box() -> None:
    cfg = LimiterConfig(reject_far_m=2.0, sphere_radius_m=0.6)
    lim = CartesianLimiter(cfg)
    lim.reset(start_pose())
    target = start_pose()
    target[3] = 1.2  # outside the 0.6 m sphere around the shoulder
    for _ in range(4000):
        c = lim.step(target, 0.001)
        d = math.dist((c[3], c[7], c[11]), cfg.sphere_center_m)
        assert d <= 0.6 + 1e-9
    assert math.dist((lim.cmd[3], lim.cmd[7], lim.cmd[11]), cfg.sphere_center_m) == \
        pytest.approx(0.6, abs=1e-4)
    assert lim.clamped_count > 0
    box = LimiterConfig(workspace="box", box_min_m=(0.3, -0.1, 0.5), box_max_m=(0.5, 0.1, 0.7),
                        reject_far_m=2.0)
    lb = CartesianLimiter(box)
    lb.reset(start_pose())
    t = start_pose()
    t[3], t[7], t[11] = 0.9, -0.5, 0.0
    for _ in range(4000):
        c = lb.step(t, 0.001)
        assert 0.3 - 1e-9 <= c[3] <= 0.5 + 1e-9 and -0.1 - 1e-9 <= c[7] <= 0.1 + 1e-9
        assert c[11] >= 0.5 - 1e-9
    assert c[3] == pytest.approx(0.5, abs=1e-4) and c[7] == pytest.approx(-0.1, abs=1e-4)


def test_nan_far_and_non_rotation_rejected() -> None:
    rng = np.random.default_rng(5)
    lim = CartesianLimiter(LimiterConfig())
    lim.reset(start_pose())
    for _ in range(200):
        t = start_pose()
        k = int(rng.integers(0, 12))
        t[k] = float(rng.choice([math.nan, math.inf, -math.inf]))
        assert lim.check_target(t) == TargetCheck.NAN
    t = start_pose()
    t[0] = 2.0
    assert lim.check_target(t) == TargetCheck.NOT_ROTATION
    t = start_pose()
    t[0], t[1], t[2] = -t[0], -t[1], -t[2]  # det -1
    assert lim.check_target(t) == TargetCheck.NOT_ROTATION
    t = start_pose()
    t[3] += 0.6
    assert lim.check_target(t) == TargetCheck.FAR
    assert lim.check_target(start_pose()[:11]) == TargetCheck.NAN


def test_joint_limiter_limits_and_joint_bounds() -> None:
    rng = np.random.default_rng(3)
    cfg = LimiterConfig()
    jl = JointLimiter(cfg)
    jl.reset([0.0] * 7)
    prev = np.zeros(7)
    prev_v = np.zeros(7)
    for i in range(3000):
        if i % 300 == 0:
            target = list(rng.uniform(-3.5, 3.5, 7))
        c = np.array(jl.step(target, 0.001))
        v = (c - prev) / 0.001
        assert np.all(np.abs(v) <= cfg.max_jnt_vel_rad_s * (1 + 1e-9))
        assert np.all(np.abs(v - prev_v) <= cfg.max_jnt_acc_rad_s2 * 0.001 * (1 + 1e-6) + 1e-9)
        prev, prev_v = c, v
    lim = np.radians([170, 120, 170, 120, 170, 120, 170]) - cfg.joint_margin_rad
    assert np.all(np.abs(prev) <= lim + 1e-3)
    assert jl.check_target([math.nan] + [0.0] * 6) == TargetCheck.NAN
