"""Issue 14, second round: 8-dot groups repaired by single swaps (clutter beside the plate),
the projected-disc centroid, the radial (scale) noise mode, and ROI tracking with a full-frame
fallback in the same frame. Seeded renders with known truth."""

import math

import numpy as np

from duav.bench.vision import _pose, is_wrong_absolute
from duav.geometry import R_from_rpy, exp_se3, make_T
from duav.sim.camera import RenderConfig, Renderer
from duav.vision import pose as pnp
from duav.vision.detector import MarkerPipeline, VisionConfig, _inside_quad, _swap_groups


def test_swap_groups_recover_the_marker_from_a_group_with_one_clutter_dot(cam, marker):
    """The marker's 8 projected dots + clutter dots beside the plate; the tried group has a
    clutter dot instead of a corner dot: a single swap gives the true group, and every variant
    has the marker's structure (hull of 4 corners, no other dot inside)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        T = _pose(rng, 0.4, 1.0, 40.0)
        c_true = pnp.project_ideal(T, marker.dots_m, cam.K)
        span = np.ptp(c_true, axis=0)
        centre = c_true.mean(axis=0)
        # two clutter dots just outside the dots' box, beside a corner
        k = int(rng.integers(0, 4))
        corner = c_true[marker.hull_idx[k]]
        out_dir = (corner - centre) / np.linalg.norm(corner - centre)
        clutter = np.array([corner + out_dir * 0.35 * span.max(),
                            centre + np.array([1.0, -1.0]) * 0.9 * span])
        c = np.vstack([c_true, clutter])
        r = np.full(len(c), 6.0)
        wrong = np.array([j for j in range(8) if j != marker.hull_idx[(k + 2) % 4]] + [8])
        variants = _swap_groups(c, r, [np.sort(wrong)], 8)
        assert any(set(v.tolist()) == set(range(8)) for v in variants)
        for v in variants:
            assert len(v) == 8 and len(set(v.tolist())) == 8


def test_inside_quad_either_winding():
    q = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    p = np.array([[5.0, 5.0], [0.5, 5.0], [-1.0, 5.0], [12.0, 3.0]])
    np.testing.assert_array_equal(_inside_quad(q, p, 1.0), [True, False, False, False])
    np.testing.assert_array_equal(_inside_quad(q[::-1], p, 1.0), [True, False, False, False])


def test_group_swaps_find_the_plate_touching_clutter(cam, marker):
    """Seeded clutter renders at 0.3-0.5 m where the plate merges with marker-coloured clutter:
    the swaps find markers the greedy groups miss, and no pose they give is wrong."""
    r = Renderer(RenderConfig(scene="distractors", seed=41, plate_clutter=6), cam, marker)
    rng = np.random.default_rng(41)
    with_s = MarkerPipeline(VisionConfig(), cam, marker)
    without = MarkerPipeline(VisionConfig(group_swaps=False), cam, marker)
    n_with = n_without = 0
    for _ in range(13):
        T = _pose(rng, 0.3, 0.5, 45.0)
        img = r.render(T).copy()
        a, b = with_s.process(img), without.process(img)
        with_s.reset_tracking()
        without.reset_tracking()
        for res in (a, b):
            assert not (res.ok and is_wrong_absolute(T, res.c_T_m))
        n_with += a.ok
        n_without += b.ok
        assert a.ok or not b.ok  # the swaps only add candidates
    assert n_with >= n_without + 2, (n_with, n_without)
    assert n_with >= 12


def _disc_centroid_dense(T, marker, K, k, n=2000):
    ol = marker.dot_outline_m(n)[k]
    uv = pnp.project_ideal(T, ol, K)
    x, y = uv[:, 0], uv[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    return np.array([((x + x1) * cr).sum(), ((y + y1) * cr).sum()]) / (6 * A)


def test_disc_centroid_offset_matches_a_dense_outline(cam, marker):
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(8)
    biggest = 0.0
    for _ in range(10):
        T = _pose(rng, 0.3, 0.6, 50.0)
        off = det._disc_centroid_offset(T)
        ctr = pnp.project_ideal(T, marker.dots_m, cam.K)
        for k in range(marker.n_dots):
            want = _disc_centroid_dense(T, marker, cam.K, k) - ctr[k]
            np.testing.assert_allclose(off[k], want, rtol=0.02, atol=1e-3)
        biggest = max(biggest, float(np.abs(off).max()))
    assert biggest > 0.03  # the effect is real at 0.3-0.6 m, tilted
    # fronto-parallel marker on the optical axis: a dot seen straight on has no offset
    T0 = make_T(R_from_rpy(math.pi, 0, 0), [0.0, 0.0, 0.5])
    assert np.abs(det._disc_centroid_offset(T0)).max() < 0.03


def test_perspective_centroid_is_more_accurate_up_close(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=5, noise_sigma_dn=1.0), cam, marker)
    on = MarkerPipeline(VisionConfig(), cam, marker)
    off = MarkerPipeline(VisionConfig(perspective_centroid=False), cam, marker)
    rng = np.random.default_rng(12)
    e_on, e_off = [], []
    for _ in range(16):
        T = _pose(rng, 0.3, 0.4, 50.0)
        img = r.render(T).copy()
        a, b = on.process(img), off.process(img)
        on.reset_tracking()
        off.reset_tracking()
        if a.ok and b.ok:
            e_on.append(pnp.pose_errors(T, a.c_T_m)[0])
            e_off.append(pnp.pose_errors(T, b.c_T_m)[0])
    assert len(e_on) >= 14
    assert np.median(e_on) < np.median(e_off)


def test_covariance_scale_mode_matches_monte_carlo(cam, marker):
    """A shared radial displacement of the dots: the covariance formula equals the Monte-Carlo
    covariance of the linearised weighted fit."""
    T = _pose(np.random.default_rng(2), 0.6, 0.6, 30.0)
    uv = pnp.project_ideal(T, marker.dots_m, cam.K)
    _, J = pnp.residual_and_jacobian(T, marker.dots_m, uv, cam.K)
    sig = np.linspace(0.05, 0.12, 8)
    sig_c, sig_s = 0.04, 0.1
    cov = pnp.covariance_image_noise(J, sig, sig_c, uv, sig_s)
    q = uv - uv.mean(axis=0)
    q = q / math.sqrt(float(np.mean(np.sum(q * q, axis=1))))
    rng = np.random.default_rng(0)
    n = 20000
    e = (rng.normal(size=(n, 8, 2)) * sig[None, :, None]
         + rng.normal(size=(n, 1, 2)) * sig_c
         + rng.normal(size=(n, 1, 1)) * sig_s * q[None])
    W = np.repeat(1.0 / sig ** 2, 2)
    A = np.linalg.solve((J * W[:, None]).T @ J, (J * W[:, None]).T)
    dx = e.reshape(n, -1) @ A.T
    emp = np.cov(dx.T)
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.05)
    assert not np.allclose(cov, pnp.covariance_image_noise(J, sig, sig_c), rtol=0.05)


def test_roi_miss_falls_back_to_the_full_frame_in_the_same_frame(cam, marker):
    """Tracking, then the marker jumps far out of the predicted region: found in that frame
    by the full-frame search (no lost frame), counted as a fallback."""
    r = Renderer(RenderConfig(scene="office", seed=3), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    T = make_T(R_from_rpy(np.pi + 0.2, 0.1, 0.0), [-0.15, 0.0, 0.7])
    for _ in range(3):
        res = det.process(r.render(T).copy())
        assert res.ok
        T = exp_se3(np.array([0.0, 0.0, 0.0, 0.005, 0.0, 0.0])) @ T
    assert res.roi is not None and det.roi_fallbacks == 0
    T_jump = make_T(T[:3, :3], T[:3, 3] + [0.3, 0.05, 0.0])
    res = det.process(r.render(T_jump).copy())
    assert res.ok and res.roi is None and det.roi_fallbacks == 1
    assert not is_wrong_absolute(T_jump, res.c_T_m)
    res = det.process(r.render(T_jump).copy())  # tracking again from the new pose
    assert res.ok and res.roi is not None and det.roi_fallbacks == 1
