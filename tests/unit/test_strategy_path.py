"""Path generator (thesis 2.2.3): log/exp round trips and the limiter, seeded properties."""

from __future__ import annotations

import numpy as np
import pytest

from duav.geometry import R_from_rpy, exp_se3, inv, log_se3, make_T
from duav.strategy.path import (
    PathLimits,
    brake_step,
    limit_acceleration,
    limit_velocity,
    path_step,
)

EPS = 1e-9


def random_pose(rng: np.random.Generator, pos_scale: float = 0.5, ang: float = np.pi) -> np.ndarray:
    rpy = rng.uniform(-ang, ang, 3)
    rpy[1] = rng.uniform(-ang / 2, ang / 2)
    return make_T(R_from_rpy(*rpy), rng.uniform(-pos_scale, pos_scale, 3))


def random_limits(rng: np.random.Generator) -> PathLimits:
    return PathLimits(k_p=rng.uniform(0.5, 10.0), v_max_mps=rng.uniform(0.05, 1.0),
                      w_max_radps=rng.uniform(0.1, 2.0), a_max_mps2=rng.uniform(0.2, 5.0),
                      alpha_max_radps2=rng.uniform(0.5, 10.0))


def test_unlimited_step_with_kp_dt_one_lands_on_target_log_exp_round_trip() -> None:
    rng = np.random.default_rng(1)
    dt = 0.01
    big = PathLimits(k_p=1.0 / dt, v_max_mps=1e9, w_max_radps=1e9, a_max_mps2=1e12,
                     alpha_max_radps2=1e12)
    for _ in range(200):
        a = random_pose(rng)
        b = a @ random_pose(rng, 0.3, 2.5)  # rotation angle < pi so the log is unique
        st = path_step(a, b, np.zeros(6), dt, big)
        assert st.vel_scale == 1.0
        np.testing.assert_allclose(st.g_T_s, b, atol=1e-9)
        np.testing.assert_allclose(st.twist_des_b, log_se3(inv(a) @ b) / dt, atol=1e-9)


def test_intermediate_pose_is_base_times_exp_of_twist_dt() -> None:
    rng = np.random.default_rng(2)
    for _ in range(100):
        a, b = random_pose(rng), random_pose(rng)
        lim = random_limits(rng)
        xi_prev = rng.normal(0, 0.05, 6)
        st = path_step(a, b, xi_prev, 0.01, lim)
        np.testing.assert_allclose(st.g_T_s, a @ exp_se3(st.twist_b * 0.01), atol=1e-12)


def test_velocity_limiter_one_common_scale_keeps_direction_and_respects_both_caps() -> None:
    rng = np.random.default_rng(3)
    for _ in range(1000):
        xi = rng.normal(0, rng.uniform(0.01, 5.0), 6)
        w_max, v_max = rng.uniform(0.05, 2.0), rng.uniform(0.05, 2.0)
        out, s = limit_velocity(xi, w_max, v_max)
        assert 0.0 < s <= 1.0
        assert np.linalg.norm(out[:3]) <= w_max * (1 + 1e-12)
        assert np.linalg.norm(out[3:]) <= v_max * (1 + 1e-12)
        # one common scale: the whole 6-vector is parallel to the input (path unchanged)
        np.testing.assert_allclose(out, s * xi, rtol=1e-12)
        # and it is the largest such scale: one of the caps is active unless s == 1
        if s < 1.0:
            assert (np.isclose(np.linalg.norm(out[:3]), w_max)
                    or np.isclose(np.linalg.norm(out[3:]), v_max))


def test_acceleration_limiter_one_common_scale_on_the_change() -> None:
    rng = np.random.default_rng(4)
    for _ in range(1000):
        xi, prev = rng.normal(0, 1.0, 6), rng.normal(0, 1.0, 6)
        dt, a_max, al_max = rng.uniform(0.001, 0.05), rng.uniform(0.1, 5), rng.uniform(0.1, 10)
        out, s = limit_acceleration(xi, prev, dt, a_max, al_max)
        d = out - prev
        assert np.linalg.norm(d[:3]) <= al_max * dt * (1 + 1e-12)
        assert np.linalg.norm(d[3:]) <= a_max * dt * (1 + 1e-12)
        np.testing.assert_allclose(d, s * (xi - prev), rtol=1e-10, atol=1e-15)


