"""Marker detector + pose pipeline (thesis 2.5.2 and 2.5.3, plus ROI tracking and sub-pixel dots).

``MarkerPipeline(VisionConfig(...), camera=CameraModel.load(path)).process(image_bgr)``
returns a :class:`MarkerResult` for every frame; failures are results with a reason, never
exceptions (only a wrong config or camera raises, at construction / :meth:`update_config`).

Steps of the colour detector (``method="dots"``):

1. candidates: the predicted region of interest while tracking, else the magenta regions of a
   ``coarse_downscale``-times smaller copy of the frame (``coarse_downscale=1``: the thesis's
   full-resolution threshold);
2. per candidate, full resolution: BGR->HSV, magenta threshold (hue band that may wrap past
   179: two ``inRange`` ORed), morphological opening, connected magenta regions, largest first;
3. per magenta region ("cut out"): yellow threshold, opening, blobs tested for area, aspect
   ratio (second moments), roundness (area / moment-ellipse area) and a magenta ring around;
4. exactly 8 dots -> sub-pixel centres (coverage-weighted moments), undistorted, sorted into the
   model's order (hull corners + IPPE rotation test, :func:`duav.vision.pose.order_dots`);
5. pose: initial IPPE pose of the ordering (or SQPnP), Levenberg-Marquardt on all dots,
   covariance ``sigma^2 (J^T J)^+``, gates (reprojection RMS, covariance, range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.vision import pose as pnp
from duav.vision.camera import CameraModel
from duav.vision.marker import MarkerModel, load_marker


class Reason(StrEnum):
    """Why a frame gave no pose (``MarkerResult.reason``); ``OK`` when it did."""

    OK = "ok"
    BAD_IMAGE = "bad_image"
    NO_MAGENTA = "no_magenta"
    DOT_COUNT = "dot_count"
    ORDERING_AMBIGUOUS = "ordering_ambiguous"
    NO_TAG = "no_tag"
    PNP_FAILED = "pnp_failed"
    REPROJECTION = "reprojection"
    COVARIANCE = "covariance"
    OUT_OF_RANGE = "out_of_range"


_REASON_RANK = {r: k for k, r in enumerate(
    [Reason.NO_MAGENTA, Reason.DOT_COUNT, Reason.ORDERING_AMBIGUOUS, Reason.PNP_FAILED,
     Reason.OUT_OF_RANGE, Reason.COVARIANCE, Reason.REPROJECTION])}


class VisionConfig(BaseModel):
    """Detector thresholds and gates (the vision node's params). Hue on OpenCV's 0..179 scale;
    a band with ``h_lo > h_hi`` wraps through 0 (magenta under warm light)."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["dots", "apriltag"] = "dots"
    # --- colour thresholds
    magenta_h_lo: int = Field(138, ge=0, le=179)
    magenta_h_hi: int = Field(4, ge=0, le=179)
    magenta_s_min: int = Field(70, ge=0, le=255)
    magenta_v_min: int = Field(50, ge=0, le=255)
    yellow_h_lo: int = Field(14, ge=0, le=179)
    yellow_h_hi: int = Field(42, ge=0, le=179)
    yellow_s_min: int = Field(90, ge=0, le=255)
    yellow_v_min: int = Field(80, ge=0, le=255)
    magenta_open_px: int = Field(3, ge=1, le=15, description="opening kernel, magenta mask")
    yellow_open_px: int = Field(2, ge=1, le=15, description="opening kernel, yellow mask")
    coarse_downscale: int = Field(4, ge=1, le=8, description="magenta search resolution divisor")
    min_region_area_px: int = Field(300, ge=1, description="smallest magenta region, full res")
    max_regions: int = Field(12, ge=1, le=200)
    # --- dot tests
    dot_min_area_px: int = Field(5, ge=1)
    dot_max_area_frac: float = Field(0.08, gt=0, le=1, description="of the region's bbox area")
    dot_max_aspect: float = Field(6.0, ge=1.0)
    dot_min_roundness: float = Field(0.6, ge=0.0, le=1.2,
                                     description="area / area of the moment ellipse")
    dot_min_area_frac_of_median: float = Field(
        0.25, ge=0.0, le=1.0, description="drop blobs smaller than this x the median dot area")
    dot_ring_min_magenta: float = Field(0.45, ge=0.0, le=1.0,
                                        description="fraction of magenta around each dot")
    subpixel: bool = True
    # --- ordering / pose
    ordering_min_ratio: float = Field(9.0, ge=1.0)
    initial_pose: Literal["ippe_ordering", "sqpnp"] = "ippe_ordering"
    lm_max_iter: int = Field(30, ge=1, le=500)
    pixel_sigma_px: float = Field(
        0.08, gt=0.0, le=20.0,
        description="1-sigma noise of a centre coordinate (floor; 0.08 measured on renders: "
                    "NEES ~ 5-8 for 6 DOF)")
    sigma_from_residual: bool = Field(
        True, description="sigma = max(pixel_sigma_px, sqrt(RSS / (2N - 6))): the pixel noise "
                          "measured on this frame's residuals; False: pixel_sigma_px fixed")
    max_reproj_rms_px: float = Field(1.5, gt=0.0)
    max_pos_std_m: float = Field(0.05, gt=0.0)
    max_rot_std_rad: float = Field(0.2, gt=0.0)
    min_range_m: float = Field(0.05, ge=0.0)
    max_range_m: float = Field(4.0, gt=0.0)
    # --- tracking
    roi_tracking: bool = True
    roi_margin_frac: float = Field(0.6, ge=0.0, le=5.0, description="of the dots' bbox size")
    roi_margin_px: int = Field(24, ge=0)
    # --- apriltag alternative
    tag_size_m: float = Field(0.08, gt=0.0, description="black square side")
    tag_id: int | None = Field(None, ge=0, description="None: the first tag found")


@dataclass(frozen=True)
class MarkerResult:
    """One frame's outcome. The node adds the exposure stamp.

    Attributes
    ----------
    ok : bool, a pose passed every gate.
    reason : str, a :class:`Reason` value ("ok" when ok).
    c_T_m : (4, 4) marker pose in the camera frame, or None.
    cov : (6, 6) covariance of the right-perturbation twist (omega, v) of ``c_T_m``, or None.
    image_points : (N, 2) distorted pixel centres in model order (N=8 dots, 4 tag corners);
        empty (0, 2) when the ordering failed.
    reproj_rms_px : float, RMS reprojection error (nan if no pose).
    n_dots : int, dots found in the best magenta region (0 for the tag path: corners found).
    roi : (x, y, w, h) searched region of interest, or None for the full frame.
    """

    ok: bool
    reason: str
    c_T_m: np.ndarray | None
    cov: np.ndarray | None
    image_points: np.ndarray
    reproj_rms_px: float
    n_dots: int
    roi: tuple[int, int, int, int] | None
    extra: dict = field(default_factory=dict, compare=False)


def _fail(reason: Reason, roi: tuple[int, int, int, int] | None, n: int = 0,
          pts: np.ndarray | None = None) -> MarkerResult:
    return MarkerResult(False, reason.value, None, None,
                        np.zeros((0, 2)) if pts is None else pts, math.nan, n, roi)


def _hue_mask(hsv: np.ndarray, h_lo: int, h_hi: int, s_min: int, v_min: int) -> np.ndarray:
    if h_lo <= h_hi:
        return cv2.inRange(hsv, (h_lo, s_min, v_min), (h_hi, 255, 255))
    a = cv2.inRange(hsv, (h_lo, s_min, v_min), (179, 255, 255))
    b = cv2.inRange(hsv, (0, s_min, v_min), (h_hi, 255, 255))
    return cv2.bitwise_or(a, b)


def _open(mask: np.ndarray, k: int) -> np.ndarray:
    if k <= 1:
        return mask
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT,
                                                                             (k, k)))


