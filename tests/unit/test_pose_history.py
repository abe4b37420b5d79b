"""Pose history: geodesic interpolation at any recent time, 'missing' outside."""

import numpy as np

from duav.geometry import exp_se3, interpolate
from duav.geometry.history import PoseHistory

T0 = 10**12


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return [exp_se3(rng.normal(0, 0.3, 6)) for _ in range(n)]


def test_interpolates_geodesically_and_exactly_at_samples():
    h = PoseHistory(horizon_s=10.0)
    P = _poses(50)
    for k, T in enumerate(P):
        assert h.add(T0 + k * 10_000_000, T)
    assert np.allclose(h.at(T0 + 70_000_000), P[7])
    got = h.at(T0 + 72_500_000)
    assert np.allclose(got, interpolate(P[7], P[8], 0.25), atol=1e-12)


def test_missing_outside_buffer_and_across_gaps():
    h = PoseHistory(horizon_s=0.5, max_gap_s=0.05, max_extrapolation_s=0.01)
    P = _poses(200, 1)
    for k, T in enumerate(P):
        h.add(T0 + k * 10_000_000, T)
    assert h.at(T0) is None  # dropped (older than horizon)
    last = T0 + 199 * 10_000_000
    assert np.allclose(h.at(last + 5_000_000), P[-1])  # small extrapolation: newest
    assert h.at(last + 50_000_000) is None
    h.add(last + 200_000_000, P[0])  # a 0.2 s hole in the stream
    assert h.at(last + 100_000_000) is None


def test_rejects_bad_input():
    h = PoseHistory()
    assert h.add(T0, np.eye(4))
    assert not h.add(T0, np.eye(4))  # duplicate stamp
    assert not h.add(T0 - 1, np.eye(4))
    bad = np.eye(4)
    bad[0, 0] = np.nan
    assert not h.add(T0 + 1, bad)
    assert not h.add(T0 + 2, np.ones((3, 3)))
    assert len(h) == 1
