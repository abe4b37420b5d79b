"""Marker detector + pose pipeline (thesis 2.5.2 and 2.5.3, plus ROI tracking and sub-pixel dots).

``MarkerPipeline(VisionConfig(...), camera=CameraModel.load(path)).process(image_bgr)``
returns a :class:`MarkerResult` for every frame; failures are results with a reason, never
exceptions (only a wrong config or camera raises, at construction / :meth:`update_config`).

Steps of the colour detector (``method="dots"``):

1. candidates: the predicted region of interest while tracking (the one candidate; a miss
   searches the full frame in the same frame), else the magenta regions of a
   ``coarse_downscale``-times smaller copy of the frame (``coarse_downscale=1``: the thesis's
   full-resolution threshold), ranked by how near their yellow spot count is to 8;
2. per candidate, full resolution: BGR->HSV, magenta threshold (hue band that may wrap past
   179: two ``inRange`` ORed), morphological opening, connected magenta regions, largest first;
   a region whose box holds too little yellow for 8 dots is rejected before any blob work;
3. per magenta region ("cut out"): yellow threshold, opening, blobs tested for area, aspect
   ratio (second moments), roundness (area / moment-ellipse area), the surround test (rays
   out of the blob must meet plate colour: partly covered / truncated dots are refused or
   down-weighted; fewer than 8 left: rejected here), the optional layout screen
   (``layout_screen``, off by default: no set of 8 blobs with
   the marker's layout, :func:`duav.vision.pose.marker_fingerprint`: rejected here, before the
   ring, sub-pixel and grouping work; skipped while tracking), a magenta ring around;
4. exactly 8 dots -> sub-pixel centres (coverage-weighted moments), undistorted, sorted into the
   model's order (hull corners + IPPE rotation test, :func:`duav.vision.pose.order_dots`); more
   than 8 (clutter merged with the plate): groups of 8 alike dots (:func:`_dot_groups`), and if
   all are refused their single-swap variants with the marker's structure
   (:func:`_swap_groups`); with the layout screen on, every candidate set is screened by its
   layout again before any pose;
5. pose: initial IPPE pose of the ordering (or SQPnP), weighted Levenberg-Marquardt on all dots
   (fitting each dot's projected-disc centroid, not its projected centre), covariance from the
   image-noise model (:meth:`MarkerPipeline._dot_covariance`), gates (reprojection RMS,
   covariance, range, no other yellow blob on the plate).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal, NamedTuple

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
    PLATE_MISMATCH = "plate_mismatch"


_REASON_RANK = {r: k for k, r in enumerate(
    [Reason.NO_MAGENTA, Reason.DOT_COUNT, Reason.ORDERING_AMBIGUOUS, Reason.PNP_FAILED,
     Reason.OUT_OF_RANGE, Reason.COVARIANCE, Reason.PLATE_MISMATCH, Reason.REPROJECTION])}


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
    max_regions: int = Field(24, ge=1, le=200)
    group_swaps: bool = Field(
        True, description="every 8-dot group of a region with more dots refused: try its "
                          "single-swap variants with the marker's structure (hull of 4, "
                          "no other dot inside)")
    layout_groups: bool = Field(
        True, description="a region with more dots than the marker where no colour group "
                          "formed: groups by size and distance alone, kept "
                          "only when they have the marker's layout (:meth:`MarkerPipeline."
                          "_layout_groups`; a plate lit unevenly, its red clipping)")
    max_dot_groups: int = Field(
        12, ge=1, le=200, description="candidate 8-dot groups tried in a region with more "
                                      "dots than the marker (clutter touching the plate)")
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
    dot_min_contrast_frac_of_median: float = Field(
        0.35, ge=0.0, le=1.0,
        description="with more than 8 blobs left: drop blobs whose yellowness contrast to their "
                    "ring is below this x the median blob's (background in the cut-out)")
    dot_ring_rays: int = Field(16, ge=4, le=64, description="rays of the surround test")
    dot_ring_max_failed_rays: int = Field(
        4, ge=0, le=64, description="more rays than this meet no plate colour: the dot is "
                                    "refused (occluder, search-region edge, off the plate)")
    dot_suspect_sigma_frac: float = Field(
        0.6, ge=0.0, le=5.0, description="a dot with 1..max failed rays (grazed, blurred "
                                         "over the rim) is down-weighted: its sigma is at "
                                         "least this x its semi-axis")
    sigma_common_px: float = Field(
        0.018, ge=0.0, le=20.0, description="1-sigma shift shared by all dots (per coordinate, "
                                           "px): demosaic/compression/lighting")
    dot_sigma_floor_px: float = Field(
        0.057, gt=0.0, le=20.0, description="smallest per-dot 1-sigma per coordinate [px] (the "
                                           "tag path keeps pixel_sigma_px)")
    sigma_dot_k: float = Field(
        0.0, ge=0.0, le=20.0, description="per-dot 1-sigma floor grows as dots shrink: at "
                                          "least this / sqrt(minor semi-axis [px]) px")
    sigma_common_k: float = Field(
        0.0, ge=0.0, le=20.0, description="common shift grows as dots shrink: at least this / "
                                           "sqrt(median minor semi-axis [px]) px")
    sigma_scale_k: float = Field(
        0.010, ge=0.0, le=20.0, description="common radial (scale) displacement of the dots: "
                                          "this / sqrt(median minor semi-axis [px]) px at "
                                          "their RMS radius, times the residual scale")
    perspective_centroid: bool = Field(
        True, description="fit the centroid of each dot's projected disc, not the projection "
                          "of its centre (they differ by up to ~0.2 px at 0.3 m, tilted)")
    sigma_streak_k: float = Field(
        0.14, ge=0.0, le=20.0, description="a dot's 1-sigma grows (in quadrature) by this x "
                                           "(edge softness - soft_sharp_px)+^3 px (motion "
                                           "blur: the streak's ends fade out)")
    residual_prior_dof: float = Field(
        2.8, ge=0.0, le=1000.0, description="the a-priori dot noise counts as this many "
                                            "degrees of freedom beside the fit's 2N - 6 "
                                            "residuals when the frame's noise is measured")
    residual_scale_min: float = Field(
        0.44, gt=0.0, le=1.0, description="the measured noise scale is at least this x the "
                                         "a-priori model")
    sigma_mix_k: float = Field(
        2.0, ge=0.0, le=100.0, description="a dot's 1-sigma grows (in quadrature) by this x "
                                          "(two-colour disagreement - mix_free_px)+ px: its "
                                          "window holds a third colour (DOT_INFO mix_px)")
    sigma_scale_mix_k: float = Field(
        2.0, ge=0.0, le=100.0, description="the common scale 1-sigma grows (in quadrature) by "
                                           "this x the RMS over the dots of (two-colour "
                                           "disagreement - mix_free_px)+ px")
    mix_free_px: float = Field(
        0.4, ge=0.0, le=20.0, description="two-colour disagreement [px] explained by the "
                                          "compression alone (JPEG's 4:2:0 chroma moves the "
                                          "yellowness centroid by up to 0.41 px in the vision "
                                          "bench's Bayer + JPEG frames)")
    sigma_common_per_soft_px: float = Field(
        0.0, ge=0.0, le=20.0, description="added to sigma_common_px: this x (edge softness - "
                                          "soft_sharp_px)^2 (motion blur)")
    soft_sharp_px: float = Field(0.7, ge=0.0, le=5.0,
                                 description="edge softness of sharp dots [px]")
    max_pos_std_m: float = Field(0.008, gt=0.0, description="largest 1-sigma position "
                                 "(norm of the 3 axes, mostly range): a pose this unsure is "
                                 "no pose")
    max_rot_std_rad: float = Field(0.05, gt=0.0, description="largest 1-sigma rotation (norm)")
    subpixel: bool = True
    subpixel_signal: Literal["luma", "yellowness"] = Field(
        "luma", description="coverage signal of the sub-pixel centroid (luma: full resolution "
                            "in JPEG/MJPEG; yellowness R+G-2B: more contrast, chroma only)")
    # --- layout test (before any pose)
    #: off by default: in the vision bench at load ~1 a full frame with the marker took 0.43x
    #: AprilTag 3 with it on (docs/results/vision-20261216T135524Z.json) against 0.36x before
    #: it existed (vision-20261216T103713Z.json), a marker-free cluttered frame 4.08x against
    #: 4.15x: it costs more on the frames that matter than it saves on clutter
    layout_screen: bool = Field(
        False, description="screen candidate dot sets by the marker's layout "
                           "(:func:`duav.vision.pose.marker_fingerprint`) before ordering and "
                           "pose: a region with no marker-like set of 8 is dropped early")
    layout_tol_m: float = Field(
        0.004, gt=0.0, description="largest distance of an inner dot from its model place in "
                                   "the marker's plane (hull-corner homography, fold parallax "
                                   "removed); the marker's own dots: < 1.5 mm measured")
    layout_tol_px: float = Field(2.0, ge=0.0, description="plus this many image px")
    layout_link_radii: float = Field(
        10.0, gt=0.0, description="layout screen: blobs closer than this x the larger major "
                                  "semi-axis are one cluster (the marker's farthest nearest "
                                  "neighbour: 6.1 dot radii)")
    layout_max_subsets: int = Field(
        165, ge=1, le=5000, description="a region's blobs are screened for a marker-like set "
                                        "of 8 when there are at most this many sets (11 blobs)")
    # --- ordering / pose
    ordering_min_ratio: float = Field(9.0, ge=1.0)
    initial_pose: Literal["ippe_ordering", "sqpnp"] = "ippe_ordering"
    lm_max_iter: int = Field(30, ge=1, le=500)
    pixel_sigma_px: float = Field(
        0.08, gt=0.0, le=20.0,
        description="1-sigma noise of a centre coordinate (floor; 0.08 measured on renders: "
                    "NEES ~ 5-8 for 6 DOF)")
    sigma_from_residual: bool = Field(
        True, description="the noise measured on this frame's residuals scales the model (dots: "
                          "pooled with the a-priori model, residual_prior_dof; tag corners: "
                          "sigma = max(pixel_sigma_px, sqrt(RSS / (2N - 6)))); False: the "
                          "a-priori model / pixel_sigma_px alone")
    max_reproj_rms_px: float = Field(1.5, gt=0.0)
    min_range_m: float = Field(0.05, ge=0.0)
    max_range_m: float = Field(4.0, gt=0.0)
    # --- tracking
    roi_tracking: bool = True
    roi_margin_frac: float = Field(0.25, ge=0.0, le=5.0, description="of the dots' bbox size")
    roi_margin_px: int = Field(24, ge=0)
    roi_lean: bool = Field(
        True, description="tracking: measure the 8 dots near their predicted places first (no "
                          "magenta-region analysis, one small crop, only those blobs); when that "
                          "is not clean (a dot missing, ambiguous, a gate fails) the general ROI "
                          "search runs on the same frame")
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
    """Morphological opening of a 0/255 mask with a k x k square, without a shift.

    ``cv2.morphologyEx(MORPH_OPEN)`` erodes and dilates with the same anchor: for an even
    ``k`` that moves every blob by one pixel toward +x, +y (a 2 x 2 kernel keeps the pixels
    (x-1, x) in the erosion and adds (x-1, x) back in the dilation). The sub-pixel centroid
    then sees a blob border of 1 px on one side and 3 px on the other: on soft dots (motion
    blur, JPEG, low exposure) a common shift of ~0.5 px toward +x, +y. Here the dilation uses
    the reflected anchor, so the opened mask is the largest union of k x k squares inside
    ``mask`` for every k.
    """
    if k <= 1:
        return mask
    se = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    a = k // 2
    return cv2.dilate(cv2.erode(mask, se, anchor=(a, a)), se, anchor=(k - 1 - a, k - 1 - a))


_K5 = np.ones((5, 5), np.uint8)  # = two 3x3 dilations
#: columns of the per-dot blob info carried with each dot centre: second moments l1 >= l2
#: [px^2], surround rays that met no plate colour, edge softness [px] (yellow coverage in the
#: 2-px border per px of perimeter), two-colour disagreement [px] (distance between the luma
#: and the yellowness coverage centroids; 0 with ``subpixel_signal="yellowness"``)
DOT_INFO = ("l1_px2", "l2_px2", "failed_rays", "soft_px", "mix_px")
#: ring samples of the surround test: semi-axis scale and offset [px] of each radius
_RING_SCALES = (1.0, 1.0, 1.15, 1.3, 1.5, 1.75, 2.0)
_RING_OFFSETS_PX = (1.5, 2.5, 3.0, 3.5, 4.0, 4.0, 4.0)


@functools.lru_cache(maxsize=8)
def _ray_tables(n_rays: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Surround-test constants: scales and offsets (radii, 1, 1), cos and sin of the ray
    angles (1, rays, 1)."""
    th = np.linspace(0.0, 2 * math.pi, n_rays, endpoint=False)
    return (np.asarray(_RING_SCALES)[:, None, None], np.asarray(_RING_OFFSETS_PX)[:, None, None],
            np.cos(th)[:, None], np.sin(th)[:, None])


