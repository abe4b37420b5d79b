"""Issue 14: the dot detector on webcam-like renders with known truth -- marker-coloured
clutter touching the plate, partly covered dots, blur, Bayer + JPEG -- judged by the absolute
rule (reported ok yet > 1 cm or > 5 deg off = wrong) and by NEES against the reported
covariance; and the image-noise covariance model itself."""

import cv2
import numpy as np
import pytest

from duav.bench.vision import (
    NEES_BAND_6DOF,
    WEBCAM_BAYER_JPEG60,
    _blur_end,
    _graze_one_dot,
    _pose,
    is_wrong_absolute,
    nees,
)
from duav.geometry import interpolate, make_T
from duav.sim.camera import ImageRect, RenderConfig, Renderer
from duav.vision import pose as pnp
from duav.vision.detector import MarkerPipeline, VisionConfig


def _run(cam, marker, rcfg, n, d_lo, d_hi, seed, blur=0.0, graze=False):
    """(detected, wrong by the absolute rule, NEES list) over ``n`` seeded renders."""
    det = MarkerPipeline(VisionConfig(), cam, marker)
    r = Renderer(rcfg, cam, marker)
    rng = np.random.default_rng(seed)
    ok = wrong = 0
    nv = []
    for _ in range(n):
        T = _pose(rng, d_lo, d_hi, 45.0)
        T1 = _blur_end(T, blur, cam.fx, rng) if blur else None
        occ = [_graze_one_dot(r, T, rng)] if graze else []
        det.reset_tracking()
        res = det.process(r.render(T, T1, occluders=occ))
        if res.ok:
            T_mid = T if T1 is None else interpolate(T, T1, 0.5)
            ok += 1
            wrong += is_wrong_absolute(T_mid, res.c_T_m)
            nv.append(nees(T_mid, res.c_T_m, res.cov))
    return ok, wrong, np.array(nv)


@pytest.mark.parametrize("d_lo,d_hi,seed", [(0.3, 0.5, 11), (0.5, 1.0, 12), (1.0, 1.2, 13)])
def test_clutter_touching_the_plate(cam, marker, d_lo, d_hi, seed):
    """Magenta patches (with yellow dots), yellow and olive dots beside and behind the plate,
    on a background of fake markers: the plate is found (it used to merge with the clutter
    into one region with 20-60 dots) and no pose is wrong."""
    rcfg = RenderConfig(scene="distractors", seed=seed, plate_clutter=6)
    ok, wrong, _ = _run(cam, marker, rcfg, 8, d_lo, d_hi, seed)
    assert wrong == 0
    assert ok >= 7


def test_grazed_dot_is_refused_or_down_weighted(cam, marker):
    """One dot 20-60 % covered by an occluder from one side: never a wrong pose."""
    ok, wrong, nv = _run(cam, marker, RenderConfig(scene="office", seed=18), 20, 0.4, 1.0, 18,
                         graze=True)
    assert wrong == 0
    assert np.all(nv <= NEES_BAND_6DOF[1] * 2)


def test_dot_cut_by_occluder_has_failed_rays(cam, marker):
    """The surround test: a dot half under an occluder is refused (7 dots left -> no pose),
    the same frame without the occluder gives the pose."""
    r = Renderer(RenderConfig(scene="office", seed=3), cam, marker)
    T = _pose(np.random.default_rng(4), 0.5, 0.7, 20.0)
    uv = r.project_dots(T)
    rad = marker.dot_radius_m * cam.fx / T[2, 3]
    cx, cy = uv[0]
    occ = ImageRect(cx, cy - 6 * rad, cx + 6 * rad, cy + 6 * rad)  # covers its right half
    det = MarkerPipeline(VisionConfig(), cam, marker)
    assert det.process(r.render(T).copy()).ok
    det.reset_tracking()
    res = det.process(r.render(T, occluders=[occ]).copy())
    assert not res.ok and res.reason == "dot_count"


def test_blur_16px_detected_and_judged_at_mid_exposure(cam, marker):
    ok, wrong, nv = _run(cam, marker, RenderConfig(scene="office", seed=14), 12, 0.4, 1.0, 14,
                         blur=16.0)
    assert ok >= 10 and wrong == 0
    assert np.mean((nv >= NEES_BAND_6DOF[0]) & (nv <= NEES_BAND_6DOF[1])) >= 0.7


def test_bayer_jpeg_nees_consistent(cam, marker):
    """Bayer demosaic + JPEG q60: the reported covariance covers the error (NEES median was
    ~70 with the old fixed 0.08 px model)."""
    rcfg = RenderConfig(scene="office", seed=17, webcam=WEBCAM_BAYER_JPEG60)
    ok, wrong, nv = _run(cam, marker, rcfg, 16, 0.4, 1.0, 17)
    assert ok >= 15 and wrong == 0
    assert NEES_BAND_6DOF[0] < float(np.median(nv)) < NEES_BAND_6DOF[1]
    assert np.mean((nv >= NEES_BAND_6DOF[0]) & (nv <= NEES_BAND_6DOF[1])) >= 0.8


