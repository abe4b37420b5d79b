"""Renderer: dots land where the camera model projects them; seeded; blur; occluders; speed."""

import dataclasses
import time

import numpy as np
import pytest

from duav.geometry import R_from_rpy, exp_se3, make_T
from duav.sim.camera import ImageRect, Lighting, PlanarRect, RenderConfig, Renderer
from duav.vision.camera import CameraModel
from duav.vision.marker import load_marker


@pytest.fixture(scope="module")
def setup():
    return CameraModel.load(), load_marker()


def _pose(rx, ry, rz, t):
    return make_T(R_from_rpy(np.pi + rx, ry, rz), t)


def _dot_centroids(img, img_nodots, uv_truth, r_px):
    """Independent measurement: moments of the yellowness that the dots add to the image."""
    d = img.astype(np.float64) - img_nodots.astype(np.float64)
    s = np.clip(d[..., 2] + d[..., 1] - 2 * d[..., 0], 0, None)
    out = []
    for k, (u, v) in enumerate(uv_truth):
        h = int(np.ceil(r_px * 1.6)) + 2
        x0, y0 = int(round(u)) - h, int(round(v)) - h
        w = s[y0:y0 + 2 * h + 1, x0:x0 + 2 * h + 1].copy()
        yy, xx = np.mgrid[0:w.shape[0], 0:w.shape[1]]
        # keep only this dot's Voronoi cell (neighbours may reach into the window)
        d2 = (xx[..., None] + x0 - uv_truth[:, 0]) ** 2 + (yy[..., None] + y0 - uv_truth[:, 1]) ** 2
        w[np.argmin(d2, axis=2) != k] = 0.0
        out.append(((w * xx).sum() / w.sum() + x0, (w * yy).sum() / w.sum() + y0))
    return np.array(out)


@pytest.mark.parametrize("T", [_pose(0.0, 0.0, 0.0, [0.0, 0.0, 0.4]),
                               _pose(0.3, -0.4, 0.5, [0.05, -0.02, 0.6]),
                               _pose(-0.5, 0.2, 2.0, [-0.1, 0.05, 0.5])])
def test_rendered_dot_centres_match_projection(setup, T):
    cam, m = setup
    cfg = RenderConfig(scene="plain", noise_sigma_dn=0.0)
    r = Renderer(cfg, cam, m)
    img = r.render(T).copy()
    blank = Renderer(cfg, cam, dataclasses.replace(m, dot_bgr=m.plate_bgr)).render(T)
    uv = r.project_dots(T)
    r_px = cam.fx * m.dot_radius_m / T[2, 3]
    meas = _dot_centroids(img, blank, uv, r_px)
    err = np.linalg.norm(meas - uv, axis=1)
    assert err.max() < 0.25, err  # measured: <= 0.19 px (OpenCV AA polygon fill bias)


def test_render_is_seeded_and_sized(setup):
    cam, m = setup
    T = _pose(0.2, 0.1, 0.0, [0.0, 0.0, 0.7])
    a = Renderer(RenderConfig(seed=5, scene="distractors"), cam, m).render(T).copy()
    b = Renderer(RenderConfig(seed=5, scene="distractors"), cam, m).render(T).copy()
    c = Renderer(RenderConfig(seed=6, scene="distractors"), cam, m).render(T).copy()
    assert a.shape == (720, 1280, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_motion_blur_spreads_along_motion(setup):
    cam, m = setup
    r = Renderer(RenderConfig(scene="plain", noise_sigma_dn=0.0), cam, m)
    T0 = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 0.5])
    T1 = exp_se3(np.array([0, 0, 0, 0.0089, 0, 0])) @ T0  # ~16 px to the right in the camera
    sharp = r.render(T0).copy()
    blurred = r.render(T0, T1).copy()
    assert r.last_substeps >= 16
    rb = Renderer(RenderConfig(scene="plain", noise_sigma_dn=0.0), cam,
                  dataclasses.replace(m, dot_bgr=m.plate_bgr))
    blank0, blank1 = rb.render(T0).copy(), rb.render(T0, T1).copy()
    u, v = r.project_dots(T0)[0].round().astype(int)  # dot A: no neighbour within 30 px

    def spread(im, blank):
        d = im[v - 15:v + 16, u - 15:u + 33].astype(float) - blank[v - 15:v + 16, u - 15:u + 33]
        w = np.clip(d[..., 2] + d[..., 1] - 2 * d[..., 0], 0, None)
        yy, xx = np.mgrid[0:w.shape[0], 0:w.shape[1]]
        mx, my = (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()
        return (w * (xx - mx) ** 2).sum() / w.sum(), (w * (yy - my) ** 2).sum() / w.sum()

    vx0, vy0 = spread(sharp, blank0)
    vx1, vy1 = spread(blurred, blank1)
    # a box blur of length L adds L^2 / 12 to the variance along the motion only
    L = float(np.linalg.norm(r.project_dots(T1)[0] - r.project_dots(T0)[0]))
    assert L > 14
    assert abs((vx1 - vx0) - L * L / 12) < 0.15 * L * L / 12
    assert abs(vy1 - vy0) < 1.0


def test_occluders_and_lighting(setup):
    cam, m = setup
    r = Renderer(RenderConfig(scene="plain", noise_sigma_dn=0.0), cam, m)
    T = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 0.5])
    uv = r.project_dots(T)
    img = r.render(T, occluders=[ImageRect(uv[0, 0] - 20, uv[0, 1] - 20, uv[0, 0] + 20,
                                           uv[0, 1] + 20, (10, 10, 10))]).copy()
    u, v = uv[0].round().astype(int)
    assert img[v, u].max() <= 12
    occ = PlanarRect(make_T(np.eye(3), [0.0, 0.0, 0.3]), 0.02, 0.02, (0, 0, 0))
    img = r.render(T, occluders=[occ]).copy()
    assert img[360, 642].max() < 5
    warm = r.render(T, lighting=Lighting(white_balance_bgr=(0.7, 1.0, 1.2))).copy()
    neutral = r.render(T).copy()
    assert warm[..., 0].mean() < neutral[..., 0].mean()


