"""Issue 14, third round: the webcam combination (clutter, Bayer, JPEG q75, auto exposure,
white-balance drift) where the colour groups fail, the opening that shifted every yellow blob,
and the dot-noise model's consistency -- seeded renders judged against their truth."""

import numpy as np
import pytest

from duav.bench.vision import (
    NEES_BAND_6DOF,
    _blur_end,
    _pose,
    is_wrong_absolute,
    nees,
    webcam_condition_list,
)
from duav.geometry import interpolate
from duav.sim.camera import RenderConfig, Renderer
from duav.vision import pose as pnp
from duav.vision.detector import MarkerPipeline, VisionConfig, _open


def _condition(name: str) -> tuple[RenderConfig, tuple[float, float], dict]:
    for n, rcfg, band, extra in webcam_condition_list():
        if n.startswith(name):
            return rcfg, band, extra
    raise KeyError(name)


def test_open_does_not_shift_blobs():
    """The opening of a blob by a k x k square (k even or odd) is the union of the k x k
    squares inside it: a 6 x 6 square stays in place (OpenCV's MORPH_OPEN with a 2 x 2 kernel
    moves it one pixel toward +x, +y)."""
    m = np.zeros((20, 20), np.uint8)
    m[5:11, 7:13] = 255
    m[15, 2] = 255  # a speck: removed
    for k in (2, 3, 4):
        o = _open(m, k)
        ys, xs = np.nonzero(o)
        assert (xs.min(), xs.max(), ys.min(), ys.max()) == (7, 12, 5, 10)
    rng = np.random.default_rng(0)
    for k in (2, 3, 4):
        a = ((rng.random((24, 24)) < 0.7) * 255).astype(np.uint8)
        a[:5], a[-5:], a[:, :5], a[:, -5:] = 0, 0, 0, 0
        ref = np.zeros_like(a)
        for y in range(25 - k):
            for x in range(25 - k):
                if a[y:y + k, x:x + k].all():
                    ref[y:y + k, x:x + k] = 255
        np.testing.assert_array_equal(_open(a, k), ref)


def test_blurred_dots_have_no_common_shift(cam, marker):
    """16 px motion blur: the dot centres' common error against the truth (the projected
    discs' centroids at mid-exposure) is a few hundredths of a pixel (it was 0.4-0.9 px
    toward +x, +y with the shifting opening)."""
    r = Renderer(RenderConfig(scene="office", seed=5), cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(5)
    shifts = []
    for _ in range(8):
        T = _pose(rng, 0.5, 0.8, 20.0)
        T1 = _blur_end(T, 16.0, cam.fx, rng)
        Tm = interpolate(T, T1, 0.5)
        det.reset_tracking()
        res = det.process(r.render(T, T1).copy())
        if not res.ok:
            continue
        truth = pnp.project_ideal(Tm, marker.dots_m, cam.K) + det._disc_centroid_offset(Tm)
        shifts.append(np.linalg.norm((cam.undistort_px(res.image_points) - truth).mean(axis=0)))
    assert len(shifts) >= 6
    assert float(np.median(shifts)) < 0.1 and max(shifts) < 0.25


def test_webcam_combo_at_drifted_white_balance(cam, marker):
    """The bench's webcam combination late in its white-balance drift (frames 80-95, two
    pose seeds): the plate's two halves lit differently with red clipping -- no colour group
    forms, and the marker used to be refused ('ordering_ambiguous', from fake markers
    elsewhere; 6 of 16 frames of seed 21). With the colour-free layout groups it is found,
    and no pose is wrong."""
    rcfg, (lo, hi), _ = _condition("webcam")
    det = MarkerPipeline(VisionConfig(), cam, marker)
    colour_only = MarkerPipeline(VisionConfig(layout_groups=False), cam, marker)
    n = ok = ok_colour = wrong = 0
    for seed in (20, 21):
        r = Renderer(rcfg, cam, marker)
        r.frame_index = 80
        rng = np.random.default_rng(seed)
        for _ in range(16):
            T = _pose(rng, lo, hi, 45.0)
            img = r.render(T).copy()
            r.frame_index += 1
            n += 1
            for d in (det, colour_only):
                d.reset_tracking()
            a, b = det.process(img), colour_only.process(img)
            ok += a.ok
            ok_colour += b.ok
            wrong += a.ok and is_wrong_absolute(T, a.c_T_m)
            wrong += b.ok and is_wrong_absolute(T, b.c_T_m)
    assert wrong == 0
    assert ok >= n - 1
    assert ok_colour <= ok - 3


def _nees_run(cam, marker, name, n, seed):
    rcfg, (lo, hi), extra = _condition(name)
    r = Renderer(rcfg, cam, marker)
    det = MarkerPipeline(VisionConfig(), cam, marker)
    rng = np.random.default_rng(seed)
    ok = wrong = 0
    nv = []
    for _ in range(n):
        T = _pose(rng, lo, hi, 45.0)
        T1 = _blur_end(T, extra["blur"], cam.fx, rng) if "blur" in extra else None
        Tm = T if T1 is None else interpolate(T, T1, 0.5)
        det.reset_tracking()
        res = det.process(r.render(T, T1).copy())
        if res.ok:
            ok += 1
            wrong += is_wrong_absolute(Tm, res.c_T_m)
            nv.append(nees(Tm, res.c_T_m, res.cov))
    return ok, wrong, np.array(nv)


@pytest.mark.parametrize("name,seed", [("clean office", 61), ("blur 4", 62),
                                       ("exposure", 63), ("blur 16", 64)])
def test_covariance_follows_image_quality(cam, marker, name, seed):
    """Clean, slightly blurred, dark and strongly blurred frames: the NEES is inside the 95 %
    band of chi-square(6) for most detections and its median near 6 -- the covariance is
    neither too small (fusion would trust bad poses) nor inflated everywhere."""
    ok, wrong, nv = _nees_run(cam, marker, name, 16, seed)
    assert ok >= 14 and wrong == 0
    inside = np.mean((nv >= NEES_BAND_6DOF[0]) & (nv <= NEES_BAND_6DOF[1]))
    assert inside >= 0.8
    assert 2.0 < float(np.median(nv)) < 10.0
