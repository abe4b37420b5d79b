"""Render -> detect -> pose with known truth; ROI; NEES; distractors; hue wrap; tag; bad input."""

import math

import cv2
import numpy as np
import pytest

from duav.geometry import R_from_rpy, exp_se3, inv, log_se3, make_T
from duav.sim.camera import (
    ImageRect,
    Lighting,
    RenderConfig,
    Renderer,
    TexturedPlane,
    checkerboard_texture,
    tag_plane,
)
from duav.vision import pose as pnp
from duav.vision.calibrate import CalibrationError, calibrate
from duav.vision.detector import MarkerPipeline, Reason, VisionConfig, _hue_mask


def random_pose(rng, max_tilt_deg=60.0, d_lo=0.2, d_hi=1.5):
    d = rng.uniform(d_lo, d_hi)
    tilt = rng.uniform(0, np.radians(max_tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    R = R_from_rpy(np.pi, 0, 0) @ R_from_rpy(tilt * np.cos(az), tilt * np.sin(az),
                                             rng.uniform(-np.pi, np.pi))
    return make_T(R, [rng.uniform(-0.3, 0.3) * d, rng.uniform(-0.15, 0.15) * d, d])


def test_known_truth_render_detect_pose(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=1), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(11)
    n_ok, terr, rerr = 0, [], []
    for _ in range(40):
        T = random_pose(rng, 45.0, 0.4, 1.0)
        det.reset_tracking()
        res = det.process(r.render(T))
        if not res.ok:
            continue
        n_ok += 1
        dt, dr = pnp.pose_errors(T, res.c_T_m)
        terr.append(dt)
        rerr.append(dr)
        assert res.image_points.shape == (8, 2) and res.cov.shape == (6, 6)
        np.testing.assert_allclose(res.image_points, r.project_dots(T), atol=0.6)
    assert n_ok >= 36
    assert np.median(terr) < 1e-3 and max(terr) < 6e-3
    assert np.degrees(np.median(rerr)) < 0.3 and np.degrees(max(rerr)) < 1.5


def test_roi_path_equals_full_frame(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=2), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(5)
    compared = 0
    for _ in range(10):
        T = random_pose(rng, 45.0, 0.3, 1.2)
        img = r.render(T).copy()
        det.reset_tracking()
        full = det.process(img)
        if not full.ok:
            continue
        roi = det.process(img)
        assert roi.ok and roi.roi is not None and full.roi is None
        np.testing.assert_allclose(roi.image_points, full.image_points, atol=1e-9)
        # the ROI fit starts at the previous pose and takes the dots' disc-centroid offsets
        # there (one fit, not two): the same optimum to well under a micrometre / microradian
        np.testing.assert_allclose(roi.c_T_m, full.c_T_m, atol=1e-6)
        compared += 1
    assert compared >= 8


def test_tracking_follows_motion_and_recovers(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=3), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    T = make_T(R_from_rpy(np.pi + 0.2, 0.1, 0.0), [-0.1, 0.0, 0.7])
    step = exp_se3(np.array([0.0, 0.01, 0.0, 0.004, 0.0, 0.0]))
    rois = 0
    for k in range(20):
        res = det.process(r.render(T))
        assert res.ok, (k, res.reason)
        rois += res.roi is not None
        T = step @ T
    assert rois == 19
    assert not det.process(r.render(None)).ok  # lost -> next frame full frame
    assert det.predicted_roi() is None


def test_nees_consistent(cam, marker):
    """Mean NEES of the 6-DOF covariance over 200 noisy renders is near 6."""
    r = Renderer(RenderConfig(scene="plain", seed=4, noise_sigma_dn=3.0), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(9)
    nees = []
    for _ in range(200):
        T = random_pose(rng, 40.0, 0.5, 1.0)
        det.reset_tracking()
        res = det.process(r.render(T))
        if not res.ok:
            continue
        xi = log_se3(inv(res.c_T_m) @ T)  # right perturbation: T_true = T_hat exp(xi)
        nees.append(float(xi @ np.linalg.solve(res.cov, xi)))
    assert len(nees) >= 190
    assert 3.0 <= np.mean(nees) <= 12.0, np.mean(nees)


def test_distractor_scenes_give_no_detection(cam, marker):
    det = MarkerPipeline(VisionConfig(), cam, marker)
    reasons = set()
    for seed in range(25):
        r = Renderer(RenderConfig(scene="distractors", seed=100 + seed, n_distractors=80), cam,
                     marker)
        res = det.process(r.render(None))
        assert not res.ok
        reasons.add(res.reason)
    assert reasons <= {r.value for r in Reason} - {"ok"}


def test_hue_wrap_two_bands():
    hsv = np.zeros((1, 4, 3), np.uint8)
    hsv[0, :, 0] = [176, 179, 0, 3]
    hsv[0, :, 1:] = 200
    assert (_hue_mask(hsv, 150, 5, 70, 50) > 0).all()
    assert (_hue_mask(hsv, 150, 179, 70, 50) > 0).sum() == 2


def test_warm_white_balance_magenta_wraps_and_is_detected(cam, marker):
    r = Renderer(RenderConfig(scene="plain", seed=5), cam, marker)
    T = make_T(R_from_rpy(np.pi + 0.2, 0.2, 0.1), [0.0, 0.0, 0.6])
    img = r.render(T, lighting=Lighting(white_balance_bgr=(0.22, 1.0, 1.25))).copy()
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    uv = r.project_dots(T)
    patch = hsv[int(uv[:, 1].max()) + 4, int(uv[:, 0].min()):int(uv[:, 0].max()), 0]
    assert (patch < 10).any() and (patch > 170).any()  # the plate straddles hue 0/179
    assert MarkerPipeline(VisionConfig(), cam, marker).process(img).ok
    no_wrap = VisionConfig(magenta_h_lo=138, magenta_h_hi=179)
    assert not MarkerPipeline(no_wrap, cam, marker).process(img).ok


def test_update_config_at_runtime(cam, marker):
    r = Renderer(RenderConfig(scene="plain"), cam, marker)
    img = r.render(make_T(R_from_rpy(np.pi, 0.2, 0.0), [0.0, 0.0, 0.6])).copy()
    det = MarkerPipeline(VisionConfig(), cam, marker)
    assert det.process(img).ok
    det.update_config(VisionConfig(yellow_s_min=255))
    assert det.process(img).reason == "dot_count"
    det.update_config(VisionConfig())
    assert det.process(img).ok


def test_blur_and_occlusion(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=6), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    T0 = make_T(R_from_rpy(np.pi + 0.2, 0.1, 0.0), [0.0, 0.0, 0.6])
    T1 = exp_se3(np.array([0, 0, 0, 0.0053, 0, 0])) @ T0  # ~8 px
    res = det.process(r.render(T0, T1))
    assert res.ok and pnp.pose_errors(T0, res.c_T_m)[0] < 0.01
    uv = r.project_dots(T0)
    det.reset_tracking()
    occ = ImageRect(uv[0, 0] - 15, uv[0, 1] - 15, uv[0, 0] + 15, uv[0, 1] + 15)
    res = det.process(r.render(T0, occluders=[occ]))
    assert not res.ok and res.reason == "dot_count" and res.n_dots == 7


def test_apriltag_path(cam, marker):
    r = Renderer(RenderConfig(scene="office", seed=7), cam, marker)
    det = MarkerPipeline(VisionConfig(method="apriltag", tag_size_m=0.08), cam, marker)
    T = make_T(R_from_rpy(np.pi + 0.3, -0.2, 0.4), [0.05, 0.02, 0.6])
    res = det.process(r.render(None, planes=[tag_plane(T, 0.08, tag_id=3)]))
    assert res.ok and res.image_points.shape == (4, 2) and res.cov.shape == (6, 6)
    dt, dr = pnp.pose_errors(T, res.c_T_m)
    assert dt < 5e-3 and math.degrees(dr) < 2.0
    assert det.process(r.render(None)).reason == "no_tag"


@pytest.mark.parametrize("img", [
    None, np.zeros((0, 0, 3), np.uint8), np.zeros((720, 1280), np.uint8),
    np.zeros((480, 640, 3), np.uint8), np.zeros((720, 1280, 3), np.float32),
    np.zeros((720, 1280, 4), np.uint8), "not an image",
])
def test_bad_images_are_counted_not_raised(cam, marker, img):
    det = MarkerPipeline(VisionConfig(), cam, marker)
    res = det.process(img)
    assert not res.ok and res.reason == "bad_image" and det.counts["bad_image"] == 1


def test_bad_config_rejected():
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        VisionConfig(magenta_h_lo=200)
    with pytest.raises(ValidationError):
        VisionConfig(unknown_field=1)


def test_calibration_round_trip(cam, marker):
    """Synthetic checkerboard views with known intrinsics -> fx within 1 %."""
    r = Renderer(RenderConfig(scene="plain", noise_sigma_dn=1.0), cam, marker)
    sq = 0.025
    tex = checkerboard_texture(10, 7, 24)
    rng = np.random.default_rng(3)
    views = []
    for _ in range(10):
        R = R_from_rpy(np.pi + rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
                       rng.uniform(-0.3, 0.3))
        T = make_T(R, [rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05), rng.uniform(0.35, 0.6)])
        views.append(r.render(None, planes=[TexturedPlane(T, tex, 12 * sq, 9 * sq)]).copy())
    cal = calibrate(views, (9, 6), sq)
    assert abs(cal.camera.fx / cam.fx - 1) < 0.01 and abs(cal.camera.fy / cam.fy - 1) < 0.01
    assert abs(cal.camera.cx - cam.cx) < 5 and abs(cal.camera.cy - cam.cy) < 5
    assert cal.rms_px < 0.3
    with pytest.raises(CalibrationError):
        calibrate([np.zeros((100, 100), np.uint8)] * 5, (9, 6), sq)


# Office-scene views (seed 1) where olive/khaki background inside the cut-out's concave part
# passed every blob test (ring ~0.5 magenta) and made a 9th blob: 5-6 % of the bench's frames.
# Either rule refuses it: the contrast rule, and the surround test (not all rays out of the
# olive blob meet magenta).  (With both off the 8-dot grouping still finds the marker.)
_NINTH_BLOB_VIEWS = [
    [2.096659419, 1.3500100068, -0.1325511661, -0.533255781, 0.7167736289, 0.4049359203],
    [-2.2675652236, 1.98822148, 0.8061643899, -0.6990786003, -0.5165780418, 0.058660444],
    [-2.3060981146, 1.9085656859, -0.1607834809, -0.7810118388, -0.9893177042, 0.0418010359],
    [-0.5624101151, 2.7243807505, 0.2048070626, -0.8648199598, -0.1887993981, 0.2581779336],
]


@pytest.mark.parametrize("xi", _NINTH_BLOB_VIEWS)
def test_background_in_cut_out_dropped_by_contrast_rule(cam, marker, xi):
    T = exp_se3(np.array(xi))
    img = Renderer(RenderConfig(scene="office", seed=1), cam, marker).render(T).copy()
    for cfg in (VisionConfig(), VisionConfig(dot_min_contrast_frac_of_median=0.0),
                VisionConfig(dot_ring_max_failed_rays=16)):
        res = MarkerPipeline(cfg, cam, marker).process(img)
        assert res.ok, res.reason
        dt, dr = pnp.pose_errors(T, res.c_T_m)
        assert dt < 2e-3 and math.degrees(dr) < 0.5
        np.testing.assert_allclose(res.image_points, r_project(cam, marker, T), atol=0.6)


def r_project(cam, marker, T):
    return Renderer(RenderConfig(scene="plain"), cam, marker).project_dots(T)


def test_roi_tracking_searches_only_around_the_marker(cam, marker):
    """While tracking, the coarse search runs inside the ROI only: a second marker-like target
    outside the ROI is not looked at, and the ROI result equals the full-frame one."""
    r = Renderer(RenderConfig(scene="office", seed=2), cam, marker)
    T = make_T(R_from_rpy(np.pi + 0.2, 0.1, 0.3), [-0.05, 0.0, 0.8])
    img = r.render(T).copy()
    det = MarkerPipeline(VisionConfig(), cam, marker)
    full = det.process(img)
    assert full.ok and full.roi is None
    x, y, w, h = det.predicted_roi()
    rects = list(det._coarse_candidates(img, (x, y, w, h)))
    assert rects and all(x <= rx and rx + rw <= x + w and y <= ry and ry + rh <= y + h
                         for rx, ry, rw, rh in rects)
    state = (det._last_pts, det._prev_pts, det._last_T, det._prev_T, det._last_info)
    roi = det.process(img)
    # the lean tracked path: its crop (the dots' reach and the plate) inside the predicted ROI
    lx, ly, lw, lh = roi.roi
    assert roi.ok and det.roi_lean_frames == 1
    assert x <= lx and lx + lw <= x + w and y <= ly and ly + lh <= y + h
    np.testing.assert_allclose(roi.image_points, full.image_points, atol=1e-9)
    # the general ROI search searches the predicted ROI itself
    gen = MarkerPipeline(VisionConfig(roi_lean=False), cam, marker)
    gen._last_pts, gen._prev_pts, gen._last_T, gen._prev_T, gen._last_info = state
    roi = gen.process(img)
    assert roi.ok and roi.roi == (x, y, w, h)
    np.testing.assert_allclose(roi.image_points, full.image_points, atol=1e-9)