_YELLOWNESS = np.array([[-2.0, 1.0, 1.0]], dtype=np.float32)
_K3 = np.ones((3, 3), np.uint8)


def _subpixel(yness: np.ndarray, blob: np.ndarray, ring: np.ndarray, allowed: np.ndarray
              ) -> tuple[float, float] | None:
    """Coverage-weighted centroid (window coordinates) of one dot.

    ``yness`` (h, w) float32 yellowness; ``blob``/``ring``/``allowed`` (h, w) uint8 0/1 masks.
    Normalising yellowness between the ring's (magenta) and the blob's (yellow) level gives
    each pixel's yellow coverage (exact under linear colour mixing: anti-aliasing, blur); its
    first moment over the blob and its 2-px border is the sub-pixel centre.
    """
    s_bg = cv2.mean(yness, mask=ring)[0]
    s_fg = cv2.mean(yness, mask=blob)[0]
    if s_fg - s_bg < 20.0:
        return None
    w = cv2.multiply(cv2.subtract(yness, s_bg), 1.0 / (s_fg - s_bg))
    np.clip(w, 0.0, 1.0, out=w)
    w[allowed == 0] = 0.0
    mo = cv2.moments(w)
    if mo["m00"] <= 0:
        return None
    return mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]


@dataclass
class _RegionOutcome:
    reason: Reason
    n_dots: int
    centres_px: np.ndarray | None = None  # (8, 2) distorted px


