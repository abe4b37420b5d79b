"""vision: dot-marker pipeline (full frame, ROI) beside AprilTag 3 and cv2.aruco tag36h11.

All frames are renders with known truth (duav.sim.camera).  The baselines at their best:

* ``apriltag3``: the AprilTag 3 library (pupil-apriltags) with its recommended settings
  (tag36h11, quad_decimate 2, quad_sigma 0, refine_edges, decode_sharpening 0.25, one thread)
  and solvePnP IPPE_SQUARE on its corners;
* ``aruco``: cv2.aruco tag36h11 with ``CORNER_REFINE_APRILTAG``, solvePnP IPPE_SQUARE.

Tag frames get the same sensor noise, blur and webcam pipeline as the marker's.  Experiment
(f) runs webcam-like conditions (clutter beside the plate, 16 px blur, exposure gain 0.5,
Bayer + JPEG, a partly covered dot, everything at once) and judges each pose by the absolute
rule (wrong: > 1 cm or > 5 deg off yet reported ok) and by its NEES against the reported
covariance (consistent: inside the two-sided 95 % chi-square band of 6 DoF).  A motion-blurred
frame is judged against the pose at mid-exposure (the image is the average over the exposure;
the camera node stamps mid-exposure), not at its start.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from duav.bench.common import percentiles
from duav.geometry import R_from_rpy, exp_se3, interpolate, make_T
from duav.sim.camera import ImageRect, RenderConfig, Renderer, Webcam, tag_plane
from duav.vision import pose as pnp
from duav.vision.camera import CameraModel
from duav.vision.detector import MarkerPipeline, VisionConfig
from duav.vision.marker import load_marker

TAG_M = 0.08  # tag black square = marker plate height


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=1000, help="frames per experiment")
    parser.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads")
    parser.add_argument("--sections", default="abcdf",
                        help="experiments to run, letters of: a (time), b (accuracy and e, "
                             "wrong poses), c (blur, occlusion), d (false detections), f "
                             "(webcam conditions; accuracy and NEES do not depend on load)")
    parser.add_argument("--conditions", default="",
                        help="(f) only conditions whose name contains one of these "
                             "comma-separated strings (e.g. 'blur 16,webcam')")


def _pose(rng: np.random.Generator, d_lo: float, d_hi: float, tilt_deg: float = 50.0
          ) -> np.ndarray:
    d = rng.uniform(d_lo, d_hi)
    tilt = rng.uniform(0, math.radians(tilt_deg))
    az = rng.uniform(0, 2 * math.pi)
    R = R_from_rpy(math.pi, 0, 0) @ R_from_rpy(tilt * math.cos(az), tilt * math.sin(az),
                                               rng.uniform(-math.pi, math.pi))
    return make_T(R, [rng.uniform(-0.25, 0.25) * d, rng.uniform(-0.12, 0.12) * d, d])


def _blur_end(T: np.ndarray, blur_px: float, fx: float, rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, 2 * math.pi)
    dv = blur_px * T[2, 3] / fx
    return exp_se3(np.array([0, 0, 0, dv * math.cos(a), dv * math.sin(a), 0])) @ T


_S = TAG_M / 2
#: IPPE_SQUARE's required object order: (-s, s), (s, s), (s, -s), (-s, -s)
_TAG_OBJ = np.array([[-_S, _S, 0], [_S, _S, 0], [_S, -_S, 0], [-_S, -_S, 0]], np.float64)


class _Tag:
    """cv2.aruco tag36h11 with CORNER_REFINE_APRILTAG + solvePnP IPPE_SQUARE."""

    name = "aruco"

    def __init__(self, cam: CameraModel) -> None:
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        prm = cv2.aruco.DetectorParameters()
        prm.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
        self.det = cv2.aruco.ArucoDetector(d, prm)
        self.cam = cam

    def __call__(self, img: np.ndarray) -> np.ndarray | None:
        corners, ids, _ = self.det.detectMarkers(img)
        if ids is None or len(ids) == 0:
            return None
        return _tag_pose(self.cam, corners[0].reshape(4, 2))


class _AprilTag3:
    """The AprilTag 3 library (pupil-apriltags) with its recommended settings, one thread."""

    name = "apriltag3"

    def __init__(self, cam: CameraModel) -> None:
        import pupil_apriltags

        self.det = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=2.0,
                                            quad_sigma=0.0, refine_edges=1,
                                            decode_sharpening=0.25)
        self.cam = cam

    def __call__(self, img: np.ndarray) -> np.ndarray | None:
        dets = self.det.detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        if not dets:
            return None
        # the library's corners wrap the other way round: reorder to IPPE_SQUARE's order
        return _tag_pose(self.cam, np.asarray(dets[0].corners)[[1, 0, 3, 2]])


def _tag_pose(cam: CameraModel, corners_px: np.ndarray) -> np.ndarray | None:
    ok, rvec, tvec = cv2.solvePnP(_TAG_OBJ, corners_px.astype(np.float64), cam.K, cam.dist,
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return pnp.rvec_tvec_to_T(rvec, tvec) if ok else None


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(args.threads)
    n = 40 if args.smoke else args.frames
    cam, m = CameraModel.load(), load_marker()
    rows: list[dict] = []
    tag = _AprilTag3(cam)
    aruco = _Tag(cam)
    det = MarkerPipeline(VisionConfig(), cam, m)
    sections = set(args.sections)
    unknown = sections - set("abcdf")
    if unknown:
        raise SystemExit(f"vision: --sections {args.sections!r}: unknown {sorted(unknown)}; "
                         "allowed letters a, b, c, d, f")
    # each experiment has its own seeded generator: any subset of them renders the same
    # frames as the full run
    for k, (letter, fn) in enumerate([("a", _time_rows), ("b", _accuracy_rows),
                                      ("c", _blur_occlusion_rows), ("d", _false_rows)]):
        if letter in sections:
            r = Renderer(RenderConfig(scene="office", seed=1), cam, m)
            rows += fn(cam, m, det, tag, aruco, r, n, np.random.default_rng([2024, k]))
    if "f" in sections:
        wanted = [c.strip() for c in args.conditions.split(",") if c.strip()]
        rows += webcam_conditions(cam, m, det, tag, max(n // 5, 6), 2024, wanted)
    return {"rows": rows, "threads": args.threads, "frames": n,
            "baselines": {"tag": "AprilTag 3 (pupil-apriltags), recommended settings",
                          "aruco": "cv2.aruco tag36h11, CORNER_REFINE_APRILTAG"},
            "loadavg_1min": _loadavg(),
            "goals": {"full_vs_tag": "<= 0.5", "roi_tracking_p50_ms": "< 1",
                      "t_med_mm_0.5-1m": "< 1", "wrong": 0, "false": 0, "blur8_rate": ">= tag"}}


def _time_rows(cam: CameraModel, m, det: MarkerPipeline, tag, aruco, r: Renderer, n: int,
        rng: np.random.Generator) -> list[dict]:
    """(a) time per frame beside AprilTag 3, interleaved; ROI tracking; marker-free
    cluttered frames."""
    rows: list[dict] = []
    # (a) time per frame: marker and tag side by side in the same frames, interleaved. Each
    # frame is measured in 3 rounds (full frame, ROI, tag); round 1 gives the p50/p99 figures,
    # the per-frame best of the 3 rounds a second, scheduler-noise-free figure for both.
    rounds = 3
    t_full, t_roi, t_tag, t_aru = [], [], [], []
    b_full, b_roi, b_tag = [], [], []
    for _ in range(max(n // 3, 20)):
        T = _pose(rng, 0.4, 1.0, 35.0)
        Tt = make_T(T[:3, :3], T[:3, 3] + [0.14 * T[2, 3], 0, 0])
        img = r.render(T, planes=[tag_plane(Tt, TAG_M)]).copy()
        tf, tr, tt = [], [], []
        for _ in range(rounds):
            det.reset_tracking()
            t0 = time.perf_counter()
            res = det.process(img)
            t1 = time.perf_counter()
            if res.ok:
                det.process(img)
                t2 = time.perf_counter()
                det.process(img)
                tr.append(time.perf_counter() - t2)
            tf.append(t1 - t0)
            t0 = time.perf_counter()
            tag(img)
            tt.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        aruco(img)
        t_aru.append(time.perf_counter() - t0)
        t_full.append(tf[0])
        t_tag.append(tt[0])
        b_full.append(min(tf))
        b_tag.append(min(tt))
        if tr:
            t_roi.append(tr[0])
            b_roi.append(min(tr))
    pf, pr, pt, pa = (percentiles(np.array(x) * 1e3) for x in (t_full, t_roi, t_tag, t_aru))
    bf, br, bt = (percentiles(np.array(x) * 1e3) for x in (b_full, b_roi, b_tag))
    rows.append({"exp": "a time", "case": "dots full frame", "p50_ms": pf["p50"],
                 "p99_ms": pf["p99"], "tag_p50_ms": pt["p50"],
                 "ratio_to_tag": pf["p50"] / pt["p50"], "aruco_p50_ms": pa["p50"]})
    rows.append({"exp": "a time", "case": "dots ROI, same frame again", "p50_ms": pr["p50"],
                 "p99_ms": pr["p99"], "tag_p50_ms": pt["p50"],
                 "ratio_to_tag": pr["p50"] / pt["p50"]})
    rows.append({"exp": "a time", "case": "dots full frame, best of 3", "p50_ms": bf["p50"],
                 "p99_ms": bf["p99"], "tag_p50_ms": bt["p50"],
                 "ratio_to_tag": bf["p50"] / bt["p50"]})
    rows.append({"exp": "a time", "case": "dots ROI, same frame again, best of 3",
                 "p50_ms": br["p50"], "p99_ms": br["p99"], "tag_p50_ms": bt["p50"],
                 "ratio_to_tag": br["p50"] / bt["p50"]})
    rows += roi_tracking_rows(cam, m, tag, max(n // 5, 20), rng)

    # (a') marker-free cluttered frames: the cost of finding nothing
    t_none, t_none_tag = [], []
    rc = Renderer(RenderConfig(scene="distractors", seed=77, n_distractors=80), cam, m)
    for _ in range(max(n // 5, 10)):
        img = rc.render(None).copy()
        det.reset_tracking()
        t0 = time.perf_counter()
        det.process(img)
        t1 = time.perf_counter()
        tag(img)
        t_none.append(t1 - t0)
        t_none_tag.append(time.perf_counter() - t1)
    pn, pnt = (percentiles(np.array(x) * 1e3) for x in (t_none, t_none_tag))
    rows.append({"exp": "a time", "case": "marker-free cluttered frame", "p50_ms": pn["p50"],
                 "p99_ms": pn["p99"], "tag_p50_ms": pnt["p50"],
                 "ratio_to_tag": pn["p50"] / pnt["p50"]})
    return rows


def _accuracy_rows(cam: CameraModel, m, det: MarkerPipeline, tag, aruco, r: Renderer, n: int,
        rng: np.random.Generator) -> list[dict]:
    """(b) accuracy against distance, (e) wrong poses."""
    rows: list[dict] = []
    # (b) + (e) accuracy against distance, wrong poses
    bins = [(0.2, 0.5), (0.5, 1.0), (1.0, 1.5)]
    wrong_dots = wrong_tag = ok_total = tag_total = 0
    per_bin = max(n // len(bins), 10)
    for lo, hi in bins:
        te, re, tt, rt, okd, okt, aru = [], [], [], [], 0, 0, []
        for _ in range(per_bin):
            T = _pose(rng, lo, hi)
            det.reset_tracking()
            res = det.process(r.render(T))
            if res.ok:
                okd += 1
                dt, dr = pnp.pose_errors(T, res.c_T_m)
                te.append(dt)
                re.append(dr)
                wrong_dots += pnp.is_wrong_pose(T, res.c_T_m)
            tag_img = r.render(None, planes=[tag_plane(T, TAG_M)])
            Ta = aruco(tag_img)
            if Ta is not None:
                aru.append(pnp.pose_errors(T, Ta)[0])
            Tg = tag(tag_img)
            if Tg is not None:
                okt += 1
                dt, dr = pnp.pose_errors(T, Tg)
                tt.append(dt)
                rt.append(dr)
                wrong_tag += pnp.is_wrong_pose(T, Tg)
        ok_total += okd
        tag_total += okt
        med = lambda a: float(np.median(a)) if a else float("nan")  # noqa: E731
        rows.append({"exp": "b accuracy", "case": f"{lo}-{hi} m", "rate": okd / per_bin,
                     "t_med_mm": med(te) * 1e3, "t_p95_mm": float(np.percentile(te, 95)) * 1e3
                     if te else float("nan"), "r_med_deg": math.degrees(med(re)),
                     "tag_rate": okt / per_bin, "tag_t_med_mm": med(tt) * 1e3,
                     "tag_r_med_deg": math.degrees(med(rt)),
                     "aruco_rate": len(aru) / per_bin, "aruco_t_med_mm": med(aru) * 1e3})
    rows.append({"exp": "e wrong poses", "case": ">5 deg or >10% dist", "frames": per_bin * 3,
                 "ok": ok_total, "wrong": wrong_dots, "tag_ok": tag_total, "tag_wrong": wrong_tag})
    return rows


def _blur_occlusion_rows(cam: CameraModel, m, det: MarkerPipeline, tag, aruco, r: Renderer, n: int,
        rng: np.random.Generator) -> list[dict]:
    """(c) detection rate against motion blur and occlusion."""
    rows: list[dict] = []
    # (c) detection rate against motion blur and occlusion
    per = max(n // 5, 10)
    for blur in (0, 4, 8, 12, 16):
        okd = okt = 0
        for _ in range(per):
            T = _pose(rng, 0.4, 1.0, 40.0)
            T1 = _blur_end(T, blur, cam.fx, rng)
            det.reset_tracking()
            okd += det.process(r.render(T, T1)).ok
            okt += tag(r.render(None, planes=[tag_plane(T, TAG_M)]) if blur == 0 else
                       _render_tag_blur(r, T, T1)) is not None
        rows.append({"exp": "c blur", "case": f"{blur} px", "rate": okd / per,
                     "tag_rate": okt / per})
    okd = okt = 0
    for _ in range(per):
        T = _pose(rng, 0.4, 1.0, 40.0)
        uv = r.project_dots(T)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        w = (hi - lo) * 0.3
        x0 = rng.uniform(lo[0] - w[0], hi[0])
        y0 = rng.uniform(lo[1] - w[1], hi[1])
        occ = [ImageRect(x0, y0, x0 + w[0], y0 + w[1])]
        det.reset_tracking()
        okd += det.process(r.render(T, occluders=occ)).ok
        okt += tag(r.render(None, planes=[tag_plane(T, TAG_M)], occluders=occ)) is not None
    rows.append({"exp": "c occlusion", "case": "30% x 30% box", "rate": okd / per,
                 "tag_rate": okt / per})
    return rows


def _false_rows(cam: CameraModel, m, det: MarkerPipeline, tag, aruco, r: Renderer, n: int,
        rng: np.random.Generator) -> list[dict]:
    """(d) false detections on marker-free distractor scenes."""
    rows: list[dict] = []
    # (d) false detections on marker-free distractor scenes
    false_dots = false_tag = 0
    n_scenes = max(n // 50, 4)
    frames_d = 0
    for s in range(n_scenes):
        rd = Renderer(RenderConfig(scene="distractors", seed=1000 + s, n_distractors=80), cam, m)
        for _ in range(n // n_scenes):
            img = rd.render(None)
            det.reset_tracking()
            false_dots += det.process(img).ok
            false_tag += tag(img) is not None
            frames_d += 1
    rows.append({"exp": "d false det", "case": "distractor scenes", "frames": frames_d,
                 "false": false_dots, "tag_false": false_tag})
    return rows


def roi_tracking_rows(cam: CameraModel, m, tag, n: int, rng: np.random.Generator
                      ) -> list[dict]:
    """(a'') ROI tracking as the vision node runs it: sequences of consecutive frames of a
    moving marker (30 fps, up to 0.3 m/s and 40 deg/s), the region of interest predicted from
    the previous poses, a full-frame search when the ROI loses the marker. Per frame our
    pipeline, then AprilTag 3 on the same frame (interleaved); ROI frames judged by the
    absolute rule."""
    r = Renderer(RenderConfig(scene="office", seed=21), cam, m)
    det = MarkerPipeline(VisionConfig(), cam, m)
    t_roi, t_tag, t_full = [], [], []
    frames = tracked = wrong = ok = 0
    fallbacks0 = det.roi_fallbacks
    seq = 20
    for _ in range(max(n // seq, 1)):
        T = _pose(rng, 0.4, 1.0, 35.0)
        xi = np.concatenate([rng.uniform(-1, 1, 3) * math.radians(40.0) / 30.0,
                             rng.uniform(-1, 1, 3) * 0.3 / 30.0 / math.sqrt(3)])
        step = exp_se3(xi)
        det.reset_tracking()
        for _k in range(seq):
            img = r.render(T).copy()
            t0 = time.perf_counter()
            res = det.process(img)
            dt = time.perf_counter() - t0
            t0 = time.perf_counter()
            tag(img)
            tt = time.perf_counter() - t0
            frames += 1
            ok += res.ok
            if res.roi is not None:
                tracked += 1
                t_roi.append(dt)
                t_tag.append(tt)
                wrong += res.ok and is_wrong_absolute(T, res.c_T_m)
            else:
                t_full.append(dt)
            T = T @ step
            if T[2, 3] < 0.3 or T[2, 3] > 1.3:
                break
    pr, pt = percentiles(np.array(t_roi) * 1e3), percentiles(np.array(t_tag) * 1e3)
    return [{"exp": "a time", "case": "dots ROI tracking (moving marker, previous pose)",
             "frames": frames, "roi_frames": tracked, "detected": ok,
             "roi_fallbacks": det.roi_fallbacks - fallbacks0, "wrong_abs": wrong,
             "lean_frames": det.roi_lean_frames, "lean_handovers": det.roi_lean_handovers,
             "p50_ms": pr.get("p50", float("nan")), "p99_ms": pr.get("p99", float("nan")),
             "tag_p50_ms": pt.get("p50", float("nan")),
             "ratio_to_tag": pr.get("p50", float("nan")) / pt.get("p50", float("nan"))
             if t_roi else float("nan")}]


def _loadavg() -> float:
    """1-minute load average at the end of the run (the machine is shared)."""
    try:
        import os

        return float(os.getloadavg()[0])
    except (OSError, AttributeError):
        return float("nan")


def _render_tag_blur(r: Renderer, T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """Tag with the same motion blur: sub-frames averaged (as the marker renderer does)."""
    k = 12
    acc = None
    for i in range(k):
        img = r.render(None, planes=[tag_plane(interpolate(T0, T1, (i + 0.5) / k), TAG_M)],
                       noise=False).astype(np.float32)
        acc = img if acc is None else acc + img
    out = np.clip(acc / k, 0, 255).astype(np.uint8)
    r._add_noise(out)  # the same sensor noise as the marker's frames
    return out


# ---------------------------------------------------------------------- (f) webcam conditions
#: two-sided 95 % band of chi-square with 6 degrees of freedom
NEES_BAND_6DOF = (1.2373442, 14.4493753)
WEBCAM_BAYER_JPEG60 = Webcam(bayer=True, jpeg_quality=60)
WEBCAM_ALL = Webcam(bayer=True, jpeg_quality=75, auto_exposure=True, wb_drift=0.08)


def nees(c_T_m_true: np.ndarray, c_T_m_est: np.ndarray, cov: np.ndarray) -> float:
    """Normalised estimation error squared of a pose against its right-perturbation covariance
    (omega, v): xi = log(T_est^-1 T_true), NEES = xi^T cov^-1 xi."""
    from duav.geometry import inv, log_se3

    xi = log_se3(inv(c_T_m_est) @ c_T_m_true)
    return float(xi @ np.linalg.pinv(cov) @ xi)


def is_wrong_absolute(c_T_m_true: np.ndarray, c_T_m_est: np.ndarray) -> bool:
    """The absolute rule: more than 1 cm or 5 degrees off."""
    dt, dr = pnp.pose_errors(c_T_m_true, c_T_m_est)
    return dt > 0.01 or math.degrees(dr) > 5.0


def _graze_one_dot(r: Renderer, T: np.ndarray, rng: np.random.Generator) -> ImageRect:
    """An occluder covering 20-60 % of one dot's diameter, coming from one side."""
    uv = r.project_dots(T)
    k = int(rng.integers(0, len(uv)))
    rad = r.marker.dot_radius_m * r.camera.fx / T[2, 3]
    f = rng.uniform(0.2, 0.6)
    cx, cy = uv[k]
    big = 6 * rad
    side = int(rng.integers(0, 4))
    edge = rad - 2 * rad * f  # the occluder's edge, from the dot centre toward its side
    if side == 0:
        return ImageRect(cx + edge, cy - big, cx + big, cy + big)
    if side == 1:
        return ImageRect(cx - big, cy - big, cx - edge, cy + big)
    if side == 2:
        return ImageRect(cx - big, cy + edge, cx + big, cy + big)
    return ImageRect(cx - big, cy - big, cx + big, cy - edge)