def test_render_speed_budget(setup):
    cam, m = setup
    r = Renderer(RenderConfig(scene="office"), cam, m)
    T0 = _pose(0.2, 0.3, 0.1, [0.0, 0.0, 0.6])
    T1 = exp_se3(np.array([0, 0, 0, 0.004, 0.0, 0])) @ T0
    r.render(T0, T1)
    ts = []
    for _ in range(30):
        t = time.perf_counter()
        r.render(T0, T1)
        ts.append(time.perf_counter() - t)
    assert np.median(ts) < 0.025  # goal 10 ms (see the camera bench); loose for CI machines


# ---------------------------------------------------------------------- webcam pipeline
def test_bayer_mosaic_keeps_one_colour_per_pixel_and_demosaics_back():
    from duav.sim.camera import bayer_mosaic_rggb

    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    m = bayer_mosaic_rggb(img)
    assert m[0, 0] == img[0, 0, 2] and m[0, 1] == img[0, 1, 1]
    assert m[1, 0] == img[1, 0, 1] and m[1, 1] == img[1, 1, 0]
    import cv2

    flat = np.full((8, 8, 3), (10, 50, 200), np.uint8)
    out = cv2.cvtColor(bayer_mosaic_rggb(flat), cv2.COLOR_BayerBG2BGR)
    np.testing.assert_array_equal(out[2:-2, 2:-2], flat[2:-2, 2:-2])  # colours stay put


def test_webcam_pipeline_degrades_like_a_webcam_and_stays_seeded(setup):
    from duav.sim.camera import Webcam

    cam, m = setup
    T = _pose(0.2, 0.1, 0.3, [0.02, 0.01, 0.5])
    clean = Renderer(RenderConfig(seed=2, noise_sigma_dn=0.0), cam, m).render(T).copy()
    web = RenderConfig(seed=2, noise_sigma_dn=0.0, webcam=Webcam(bayer=True, jpeg_quality=60))
    a = Renderer(web, cam, m).render(T).copy()
    b = Renderer(web, cam, m).render(T).copy()
    np.testing.assert_array_equal(a, b)  # seeded, byte-identical
    diff = np.abs(a.astype(int) - clean.astype(int))
    assert 0.5 < diff.mean() < 20.0  # degraded, but the same scene
    # demosaic + JPEG smear the dots' edges: the change is largest on the marker
    r = Renderer(web, cam, m)
    r.render(T)
    x, y, w, h = r.last_roi
    assert diff[y:y + h, x:x + w].mean() > diff.mean()


def test_auto_exposure_brings_a_dark_scene_to_its_target(setup):
    from duav.sim.camera import Webcam

    cam, m = setup
    T = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 0.6])
    cfg = RenderConfig(seed=3, lighting=Lighting(gain=0.4),
                       webcam=Webcam(auto_exposure=True, ae_target_dn=110.0, ae_rate=0.3))
    r = Renderer(cfg, cam, m)
    first = float(r.render(T).mean())
    for _ in range(40):
        last = float(r.render(T).mean())
    assert first < 80.0 and abs(last - 110.0) < 12.0 and r.ae_gain > 1.5


def test_plate_clutter_is_drawn_beside_the_plate_only(setup):
    cam, m = setup
    T = _pose(0.1, 0.0, 0.2, [0.0, 0.0, 0.5])
    plain = Renderer(RenderConfig(seed=4, noise_sigma_dn=0.0), cam, m)
    clut = Renderer(RenderConfig(seed=4, noise_sigma_dn=0.0, plate_clutter=12), cam, m)
    a, b = plain.render(T).copy(), clut.render(T).copy()
    changed = np.any(a != b, axis=2)
    x, y, w, h = plain.last_roi
    far = changed.copy()
    far[max(0, y - 2 * h):y + 3 * h, max(0, x - 2 * w):x + 3 * w] = False
    assert changed.sum() > 200 and not far.any()
    uv = plain.project_dots(T).round().astype(int)
    np.testing.assert_array_equal(a[uv[:, 1], uv[:, 0]], b[uv[:, 1], uv[:, 0]])  # dots on top