def test_velocity_limited_twist_is_parallel_to_the_log_so_the_path_is_unchanged() -> None:
    rng = np.random.default_rng(5)
    for _ in range(300):
        a, b = random_pose(rng), random_pose(rng)
        lim = random_limits(rng)
        # previous twist = what the velocity stage will output: acceleration stage inactive
        st0 = path_step(a, b, np.zeros(6), 0.01, lim)
        xi_v = st0.vel_scale * st0.twist_des_b
        st = path_step(a, b, xi_v, 0.01, lim)
        assert st.acc_scale == 1.0
        e = log_se3(inv(a) @ b)
        cos = st.twist_b @ e / (np.linalg.norm(st.twist_b) * np.linalg.norm(e))
        assert cos == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_closed_loop_limits_never_exceeded_and_target_reached(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    lim = random_limits(rng)
    dt = 0.01
    T = random_pose(rng)
    xi = np.zeros(6)
    for _leg in range(3):
        target = random_pose(rng)
        for _k in range(4000):  # bounded: 40 s of simulated time
            st = path_step(T, target, xi, dt, lim)
            assert np.linalg.norm(st.twist_b[:3]) <= lim.w_max_radps * (1 + 1e-9)
            assert np.linalg.norm(st.twist_b[3:]) <= lim.v_max_mps * (1 + 1e-9)
            d = st.twist_b - xi
            assert np.linalg.norm(d[:3]) <= lim.alpha_max_radps2 * dt * (1 + 1e-9)
            assert np.linalg.norm(d[3:]) <= lim.a_max_mps2 * dt * (1 + 1e-9)
            T, xi = st.g_T_s, st.twist_b
            if np.linalg.norm(log_se3(inv(T) @ target)) < 1e-4 and np.linalg.norm(xi) < 1e-3:
                break
        assert np.linalg.norm(log_se3(inv(T) @ target)) < 1e-3, "target not reached in 40 s"


def test_runtime_reduction_of_the_caps_is_respected_at_once() -> None:
    lim_fast = PathLimits(2.0, 1.0, 2.0, 1.0, 3.0)
    lim_slow = PathLimits(2.0, 0.1, 0.2, 1.0, 3.0)
    a = np.eye(4)
    b = make_T(R_from_rpy(0.5, 0, 0), np.array([1.0, 0.0, 0.0]))
    xi = np.zeros(6)
    for _ in range(60):
        st = path_step(a, b, xi, 0.01, lim_fast)
        a, xi = st.g_T_s, st.twist_b
    assert np.linalg.norm(xi[3:]) > 0.3
    st = path_step(a, b, xi, 0.01, lim_slow)
    assert np.linalg.norm(st.twist_b[3:]) <= 0.1 + 1e-12
    assert np.linalg.norm(st.twist_b[:3]) <= 0.2 + 1e-12


def test_brake_decelerates_within_the_limit_along_the_same_direction() -> None:
    lim = PathLimits(2.0, 0.5, 1.0, 1.0, 3.0)
    xi = np.array([0.1, -0.2, 0.05, 0.3, 0.1, -0.2])
    T = np.eye(4)
    travelled = 0.0
    for _ in range(200):
        st = brake_step(T, xi, 0.01, lim)
        d = st.twist_b - xi
        assert np.linalg.norm(d[3:]) <= lim.a_max_mps2 * 0.01 * (1 + 1e-9)
        assert np.linalg.norm(d[:3]) <= lim.alpha_max_radps2 * 0.01 * (1 + 1e-9)
        if np.linalg.norm(xi) > 0:
            assert st.twist_b @ xi >= 0.0  # never reverses
        travelled += float(np.linalg.norm(st.g_T_s[:3, 3] - T[:3, 3]))
        T, xi = st.g_T_s, st.twist_b
    assert np.linalg.norm(xi) == 0.0
    v0 = np.linalg.norm([0.3, 0.1, -0.2])
    assert travelled <= v0**2 / (2 * lim.a_max_mps2) + v0 * 0.01 + EPS