def webcam_condition_list() -> list[tuple[str, RenderConfig, tuple[float, float], dict]]:
    """(f)'s conditions: (name, render config, distance band [m], extra: ``blur`` px of motion
    blur, ``graze``: one dot 20-60 % covered)."""
    from duav.sim.camera import Lighting

    return [
        ("clutter 0.3-0.5 m", RenderConfig(scene="distractors", seed=11, plate_clutter=6),
         (0.3, 0.5), {}),
        ("clutter 0.5-1.0 m", RenderConfig(scene="distractors", seed=12, plate_clutter=6),
         (0.5, 1.0), {}),
        ("clutter 1.0-1.2 m", RenderConfig(scene="distractors", seed=13, plate_clutter=6),
         (1.0, 1.2), {}),
        ("blur 16 px", RenderConfig(scene="office", seed=14), (0.4, 1.0), {"blur": 16}),
        ("blur 4 px", RenderConfig(scene="office", seed=15), (0.4, 1.0), {"blur": 4}),
        ("exposure gain 0.5", RenderConfig(scene="office", seed=16,
                                           lighting=Lighting(gain=0.5)), (0.4, 1.0), {}),
        ("bayer + jpeg q60", RenderConfig(scene="office", seed=17,
                                          webcam=WEBCAM_BAYER_JPEG60), (0.4, 1.0), {}),
        ("dot 20-60 % covered", RenderConfig(scene="office", seed=18), (0.4, 1.0),
         {"graze": True}),
        ("webcam: clutter, bayer, jpeg q75, AE, WB drift",
         RenderConfig(scene="distractors", seed=19, plate_clutter=4, webcam=WEBCAM_ALL),
         (0.3, 1.2), {}),
        # the reference: the covariance must stay consistent on clean frames as well
        ("clean office 0.3-1.2 m", RenderConfig(scene="office", seed=20), (0.3, 1.2), {}),
    ]