def test_covariance_image_noise_matches_monte_carlo():
    """The sandwich formula of the weighted fit equals the sample covariance of the linear
    estimate under per-point noise + a common shift, and reduces to sigma^2 (J^T J)^-1."""
    rng = np.random.default_rng(0)
    J = rng.normal(size=(16, 6)) * 50.0
    sig = rng.uniform(0.05, 0.5, 8)
    sc = 0.3
    C = pnp.covariance_image_noise(J, sig, sc)
    W = np.repeat(1.0 / sig ** 2, 2)
    A = np.linalg.inv((J * W[:, None]).T @ J) @ (J * W[:, None]).T
    n = 20000
    e = rng.normal(size=(n, 8, 2)) * sig[None, :, None] + rng.normal(size=(n, 1, 2)) * sc
    dx = e.reshape(n, 16) @ A.T
    scale = np.sqrt(np.outer(np.diag(C), np.diag(C)))
    np.testing.assert_allclose(np.cov(dx.T) / scale, C / scale, atol=0.04)
    C0 = pnp.covariance_image_noise(J, np.full(8, 0.2), 0.0)
    np.testing.assert_allclose(C0, pnp.covariance(J, 0.2), rtol=1e-9)


def test_weighted_refinement_ignores_a_down_weighted_outlier(cam, marker):
    """A dot moved 3 px with weight 1/50: the weighted fit stays within 0.3 mm of the truth."""
    T = _pose(np.random.default_rng(2), 0.6, 0.6, 30.0)
    uv = pnp.project_ideal(T, marker.dots_m, cam.K)
    uv[2] += (3.0, -1.0)
    w = np.ones(8)
    w[2] = 1.0 / 50.0
    T0 = T.copy()
    T0[:3, 3] += 0.002
    fit = pnp.refine_lm(T0, marker.dots_m, uv, cam.K, 30, weights=w)
    dt, _ = pnp.pose_errors(T, fit.c_T_m)
    assert dt < 3e-4
    fit_u = pnp.refine_lm(T0, marker.dots_m, uv, cam.K, 30)
    assert pnp.pose_errors(T, fit_u.c_T_m)[0] > dt


def _rim_streak_pose():
    """Known truth from the vision bench's 16 px blur condition (seed 2024, frame 88): 0.77 m,
    the streak nearly vertical; corner dot B's streak ends at the plate's blurred top rim, where
    the grey background mixes into the plate. Its luma coverage centroid was 1.0 px off along
    the streak (the yellowness one 0.4 px): the pose came out 11 mm off, reported ok."""
    T = make_T(cv2.Rodrigues(np.array([-2.5064405811170474, 0.3816290811725625,
                                       0.4618256947661952]))[0],
               [-0.1270528559687214, -0.042845013547433586, 0.771563696628839])
    T1 = T.copy()
    T1[:3, 3] = [-0.12591233684642736, -0.02925187156332331, 0.771563696628839]
    return T, T1


def test_blur_over_the_rim_is_down_weighted(cam, marker):
    """The same rim-crossing blurred frame under 6 noise draws: with the two-colour
    disagreement in the noise model (a dot's own sigma and the common scale) no pose is wrong
    and every NEES stays below the 99.9 % point of chi-square(6); without it one draw is a
    wrong pose with a NEES of 33."""
    T, T1 = _rim_streak_pose()
    T_mid = interpolate(T, T1, 0.5)

    def run(cfg):
        det = MarkerPipeline(cfg, cam, marker)
        r = Renderer(RenderConfig(scene="office", seed=14), cam, marker)
        out = []
        for _ in range(6):
            det.reset_tracking()
            res = det.process(r.render(T, T1))
            out.append(None if not res.ok else
                       (is_wrong_absolute(T_mid, res.c_T_m), nees(T_mid, res.c_T_m, res.cov)))
        return out

    with_mix = run(VisionConfig())
    assert all(o is not None for o in with_mix)  # still detected: down-weighted, not refused
    assert not any(w for w, _ in with_mix)
    assert max(n for _, n in with_mix) < 22.46
    without = run(VisionConfig(sigma_mix_k=0.0, sigma_scale_mix_k=0.0))
    assert any(o is not None and o[0] for o in without)


def test_two_colour_disagreement_small_on_sharp_dots(cam, marker):
    """Sharp, clean frames: the luma and yellowness centroids agree (the two-colour model
    holds) -- the mix term adds nothing there."""
    det = MarkerPipeline(VisionConfig(), cam, marker)
    r = Renderer(RenderConfig(scene="office", seed=20), cam, marker)
    rng = np.random.default_rng(20)
    mixes = []
    for _ in range(6):
        det.reset_tracking()
        res = det.process(r.render(_pose(rng, 0.3, 1.2, 45.0)))
        assert res.ok
        mixes.append(res.extra["dot_info"][:, 4])
    mixes = np.concatenate(mixes)
    assert float(mixes.max()) < VisionConfig().mix_free_px
    assert float(np.median(mixes)) < 0.03
