"""LWR4+ kinematics: zero pose, Jacobian vs finite differences, FK/IK round trip (seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from duav.geometry import exp_so3, log_so3
from duav.sim import lwr4


def test_zero_pose_straight_up() -> None:
    T = lwr4.fk(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 0.31 + 0.40 + 0.39 + 0.078], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
    Ts = lwr4.link_transforms(np.zeros(7))
    assert Ts[2][2, 3] == pytest.approx(0.31)  # shoulder (joint 2 axis origin ... joint 3)
    assert Ts[4][2, 3] == pytest.approx(0.71)  # elbow
    assert Ts[6][2, 3] == pytest.approx(1.10)  # wrist


def test_joint_axes_alternate() -> None:
    Ts = lwr4.link_transforms(np.zeros(7))
    z = [Ts[i][:3, 2] for i in range(7)]
    # joints 1,3,5,7 about the vertical, 2,4,6 about a horizontal axis
    for i in (0, 2, 4, 6):
        np.testing.assert_allclose(np.abs(z[i]), [0, 0, 1], atol=1e-12)
    for i in (1, 3, 5):
        assert abs(z[i][2]) < 1e-12


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(lwr4.Q_MIN, lwr4.Q_MAX)
        J = lwr4.jacobian(q)
        T0 = lwr4.fk(q)
        h = 1e-6
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            T1 = lwr4.fk(q + dq)
            w = log_so3(T1[:3, :3] @ T0[:3, :3].T) / h
            v = (T1[:3, 3] - T0[:3, 3]) / h
            np.testing.assert_allclose(J[:3, i], w, atol=1e-5)
            np.testing.assert_allclose(J[3:, i], v, atol=1e-5)


def test_fri_jacobian_row_order() -> None:
    J = np.arange(42.0).reshape(6, 7)
    F = lwr4.fri_jacobian(J)
    np.testing.assert_array_equal(F[0], J[3])  # X
    np.testing.assert_array_equal(F[3], J[2])  # RZ
    np.testing.assert_array_equal(F[5], J[0])  # RX


def test_ik_round_trip_seeded() -> None:
    rng = np.random.default_rng(11)
    ok = 0
    for _ in range(15):
        q_true = rng.uniform(lwr4.Q_MIN * 0.7, lwr4.Q_MAX * 0.7)
        T = lwr4.fk(q_true)
        # seed near the solution (IK for start poses, not global)
        q0 = q_true + rng.normal(0, 0.15, 7)
        r = lwr4.ik_dls(T, q0)
        assert r.converged, (r.pos_err_m, r.rot_err_rad)
        Tr = lwr4.fk(r.q)
        np.testing.assert_allclose(Tr, T, atol=1e-5)
        assert lwr4.within_limits(r.q)
        ok += 1
    assert ok == 15


def test_ik_default_start_pose() -> None:
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
    T[:3, 3] = [0.40, 0.0, 0.60]
    r = lwr4.ik_dls(T)
    assert r.converged
    Tr = lwr4.fk(r.q)
    np.testing.assert_allclose(Tr[:3, 2], [1, 0, 0], atol=1e-6)  # tool along +x of g
    np.testing.assert_allclose(Tr[:3, 3], [0.40, 0.0, 0.60], atol=1e-6)


def test_unreachable_does_not_converge_and_stays_in_limits() -> None:
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.0, 0.3]
    r = lwr4.ik_dls(T, max_iter=100)
    assert not r.converged
    assert lwr4.within_limits(r.q)


def test_bad_input_rejected() -> None:
    with pytest.raises(ValueError):
        lwr4.fk(np.zeros(6))
    with pytest.raises(ValueError):
        lwr4.fk(np.array([math.nan] * 7))


def test_limits() -> None:
    np.testing.assert_allclose(np.degrees(lwr4.Q_MAX), [170, 120, 170, 120, 170, 120, 170])
    q = np.radians([180, 0, 0, 0, 0, 0, 0])
    assert not lwr4.within_limits(q)
    assert lwr4.within_limits(lwr4.clamp_to_limits(q))
    _ = exp_so3  # geometry import used for symmetry with other tests


def test_flat_fk_and_jacobian_equals_numpy_version() -> None:
    """The simulator's float path computes the same numbers as fk_and_jacobian (seeded)."""
    rng = np.random.default_rng(11)
    for _ in range(500):
        q = rng.uniform(lwr4.Q_MIN, lwr4.Q_MAX)
        T, J = lwr4.fk_and_jacobian(q)
        R, p, cols = lwr4.fk_and_jacobian_flat([float(x) for x in q])
        np.testing.assert_array_equal(np.array(R).reshape(3, 3), T[:3, :3])
        np.testing.assert_array_equal(np.array(p), T[:3, 3])
        np.testing.assert_array_equal(np.array(cols).T, J)