def _yness(bgr: np.ndarray) -> np.ndarray:
    """Yellowness R + G - 2B of (..., 3) BGR values (float)."""
    v = bgr.astype(np.float64)
    return v[..., 2] + v[..., 1] - 2.0 * v[..., 0]


def _luma(bgr: np.ndarray) -> np.ndarray:
    """Luma 0.299 R + 0.587 G + 0.114 B of (..., 3) BGR values (float; JPEG's Y)."""
    v = bgr.astype(np.float64)
    return 0.114 * v[..., 0] + 0.587 * v[..., 1] + 0.299 * v[..., 2]


def _yness_f(v: np.ndarray) -> np.ndarray:
    """Yellowness R + G - 2B of (..., 3) float64 BGR values (no conversion)."""
    return v[..., 2] + v[..., 1] - 2.0 * v[..., 0]


def _luma_f(v: np.ndarray) -> np.ndarray:
    """Luma of (..., 3) float64 BGR values (no conversion; :func:`_luma`)."""
    return 0.114 * v[..., 0] + 0.587 * v[..., 1] + 0.299 * v[..., 2]


def _median(x: np.ndarray) -> float:
    """Median of a small 1-D array (``np.median`` without its overhead; identical values)."""
    v = sorted(np.asarray(x, float).ravel().tolist())
    n = len(v)
    if n == 0:
        return math.nan
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def _moved(T0: np.ndarray, T1: np.ndarray, rot_rad: float = 2e-3, rel_t: float = 2e-3) -> bool:
    """More than ``rot_rad`` of rotation or ``rel_t`` x the range of translation between two
    poses (4, 4) (below that, the dots' disc-centroid offsets change by < 1e-3 px)."""
    c = 0.5 * (float(np.trace(T0[:3, :3].T @ T1[:3, :3])) - 1.0)
    if math.acos(max(-1.0, min(1.0, c))) > rot_rad:
        return True
    return float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])) > rel_t * float(np.linalg.norm(T0[:3, 3]))


def _link_clusters(adj: np.ndarray) -> list[np.ndarray]:
    """Connected components (index arrays) of a symmetric boolean adjacency matrix (k, k)."""
    k = len(adj)
    parent = list(range(k))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in zip(*np.nonzero(np.triu(adj, 1)), strict=True):
        ri, rj = root(int(i)), root(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    lab = np.array([root(i) for i in range(k)], np.int64)
    return [np.flatnonzero(lab == u) for u in np.unique(lab)]


def _labels(mask: np.ndarray) -> tuple[int, np.ndarray]:
    """8-connected components of a 0/255 mask: (count incl. background, int32 label image).

    (OpenCV's ``...WithStats`` variants cost 2-5x the labelling itself here; the few stats the
    detector needs are computed from the pixel lists or per selected region instead.)"""
    return cv2.connectedComponentsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_BBDT)


def _component_at(mask: np.ndarray, x: int, y: int) -> np.ndarray | None:
    """The 8-connected component of the 0/255 ``mask`` (h, w) holding pixel (x, y), as a 0/255
    mask (h, w) (the component a labelling gives that pixel), or None when (x, y) is 0. A
    flood fill: its cost is the component's, not the mask's."""
    if mask[y, x] == 0:
        return None
    h, w = mask.shape
    fill = np.zeros((h + 2, w + 2), np.uint8)
    cv2.floodFill(mask, fill, (x, y), 255, 0, 0,
                  8 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (255 << 8))
    return fill[1:-1, 1:-1]