class MarkerPipeline:
    """Detector + pose estimator for one camera (stateful: ROI tracking).

    Parameters
    ----------
    config : VisionConfig
    camera : CameraModel
    marker : MarkerModel, default the packaged ``duav/data/marker.yaml``.
    """

    def __init__(self, config: VisionConfig, camera: CameraModel,
                 marker: MarkerModel | None = None) -> None:
        if not isinstance(camera, CameraModel):
            raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
        self.camera = camera
        self.marker = marker if marker is not None else load_marker()
        self.config = config
        self._K = camera.K.copy()
        self.counts: dict[str, int] = {r.value: 0 for r in Reason}
        self.frames = 0
        self._last_pts: np.ndarray | None = None
        self._prev_pts: np.ndarray | None = None
        self._last_T: np.ndarray | None = None
        self._aruco: cv2.aruco.ArucoDetector | None = None
        self.update_config(config)

    # ------------------------------------------------------------------ public API
    def update_config(self, config: VisionConfig) -> None:
        """Apply new thresholds/gates from the next frame on (validated pydantic model)."""
        if not isinstance(config, VisionConfig):
            raise TypeError(f"config must be a VisionConfig, got {type(config).__name__}")
        self.config = config
        if config.method == "apriltag" and self._aruco is None:
            d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
            self._aruco = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters())
        self.reset_tracking()

    def reset_tracking(self) -> None:
        """Forget the last detection: the next frame is searched in full."""
        self._last_pts = None
        self._prev_pts = None
        self._last_T = None

    def process(self, image_bgr: np.ndarray) -> MarkerResult:
        """Detect the marker in one frame (H, W, 3) uint8 BGR of ``camera``'s size."""
        self.frames += 1
        res = self._process(image_bgr)
        self.counts[res.reason] = self.counts.get(res.reason, 0) + 1
        if res.ok and self.config.roi_tracking:
            self._prev_pts = self._last_pts
            self._last_pts = res.image_points
            self._last_T = res.c_T_m
        else:
            self.reset_tracking()
        return res

    def predicted_roi(self) -> tuple[int, int, int, int] | None:
        """Region (x, y, w, h) the next frame will be searched in, or None (full frame)."""
        if self._last_pts is None or not self.config.roi_tracking:
            return None
        pts = self._last_pts
        if self.config.method == "dots" and self._prev_pts is not None:
            shift = pts.mean(axis=0) - self._prev_pts.mean(axis=0)
            pts = np.vstack([pts, pts + shift])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        size = float(max(hi - lo))
        m = self.config.roi_margin_frac * size + self.config.roi_margin_px
        x0 = int(max(0, math.floor(lo[0] - m)))
        y0 = int(max(0, math.floor(lo[1] - m)))
        x1 = int(min(self.camera.width, math.ceil(hi[0] + m)))
        y1 = int(min(self.camera.height, math.ceil(hi[1] + m)))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        return (x0, y0, x1 - x0, y1 - y0)

    # ------------------------------------------------------------------ internals
    def _check_image(self, img: object) -> bool:
        return (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3
                and img.shape == (self.camera.height, self.camera.width, 3))

    def _process(self, img: np.ndarray) -> MarkerResult:
        if not self._check_image(img):
            return _fail(Reason.BAD_IMAGE, None)
        roi = self.predicted_roi()
        if self.config.method == "apriltag":
            return self._process_tag(img, roi)
        cfg = self.config
        candidates = [roi] if roi is not None else self._coarse_candidates(img)
        best = _RegionOutcome(Reason.NO_MAGENTA, 0)
        for rect in candidates:
            x, y, w, h = rect
            crop = img[y:y + h, x:x + w]
            hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
            mag_raw = _hue_mask(hsv, cfg.magenta_h_lo, cfg.magenta_h_hi, cfg.magenta_s_min,
                                cfg.magenta_v_min)
            mag = _open(mag_raw, cfg.magenta_open_px)
            n, mlabels, stats, _ = cv2.connectedComponentsWithStats(mag, connectivity=8)
            order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
            for lab in order[: cfg.max_regions]:
                if stats[lab, cv2.CC_STAT_AREA] < cfg.min_region_area_px:
                    break
                bx, by, bw, bh = (int(v) for v in stats[lab, :4])
                comp = (mlabels[by:by + bh, bx:bx + bw] == lab).astype(np.uint8)
                out = self._region(crop, hsv, mag_raw, comp, (bx, by, bw, bh), (x, y))
                if abs(out.n_dots - self.marker.n_dots) < abs(best.n_dots - self.marker.n_dots) \
                        or best.reason == Reason.NO_MAGENTA:
                    best = out
                if out.centres_px is None:
                    continue
                res = self._pose(out.centres_px, roi)
                if res.ok:
                    return res
                if _REASON_RANK[Reason(res.reason)] >= _REASON_RANK[best.reason]:
                    best = _RegionOutcome(Reason(res.reason), out.n_dots)
        return _fail(best.reason, roi, best.n_dots)

    def _coarse_candidates(self, img: np.ndarray) -> list[tuple[int, int, int, int]]:
        cfg = self.config
        s = cfg.coarse_downscale
        H, W = img.shape[:2]
        if s == 1:
            return [(0, 0, W, H)]
        small = np.ascontiguousarray(img[s // 2::s, s // 2::s])
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        mag = _hue_mask(hsv, cfg.magenta_h_lo, cfg.magenta_h_hi, cfg.magenta_s_min,
                        cfg.magenta_v_min)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mag, connectivity=8)
        rects = []
        min_area = cfg.min_region_area_px / (s * s)
        for lab in np.argsort(-stats[1:, cv2.CC_STAT_AREA])[: cfg.max_regions] + 1:
            if stats[lab, cv2.CC_STAT_AREA] < min_area:
                break
            bx, by, bw, bh = (int(v) for v in stats[lab, :4])
            pad = 2 * s + cfg.magenta_open_px + 4
            x0, y0 = max(0, bx * s - pad), max(0, by * s - pad)
            x1, y1 = min(W, (bx + bw) * s + pad), min(H, (by + bh) * s + pad)
            rects.append((x0, y0, x1 - x0, y1 - y0))
        return rects

    def _region(self, crop: np.ndarray, hsv: np.ndarray, mag_raw: np.ndarray, comp: np.ndarray,
                bbox: tuple[int, int, int, int], origin: tuple[int, int]) -> _RegionOutcome:
        """Yellow dots inside one magenta region (bbox in crop coordinates)."""
        cfg = self.config
        bx, by, bw, bh = bbox
        sub_hsv = hsv[by:by + bh, bx:bx + bw]
        yel = _hue_mask(sub_hsv, cfg.yellow_h_lo, cfg.yellow_h_hi, cfg.yellow_s_min,
                        cfg.yellow_v_min)
        # cut out: the convex hull of the magenta region (holes = dots filled, and dots whose
        # thin magenta margin the opening ate are kept as well)
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        filled = np.zeros_like(comp)
        cv2.fillConvexPoly(filled, cv2.convexHull(np.vstack(contours)), 255)
        cv2.bitwise_and(yel, filled, dst=yel)
        yel = _open(yel, cfg.yellow_open_px)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(yel, connectivity=8)
        max_area = cfg.dot_max_area_frac * bw * bh
        mag = mag_raw[by:by + bh, bx:bx + bw]
        sub = crop[by:by + bh, bx:bx + bw]
        a_all = stats[1:, cv2.CC_STAT_AREA]
        w_all = stats[1:, cv2.CC_STAT_WIDTH]
        h_all = stats[1:, cv2.CC_STAT_HEIGHT]
        keep = ((a_all >= cfg.dot_min_area_px) & (a_all <= max_area)
                & (np.maximum(w_all, h_all) <= cfg.dot_max_aspect * np.minimum(w_all, h_all) + 2)
                & (a_all >= 0.2 * w_all * h_all))
        labs = np.flatnonzero(keep) + 1
        if len(labs) < self.marker.n_dots:
            return _RegionOutcome(Reason.DOT_COUNT, len(labs))
        centres = []
        areas = []
        # yellowness R + G - 2B: linear in the yellow fraction of a pixel mixed with magenta
        yness = cv2.transform(sub.astype(np.float32), _YELLOWNESS) if cfg.subpixel else None
        k3 = _K3
        for lab in labs:
            area = int(stats[lab, cv2.CC_STAT_AREA])
            x, y, w, h = (int(v) for v in stats[lab, :4])
            e = int(math.ceil(0.3 * math.sqrt(area))) + 2
            wx0, wy0 = max(0, x - e), max(0, y - e)
            wx1, wy1 = min(bw, x + w + e), min(bh, y + h + e)
            lab_win = labels[wy0:wy1, wx0:wx1]
            blob = (lab_win == lab).view(np.uint8)
            mo = cv2.moments(blob, binaryImage=True)
            m00 = mo["m00"]
            # second moments (+1/12: pixel area): aspect ratio and roundness
            cxx = mo["mu20"] / m00 + 1.0 / 12.0
            cyy = mo["mu02"] / m00 + 1.0 / 12.0
            cxy = mo["mu11"] / m00
            tr, det = cxx + cyy, cxx * cyy - cxy * cxy
            disc = math.sqrt(max(0.0, tr * tr / 4 - det))
            l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
            if math.sqrt(l1 / l2) > cfg.dot_max_aspect:
                continue
            if area / (4.0 * math.pi * math.sqrt(max(det, 1e-12))) < cfg.dot_min_roundness:
                continue
            inner = cv2.dilate(blob, k3, iterations=2)
            free = (lab_win == 0).view(np.uint8)
            ring = cv2.bitwise_and(free, cv2.bitwise_not(inner) & 1)
            nring = cv2.countNonZero(ring)
            if nring == 0:
                continue
            mag_win = mag[wy0:wy1, wx0:wx1]
            if cv2.countNonZero(cv2.bitwise_and(mag_win, mag_win, mask=ring)) < \
                    cfg.dot_ring_min_magenta * nring:
                continue
            cx, cy = mo["m10"] / m00, mo["m01"] / m00
            if yness is not None:
                c = _subpixel(yness[wy0:wy1, wx0:wx1], blob, ring,
                              cv2.bitwise_and(inner, free) | blob)
                if c is not None:
                    cx, cy = c
            centres.append((cx + wx0 + bx + origin[0], cy + wy0 + by + origin[1]))
            areas.append(area)
        if len(areas) > self.marker.n_dots:
            # specks (edge colour mixing, noise) far smaller than the typical dot
            big = np.asarray(areas) >= cfg.dot_min_area_frac_of_median * float(np.median(areas))
            centres = [c for c, b in zip(centres, big, strict=True) if b]
        nd = len(centres)
        if nd != self.marker.n_dots:
            return _RegionOutcome(Reason.DOT_COUNT, nd)
        return _RegionOutcome(Reason.DOT_COUNT, nd, np.array(centres, dtype=float))

    # ------------------------------------------------------------------ pose
    def _pose(self, centres_px: np.ndarray, roi: tuple[int, int, int, int] | None
              ) -> MarkerResult:
        cfg, m, K = self.config, self.marker, self._K
        uv = self.camera.undistort_px(centres_px)
        tracked = self._tracked_order(centres_px) if roi is not None else None
        if tracked is not None and self._last_T is not None:
            return self._finish(self._last_T, m.dots_m, uv[tracked], centres_px[tracked], roi,
                                len(uv))
        ordr = pnp.order_dots(uv, m.dots_m, m.hull_idx, m.inner_idx, K, cfg.ordering_min_ratio,
                            noise_floor_px2=len(uv) * 2 * max(cfg.pixel_sigma_px, 0.25) ** 2)
        if isinstance(ordr, str):
            return _fail(Reason.ORDERING_AMBIGUOUS, roi, len(uv))
        uv_o = uv[ordr.order]
        pts = centres_px[ordr.order]
        if cfg.initial_pose == "sqpnp":
            T0 = pnp.solve_sqpnp(m.dots_m, uv_o, K)
            if T0 is None:
                return _fail(Reason.PNP_FAILED, roi, len(uv), pts)
        else:
            T0 = ordr.c_T_m
        return self._finish(T0, m.dots_m, uv_o, pts, roi, len(uv))

    def _finish(self, T0: np.ndarray, p_m: np.ndarray, uv_o: np.ndarray, pts: np.ndarray,
                roi: tuple[int, int, int, int] | None, n: int) -> MarkerResult:
        cfg, K = self.config, self._K
        fit = pnp.refine_lm(T0, p_m, uv_o, K, cfg.lm_max_iter)
        T = fit.c_T_m
        if not np.all(np.isfinite(T)) or T[2, 3] <= 0:
            return _fail(Reason.PNP_FAILED, roi, n, pts)
        # the printed face must look at the camera
        if float(T[:3, 2] @ T[:3, 3]) >= 0:
            return _fail(Reason.PNP_FAILED, roi, n, pts)
        rms = fit.rms_px
        dist = float(np.linalg.norm(T[:3, 3]))
        dof = fit.residual.size - 6
        sigma = cfg.pixel_sigma_px
        if cfg.sigma_from_residual and dof > 0:
            sigma = max(sigma, math.sqrt(float(fit.residual @ fit.residual) / dof))
        cov = pnp.covariance(fit.J, sigma)
        ex = {"iterations": fit.iterations, "sigma_px": sigma}

        def bad(reason: Reason) -> MarkerResult:
            return MarkerResult(False, reason.value, T, cov, pts, rms, n, roi, ex)

        if not cfg.min_range_m <= dist <= cfg.max_range_m:
            return bad(Reason.OUT_OF_RANGE)
        if rms > cfg.max_reproj_rms_px:
            return bad(Reason.REPROJECTION)
        d = np.diag(cov)
        if (not np.all(np.isfinite(cov)) or np.any(d < 0)
                or math.sqrt(float(d[3:].sum())) > cfg.max_pos_std_m
                or math.sqrt(float(d[:3].sum())) > cfg.max_rot_std_rad):
            return bad(Reason.COVARIANCE)
        return MarkerResult(True, Reason.OK.value, T, cov, pts, rms, n, roi, ex)

    def _tracked_order(self, centres_px: np.ndarray) -> np.ndarray | None:
        """Model order by nearest neighbour to the last (motion-predicted) dots, or None if any
        assignment is not clearly unique (then the full ordering test runs)."""
        if self._last_pts is None or len(self._last_pts) != len(centres_px):
            return None
        pred = self._last_pts
        if self._prev_pts is not None and len(self._prev_pts) == len(pred):
            pred = pred + (pred - self._prev_pts)
        d = np.linalg.norm(pred[:, None, :] - centres_px[None, :, :], axis=2)  # (model, blob)
        order = np.argmin(d, axis=1)
        if len(set(order.tolist())) != len(order):
            return None
        dp = np.linalg.norm(pred[:, None, :] - pred[None, :, :], axis=2)
        np.fill_diagonal(dp, np.inf)
        if float(d[np.arange(len(order)), order].max()) > 0.3 * float(dp.min()):
            return None
        return order

    # ------------------------------------------------------------------ apriltag
    def _process_tag(self, img: np.ndarray, roi: tuple[int, int, int, int] | None
                     ) -> MarkerResult:
        assert self._aruco is not None
        x0, y0 = 0, 0
        view = img
        if roi is not None:
            x0, y0, w, h = roi
            view = img[y0:y0 + h, x0:x0 + w]
        corners, ids, _ = self._aruco.detectMarkers(view)
        if ids is None or len(ids) == 0:
            return _fail(Reason.NO_TAG, roi)
        k = 0
        if self.config.tag_id is not None:
            hits = np.flatnonzero(ids.ravel() == self.config.tag_id)
            if hits.size == 0:
                return _fail(Reason.NO_TAG, roi)
            k = int(hits[0])
        pts = corners[k].reshape(4, 2).astype(np.float64) + [x0, y0]
        uv = self.camera.undistort_px(pts)
        s = self.config.tag_size_m / 2
        obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], dtype=np.float64)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, uv, self._K, None,
                                          flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            ok = False
        if not ok:
            return _fail(Reason.PNP_FAILED, roi, 4, pts)
        return self._finish(pnp.rvec_tvec_to_T(rvec, tvec), obj, uv, pts, roi, 4)
