"""Seeded property tests for duav.geometry: round trips and identities."""

import math

import numpy as np
import pytest

from duav import geometry as G  # noqa: N812

RNG_SEEDS = range(200)


def _random_T(rng: np.random.Generator, max_angle: float = math.pi * 0.999) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, max_angle)
    return G.make_T(G.exp_so3(axis * angle), rng.normal(scale=2.0, size=3))


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_exp_log_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = _random_T(rng)
    assert G.is_transform(T)
    np.testing.assert_allclose(G.exp_se3(G.log_se3(T)), T, atol=1e-9)
    xi = np.concatenate([rng.normal(size=3) * 0.9, rng.normal(size=3)])
    if np.linalg.norm(xi[:3]) < math.pi:
        np.testing.assert_allclose(G.log_se3(G.exp_se3(xi)), xi, atol=1e-9)


def test_small_and_pi_angles() -> None:
    for angle in (0.0, 1e-10, 1e-7, 1e-4, math.pi - 1e-6, math.pi):
        w = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]) * angle
        R = G.exp_so3(w)
        np.testing.assert_allclose(G.exp_so3(G.log_so3(R)), R, atol=1e-8)


@pytest.mark.parametrize("seed", range(50))
def test_inverse_adjoint_quaternion_rpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = _random_T(rng)
    np.testing.assert_allclose(T @ G.inv(T), np.eye(4), atol=1e-12)
    xi = rng.normal(size=6)
    # Adjoint identity: T exp(xi) T^-1 == exp(Ad_T xi)
    np.testing.assert_allclose(T @ G.exp_se3(xi) @ G.inv(T), G.exp_se3(G.adjoint(T) @ xi),
                               atol=1e-9)
    R = T[:3, :3]
    q = G.quat_from_R(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(G.R_from_quat(q), R, atol=1e-12)
    rpy = G.rpy_from_R(R)
    if abs(rpy[1]) < 1.5:
        np.testing.assert_allclose(G.R_from_rpy(*rpy), R, atol=1e-9)


def test_twist_order_is_rotation_first() -> None:
    T = G.exp_se3(np.array([0, 0, 0, 1.0, 2.0, 3.0]))
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:3, :3], np.eye(3))


def test_interpolate_endpoints_and_midpoint() -> None:
    rng = np.random.default_rng(7)
    T0, T1 = _random_T(rng, 1.0), _random_T(rng, 1.0)
    np.testing.assert_allclose(G.interpolate(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(G.interpolate(T0, T1, 1.0), T1, atol=1e-9)
    mid = G.interpolate(T0, T1, 0.5)
    np.testing.assert_allclose(G.interpolate(T0, mid, 2.0), T1, atol=1e-9)


def test_se3_type_matches_functions() -> None:
    rng = np.random.default_rng(3)
    A, B = G.SE3.from_matrix(_random_T(rng)), G.SE3.from_matrix(_random_T(rng))
    np.testing.assert_allclose((A @ B).matrix(), A.matrix() @ B.matrix(), atol=1e-12)
    np.testing.assert_allclose((A @ A.inverse()).matrix(), np.eye(4), atol=1e-12)
    pts = rng.normal(size=(5, 3))
    np.testing.assert_allclose(A.apply(pts), (A.matrix() @ np.c_[pts, np.ones(5)].T).T[:, :3])
    assert not G.is_transform(np.full((4, 4), np.nan))