def _nonzero_xy(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys) int64 of the non-zero pixels of a single-channel image (``cv2.findNonZero``)."""
    pts = cv2.findNonZero(mask)
    if pts is None:
        z = np.zeros(0, np.int64)
        return z, z
    xy = pts.reshape(-1, 2).astype(np.int64)
    return xy[:, 0], xy[:, 1]



class _Blobs(NamedTuple):
    """The blobs of a labelled yellow mask (``n`` labels, 0 the background).

    ``xs, ys, lab`` (P,): the pixels sorted by label; ``starts`` (n-1,): each label's first
    pixel; ``area, x_lo, y_lo, w, h`` (n-1,): pixel count and box; ``keep`` (n-1,): passes the
    area, aspect and fill tests of a dot.
    """

    xs: np.ndarray
    ys: np.ndarray
    lab: np.ndarray
    starts: np.ndarray
    area: np.ndarray
    x_lo: np.ndarray
    y_lo: np.ndarray
    w: np.ndarray
    h: np.ndarray
    keep: np.ndarray


def _blobs(yel: np.ndarray, labels: np.ndarray, n: int, cfg: VisionConfig,
           max_area: float) -> _Blobs:
    """Per-blob area and box from the yellow pixel list (sorted by label), and the dot tests."""
    xs, ys = _nonzero_xy(yel)
    lab = labels[ys, xs]
    # the same stable order; up to 65535 labels as uint16, which numpy sorts by radix
    srt = np.argsort(lab.astype(np.uint16) if n <= 65535 else lab, kind="stable")
    xs, ys, lab = xs[srt], ys[srt], lab[srt]
    a = np.bincount(lab, minlength=n)[1:]
    starts = np.concatenate([[0], np.cumsum(a)[:-1]])
    x_lo = np.minimum.reduceat(xs, starts)
    y_lo = np.minimum.reduceat(ys, starts)
    w = np.maximum.reduceat(xs, starts) - x_lo + 1
    h = np.maximum.reduceat(ys, starts) - y_lo + 1
    keep = ((a >= cfg.dot_min_area_px) & (a <= max_area)
            & (np.maximum(w, h) <= cfg.dot_max_aspect * np.minimum(w, h) + 2)
            & (a >= 0.2 * w * h))
    return _Blobs(xs, ys, lab, starts, a, x_lo, y_lo, w, h, keep)


class _Moments(NamedTuple):
    """Moments of chosen blobs (k of them): ``xs, ys, ids`` (P,) their pixels and blob index
    0..k-1; ``st`` (k, 4) box x, y, w, h; ``area, mx, my`` (k,) count and blob-local centre;
    ``cxx, cyy, cxy`` second moments (+1/12: pixel area); ``l1, l2`` the moment ellipse's
    eigenvalues; ``shape_ok`` (k,): aspect ratio and roundness within the dot tests."""

    xs: np.ndarray
    ys: np.ndarray
    ids: np.ndarray
    st: np.ndarray
    area: np.ndarray
    mx: np.ndarray
    my: np.ndarray
    cxx: np.ndarray
    cyy: np.ndarray
    cxy: np.ndarray
    l1: np.ndarray
    l2: np.ndarray
    shape_ok: np.ndarray


def _moments(b: _Blobs, labs: np.ndarray, n: int, cfg: VisionConfig) -> _Moments:
    """Moments of the blobs ``labs`` (label - 1 each, in that order) of ``b``."""
    k = len(labs)
    lut = np.full(n, -1, np.int64)
    lut[labs + 1] = np.arange(k)
    ids = lut[b.lab]
    sel = ids >= 0
    ys, xs, ids = b.ys[sel], b.xs[sel], ids[sel]
    st = np.stack([b.x_lo[labs], b.y_lo[labs], b.w[labs], b.h[labs]], axis=1)
    lx, ly = xs - st[ids, 0], ys - st[ids, 1]  # blob-local coordinates (precision)
    area = b.area[labs].astype(float)
    mx = np.bincount(ids, lx, k) / area
    my = np.bincount(ids, ly, k) / area
    cxx = np.bincount(ids, lx * lx, k) / area - mx * mx + 1.0 / 12.0
    cyy = np.bincount(ids, ly * ly, k) / area - my * my + 1.0 / 12.0
    cxy = np.bincount(ids, lx * ly, k) / area - mx * my
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(0.0, tr * tr / 4 - det))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 1e-9)
    shape_ok = ((np.sqrt(l1 / l2) <= cfg.dot_max_aspect)
                & (area / (4.0 * math.pi * np.sqrt(np.maximum(det, 1e-12)))
                   >= cfg.dot_min_roundness))
    return _Moments(xs, ys, ids, st, area, mx, my, cxx, cyy, cxy, l1, l2, shape_ok)

def _regions(mask: np.ndarray, min_area: float, max_regions: int
             ) -> Iterator[tuple[np.ndarray, tuple[int, int, int, int], int]]:
    """Connected regions of ``mask`` with >= ``min_area`` pixels, largest first (at most
    ``max_regions``), lazily: (0/255 mask of the region inside its bbox, bbox (x, y, w, h),
    area). The caller usually stops at the first (the marker).

    Large crops: one labelling, each region's box from its outer border and its mask compared
    inside that box only (a comparison over the whole crop per region cost more than the rest
    of the region's tests in cluttered frames); small crops (ROI): plain labelling and pixel
    counts, cheaper there."""
    if mask.size <= 200_000:  # small (ROI) crops: plain labelling is cheaper than with stats
        n, labels = _labels(mask)
        if n < 2:
            return
        area = np.bincount(labels.ravel(), minlength=n)
        area[0] = 0
        for lab in np.argsort(-area, kind="stable")[:max_regions]:
            if area[lab] < min_area or area[lab] == 0:
                return
            comp = cv2.compare(labels, int(lab), cv2.CMP_EQ)
            x, y, w, h = cv2.boundingRect(comp)
            yield comp[y:y + h, x:x + w], (x, y, w, h), int(area[lab])
        return
    # large crops: plain labelling (the stats variant costs 2.5x it) and each component's box
    # from its outer border (one per 8-connected component, also inside another's hole); the
    # pixel count by comparison inside the box, only where the box could hold min_area
    n, labels = _labels(mask)
    if n < 2:
        return
    contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    found: list[tuple[int, int, np.ndarray, tuple[int, int, int, int]]] = []
    for c, hh in zip(contours, hier[0], strict=True):
        if hh[3] >= 0:  # a hole's border
            continue
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area:
            continue
        lab = int(labels[c[0, 0, 1], c[0, 0, 0]])
        comp = cv2.compare(labels[y:y + h, x:x + w], lab, cv2.CMP_EQ)
        a = cv2.countNonZero(comp)
        if a >= min_area:
            found.append((-a, lab, comp, (x, y, w, h)))
    # largest first, ties by label (the order of a stable sort of the labels by area)
    found.sort(key=lambda f: (f[0], f[1]))
    for neg_a, _, comp, box in found[:max_regions]:
        yield comp, box, -neg_a


class _LazyPoints:
    """(M, 2) distorted px made on first use (:meth:`MarkerPipeline._region`'s other yellow
    blobs: their sub-pixel centres are measured only when a pose reaches the plate test)."""

    def __init__(self, make: Callable[[], np.ndarray]) -> None:
        self._make = make
        self._pts: np.ndarray | None = None

    def __call__(self) -> np.ndarray:
        if self._pts is None:
            self._pts = self._make()
        return self._pts


def _points(p: np.ndarray | _LazyPoints) -> np.ndarray:
    """The (M, 2) points of an array or a :class:`_LazyPoints`."""
    return p() if isinstance(p, _LazyPoints) else p


@dataclass
class _RegionOutcome:
    reason: Reason
    n_dots: int
    #: candidate dot sets, each (8, 2) distorted px, best first
    centres_px: list[np.ndarray] = field(default_factory=list)
    #: per set: (M, 2) distorted px of the region's other yellow blobs (none may be on the
    #: plate), made on first use
    others_px: list[_LazyPoints] = field(default_factory=list)
    #: per set: (8, 4) blob info (:data:`DOT_INFO`)
    dot_info: list[np.ndarray] = field(default_factory=list)
    #: more dots than the marker's: (pool centres (k, 2), pool info (k, 4), pool index of each
    #: set (8,), (M, 2) the region's other yellow blobs made on use) for :func:`_swap_groups`
    pool: tuple[np.ndarray, np.ndarray, list[np.ndarray], _LazyPoints] | None = None


def _ring_colour(crop: np.ndarray, samples: tuple[np.ndarray, np.ndarray, np.ndarray],
                 sel: np.ndarray) -> np.ndarray:
    """(len(sel), 3) colour around the selected blobs: the median BGR of their magenta ray
    samples (robust to the yellow bleeding into the nearest ones and to rays that reach past
    the plate's rim onto other magenta things)."""
    px, py, hit = (a[..., sel] for a in samples)
    k = len(sel)
    col = np.full(px.shape + (3,), np.inf)
    col[hit] = crop[py[hit], px[hit]]
    col = np.sort(col.transpose(2, 0, 1, 3).reshape(k, -1, 3), axis=1)  # misses (inf) last
    cnt = hit.sum(axis=(0, 1))  # (k,) samples per blob
    ring = np.zeros((k, 3))
    has = cnt > 0
    if has.any():
        # the median of the first cnt sorted samples (as np.nanmedian, without its cost)
        ar = np.flatnonzero(has)
        lo, hi = (cnt[has] - 1) // 2, cnt[has] // 2
        ring[has] = 0.5 * (col[ar, lo] + col[ar, hi])
    return ring


#: up to this many blobs, the ring windows are summed one by one (else integral images)
_FEW_BLOBS = 12
#: a crop with at least this many pixels per measured blob is measured blob by blob in each
#: blob's own window (:class:`_RingPrep`): the crop-wide images cost more there (a magenta
#: region covering a cluttered frame: ~100 blobs measured in ~900 000 px)
_WINDOW_COST_PX = 4000


#: the windowed measurement stacks its blobs' windows into one image (the borders' dilation
#: inputs in a vertical strip, when that has at most this many times their pixels; the ring
#: windows packed in shelves); <= 0: window by window
_STRIP_WASTE = 4.0


def _strip_layout(boxes: np.ndarray, gap: int) -> tuple[list[int], int, int] | None:
    """Where each of the windows ``boxes`` (m, 4) (x0, y0, x1, y1) goes in a vertical strip
    (each at column 0, ``gap`` empty rows apart, in order): (first row of each, strip height,
    strip width), or None when the strip would hold more than ``_STRIP_WASTE`` x the windows'
    pixels (one wide window beside many small ones) or ``_STRIP_WASTE <= 0``."""
    hs = boxes[:, 3] - boxes[:, 1]
    ws = boxes[:, 2] - boxes[:, 0]
    if len(boxes) == 0 or _STRIP_WASTE <= 0:
        return None
    rows = np.concatenate([[0], np.cumsum(hs + gap)[:-1]])
    height, width = int(rows[-1] + hs[-1]), int(ws.max())
    if width * height > _STRIP_WASTE * float(np.dot(hs, ws)) + 64:
        return None
    return rows.tolist(), height, width


def _shelf_layout(boxes: np.ndarray) -> tuple[list[int], list[int], int, int]:
    """Where each of the windows ``boxes`` (m, 4) (x0, y0, x1, y1) goes in one packed image
    (shelves of windows side by side, tallest first): (first column, first row of each, image
    height, image width). For sums over each window, which need no order."""
    hs = (boxes[:, 3] - boxes[:, 1]).tolist()
    ws = (boxes[:, 2] - boxes[:, 0]).tolist()
    width = max(max(ws), int(1.2 * math.sqrt(sum(h * w for h, w in zip(hs, ws, strict=True)))))
    cols, rows = [0] * len(hs), [0] * len(hs)
    x = top = shelf = 0
    for i in sorted(range(len(hs)), key=lambda i: -hs[i]):
        if x + ws[i] > width:
            x, top, shelf = 0, top + shelf, 0
        cols[i], rows[i] = x, top
        x += ws[i]
        shelf = max(shelf, hs[i])
    return cols, rows, top + shelf, width


class _RingPrep:
    """What the ring and sub-pixel measurements of a crop's k blobs share.

    Parameters
    ----------
    sub : (h, w, 3) BGR; mag : (h, w) 0/255 magenta (unopened); yel : (h, w) 0/255 yellow
        (opened: every yellow blob).
    xs, ys, ids : (P,) the blobs' pixels and blob index 0..k-1.
    windowed : measure each blob in its own window (a large crop with few blobs measured:
        the cost follows the blobs, not the crop), else crop-wide images.

    A blob's border is its 5 x 5 dilation off every yellow blob; a pixel within 2 px of two
    blobs goes to the higher index (the dilation's maximum) -- the same in both ways.
    """

    def __init__(self, sub: np.ndarray, mag: np.ndarray, yel: np.ndarray, xs: np.ndarray,
                 ys: np.ndarray, ids: np.ndarray, windowed: bool) -> None:
        self.sub, self.mag, self.yel, self.windowed = sub, mag, yel, windowed
        self.idimg = np.zeros(yel.shape, np.uint16)
        self.idimg[ys, xs] = ids + 1
        self.cache: dict[str, np.ndarray] = {}
        if windowed:
            return
        dl = cv2.dilate(self.idimg, _K5)
        free = cv2.compare(yel, 0, cv2.CMP_EQ)  # 255 off every yellow blob
        self.bxs, self.bys = _nonzero_xy(cv2.bitwise_and(dl, dl, mask=free))
        self.bids = dl[self.bys, self.bxs].astype(np.int64) - 1
        self.free01 = free & 1
        self.magfree = cv2.bitwise_and(mag, self.free01)
        self.sub_free = cv2.bitwise_and(sub, sub, mask=free)

    def border(self, sel: np.ndarray | None, st: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bxs, bys, bids) (Q,) the border pixels of the blobs ``sel`` (m,) (None: all k;
        ``st`` (k, 4) every blob's box) and their index 0..m-1 in ``sel``; each blob's pixels
        in row-major order."""
        if not self.windowed:
            if sel is None:
                return self.bxs, self.bys, self.bids
            lut = np.full(len(st), -1, np.int64)
            lut[sel] = np.arange(len(sel))
            bid = lut[self.bids]
            keep = bid >= 0
            return self.bxs[keep], self.bys[keep], bid[keep]
        h, w = self.yel.shape
        js = np.arange(len(st)) if sel is None else np.asarray(sel, np.int64)
        x, y = st[js, 0], st[js, 1]
        x0, y0 = np.maximum(0, x - 2), np.maximum(0, y - 2)
        x1, y1 = np.minimum(w, x + st[js, 2] + 2), np.minimum(h, y + st[js, 3] + 2)
        # the dilation's input: 2 px more
        patch = np.stack([np.maximum(0, x0 - 2), np.maximum(0, y0 - 2), np.minimum(w, x1 + 2),
                          np.minimum(h, y1 + 2)], axis=1)
        lay = _strip_layout(patch, 2)
        if lay is None:
            return self._border_by_window(js, x0, y0, x1, y1, patch)
        # every blob's dilation input stacked in one strip, 2 zero rows apart (the dilation of a
        # window's pixels sees only its own input, zeros past the crop's edge, as one by one):
        # one dilation, one comparison; the strip's row-major order is blob by blob, each
        # blob's window row-major -- the window-by-window order
        rows, sh, sw = lay
        ids_s = np.zeros((sh, sw), np.uint16)
        yel_s = np.full((sh, sw), 255, np.uint8)
        win_s = np.zeros((sh, sw), np.uint16)  # window t's pixels: t + 1
        lab_s = np.zeros((sh, sw), np.uint16)  # window t's pixels: its blob's label
        idimg, yel = self.idimg, self.yel
        for t, (j, r0, (u0, v0, u1, v1), a0, b0, a1, b1) in enumerate(zip(
                js.tolist(), rows, patch.tolist(), x0.tolist(), y0.tolist(), x1.tolist(),
                y1.tolist(), strict=True)):
            ids_s[r0:r0 + v1 - v0, :u1 - u0] = idimg[v0:v1, u0:u1]
            yel_s[r0:r0 + v1 - v0, :u1 - u0] = yel[v0:v1, u0:u1]
            win_s[r0 + b0 - v0:r0 + b1 - v0, a0 - u0:a1 - u0] = t + 1
            lab_s[r0 + b0 - v0:r0 + b1 - v0, a0 - u0:a1 - u0] = j + 1
        hit = cv2.compare(cv2.dilate(ids_s, _K5), lab_s, cv2.CMP_EQ)
        cv2.bitwise_and(hit, cv2.compare(yel_s, 0, cv2.CMP_EQ), dst=hit)
        cv2.bitwise_and(hit, cv2.compare(lab_s, 0, cv2.CMP_GT), dst=hit)
        bx_, by_ = _nonzero_xy(hit)
        t_ = win_s[by_, bx_].astype(np.int64) - 1
        r_ = np.asarray(rows, np.int64)
        return bx_ + patch[t_, 0], by_ - r_[t_] + patch[t_, 1], t_

    def _border_by_window(self, js: np.ndarray, x0: np.ndarray, y0: np.ndarray,
                          x1: np.ndarray, y1: np.ndarray, patch: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`border`'s windowed figures window by window (blobs ``js`` (m,), windows
        ``x0, y0, x1, y1`` (m,), dilation inputs ``patch`` (m, 4))."""
        out: list[tuple[np.ndarray, np.ndarray]] = []
        for j, a0, b0, a1, b1, (u0, v0, u1, v1) in zip(
                js.tolist(), x0.tolist(), y0.tolist(), x1.tolist(), y1.tolist(), patch.tolist(),
                strict=True):
            dl = cv2.dilate(self.idimg[v0:v1, u0:u1], _K5)
            by_, bx_ = np.nonzero((dl[b0 - v0:b1 - v0, a0 - u0:a1 - u0] == j + 1)
                                  & (self.yel[b0:b1, a0:a1] == 0))  # row-major, as crop-wide
            out.append((bx_ + a0, by_ + b0))
        if not out:
            z = np.zeros(0, np.int64)
            return z, z, z
        n = [len(a) for a, _ in out]
        return (np.concatenate([a for a, _ in out]), np.concatenate([b for _, b in out]),
                np.repeat(np.arange(len(out)), n))

    def sums(self, st: np.ndarray, area: np.ndarray, clip: tuple[int, int, int, int]
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per blob (bbox ``st`` (m, 4), ``area`` (m,)), over its ring window (the bbox grown
        by ``ceil(0.3 sqrt(area)) + 2`` px, clipped to ``clip``): the count of pixels off
        yellow (m,), of magenta ones among them (m,) and their BGR sum (m, 3) -- exact
        integer sums: window by window (few blobs, or windowed), else from integral images."""
        e = np.ceil(0.3 * np.sqrt(area)).astype(np.int64) + 2
        win = np.stack([np.maximum(clip[0], st[:, 0] - e), np.maximum(clip[1], st[:, 1] - e),
                        np.minimum(clip[2], st[:, 0] + st[:, 2] + e),
                        np.minimum(clip[3], st[:, 1] + st[:, 3] + e)], axis=1)
        if self.windowed:
            yel, mag, sub = self.yel, self.mag, self.sub
            if len(win) and _STRIP_WASTE > 0:
                # the windows packed into one image: the same exact sums from its integral
                # images (int32: exact up to 8 M px of 255)
                cols, rows, sh, sw = _shelf_layout(win)
                yel_s = np.zeros((sh, sw), np.uint8)
                mag_s = np.zeros((sh, sw), np.uint8)
                sub_s = np.zeros((sh, sw, 3), np.uint8)
                for c0, r0, (x0, y0, x1, y1) in zip(cols, rows, win.tolist(), strict=True):
                    yel_s[r0:r0 + y1 - y0, c0:c0 + x1 - x0] = yel[y0:y1, x0:x1]
                    mag_s[r0:r0 + y1 - y0, c0:c0 + x1 - x0] = mag[y0:y1, x0:x1]
                    sub_s[r0:r0 + y1 - y0, c0:c0 + x1 - x0] = sub[y0:y1, x0:x1]
                free = cv2.compare(yel_s, 0, cv2.CMP_EQ)
                free01 = cv2.bitwise_and(free, 1)
                ii = [cv2.integral(a) for a in (free01, cv2.bitwise_and(mag_s, free01),
                                                cv2.bitwise_and(sub_s, sub_s, mask=free))]
                c0_, r0_ = np.asarray(cols, np.int64), np.asarray(rows, np.int64)
                c1_, r1_ = c0_ + win[:, 2] - win[:, 0], r0_ + win[:, 3] - win[:, 1]

                def packed_box(a: np.ndarray) -> np.ndarray:
                    return (a[r1_, c1_] - a[r0_, c1_] - a[r1_, c0_] + a[r0_, c0_]).astype(float)

                return packed_box(ii[0]), packed_box(ii[1]), packed_box(ii[2])
            sums = np.zeros((len(area), 5))
            for i, (x0, y0, x1, y1) in enumerate(win.tolist()):
                free = cv2.compare(yel[y0:y1, x0:x1], 0, cv2.CMP_EQ)
                sw = sub[y0:y1, x0:x1]
                sums[i] = (cv2.countNonZero(free),
                           cv2.countNonZero(cv2.bitwise_and(mag[y0:y1, x0:x1], free)),
                           *cv2.sumElems(cv2.bitwise_and(sw, sw, mask=free))[:3])
            return sums[:, 0], sums[:, 1], sums[:, 2:5]
        if len(area) <= _FEW_BLOBS:
            if "fm" not in self.cache:
                self.cache["fm"] = cv2.merge([self.free01, self.magfree])
            fm, sf = self.cache["fm"], self.sub_free
            sums = np.array([cv2.sumElems(fm[y0:y1, x0:x1])[:2]
                             + cv2.sumElems(sf[y0:y1, x0:x1])[:3]
                             for x0, y0, x1, y1 in win.tolist()]).reshape(-1, 5)
            return sums[:, 0], sums[:, 1], sums[:, 2:5]
        if "i_free" not in self.cache:
            self.cache.update(i_free=cv2.integral(self.free01), i_mag=cv2.integral(self.magfree),
                              i_bgr=cv2.integral(self.sub_free))
        wx0, wy0, wx1, wy1 = win.T

        def box(ii: np.ndarray) -> np.ndarray:
            return (ii[wy1, wx1] - ii[wy0, wx1] - ii[wy1, wx0] + ii[wy0, wx0]).astype(float)

        return box(self.cache["i_free"]), box(self.cache["i_mag"]), box(self.cache["i_bgr"])


def _coverage_centroid(aid: np.ndarray, axs: np.ndarray, ays: np.ndarray, sig: np.ndarray,
                       bg: np.ndarray, den: np.ndarray, con_ok: np.ndarray, cx: np.ndarray,
                       cy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coverage-weighted centroids of m blobs from their pixels and borders: ``aid, axs, ays,
    sig`` (P,) blob index, position and signal of each pixel; ``bg, den`` (m,) the ring's level
    and the blob's contrast over it; ``con_ok`` (m,) contrast enough. Blobs without keep their
    ``cx, cy`` (m,). Returns (cx, cy, good) (m,) each."""
    k = len(bg)
    w = np.clip((sig - bg[aid]) / den[aid], 0.0, 1.0)
    wm = np.bincount(aid, w, k)
    wx = np.bincount(aid, w * axs, k)
    wy = np.bincount(aid, w * ays, k)
    good = con_ok & (wm > 0)
    cx = np.where(good, wx / np.where(good, wm, 1.0), cx)
    cy = np.where(good, wy / np.where(good, wm, 1.0), cy)
    return cx, cy, good


#: chromaticity tolerances of "alike" dots: the marker's own dots differ by < 0.005 in clean
#: frames, up to 0.035 under JPEG + white-balance drift; nearby clutter by 0.018-0.025 and more
_CHROMA_TOLS = (0.025, 0.035)


class _PairTables(NamedTuple):
    """Pairwise tables of k dots that every chromaticity tolerance of :func:`_grow_groups`
    shares: ``d`` (k, k) centre distances [px], ``near`` (k, k) sizes within 1.6x and closer
    than 24 dot radii, ``chroma`` (k, k) chromaticity distances of the plate colour around."""

    d: np.ndarray
    near: np.ndarray
    chroma: np.ndarray


def _pair_tables(c: np.ndarray, r: np.ndarray, ring_bgr: np.ndarray) -> _PairTables:
    """:class:`_PairTables` of dots ``c`` (k, 2) px, major semi-axes ``r`` (k,), ``ring_bgr``
    (k, 3)."""
    dx, dy = c[:, 0, None] - c[None, :, 0], c[:, 1, None] - c[None, :, 1]
    d = np.sqrt(dx * dx + dy * dy)
    rmax = np.maximum(r[:, None], r[None])
    near = (rmax < 1.6 * np.minimum(r[:, None], r[None])) & (d < 24.0 * rmax)
    chrom = ring_bgr / np.maximum(ring_bgr.sum(axis=1, keepdims=True), 1.0)
    ch = chrom[:, None] - chrom[None]
    return _PairTables(d, near, np.sqrt((ch * ch).sum(axis=2)))


def _clique_core(adj: np.ndarray, n: int) -> np.ndarray:
    """(k,) the (n-1)-core of the graph ``adj`` (k, k) bool (diagonal ignored): the vertices
    left when those with fewer than n - 1 neighbours among the rest are dropped, again and
    again. Every n-clique lies inside it."""
    a = adj.copy()
    np.fill_diagonal(a, False)
    keep = np.ones(len(a), bool)
    while True:
        new = keep & (np.count_nonzero(a & keep[None, :], axis=1) >= n - 1)
        if np.array_equal(new, keep):
            return keep
        keep = new


def _grow_groups(c: np.ndarray, r: np.ndarray, ring_bgr: np.ndarray, n: int,
                 chroma_tol: float, tables: _PairTables | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Groups of ``n`` alike dots grown from every dot, two ways.

    Two dots are alike when their sizes differ by < 1.6x, the chromaticities of the plate colour
    around them by < ``chroma_tol``, and they are closer than 24 dot radii (the marker's
    diagonal is 19).  From each dot, grown by the nearest alike dot (to the seed, or to the
    whole group) that is alike to every one chosen, up to ``n``.

    ``tables``: :func:`_pair_tables` of the same dots (made here when None).

    Returns
    -------
    d : (k, k) distances between the centres [px]
    chosen : (2, k, n) members grown from each dot (``[0]`` nearest to the seed first, ``[1]``
        nearest to the whole group chosen so far: the most compact cluster); rows of seeds that
        cannot grow a group hold only the seed
    valid : (2, k) the growth found ``n`` members

    The members of a grown group are alike in pairs (an n-clique of the alike graph), so only
    seeds in the graph's (n-1)-core (:func:`_clique_core`) can grow one: the growth runs from
    those alone (a clutter region's ~90 dots: a handful), the others are not valid.
    """
    t = _pair_tables(c, r, ring_bgr) if tables is None else tables
    d = t.d
    k = len(d)
    alike = t.near & (t.chroma < chroma_tol)
    chosen = np.repeat(np.arange(k)[None, :, None], n, axis=2).repeat(2, axis=0)
    valid = np.zeros((2, k), bool)
    seeds = np.flatnonzero(_clique_core(alike, n))
    if seeds.size == 0:
        return d, chosen, valid
    ar = np.arange(seeds.size)
    for m, grow in enumerate(("seed", "group")):  # all seeds at once
        free = alike[seeds]
        free[ar, seeds] = False
        cost = d[seeds]
        ok = np.ones(seeds.size, bool)
        for step in range(1, n):
            ok &= free.any(axis=1)
            j = np.argmin(np.where(free, cost, np.inf), axis=1)
            chosen[m, seeds, step] = j
            free &= alike[j]
            free[ar, j] = False
            if grow == "group":
                cost = cost + d[j]
        valid[m, seeds] = ok
    return d, chosen, valid


def _dot_groups(c: np.ndarray, r: np.ndarray, ring_bgr: np.ndarray, n: int, max_groups: int,
                chroma_tol: float = 0.025, tables: _PairTables | None = None
                ) -> list[np.ndarray]:
    """Candidate marker dot sets among ``k > n`` dots, most compact first (the distinct
    groups of :func:`_grow_groups`).

    Parameters
    ----------
    c : (k, 2) centres [px]; r : (k,) major semi-axes [px]; ring_bgr : (k, 3) colour around.
    tables : :func:`_pair_tables` of the same dots, or None.
    """
    d, chosen, valid = _grow_groups(c, r, ring_bgr, n, chroma_tol, tables)
    # the distinct groups (sorted members) in the order seed 0 "seed", seed 0 "group", seed 1
    # ...; most compact first (a stable sort: ties keep that order)
    cand = np.sort(chosen.transpose(1, 0, 2)[valid.T], axis=1)  # (G, n)
    if len(cand) == 0:
        return []
    # first occurrences (a handful of rows: a set, not np.unique's sort of rows)
    seen: set[tuple[int, ...]] = set()
    first: list[int] = []
    for i, row in enumerate(map(tuple, cand.tolist())):
        if row not in seen:
            seen.add(row)
            first.append(i)
    cand = cand[first]
    score = d[cand[:, :, None], cand[:, None, :]].reshape(len(cand), -1).sum(axis=1) \
        / r[cand].mean(axis=1)
    return list(cand[np.argsort(score, kind="stable")[:max_groups]])


def _inside_quad(q: np.ndarray, p: np.ndarray, margin: float) -> np.ndarray:
    """(M,) True where points ``p`` (M, 2) lie more than ``margin`` px inside the convex
    quadrilateral ``q`` (4, 2) (either winding)."""
    e = np.roll(q, -1, axis=0) - q  # (4, 2) edges
    cr = e[None, :, 0] * (p[:, None, 1] - q[None, :, 1]) - e[None, :, 1] * (p[:, None, 0]
                                                                          - q[None, :, 0])
    cr = cr / np.linalg.norm(e, axis=1)[None, :]  # signed distance to each edge's line
    return np.all(cr > margin, axis=1) | np.all(cr < -margin, axis=1)


def _swap_groups(c: np.ndarray, r: np.ndarray, tried: list[np.ndarray], n: int,
                 n_seed_groups: int = 12, max_variants: int = 24) -> list[np.ndarray]:
    """Single-swap variants of the first ``n_seed_groups`` candidate groups (the greedy
    growth's groups, all refused): one member out, one nearby dot in.

    Parameters
    ----------
    c : (k, 2) dot centres [px]; r : (k,) major semi-axes [px]; tried : groups already tried.

    The nearest-first growth takes a clutter dot just beside the plate before the plate's
    own far corner dot (found on seeded clutter renders: all 8 dots found, the best group 7
    of 8). A variant is kept only if it has the marker's structure: its convex hull has
    exactly 4 corners and no other dot of the region lies inside it (the plate hides what is
    behind it). Most compact first.
    """
    seen = {tuple(g.tolist()) for g in tried}
    out: list[tuple[float, np.ndarray]] = []
    for g in tried[:n_seed_groups]:
        cen = c[g].mean(axis=0)
        dist = np.linalg.norm(c - cen, axis=1)
        rm = _median(r[g])
        near = (dist < 1.3 * float(dist[g].max())) & (r < 1.6 * rm) & (r > rm / 1.6)
        near[g] = False
        for q in np.flatnonzero(near)[np.argsort(dist[near])][:8]:
            for j in range(n):
                v = np.sort(np.concatenate([np.delete(g, j), [q]]))
                key = tuple(v.tolist())
                if key in seen:
                    continue
                seen.add(key)
                pts = c[v].astype(np.float32)
                hull = cv2.convexHull(pts, returnPoints=False).ravel()
                if len(hull) != 4:
                    continue
                rest = np.setdiff1d(np.arange(len(c)), v)
                if rest.size and _inside_quad(c[v][hull], c[rest], 1.0).any():
                    continue
                dd = np.linalg.norm(c[v][:, None] - c[v][None], axis=2)
                out.append((float(dd.sum() / np.mean(r[v])), v))
    out.sort(key=lambda t: t[0])
    return [v for _, v in out[:max_variants]]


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
        #: frames whose ROI search failed and were searched again in full
        self.roi_fallbacks = 0
        #: tracked frames the lean path (:meth:`_track`) decided, and those it handed over
        self.roi_lean_frames = 0
        self.roi_lean_handovers = 0
        self._last_pts: np.ndarray | None = None
        self._prev_pts: np.ndarray | None = None
        self._last_T: np.ndarray | None = None
        self._prev_T: np.ndarray | None = None
        #: (8, 4) the last pose's per-dot blob info in model order (:data:`DOT_INFO`)
        self._last_info: np.ndarray | None = None
        self._aruco: cv2.aruco.ArucoDetector | None = None
        self._magenta_without_dots = False
        self._tracking = False
        #: measure every blob of a region (rings, sub-pixel centres), not only those still in
        #: the running: the same outputs, slower (kept for the equivalence test)
        self._measure_all = False
        self._dot_outline_m = self.marker.dot_outline_m(32)  # (N, 32, 3)
        self._outline_and_centres_m = np.vstack([self._dot_outline_m.reshape(-1, 3),
                                                 self.marker.dots_m])
        self._next_outline = np.r_[1:32, 0]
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
        self._prev_T = None
        self._last_info = None

    def process(self, image_bgr: np.ndarray) -> MarkerResult:
        """Detect the marker in one frame (H, W, 3) uint8 BGR of ``camera``'s size."""
        self.frames += 1
        res = self._process(image_bgr)
        if not res.ok and res.roi is not None:
            # lost inside the predicted region (fast motion, occlusion at the ROI's edge): the
            # full frame at once, in the same frame
            self.roi_fallbacks += 1
            self.reset_tracking()
            res = self._process(image_bgr)
        self.counts[res.reason] = self.counts.get(res.reason, 0) + 1
        if res.ok and self.config.roi_tracking:
            self._prev_pts = self._last_pts
            self._last_pts = res.image_points
            self._prev_T = self._last_T
            self._last_T = res.c_T_m
            self._last_info = res.extra.get("dot_info")
        else:
            self.reset_tracking()
        return res

    def _predicted_T(self) -> np.ndarray | None:
        """The pose (4, 4) expected in this frame: the last one moved once more by the last
        frame-to-frame motion (in the marker frame), or the last one; None when lost. Only
        a start: the fit and its disc-centroid offsets begin there."""
        T1, T0 = self._last_T, self._prev_T
        if T1 is None or T0 is None:
            return T1
        # T0^-1 of a rigid transform in closed form (R^T, -R^T t)
        R0t = T0[:3, :3].T
        D = R0t @ T1[:3, :3]
        Tp = np.empty((4, 4))
        Tp[:3, :3] = T1[:3, :3] @ D
        Tp[:3, 3] = T1[:3, :3] @ (R0t @ (T1[:3, 3] - T0[:3, 3])) + T1[:3, 3]
        Tp[3] = (0.0, 0.0, 0.0, 1.0)
        return Tp if np.isfinite(Tp).all() and Tp[2, 3] > 0 else T1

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
        cfg = self.config
        tracking = self._last_pts is not None and cfg.roi_tracking
        if tracking and cfg.method == "dots" and cfg.roi_lean and self._last_info is not None:
            lean = self._track(img)
            if lean is not None:
                self.roi_lean_frames += 1
                return lean
            self.roi_lean_handovers += 1
        roi = self.predicted_roi() if tracking else None
        if cfg.method == "apriltag":
            return self._process_tag(img, roi)
        best = _RegionOutcome(Reason.NO_MAGENTA, 0)
        self._magenta_without_dots = False
        #: searching the predicted ROI (the layout screens are skipped: the previous pose
        #: orders the dots and seeds the fit)
        self._tracking = roi is not None
        # while tracking, the predicted region is the one candidate (no coarse search: the
        # ROI is already about the plate's size)
        rects = [roi] if roi is not None else self._coarse_candidates(img, None)
        done: set[tuple[int, int, int, int, int]] = set()
        for rect in rects:
            x, y, w, h = rect
            crop = img[y:y + h, x:x + w]
            hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)  # only this candidate, never the frame
            mag_raw = _hue_mask(hsv, cfg.magenta_h_lo, cfg.magenta_h_hi, cfg.magenta_s_min,
                                cfg.magenta_v_min)
            mag = _open(mag_raw, cfg.magenta_open_px)
            yel_crop = _hue_mask(hsv, cfg.yellow_h_lo, cfg.yellow_h_hi, cfg.yellow_s_min,
                                 cfg.yellow_v_min)
            for comp, (bx, by, bw, bh), a_reg in _regions(mag, cfg.min_region_area_px,
                                                          cfg.max_regions):
                # the same region seen whole in an earlier candidate rectangle: done already
                key = (x + bx, y + by, bw, bh, a_reg)
                if key in done:
                    continue
                done.add(key)
                # early rejection: too little yellow in the region's box for the marker's dots
                n_yel = cv2.countNonZero(yel_crop[by:by + bh, bx:bx + bw])
                if n_yel < self.marker.n_dots * cfg.dot_min_area_px:
                    if best.reason == Reason.NO_MAGENTA:
                        best = _RegionOutcome(Reason.DOT_COUNT, 0)
                    continue
                out = self._region(crop, yel_crop, mag_raw, comp, (bx, by, bw, bh), (x, y))
                if abs(out.n_dots - self.marker.n_dots) < abs(best.n_dots - self.marker.n_dots) \
                        or best.reason == Reason.NO_MAGENTA:
                    best = out
                for centres, others, info in self._candidate_sets(out):
                    if cfg.layout_screen and roi is None and not self._layout_ok(centres):
                        if _REASON_RANK[Reason.ORDERING_AMBIGUOUS] >= _REASON_RANK[best.reason]:
                            best = _RegionOutcome(Reason.ORDERING_AMBIGUOUS, out.n_dots)
                        continue
                    res = self._pose(centres, roi, others, info)
                    if res.ok:
                        return res
                    if _REASON_RANK[Reason(res.reason)] >= _REASON_RANK[best.reason]:
                        best = _RegionOutcome(Reason(res.reason), out.n_dots)
        if best.reason == Reason.NO_MAGENTA and self._magenta_without_dots:
            return _fail(Reason.DOT_COUNT, roi, 0)
        return _fail(best.reason, roi, best.n_dots)

    def _track(self, img: np.ndarray) -> MarkerResult | None:
        """The lean tracked frame: the marker's dots measured near their predicted places.

        One crop (the predicted dots with their ring reach, and the predicted plate), one
        yellow threshold and labelling; the blob nearest each dot's prediction (within 0.3 x
        the smallest predicted dot spacing, the general path's tracked-order bound) is that
        dot; only those 8 blobs get the dot tests (shape, surround, ring), the sub-pixel
        centre and the edge softness -- the same functions as the general path -- and the
        other yellow blobs of the crop are the ``others`` no pose may put on the plate. No
        magenta-region labelling, cut-out or grouping: a frame where this is not clean
        (a blob missing or shared, a test or gate failed) returns None and the general ROI
        search runs on the same frame.
        """
        cfg, m = self.config, self.marker
        nd = m.n_dots
        last, info0, T0 = self._last_pts, self._last_info, self._predicted_T()
        if last is None or info0 is None or T0 is None or len(last) != nd or len(info0) != nd:
            return None
        prev = self._prev_pts
        pred = last if prev is None or len(prev) != nd else 2.0 * last - prev
        dp = pred[:, None, :] - pred[None, :, :]
        dp = dp[..., 0] ** 2 + dp[..., 1] ** 2
        dp.flat[::nd + 1] = np.inf
        rs = 0.3 * math.sqrt(float(dp.min()))
        a0 = 2.0 * np.sqrt(np.maximum(info0[:, 0], 0.0))
        # reach: the blob grown by 30 %, its surround rays (2 semi-axes + 4 px) and the shift
        reach = rs + 2.6 * a0 + 6.0
        H, W = img.shape[:2]
        lo = (pred - reach[:, None]).min(axis=0)
        hi = (pred + reach[:, None]).max(axis=0)
        # the predicted plate (every other yellow blob on it must be seen)
        p_c = m.half_polygons_m.reshape(-1, 3) @ T0[:3, :3].T + T0[:3, 3]
        if np.any(p_c[:, 2] <= 1e-3):
            return None
        plate = self.camera.project(p_c)  # at the predicted pose
        plo, phi = plate.min(axis=0) - rs, plate.max(axis=0) + rs
        x0 = max(0, math.floor(min(lo[0], plo[0])))
        y0 = max(0, math.floor(min(lo[1], plo[1])))
        x1 = min(W, math.ceil(max(hi[0], phi[0])) + 1)
        y1 = min(H, math.ceil(max(hi[1], phi[1])) + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        crop = img[y0:y1, x0:x1]
        hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
        mag = _hue_mask(hsv, cfg.magenta_h_lo, cfg.magenta_h_hi, cfg.magenta_s_min,
                        cfg.magenta_v_min)
        # the plate's magenta region as the general path sees it (opened; its component at the
        # marker's centre): its box bounds the ring windows, its hull cuts the yellow out
        o = self.camera.project(T0[:3, 3][None])[0] - (x0, y0)
        oi, oj = int(round(float(o[1]))), int(round(float(o[0])))
        if not (0 <= oi < y1 - y0 and 0 <= oj < x1 - x0):
            return None
        comp = _component_at(_open(mag, cfg.magenta_open_px), oj, oi)
        if comp is None:
            return None
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        hull = cv2.convexHull(np.vstack(contours))
        bx, by, bw, bh = cv2.boundingRect(hull)
        cut = np.zeros_like(comp)
        cv2.fillConvexPoly(cut, hull, 255)
        yel = _hue_mask(hsv, cfg.yellow_h_lo, cfg.yellow_h_hi, cfg.yellow_s_min,
                        cfg.yellow_v_min)
        cv2.bitwise_and(yel, cut, dst=yel)
        yel = _open(yel, cfg.yellow_open_px)
        n, labels = _labels(yel)
        if n - 1 < nd:
            return None
        bl = _blobs(yel, labels, n, cfg, cfg.dot_max_area_frac * bw * bh)
        kl = np.flatnonzero(bl.keep)  # label - 1
        if len(kl) < nd:
            return None
        sx, sy = np.add.reduceat(bl.xs, bl.starts), np.add.reduceat(bl.ys, bl.starts)
        cm = np.stack([sx[kl] / bl.area[kl], sy[kl] / bl.area[kl]], axis=1) + (x0, y0)
        d2 = pred[:, None, :] - cm[None, :, :]
        d2 = d2[..., 0] ** 2 + d2[..., 1] ** 2  # (model dot, kept blob)
        j = np.argmin(d2, axis=1)
        if len(np.unique(j)) != nd or float(d2[np.arange(nd), j].max()) > rs * rs:
            return None
        labs = kl[j]  # label - 1 of each model dot
        mo = _moments(bl, labs, n, cfg)
        if not np.all(mo.shape_ok):
            return None
        xs, ys, ids, st, area = mo.xs, mo.ys, mo.ids, mo.st, mo.area
        mx, my, cxx, cyy, cxy, l1, l2 = mo.mx, mo.my, mo.cxx, mo.cyy, mo.cxy, mo.l1, mo.l2
        failed, _ = self._surrounded(crop, mag, mx + st[:, 0], my + st[:, 1], l1, l2,
                                     cxx - cyy, cxy)
        if np.any(failed > cfg.dot_ring_max_failed_rays):
            return None
        # the ring and sub-pixel work on the dots' own part of the crop (their windows + the
        # 2-px dilation); the same pixels as on the whole crop
        e = np.ceil(0.3 * np.sqrt(area)).astype(np.int64) + 4
        rx0, ry0 = max(0, int((st[:, 0] - e).min())), max(0, int((st[:, 1] - e).min()))
        rx1 = min(x1 - x0, int((st[:, 0] + st[:, 2] + e).max()))
        ry1 = min(y1 - y0, int((st[:, 1] + st[:, 3] + e).max()))
        sh = np.array([rx0, ry0, 0, 0])
        sub, sub_mag = crop[ry0:ry1, rx0:rx1], mag[ry0:ry1, rx0:rx1]
        # crop-wide: for the 8 dots of a tracked plate that is faster than window by window
        prep = _RingPrep(sub, sub_mag, yel[ry0:ry1, rx0:rx1], xs - rx0, ys - ry0, ids,
                         windowed=False)
        ring_ok, _, cx, cy, soft, mix = self._ring_subpixel(
            sub, sub_mag, prep, xs - rx0, ys - ry0, ids, st - sh, area, mx, my,
            (0, 0, rx1 - rx0, ry1 - ry0))
        cx, cy = cx + rx0, cy + ry0
        if not np.all(ring_ok):
            return None
        info = np.stack([l1, l2, failed, soft, mix], axis=1)
        centres = np.stack([cx + x0, cy + y0], axis=1)  # model order
        # the crop's other yellow blobs as large as the general path's "big" ones
        is_big = bl.keep & (bl.area >= cfg.dot_min_area_frac_of_median * _median(area))
        is_big[labs] = False  # not one of the model dots
        big = np.flatnonzero(is_big)
        others = np.stack([sx[big] / bl.area[big] + x0, sy[big] / bl.area[big] + y0], axis=1) \
            if big.size else np.zeros((0, 2))
        rect = (x0, y0, x1 - x0, y1 - y0)
        self._tracking = True
        res = self._finish(T0, m.dots_m, self.camera.undistort_px(centres), centres, rect, nd,
                           others, info, seeded=True)
        return res if res.ok else None

    def _candidate_sets(self, out: _RegionOutcome
                        ) -> Iterator[tuple[np.ndarray, _LazyPoints, np.ndarray]]:
        """(centres (8, 2), others (M, 2) made on use, info (8, 4)) of a region's candidate
        dot sets: the groups found, then (more dots than the marker's, every group refused)
        their single-swap variants (:func:`_swap_groups`)."""
        yield from zip(out.centres_px, out.others_px, out.dot_info, strict=True)
        if out.pool is None:
            return
        c, info, tried, rest = out.pool
        r = 2.0 * np.sqrt(np.maximum(info[:, 0], 0.0))
        done = [np.sort(g) for g in tried]

        def others(v: np.ndarray) -> _LazyPoints:
            return _LazyPoints(lambda: np.vstack([rest(), np.delete(c, v, axis=0)]))

        if self.config.group_swaps:
            for v in _swap_groups(c, r, tried, self.marker.n_dots):
                done.append(v)
                yield c[v], others(v), info[v]
        if self.config.layout_groups and not tried:
            for v in self._layout_groups(c, r, done):
                yield c[v], others(v), info[v]

    def _layout_groups(self, c: np.ndarray, r: np.ndarray, tried: list[np.ndarray],
                       max_sets: int = 8) -> list[np.ndarray]:
        """Candidate dot sets found by size, distance and layout alone (no colour).

        Parameters
        ----------
        c : (k, 2) dot centres [distorted px] of a region with more dots than the marker.
        r : (k,) major semi-axes [px].
        tried : sets (index arrays into ``c``) already tried: left out.
        max_sets : at most this many sets are returned.

        Returns
        -------
        list of (n,) sorted index arrays, smallest layout error first, each with the
        marker's layout (:meth:`_layout_err` <= 1).

        Run on a region where no colour group formed at all (where one did and was refused,
        its swaps are the repair). The colour groups (:func:`_dot_groups`) need the plate
        colour around every dot alike;
        on a plate whose two halves are lit differently and whose red channel clips (auto
        exposure, white-balance drift) the chromaticity around the dots of one marker
        differs by up to 0.045 and no group forms. Here dots are alike by size and distance
        only; those groups and their single-swap variants (:func:`_swap_groups`) are kept
        only when they have the marker's layout, so the colour test is replaced by a
        geometric one, not dropped. Swaps are tried only from the (at most 4) groups within
        3 x the layout tolerance (a marker with one clutter dot in it): marker-free clutter
        costs a few layout tests, not hundreds of swap variants.
        """
        n = self.marker.n_dots
        groups = _dot_groups(c, r, np.ones((len(c), 3)), n, self.config.max_dot_groups,
                             math.inf)
        if not groups:
            return []
        # single swaps only from groups near the marker's layout (one clutter dot in place of
        # a plate dot): on marker-free clutter no group is, and no swap is tried
        g_err = self._layout_err(c[np.stack(groups)])
        near = [groups[i] for i in np.argsort(g_err, kind="stable") if g_err[i] <= 3.0]
        cands = groups + (_swap_groups(c, r, near, n, n_seed_groups=4)
                          if self.config.group_swaps and near else [])
        seen = {tuple(np.sort(g).tolist()) for g in tried}
        sets: list[np.ndarray] = []
        for g in cands:
            key = tuple(np.sort(g).tolist())
            if key not in seen:
                seen.add(key)
                sets.append(np.array(key, np.int64))
        if not sets:
            return []
        err = self._layout_err(c[np.stack(sets)])
        keep = np.flatnonzero(err <= 1.0)
        return [sets[i] for i in keep[np.argsort(err[keep], kind="stable")][:max_sets]]

    def _coarse_candidates(self, img: np.ndarray, roi: tuple[int, int, int, int] | None
                           ) -> Iterator[tuple[int, int, int, int]]:
        """Full-resolution rectangles (x, y, w, h) around the magenta regions of a
        ``coarse_downscale``-times subsampled copy of the frame (or of the ROI while tracking).

        The sampling grid is the frame's (pixels ``s*i + s//2``) also inside a ROI, so a ROI
        finds the same rectangles as the full frame."""
        cfg = self.config
        s = cfg.coarse_downscale
        H, W = img.shape[:2]
        X0, Y0, X1, Y1 = (0, 0, W, H) if roi is None else \
            (roi[0], roi[1], roi[0] + roi[2], roi[1] + roi[3])
        gx0, gy0 = X0 - X0 % s, Y0 - Y0 % s
        nx, ny = (X1 - gx0) // s, (Y1 - gy0) // s
        if s == 1 or nx < 2 or ny < 2:
            yield (X0, Y0, X1 - X0, Y1 - Y0)
            return
        # nearest-neighbour subsampling (pixel centres s*i + s//2), one pass in C
        small = cv2.resize(img[gy0:gy0 + ny * s, gx0:gx0 + nx * s], (nx, ny),
                           interpolation=cv2.INTER_NEAREST_EXACT)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        mag = _hue_mask(hsv, cfg.magenta_h_lo, cfg.magenta_h_hi, cfg.magenta_s_min,
                        cfg.magenta_v_min)
        pad = 2 * s + cfg.magenta_open_px + 4
        nm, _, mstats, _ = cv2.connectedComponentsWithStats(mag, connectivity=8)
        if nm < 2:
            return
        # the marker's structure at coarse scale: yellow spots inside a magenta region. Regions
        # with none are skipped; the others go by how near their spot count is to the marker's
        # dot count, then by size (not size alone: clutter may be larger than the plate)
        yel = _hue_mask(hsv, cfg.yellow_h_lo, cfg.yellow_h_hi, cfg.yellow_s_min,
                        cfg.yellow_v_min)
        ny, _, _, ycent = cv2.connectedComponentsWithStats(yel, connectivity=8)
        yc = ycent[1:]
        bb = mstats[1:, :4].astype(np.int64)
        area = mstats[1:, 4]
        cand = np.flatnonzero(area >= cfg.min_region_area_px / (s * s))
        if cand.size and ny < 2:
            self._magenta_without_dots = True
        if cand.size == 0 or ny < 2:
            return
        bx0, by0 = bb[cand, 0][:, None] - 0.5, bb[cand, 1][:, None] - 0.5
        bx1, by1 = bx0 + bb[cand, 2][:, None] + 1.0, by0 + bb[cand, 3][:, None] + 1.0
        spots = ((yc[None, :, 0] >= bx0) & (yc[None, :, 0] <= bx1) & (yc[None, :, 1] >= by0)
                 & (yc[None, :, 1] <= by1)).sum(axis=1)
        keep = spots > 0
        self._magenta_without_dots = not keep.any()
        cand, spots = cand[keep], spots[keep]
        rank = np.lexsort((-area[cand], np.abs(spots - self.marker.n_dots)))
        for j in cand[rank][:cfg.max_regions]:
            bx, by, bw, bh = (int(v) for v in bb[j])
            x0, y0 = max(X0, gx0 + bx * s - pad), max(Y0, gy0 + by * s - pad)
            x1, y1 = min(X1, gx0 + (bx + bw) * s + pad), min(Y1, gy0 + (by + bh) * s + pad)
            yield (x0, y0, x1 - x0, y1 - y0)

    def _region(self, crop: np.ndarray, yel_crop: np.ndarray, mag_raw: np.ndarray,
                comp: np.ndarray,
                bbox: tuple[int, int, int, int], origin: tuple[int, int]) -> _RegionOutcome:
        """Yellow dots inside one magenta region (bbox in crop coordinates).

        Every blob test is computed for all blobs at once: second moments and yellowness from
        the blobs' pixel lists (``np.bincount``), ring sums window by window or from integral
        images, the 2-px border of each blob from a dilated label image; the ring and
        sub-pixel work only for the blobs the cheaper tests left (:meth:`_measure_blobs`), and
        for the other large blobs when a pose first needs them (:class:`_LazyPoints`)."""
        cfg = self.config
        nd_model = self.marker.n_dots
        bx, by, bw, bh = bbox
        yel = yel_crop[by:by + bh, bx:bx + bw].copy()
        # cut out: the convex hull of the magenta region (holes = dots filled, and dots whose
        # thin magenta margin the opening ate are kept as well)
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        filled = np.zeros_like(comp)
        cv2.fillConvexPoly(filled, cv2.convexHull(np.vstack(contours)), 255)
        cv2.bitwise_and(yel, filled, dst=yel)
        yel = _open(yel, cfg.yellow_open_px)
        n, labels = _labels(yel)
        if n - 1 < nd_model:
            return _RegionOutcome(Reason.DOT_COUNT, n - 1)
        bl = _blobs(yel, labels, n, cfg, cfg.dot_max_area_frac * bw * bh)
        labs = np.flatnonzero(bl.keep)  # label - 1
        k = len(labs)
        if k < nd_model:
            return _RegionOutcome(Reason.DOT_COUNT, k)
        # pixel lists of the kept blobs (compact ids 0..k-1), moments, aspect and roundness
        mo = _moments(bl, labs, n, cfg)
        xs, ys, ids, st, area = mo.xs, mo.ys, mo.ids, mo.st, mo.area
        mx, my, cxx, cyy, cxy, l1, l2 = mo.mx, mo.my, mo.cxx, mo.cyy, mo.cxy, mo.l1, mo.l2
        ok = mo.shape_ok.copy()
        if np.count_nonzero(ok) < nd_model:  # early rejection: the dot count cannot be met
            return _RegionOutcome(Reason.DOT_COUNT, int(np.count_nonzero(ok)))
        # surrounded by plate colour: along every ray out of the blob's moment ellipse a
        # magenta pixel within a short band (a dot cut by an occluder, by the search region's
        # edge or lying on the plate's rim has rays that meet none)
        failed, ring_samples = self._surrounded(crop, mag_raw, mx + st[:, 0] + bx,
                                                my + st[:, 1] + by, l1, l2, cxx - cyy, cxy)
        ok &= failed <= cfg.dot_ring_max_failed_rays
        if np.count_nonzero(ok) < nd_model:
            return _RegionOutcome(Reason.DOT_COUNT, int(np.count_nonzero(ok)))
        # early rejection by the layout: no set of 8 of these blobs (moment centres) looks like
        # the marker -- every later candidate set is such a set and must pass the same test
        # (a tighter tolerance on the sub-pixel centres, :meth:`_layout_ok`) before any pose
        if cfg.layout_screen and not self._tracking:
            c_mom = np.stack([mx + st[:, 0] + bx + origin[0], my + st[:, 1] + by + origin[1]],
                             axis=1)
            if not self._any_layout_like(c_mom[ok], 2.0 * np.sqrt(l1[ok])):
                return _RegionOutcome(Reason.ORDERING_AMBIGUOUS, int(np.count_nonzero(ok)))
        sel = np.arange(k) if self._measure_all else np.flatnonzero(ok)
        contrast, cx, cy, soft, mix, ring_ok, measure = self._measure_blobs(
            crop, mag_raw, yel, (bx, by, bw, bh), xs, ys, ids, st, area, mx, my, sel)
        ok[sel] &= ring_ok
        info = np.stack([l1, l2, failed, soft, mix], axis=1)
        idx = self._typical_dots(np.flatnonzero(ok), area, contrast)
        nd = len(idx)
        if nd < nd_model:
            return _RegionOutcome(Reason.DOT_COUNT, nd)
        # yellow blobs that are not dots: none may lie on the plate once the pose is known.
        # Their sub-pixel centres (those not measured yet) are measured when a pose first
        # reaches that test (most candidate sets in clutter are refused before it)
        big = np.flatnonzero(area >= cfg.dot_min_area_frac_of_median * _median(area[idx]))
        centres = np.stack([cx + bx + origin[0], cy + by + origin[1]], axis=1)  # all k blobs
        is_late = np.zeros(k, bool)
        is_late[big] = True
        is_late[sel] = False
        pending = [np.flatnonzero(is_late)]  # big blobs whose centres are moment centres yet

        def resolved() -> np.ndarray:
            late, pending[0] = pending[0], pending[0][:0]
            if late.size:
                lx, ly = measure(late)
                centres[late] = np.stack([lx + bx + origin[0], ly + by + origin[1]], axis=1)
            return centres

        def others_of(members: np.ndarray) -> _LazyPoints:
            rows = np.setdiff1d(big, members)
            return _LazyPoints(lambda: resolved()[rows])

        if nd == nd_model:
            return _RegionOutcome(Reason.DOT_COUNT, nd, [centres[idx]], [others_of(idx)],
                                  [info[idx]])
        # more dots than the marker has (marker-coloured clutter touching the plate): groups
        # of 8 alike dots (size, colour around them) close enough to be one marker
        subsets = self._colour_groups(centres[idx], 2.0 * np.sqrt(l1[idx]),
                                      _ring_colour(crop, ring_samples, idx))
        sets = [centres[idx[g]] for g in subsets]
        infos = [info[idx[g]] for g in subsets]
        others = [others_of(idx[g]) for g in subsets]
        pool = (centres[idx], info[idx], subsets, others_of(idx))
        return _RegionOutcome(Reason.DOT_COUNT, nd, sets, others, infos, pool)

    def _colour_groups(self, c: np.ndarray, r: np.ndarray, ring_bgr: np.ndarray
                       ) -> list[np.ndarray]:
        """The distinct groups (:func:`_dot_groups`) of dots ``c`` (m, 2) px, major semi-axes
        ``r`` (m,), plate colour around ``ring_bgr`` (m, 3): the strict chromaticity tolerance's
        first (clutter of a close colour), then the lenient one's."""
        subsets: list[np.ndarray] = []
        seen: set[tuple[int, ...]] = set()
        tables = _pair_tables(c, r, ring_bgr)  # shared by both tolerances
        for tol in _CHROMA_TOLS:
            for g in _dot_groups(c, r, ring_bgr, self.marker.n_dots, self.config.max_dot_groups,
                                 tol, tables):
                if tuple(g) not in seen:
                    seen.add(tuple(g))
                    subsets.append(g)
        return subsets

    def _measure_blobs(self, crop: np.ndarray, mag_raw: np.ndarray, yel: np.ndarray,
                       bbox: tuple[int, int, int, int], xs: np.ndarray, ys: np.ndarray,
                       ids: np.ndarray, st: np.ndarray, area: np.ndarray, mx: np.ndarray,
                       my: np.ndarray, sel: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                  np.ndarray, Callable[[np.ndarray],
                                                       tuple[np.ndarray, np.ndarray]]]:
        """Rings and sub-pixel centres of the blobs ``sel`` of a region (:meth:`_region`'s
        k blobs, box-relative pixels ``xs, ys, ids`` (P,), boxes ``st`` (k, 4), ``area, mx,
        my`` (k,); the region's box ``bbox`` in the crop, ``yel`` (bh, bw) its yellow).

        Returns
        -------
        contrast, cx, cy, soft, mix : (k,) (box-relative centres; the blobs not in ``sel``:
            zero, moment centres); ring_ok : (len(sel),); measure : ``f(rows) -> (cx, cy)``
            the box-relative sub-pixel centres of more blobs (the same as if in ``sel``).

        The ring windows (up to ceil(0.3 sqrt(area)) + 2 px beyond a blob's box) see the
        candidate crop around the region's box, not the box alone: a dot near the plate's rim
        has the same surroundings whatever else is magenta nearby (the lean tracked path
        measures it in its own crop: the same pixels). Only the blobs still in the running
        are measured at first: a blob's figures do not depend on which others are
        (:meth:`_ring_subpixel`).
        """
        bx, by, bw, bh = bbox
        k = len(area)
        pad = int(np.ceil(0.3 * np.sqrt(area.max()))) + 2
        px0, py0 = max(0, bx - pad), max(0, by - pad)
        px1 = min(crop.shape[1], bx + bw + pad)
        py1 = min(crop.shape[0], by + bh + pad)
        dx, dy = bx - px0, by - py0
        yel_p = np.zeros((py1 - py0, px1 - px0), np.uint8)
        yel_p[dy:dy + bh, dx:dx + bw] = yel
        sub, sub_mag = crop[py0:py1, px0:px1], mag_raw[py0:py1, px0:px1]
        xs_p, ys_p, st_p = xs + dx, ys + dy, st + np.array([dx, dy, 0, 0])
        clip = (0, 0, px1 - px0, py1 - py0)
        prep = _RingPrep(sub, sub_mag, yel_p, xs_p, ys_p, ids,
                         len(sel) * _WINDOW_COST_PX <= yel_p.size)
        cx, cy = mx + st[:, 0], my + st[:, 1]
        contrast, soft, mix = np.zeros(k), np.zeros(k), np.zeros(k)
        ring_ok, contrast[sel], cx[sel], cy[sel], soft[sel], mix[sel] = self._ring_subpixel(
            sub, sub_mag, prep, xs_p, ys_p, ids, st_p, area, mx, my, clip, sel)
        cx[sel], cy[sel] = cx[sel] - dx, cy[sel] - dy

        def measure(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            _, _, lx, ly, _, _ = self._ring_subpixel(sub, sub_mag, prep, xs_p, ys_p, ids, st_p,
                                                     area, mx, my, clip, rows)
            return lx - dx, ly - dy

        return contrast, cx, cy, soft, mix, ring_ok, measure

    def _typical_dots(self, idx: np.ndarray, area: np.ndarray, contrast: np.ndarray
                      ) -> np.ndarray:
        """The dots ``idx`` (m,) less, when more than the marker's remain, the specks (area
        (k,) below ``dot_min_area_frac_of_median`` x the median) and then the weak ones
        (yellowness ``contrast`` (k,) below ``dot_min_contrast_frac_of_median`` x the
        median)."""
        cfg, n = self.config, self.marker.n_dots
        if len(idx) > n:
            # specks (edge colour mixing, noise) far smaller than the typical dot
            a = area[idx]
            idx = idx[a >= cfg.dot_min_area_frac_of_median * _median(a)]
        if len(idx) > n:
            # background seen through the cut-out's concave parts (olive, khaki, edge mixing):
            # far less yellow against its surroundings than the typical dot
            c = contrast[idx]
            idx = idx[c >= cfg.dot_min_contrast_frac_of_median * _median(c)]
        return idx

    def _ring_subpixel(self, sub: np.ndarray, mag: np.ndarray, prep: _RingPrep,
                       xs: np.ndarray, ys: np.ndarray, ids: np.ndarray, st: np.ndarray,
                       area: np.ndarray, mx: np.ndarray, my: np.ndarray,
                       clip: tuple[int, int, int, int], sel: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                  np.ndarray]:
        """Ring test, yellowness contrast, sub-pixel centre, edge softness and two-colour
        disagreement of the blobs ``sel`` among k.

        Parameters
        ----------
        sub : (h, w, 3) BGR; mag : (h, w) 0/255 magenta mask (unopened).
        prep : the crop-wide or windowed share of the same ``sub`` and all k blobs.
        xs, ys, ids : (P,) pixels of the k blobs and their blob index 0..k-1.
        st : (k, 4) blob bbox (x, y, w, h); area : (k,) pixels; mx, my : (k,) moment centres
            relative to the bbox corner.
        clip : (x0, y0, x1, y1) the ring windows are clipped to (the region's box).
        sel : (m,) the blobs measured (None: all k). A blob's figures depend only on its own
            pixels, its 2-px border (shared border pixels go to the higher index among all
            k, as ``prep`` assigns them) and its window: the same for any ``sel``.

        Returns
        -------
        ring_ok, contrast, cx, cy, soft, mix : (m,) each (centres in ``sub``'s pixels).
        """
        bxs, bys, bids = prep.border(sel, st)
        if sel is not None:
            lut = np.full(len(area), -1, np.int64)
            lut[sel] = np.arange(len(sel))
            pid = lut[ids]
            keep = pid >= 0
            xs, ys, ids = xs[keep], ys[keep], pid[keep]
            st, area, mx, my = st[sel], area[sel], mx[sel], my[sel]
        cfg = self.config
        k = len(area)
        s_free, s_mag, bgr_box = prep.sums(st, area, clip)
        b_mag = mag[bys, bxs] & 1
        nring = s_free - np.bincount(bids, minlength=k)
        mring = s_mag - np.bincount(bids, b_mag, k)
        ring_ok = (nring > 0) & (mring >= cfg.dot_ring_min_magenta * np.maximum(nring, 1))
        # the blobs' pixels, then their borders, in one list: gathered once for both signals
        n_px = len(xs)
        aid = np.concatenate([ids, bids])
        axs, ays = np.concatenate([xs, bxs]), np.concatenate([ys, bys])
        all_v = sub[ays, axs].astype(np.float64)  # (P + Q, 3)
        # yellowness R + G - 2B: linear in the yellow fraction of a pixel mixed with magenta
        all_y = _yness_f(all_v)
        px_y, bd_y = all_y[:n_px], all_y[n_px:]
        s_bg = (_yness(bgr_box) - np.bincount(bids, bd_y, k)) / np.maximum(nring, 1)
        s_fg = np.bincount(ids, px_y, k) / area
        contrast = s_fg - s_bg
        cx = mx + st[:, 0]
        cy = my + st[:, 1]
        mix = np.zeros(k)
        if not cfg.subpixel:
            return ring_ok, contrast, cx, cy, np.zeros(k), mix
        # coverage-weighted centroid: a colour signal normalised between the ring's (magenta)
        # and the blob's (yellow) level = each pixel's yellow coverage (exact under linear
        # colour mixing: anti-aliasing, blur); first moment over blob + 2-px border. Luma by
        # default: a webcam's JPEG/MJPEG keeps luma at full resolution but subsamples and
        # shifts chroma (yellowness centroids: ~0.2 px common shift at q60)
        if cfg.subpixel_signal == "luma":
            all_s = _luma_f(all_v)
            px_s, bd_s = all_s[:n_px], all_s[n_px:]
            bg_s = (_luma(bgr_box) - np.bincount(bids, bd_s, k)) / np.maximum(nring, 1)
            con_s = np.bincount(ids, px_s, k) / area - bg_s
            thr = 8.0
        else:
            all_s, px_s, bd_s, bg_s, con_s, thr = all_y, px_y, bd_y, s_bg, contrast, 20.0
        con_ok = (contrast >= 20.0) & (con_s >= thr)
        den = np.where(con_ok, con_s, np.inf)
        cx, cy, good = _coverage_centroid(aid, axs, ays, all_s, bg_s, den, con_ok, cx, cy)
        if cfg.subpixel_signal == "luma":
            # the same centroid from the yellowness: under the two-colour mixing the coverage
            # assumes (plate and dot) both signals are linear in it and the two centroids
            # agree; a third colour in the window (the background blurred over the plate's
            # rim, a shadow) moves them apart
            wy_ = np.clip((all_y - s_bg[aid])
                          / np.where(con_ok, contrast, np.inf)[aid], 0.0, 1.0)
            my_ = np.bincount(aid, wy_, k)
            gy = good & (my_ > 0)
            my_ = np.where(gy, my_, 1.0)
            mix = np.where(gy, np.hypot(np.bincount(aid, wy_ * axs, k) / my_ - cx,
                                        np.bincount(aid, wy_ * ays, k) / my_ - cy), 0.0)
        # per blob, carried with its centre: second moments, failed surround rays, and the
        # yellow coverage in the 2-px border outside the thresholded blob per px of its
        # perimeter (edge softness [px]: small when sharp, more under blur / compression)
        soft = np.bincount(bids, np.clip((bd_s - bg_s[bids]) / den[bids], 0.0, 1.0), k) \
            / (2.0 * np.sqrt(math.pi * area))
        return ring_ok, contrast, cx, cy, soft, mix

    def _layout_err(self, sets_px: np.ndarray) -> np.ndarray:
        """(G,) layout error of candidate sets (G, 8, 2) distorted px, in units of the
        tolerance (<= 1 passes): :func:`duav.vision.pose.marker_fingerprint`'s distance over
        ``layout_tol_m`` + ``layout_tol_px`` at the set's image scale."""
        G, n = sets_px.shape[:2]
        uv = self.camera.undistort_px(sets_px.reshape(-1, 2)).reshape(G, n, 2)
        m, cfg = self.marker, self.config
        err, scale = pnp.marker_fingerprint(uv, m.dots_m, m.hull_idx, m.inner_idx, self._K)
        return err / (cfg.layout_tol_m + cfg.layout_tol_px / np.maximum(scale, 1e-9))

    def _layout_ok(self, centres_px: np.ndarray) -> bool:
        """The candidate set (8, 2) distorted px has the marker's layout."""
        return bool(self._layout_err(centres_px[None])[0] <= 1.0)

    def _any_layout_like(self, c_px: np.ndarray, r_px: np.ndarray) -> bool:
        """Could some set of the marker's dot count among blobs ``c_px`` (k, 2) (moment
        centres, tolerance 1.5x) with major semi-axes ``r_px`` (k,) have its layout?

        The marker's dots are one cluster of blobs linked to a neighbour closer than
        ``layout_link_radii`` x the larger semi-axis (its farthest nearest neighbour: 6.1 dot
        radii). In each cluster only blobs with at least n - 1 others near enough to be one
        marker (closer than 30 x the larger semi-axis or the cluster's median one; its
        diagonal is 19 dot radii) can be in it (the (n-1)-core of that graph); their sets of
        n are tested. True (cannot tell cheaply) when a cluster has more than
        ``layout_max_subsets`` sets."""
        n = self.marker.n_dots
        d = np.linalg.norm(c_px[:, None] - c_px[None], axis=2)
        rpair = np.maximum(r_px[:, None], r_px[None])
        for comp in _link_clusters(d < self.config.layout_link_radii * rpair):
            if comp.size < n:
                continue
            dc = d[np.ix_(comp, comp)]
            adj = dc < 30.0 * np.maximum(rpair[np.ix_(comp, comp)], _median(r_px[comp]))
            np.fill_diagonal(adj, False)
            keep = np.arange(comp.size)
            while keep.size >= n:
                deg = adj[np.ix_(keep, keep)].sum(axis=1)
                if np.all(deg >= n - 1):
                    break
                keep = keep[deg >= n - 1]
            k = keep.size
            if k < n:
                continue
            if math.comb(k, n) > self.config.layout_max_subsets:
                return True
            sub = comp[keep[np.array(list(itertools.combinations(range(k), n)), np.int64)]]
            if np.any(self._layout_err(c_px[sub]) <= 1.5):
                return True
        return False

    def _surrounded(self, crop: np.ndarray, mag: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                    l1: np.ndarray, l2: np.ndarray, dxx_yy: np.ndarray, cxy: np.ndarray
                    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Does every ray out of each blob meet the plate's colour: ((k,) int rays that do not,
        the samples (px, py, hit), each (radii, rays, k), for :func:`_ring_colour`).

        Parameters
        ----------
        crop : (h, w, 3) BGR search crop.
        mag : (h, w) 0/255 magenta mask of the crop (unopened).
        cx, cy : (k,) blob centres in crop pixels.
        l1, l2 : (k,) eigenvalues of the blob's second moments (px^2), ``l1 >= l2``.
        dxx_yy, cxy : (k,) ``cxx - cyy`` and ``cxy`` (orientation of the major axis).

        Rays start on the moment ellipse (semi-axes ``2 sqrt(l)``, a uniform ellipse's) and
        sample it at ``_RING_SCALES`` x the semi-axes + ``_RING_OFFSETS_PX``; a ray passes
        when one sample is magenta; a sample outside the crop is not magenta.
        """
        cfg = self.config
        k = len(cx)
        if k == 0:
            z = np.zeros((len(_RING_SCALES), cfg.dot_ring_rays, 0), np.int64)
            return np.zeros(0, np.int64), (z, z, z.astype(bool))
        phi = 0.5 * np.arctan2(2.0 * cxy, dxx_yy)
        a, b = 2.0 * np.sqrt(l1), 2.0 * np.sqrt(l2)
        sc, off, cth, sth = _ray_tables(cfg.dot_ring_rays)
        ca, sa = (a * sc + off) * cth, (b * sc + off) * sth
        cph, sph = np.cos(phi), np.sin(phi)
        px = np.rint(cx + ca * cph - sa * sph).astype(np.int64)  # (radii, rays, k)
        py = np.rint(cy + ca * sph + sa * cph).astype(np.int64)
        h, w = mag.shape
        inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        hit = inside & (mag[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)] > 0)
        failed = (~hit.any(axis=0)).sum(axis=0)  # (k,)
        return failed, (px, py, hit)

    # ------------------------------------------------------------------ pose
    def _pose(self, centres_px: np.ndarray, roi: tuple[int, int, int, int] | None,
              others_px: np.ndarray | _LazyPoints | None = None,
              info: np.ndarray | None = None
              ) -> MarkerResult:
        cfg, m, K = self.config, self.marker, self._K
        uv = self.camera.undistort_px(centres_px)
        tracked = self._tracked_order(centres_px) if roi is not None else None
        if tracked is not None and self._last_T is not None:
            return self._finish(self._predicted_T(), m.dots_m, uv[tracked],
                                centres_px[tracked], roi, len(uv), others_px,
                                None if info is None else info[tracked], seeded=True)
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
        return self._finish(T0, m.dots_m, uv_o, pts, roi, len(uv), others_px,
                            None if info is None else info[ordr.order])

    def _on_plate(self, c_T_m: np.ndarray, pts_px: np.ndarray) -> bool:
        """True if any of ``pts_px`` (M, 2) distorted px lies on the plate seen at ``c_T_m``
        (more than 1 px inside a projected half)."""
        if len(pts_px) == 0:
            return False
        polys = self.marker.half_polygons_m
        p_c = polys.reshape(-1, 3) @ c_T_m[:3, :3].T + c_T_m[:3, 3]
        if np.any(p_c[:, 2] <= 1e-3):
            return False
        uv = self.camera.project(p_c).reshape(polys.shape[0], -1, 2).astype(np.float32)
        for q in uv:
            for x, y in pts_px:
                if cv2.pointPolygonTest(q, (float(x), float(y)), True) > 1.0:
                    return True
        return False

    def _finish(self, T0: np.ndarray, p_m: np.ndarray, uv_o: np.ndarray, pts: np.ndarray,
                roi: tuple[int, int, int, int] | None, n: int,
                others_px: np.ndarray | _LazyPoints | None = None,
                info: np.ndarray | None = None,
                seeded: bool = False) -> MarkerResult:
        """Refine, attach the covariance, gate. ``info`` (N, 3) per dot in model order: blob
        second moments l1 >= l2 [px^2] and failed surround rays (None: tag corners, a fixed
        ``pixel_sigma_px`` model). ``seeded``: ``T0`` is the previous frame's pose (tracking),
        not an initial estimate from this frame."""
        cfg, K = self.config, self._K
        sig_dot = None if info is None else self._dot_noise(info)
        w = None if sig_dot is None else 1.0 / sig_dot
        off0 = None
        if seeded and info is not None and cfg.perspective_centroid:
            # tracking: T0 is the previous frame's pose, close to this one -- its disc-centroid
            # offsets first, so one fit usually suffices (refitted below if they moved)
            off0 = self._disc_centroid_offset(T0)
        fit = pnp.refine_lm(T0, p_m, uv_o if off0 is None else uv_o - off0, K, cfg.lm_max_iter,
                            weights=w)
        if off0 is not None:
            if np.all(np.isfinite(fit.c_T_m)) and fit.c_T_m[2, 3] > 0 \
                    and _moved(T0, fit.c_T_m):
                off = self._disc_centroid_offset(fit.c_T_m)
                if off is not None and float(np.abs(off - off0).max()) > 0.005:
                    fit = pnp.refine_lm(fit.c_T_m, p_m, uv_o - off, K,
                                        min(cfg.lm_max_iter, 4), weights=w)
        elif info is not None and cfg.perspective_centroid and np.all(np.isfinite(fit.c_T_m)) \
                and fit.c_T_m[2, 3] > 0:
            # a dot's image centroid is its projected disc's, not its projected centre: fit
            # the measured centres less that offset at the pose found
            off = self._disc_centroid_offset(fit.c_T_m)
            if off is not None:
                # a sub-pixel correction from the optimum: a few steps suffice
                fit = pnp.refine_lm(fit.c_T_m, p_m, uv_o - off, K, min(cfg.lm_max_iter, 4),
                                    weights=w)
        T = fit.c_T_m
        if not np.all(np.isfinite(T)) or T[2, 3] <= 0:
            return _fail(Reason.PNP_FAILED, roi, n, pts)
        # the printed face must look at the camera
        if float(T[:3, 2] @ T[:3, 3]) >= 0:
            return _fail(Reason.PNP_FAILED, roi, n, pts)
        rms = fit.rms_px
        dist = float(np.linalg.norm(T[:3, 3]))
        dof = fit.residual.size - 6
        if sig_dot is None or info is None:
            sigma = cfg.pixel_sigma_px
            if cfg.sigma_from_residual and dof > 0:
                sigma = max(sigma, math.sqrt(float(fit.residual @ fit.residual) / dof))
            cov = pnp.covariance(fit.J, sigma)
            ex = {"iterations": fit.iterations, "sigma_px": sigma}
        else:
            cov, ex = self._dot_covariance(T, p_m, fit, sig_dot, info)
            ex["iterations"] = fit.iterations
            ex["dot_info"] = info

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
        if others_px is not None and self._on_plate(T, _points(others_px)):
            return bad(Reason.PLATE_MISMATCH)
        return MarkerResult(True, Reason.OK.value, T, cov, pts, rms, n, roi, ex)

    def _disc_centroid_offset(self, c_T_m: np.ndarray) -> np.ndarray | None:
        """(N, 2) area centroid of each dot's projected disc minus the projection of its centre
        (ideal px) at ``c_T_m``; None if a dot is behind the camera."""
        N, M = self._dot_outline_m.shape[:2]
        # the outlines and the centres in one transform: (N * M + N, 3)
        p_c = self._outline_and_centres_m @ c_T_m[:3, :3].T + c_T_m[:3, 3]
        z = p_c[:, 2:3]
        if z.min() <= 1e-3:
            return None
        uv = (p_c @ self._K[:2].T) / z  # (N * M + N, 2) ideal px
        xy = uv[:N * M].reshape(N, M, 2) - uv[N * M:, None, :]  # relative to the centre
        xy1 = xy[:, self._next_outline]
        cr = xy[..., 0] * xy1[..., 1] - xy1[..., 0] * xy[..., 1]  # (N, M)
        A = cr.sum(axis=1)
        if np.abs(A).min() < 1e-9:
            return None
        return ((xy + xy1) * cr[..., None]).sum(axis=1) / (3.0 * A[:, None])

    def _dot_noise(self, info: np.ndarray) -> np.ndarray:
        """(N,) the a-priori 1-sigma image noise per coordinate of each dot centre [px], from
        its blob (``info`` (N, 4), :data:`DOT_INFO`, model order).

        ``hypot(max(dot_sigma_floor_px, sigma_dot_k / sqrt(b)), sigma_streak_k x (soft -
        soft_sharp_px)+^3)``, b the minor semi-axis [px], soft the dot's edge softness [px];
        a dot whose surround test failed on some rays (grazed, blurred over the rim) at least
        ``dot_suspect_sigma_frac`` x its major semi-axis. The floor is the error of sharp
        dots (edge aliasing, 0.05 px on renders at every size); the streak term a motion-
        blurred dot's (its ends fade into the plate: measured at 16 px blur 0.35 px along the
        streak and 0.1 across for the smallest dots, soft 1.3-2.0 there against 0.2-0.3
        sharp and 0.6-1.0 at 4 px blur or after Bayer + JPEG, where it adds nothing). Isotropic:
        the blob's own moment axis is too unsure to carry the streak's direction (its ends are
        below the threshold).

        In quadrature, the two-colour term ``sigma_mix_k x (mix - mix_free_px)+``, mix the
        distance between the dot's luma and yellowness coverage centroids (:data:`DOT_INFO`).
        Both signals are linear in the yellow coverage while only the plate's and the dot's
        colours mix in the window, so the two centroids agree (< 0.06 px on clean, sharp,
        blurred 4 px or dim renders); a third colour moves them apart -- at 16 px blur the
        background blurred over the plate's rim into a corner dot's window (the vision bench's
        two wrong poses there: the luma centroids 0.7-1.0 px off along the streak, the
        disagreement 0.4-1.1 px). JPEG's subsampled chroma alone moves the yellowness centroid
        by up to 0.41 px (``mix_free_px``), which is not the luma centroid's error.
        """
        cfg = self.config
        a = 2.0 * np.sqrt(np.maximum(info[:, 0], 0.0))
        b = 2.0 * np.sqrt(np.maximum(info[:, 1], 0.25))
        s = np.maximum(cfg.dot_sigma_floor_px, cfg.sigma_dot_k / np.sqrt(b))
        s = np.hypot(s, cfg.sigma_streak_k * np.maximum(0.0, info[:, 3] - cfg.soft_sharp_px) ** 3)
        if info.shape[1] > 4:
            s = np.hypot(s, cfg.sigma_mix_k * np.maximum(0.0, info[:, 4] - cfg.mix_free_px))
        return np.where(info[:, 2] > 0, np.maximum(s, cfg.dot_suspect_sigma_frac * a), s)

    def _dot_covariance(self, T: np.ndarray, p_m: np.ndarray, fit: pnp.PoseFit,
                        sig_dot: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, dict]:
        """The pose covariance of the image-noise model of the dots.

        * per dot: :meth:`_dot_noise` (the sharp dots' floor, a motion blur's streak term);
        * shared by all dots, a shift: ``max(sigma_common_px, sigma_common_k / sqrt(b_med)) +
          sigma_common_per_soft_px * (soft - soft_sharp_px)+^2`` (b_med the median minor
          semi-axis, soft the median sharp dot's edge softness);
        * shared by all dots, a radial displacement (scale, read as range):
          ``sigma_scale_k / sqrt(b_med)`` at the dots' RMS radius, in quadrature with
          ``sigma_scale_mix_k`` x the RMS over the dots of the two-colour term's excess (a third
          colour in the windows is mostly the background over the rim: it lies outward of
          every rim-side dot and moves them outward together, a scale the residuals cannot
          show);
        * all of it scaled by the noise measured on this frame (``sigma_from_residual``): the
          a-priori model counts as ``residual_prior_dof`` degrees of freedom beside the fit's
          own ``2N - 6`` weighted residuals, ``scale^2 = (prior_dof + sum (r / sigma)^2) /
          (prior_dof + 2N - 6)`` (at least ``residual_scale_min^2``, at least 1 with a
          down-weighted dot among them): JPEG ringing or a noisy
          frame raise it, a frame cleaner than the model (slight blur smooths the edges'
          aliasing) lowers it, and one frame's few residuals cannot swing it alone.

        A common shift or scale moves the pose, not the residuals: the residual alone cannot
        reveal it. Constants fitted by maximum likelihood of the pose errors (NEES against
        render truth) on the even frames of every (f) condition of the vision bench (120
        frames each), checked on the odd ones: 83-95 % of the NEES inside the 95 % band of
        chi-square(6) per condition there, medians 3.0-5.8; ``sigma_streak_k`` then raised
        from the fitted 0.116 to 0.14 (same NEES band fractions), at which a 16 px blur pose
        14 mm off with three corner dots grazing the plate's rim is refused by the
        covariance gate instead of reported.
        """
        cfg = self.config
        n = len(info)
        dof = fit.residual.size - 6
        scale = 1.0
        if cfg.sigma_from_residual and dof > 0:
            chi2 = float(np.sum((fit.residual.reshape(n, 2) / sig_dot[:, None]) ** 2))
            nu0 = cfg.residual_prior_dof
            # a down-weighted dot's a-priori sigma is a bound, not an estimate: its small
            # whitened residual says nothing about the others' noise (no scale below 1 then)
            lo = 1.0 if np.any(info[:, 2] > 0) else cfg.residual_scale_min
            scale = max(lo, math.sqrt((nu0 + chi2) / (nu0 + dof)))
        sharp = info[:, 2] == 0
        soft = _median(info[sharp if sharp.any() else slice(None), 3])
        b_med = _median(2.0 * np.sqrt(np.maximum(info[:, 1], 0.25)))
        sig_c = max(cfg.sigma_common_px, cfg.sigma_common_k / math.sqrt(b_med)) \
            + cfg.sigma_common_per_soft_px * max(0.0, soft - cfg.soft_sharp_px) ** 2
        sig_s = cfg.sigma_scale_k / math.sqrt(b_med)
        if info.shape[1] > 4 and cfg.sigma_scale_mix_k > 0:
            # a third colour in the dots' windows is mostly the background blurred over the
            # plate's rim: it lies outward of every rim-side dot and moves their centroids
            # outward together -- a common scale error (range), invisible in the residuals
            mx_ex = np.maximum(0.0, info[:, 4] - cfg.mix_free_px)
            sig_s = math.hypot(sig_s, cfg.sigma_scale_mix_k * math.sqrt(float(np.mean(mx_ex ** 2))))
        uv = pnp.project_ideal(T, p_m, self._K)
        cov = pnp.covariance_image_noise(fit.J, sig_dot, sig_c, uv, sig_s)
        cov = cov * scale * scale
        return cov, {"sigma_px": _median(sig_dot) * scale, "sigma_common_px": sig_c * scale,
                     "sigma_scale_px": sig_s * scale, "residual_scale": scale,
                     "soft": soft, "down_weighted": int(np.count_nonzero(~sharp))}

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