def webcam_conditions(cam: CameraModel, m, det: MarkerPipeline, tag, per: int, seed: int,
                      wanted: list[str] | None = None) -> list[dict]:
    """(f): detection, wrong poses (absolute rule) and NEES per webcam-like condition.

    Each condition draws its poses from its own generator (``seed``, its index), so a run of
    some conditions (``wanted``: names containing one of these strings; None or empty: all)
    renders the same frames as the full run."""
    conds = webcam_condition_list()
    rows = []
    for k, (name, rcfg, (lo, hi), extra) in enumerate(conds):
        if wanted and not any(w in name for w in wanted):
            continue
        rng = np.random.default_rng([seed, 100 + k])
        r = Renderer(rcfg, cam, m)
        okd = wrong = okt = 0
        nees_v: list[float] = []
        reasons: dict[str, int] = {}
        t_det: list[float] = []
        for _ in range(per):
            T = _pose(rng, lo, hi, 45.0)
            T1 = _blur_end(T, extra["blur"], cam.fx, rng) if "blur" in extra else None
            T_mid = T if T1 is None else interpolate(T, T1, 0.5)
            occ = [_graze_one_dot(r, T, rng)] if extra.get("graze") else []
            img = r.render(T, T1, occluders=occ)
            det.reset_tracking()
            t0 = time.perf_counter()
            res = det.process(img)
            t_det.append(time.perf_counter() - t0)
            reasons[res.reason] = reasons.get(res.reason, 0) + 1
            if res.ok:
                okd += 1
                wrong += is_wrong_absolute(T_mid, res.c_T_m)
                nees_v.append(nees(T_mid, res.c_T_m, res.cov))
            tag_img = (r.render(None, planes=[tag_plane(T, TAG_M)], occluders=occ) if T1 is None
                       else _render_tag_blur(r, T, T1))
            Tg = tag(tag_img)
            okt += Tg is not None and not is_wrong_absolute(T_mid, Tg)
        nv = np.asarray(nees_v)
        inside = ((nv >= NEES_BAND_6DOF[0]) & (nv <= NEES_BAND_6DOF[1])).mean() if nv.size \
            else float("nan")
        rows.append({"exp": "f webcam", "case": name, "frames": per, "rate": okd / per,
                     "wrong_abs": wrong, "nees_p50": float(np.median(nv)) if nv.size
                     else float("nan"),
                     "nees_p95": float(np.percentile(nv, 95)) if nv.size else float("nan"),
                     "nees_in_band": float(inside), "p50_ms": float(np.median(t_det)) * 1e3,
                     "reasons": reasons, "tag_rate_right": okt / per})
    return rows
