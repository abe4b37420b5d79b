"""Camera simulator renderer: what the arm camera sees of the marker, fast enough for 30 fps.

One frame = background scene (seeded, precomputed) + the marker drawn from
:class:`duav.vision.marker.MarkerModel` (the two plate halves as projected polygons, the dots
as projected circles, every outline sampled and pushed through the lens distortion, so the
marker in the image is exactly the model seen through :class:`~duav.vision.camera.CameraModel`)
+ optional AprilTag / checkerboard (exact per-pixel ray casting through the distortion)
+ occluders + lighting/white balance (one LUT pass) + sensor noise (seeded noise bank)
+ optionally what a webcam's own pipeline does (:class:`Webcam`): auto-exposure and
white-balance drift, a Bayer mosaic and its demosaic, MJPEG/JPEG compression -- and clutter
in the marker's colours beside and behind the plate (``plate_clutter``).

Motion blur: the marker is drawn at ``N`` poses interpolated on SE(3) between the pose at
exposure start and at exposure end (``N`` from the largest image displacement, about one
sub-frame per ``blur_px_per_substep`` px) and the sub-frames are averaged inside the marker's
bounding box. The background is not blurred (its motion is not known to the renderer).

Everything random is drawn from ``numpy.random.Generator(PCG64(seed))``: a renderer built with
the same config and fed the same calls produces byte-identical frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.geometry import interpolate, inv
from duav.vision.camera import CameraModel
from duav.vision.marker import MarkerModel

_SHIFT = 4  # fillPoly sub-pixel bits
_SCALE = float(1 << _SHIFT)


class Lighting(BaseModel):
    """Illumination and camera colour response for one frame."""

    model_config = ConfigDict(extra="forbid")

    gain: float = Field(1.0, ge=0.05, le=4.0, description="overall exposure gain")
    white_balance_bgr: tuple[float, float, float] = Field(
        (1.0, 1.0, 1.0), description="per-channel gains (warm light: b < 1, r > 1)")
    light_dir_c: tuple[float, float, float] = Field(
        (0.3, -0.5, -1.0), description="direction TOWARD the light, camera frame")
    ambient: float = Field(0.55, ge=0.0, le=1.0)
    diffuse: float = Field(0.45, ge=0.0, le=1.0)


class Webcam(BaseModel):
    """The camera's own image pipeline, applied after lighting and sensor noise.

    Order as in a UVC webcam: exposure and white balance (auto, drifting) -> Bayer mosaic (the
    sensor samples one colour per pixel; the noise is already in) -> demosaic -> JPEG (MJPEG
    transport).  All off by default.
    """

    model_config = ConfigDict(extra="forbid")

    bayer: bool = Field(False, description="RGGB mosaic, then the camera's demosaic")
    demosaic: Literal["bilinear", "edge_aware", "vng"] = "bilinear"
    jpeg_quality: int = Field(0, ge=0, le=100, description="JPEG round trip; 0 = off")
    auto_exposure: bool = Field(False, description="per-frame gain toward ae_target_dn")
    ae_target_dn: float = Field(110.0, gt=10.0, lt=245.0, description="mean grey aimed at")
    ae_rate: float = Field(0.25, gt=0.0, le=1.0, description="fraction of the log error "
                           "corrected per frame")
    ae_limits: tuple[float, float] = Field((0.25, 4.0), description="gain range of the AE")
    wb_drift: float = Field(0.0, ge=0.0, le=0.5, description="relative amplitude of the "
                            "slow per-channel white-balance drift")
    wb_drift_period_frames: int = Field(300, ge=2)


class RenderConfig(BaseModel):
    """Renderer settings (camera_sim node params)."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0)
    scene: Literal["plain", "office", "distractors"] = "office"
    n_distractors: int = Field(40, ge=0, le=1000)
    noise_sigma_dn: float = Field(2.0, ge=0.0, le=50.0, description="sensor noise, 8-bit DN")
    lighting: Lighting = Field(default_factory=Lighting)
    blur_px_per_substep: float = Field(1.0, gt=0.05, le=20.0)
    blur_max_substeps: int = Field(24, ge=1, le=128)
    antialias: bool = True
    distort: bool = True
    dot_outline_points: int = Field(32, ge=8, le=256)
    edge_points: int = Field(6, ge=2, le=64, description="samples per plate edge")
    plate_back_bgr: tuple[int, int, int] = (120, 120, 120)
    plate_clutter: int = Field(0, ge=0, le=200, description="marker-coloured shapes (yellow "
                               "and olive dots, magenta patches) drawn beside and behind the "
                               "plate in every frame, re-drawn at random each frame")
    webcam: Webcam = Field(default_factory=Webcam)


@dataclass(frozen=True)
class ImageRect:
    """Occluder: a filled rectangle in the image, pixel corners (x0, y0)-(x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    bgr: tuple[int, int, int] = (60, 60, 60)


@dataclass(frozen=True)
class PlanarRect:
    """Occluder: a rectangle of ``width_m`` x ``height_m`` centred at ``c_T_o`` (its x-y plane)."""

    c_T_o: np.ndarray
    width_m: float
    height_m: float
    bgr: tuple[int, int, int] = (60, 60, 60)


@dataclass(frozen=True)
class TexturedPlane:
    """A planar texture (e.g. an AprilTag or a checkerboard) at ``c_T_p``.

    ``texture`` (h, w) or (h, w, 3) uint8 covers ``[-width_m/2, width_m/2] x
    [-height_m/2, height_m/2]`` of the plane's x-y, texture row 0 at +y (top).
    """

    c_T_p: np.ndarray
    texture: np.ndarray
    width_m: float
    height_m: float


def c_T_m_from_chain(g_T_h: np.ndarray, h_T_c: np.ndarray, g_T_m: np.ndarray) -> np.ndarray:
    """``c_T_m = (g_T_h h_T_c)^-1 g_T_m`` (4, 4)."""
    return inv(g_T_h @ h_T_c) @ g_T_m


def apriltag_texture(tag_id: int = 0, px_per_cell: int = 16,
                     family: int = cv2.aruco.DICT_APRILTAG_36h11) -> tuple[np.ndarray, float]:
    """Tag image with a one-cell white quiet zone; returns (texture, black_side/texture_side)."""
    d = cv2.aruco.getPredefinedDictionary(family)
    cells = d.markerSize + 2  # data + black border
    tag = cv2.aruco.generateImageMarker(d, tag_id, cells * px_per_cell)
    tex = cv2.copyMakeBorder(tag, px_per_cell, px_per_cell, px_per_cell, px_per_cell,
                             cv2.BORDER_CONSTANT, value=255)
    return tex, cells / (cells + 2)


def tag_plane(c_T_t: np.ndarray, tag_size_m: float, tag_id: int = 0) -> TexturedPlane:
    """An AprilTag tag36h11 whose black square has side ``tag_size_m``, centred at ``c_T_t``."""
    tex, frac = apriltag_texture(tag_id)
    side = tag_size_m / frac
    return TexturedPlane(np.asarray(c_T_t, float), tex, side, side)


def checkerboard_texture(cols: int, rows: int, px_per_square: int = 32) -> np.ndarray:
    """Checkerboard with ``cols x rows`` squares (inner corners (cols-1) x (rows-1)), white rim."""
    yy, xx = np.mgrid[0:rows, 0:cols]
    board = (((xx + yy) % 2) * 255).astype(np.uint8)
    board = np.kron(board, np.ones((px_per_square, px_per_square), np.uint8))
    return cv2.copyMakeBorder(board, px_per_square, px_per_square, px_per_square, px_per_square,
                              cv2.BORDER_CONSTANT, value=255)


class Renderer:
    """Renders 8-bit BGR frames of the marker seen by ``camera``.

    Parameters
    ----------
    config : RenderConfig
    camera : CameraModel
    marker : MarkerModel (the same one the detector uses)
    """

    def __init__(self, config: RenderConfig, camera: CameraModel, marker: MarkerModel) -> None:
        self.config = config
        self.camera = camera
        self.marker = marker
        self.rng = np.random.default_rng(config.seed)
        self.W, self.H = camera.width, camera.height
        self._frame = np.empty((self.H, self.W, 3), np.uint8)
        self.background = make_background(config.scene, self.W, self.H, config.seed,
                                          config.n_distractors)
        self._noise_sigma = -1.0
        self._noise_pos: np.ndarray | None = None
        self._noise_neg: np.ndarray | None = None
        self._nmap: np.ndarray | None = None
        self._lut_key: tuple[float, ...] | None = None
        self._lut: np.ndarray | None = None
        m = marker
        e = np.linspace(0.0, 1.0, config.edge_points, endpoint=False)
        outlines = []
        for poly in m.half_polygons_m:
            pts = [poly[k] + (poly[(k + 1) % 4] - poly[k]) * t for k in range(4) for t in e]
            outlines.append(np.array(pts))
        self._half_outline_m = np.array(outlines)  # (2, 4*edge_points, 3)
        self._dot_outline_m = m.dot_outline_m(config.dot_outline_points)  # (N, n, 3)
        self._dot_half = (m.plate_sv_m[:, 0] < 0).astype(int)  # 0: +x half, 1: -x half
        self.last_substeps = 1
        self.last_roi: tuple[int, int, int, int] | None = None
        self.frame_index = 0
        self.ae_gain = 1.0
        phases = np.random.default_rng(config.seed + 17).uniform(0, 2 * math.pi, 3)
        self._wb_phase = tuple(float(x) for x in phases)

    # ------------------------------------------------------------------ public API
    def set_background(self, image_bgr: np.ndarray) -> None:
        """Replace the background scene by ``image_bgr`` (H, W, 3) uint8."""
        img = np.asarray(image_bgr)
        if img.shape != (self.H, self.W, 3) or img.dtype != np.uint8:
            raise ValueError(f"background must be ({self.H}, {self.W}, 3) uint8, got "
                             f"{img.shape} {img.dtype}")
        self.background = img.copy()

    def render(self, c_T_m_start: np.ndarray | None, c_T_m_end: np.ndarray | None = None, *,
               occluders: Sequence[ImageRect | PlanarRect] = (),
               planes: Sequence[TexturedPlane] = (),
               lighting: Lighting | None = None,
               noise: bool = True) -> np.ndarray:
        """One frame (H, W, 3) uint8 BGR (a buffer reused by the next call: copy to keep).

        Parameters
        ----------
        c_T_m_start, c_T_m_end : (4, 4) marker pose in the camera at exposure start / end
            (``end=None``: no motion blur; ``start=None``: no marker in the frame).
        occluders : drawn over the marker (sharp).
        planes : textured planes (AprilTag, checkerboard) drawn before the marker.
        lighting : overrides ``config.lighting`` for this frame.
        noise : add the sensor noise.
        """
        light = self._webcam_light(lighting or self.config.lighting)
        frame = self._frame
        np.copyto(frame, self.background)
        for pl in planes:
            self._draw_plane(frame, pl, light)
        if c_T_m_start is not None:
            T0 = np.asarray(c_T_m_start, float)
            if self.config.plate_clutter:
                self._draw_plate_clutter(frame, T0)
            self._draw_marker(frame, T0,
                              None if c_T_m_end is None else np.asarray(c_T_m_end, float), light)
        for occ in occluders:
            self._draw_occluder(frame, occ)
        self._apply_lighting(frame, light)
        if noise and self.config.noise_sigma_dn > 0:
            self._add_noise(frame)
        self._webcam_pipeline(frame)
        self.frame_index += 1
        return frame

    def render_velocity(self, c_T_m: np.ndarray, xi_m: np.ndarray, exposure_s: float,
                        **kw: object) -> np.ndarray:
        """Like :meth:`render` with the marker moving by the body twist ``xi_m`` (6,) =
        (omega, v) [rad/s, m/s] (marker frame, relative to the camera) during ``exposure_s``."""
        from duav.geometry import exp_se3

        c_T_m = np.asarray(c_T_m, float)
        return self.render(c_T_m, c_T_m @ exp_se3(np.asarray(xi_m, float) * exposure_s),
                           **kw)  # type: ignore[arg-type]

    def project_dots(self, c_T_m: np.ndarray) -> np.ndarray:
        """Distorted pixel positions (N, 2) of the dot centres: the truth for the detector."""
        p_c = self.marker.dots_m @ c_T_m[:3, :3].T + c_T_m[:3, 3]
        return self.camera.project(p_c, distort=self.config.distort)

    # ------------------------------------------------------------------ webcam
    def _webcam_light(self, light: Lighting) -> Lighting:
        """``light`` with the auto-exposure gain and the drifting white balance applied."""
        w = self.config.webcam
        if not w.auto_exposure and w.wb_drift == 0.0:
            return light
        wb = light.white_balance_bgr
        if w.wb_drift > 0.0:
            ph = 2 * math.pi * self.frame_index / w.wb_drift_period_frames
            wb = tuple(c * (1.0 + w.wb_drift * math.sin(ph + p0))
                       for c, p0 in zip(wb, self._wb_phase, strict=True))
        gain = light.gain * (self.ae_gain if w.auto_exposure else 1.0)
        # quantised so the lighting LUT is rebuilt only when the gains really change
        return light.model_copy(update={"gain": round(min(max(gain, 0.05), 4.0), 3),
                                        "white_balance_bgr": tuple(round(c, 3) for c in wb)})

    def _webcam_pipeline(self, frame: np.ndarray) -> None:
        """Auto-exposure update, Bayer mosaic + demosaic, JPEG round trip, in place."""
        w = self.config.webcam
        if w.auto_exposure:
            mean = float(np.mean(cv2.mean(frame)[:3]))
            err = math.log(w.ae_target_dn / max(mean, 1.0))
            lo, hi = w.ae_limits
            self.ae_gain = min(max(self.ae_gain * math.exp(w.ae_rate * err), lo), hi)
        if w.bayer:
            mosaic = bayer_mosaic_rggb(frame)
            code = {"bilinear": cv2.COLOR_BayerBG2BGR, "edge_aware": cv2.COLOR_BayerBG2BGR_EA,
                    "vng": cv2.COLOR_BayerBG2BGR_VNG}[w.demosaic]
            cv2.cvtColor(mosaic, code, dst=frame)
        if w.jpeg_quality > 0:
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, w.jpeg_quality])
            if not ok:
                raise RuntimeError("cv2.imencode(.jpg) failed")
            np.copyto(frame, cv2.imdecode(buf, cv2.IMREAD_COLOR))

    def _draw_plate_clutter(self, frame: np.ndarray, c_T_m: np.ndarray) -> None:
        """Marker-coloured shapes beside and behind the plate (drawn before the marker)."""
        if c_T_m[2, 3] <= 0.01:
            return
        uv = self._project(self.marker.half_polygons_m.reshape(-1, 3), c_T_m)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        size = float(max(hi - lo))
        if not np.all(np.isfinite(uv)) or size < 4:
            return
        rng = self.rng
        dot_r = max(2.0, 0.06 * size)
        for _ in range(self.config.plate_clutter):
            # a point in a band around the plate's box: beside it, or under it (behind)
            side = int(rng.integers(0, 4))
            u = rng.uniform(-0.3, 1.3)
            d = rng.uniform(-0.25, 0.35)
            x, y = (lo[0] + u * (hi[0] - lo[0]), lo[1] - d * size if side == 0 else
                    hi[1] + d * size) if side < 2 else \
                (lo[0] - d * size if side == 2 else hi[0] + d * size, lo[1] + u * (hi[1] - lo[1]))
            kind = int(rng.integers(0, 4))
            c = (int(round(x)), int(round(y)))
            if kind == 0:  # a yellow dot like the marker's
                col = _rand_hsv_bgr(rng, rng.uniform(22, 32), rng.uniform(160, 255),
                                    rng.uniform(170, 255))
                cv2.circle(frame, c, int(round(dot_r * rng.uniform(0.6, 1.5))), col, -1,
                           cv2.LINE_AA)
            elif kind == 1:  # olive / ochre thing
                col = _rand_hsv_bgr(rng, rng.uniform(15, 40), rng.uniform(80, 220),
                                    rng.uniform(60, 200))
                cv2.circle(frame, c, int(round(dot_r * rng.uniform(0.8, 2.5))), col, -1,
                           cv2.LINE_AA)
            elif kind == 2:  # a magenta patch, perhaps with a yellow dot on it
                col = _rand_hsv_bgr(rng, rng.uniform(145, 170), rng.uniform(120, 240),
                                    rng.uniform(120, 240))
                a, b = (int(round(size * rng.uniform(0.08, 0.35))) for _ in range(2))
                cv2.ellipse(frame, c, (a, b), float(rng.uniform(0, 180)), 0, 360, col, -1,
                            cv2.LINE_AA)
                if rng.random() < 0.5:
                    cv2.circle(frame, c, int(round(dot_r)), (30, 220, 240), -1, cv2.LINE_AA)
            else:  # a yellow stripe
                q = (int(round(x + rng.uniform(-0.4, 0.4) * size)),
                     int(round(y + rng.uniform(-0.4, 0.4) * size)))
                cv2.line(frame, c, q, (40, 200, 230), int(round(dot_r)), cv2.LINE_AA)

    # ------------------------------------------------------------------ marker
    def _project(self, p_m: np.ndarray, c_T_m: np.ndarray) -> np.ndarray:
        p_c = p_m @ c_T_m[:3, :3].T + c_T_m[:3, 3]
        p_c[:, 2] = np.maximum(p_c[:, 2], 1e-4)
        return self.camera.project(p_c, distort=self.config.distort)

    def _marker_geometry(self, c_T_m: np.ndarray, light: Lighting) -> list[tuple[np.ndarray,
                                                                                tuple]]:
        """Polygons (pixel, int32 shifted) and colours in painting order for one pose."""
        m = self.marker
        n_half = self._half_outline_m.shape[1]
        n_dot = self._dot_outline_m.shape[1]
        pts_m = np.concatenate([self._half_outline_m.reshape(-1, 3),
                                self._dot_outline_m.reshape(-1, 3)])
        uv = self._project(pts_m, c_T_m)
        halves = uv[:2 * n_half].reshape(2, n_half, 2)
        dots = uv[2 * n_half:].reshape(m.n_dots, n_dot, 2)
        R, t = c_T_m[:3, :3], c_T_m[:3, 3]
        n_c = m.half_normals_m @ R.T
        centre_c = m.half_polygons_m.mean(axis=1) @ R.T + t
        facing = np.einsum("ij,ij->i", n_c, centre_c) < 0.0
        ldir = np.asarray(light.light_dir_c, float)
        ldir = ldir / max(np.linalg.norm(ldir), 1e-9)
        shade = light.ambient + light.diffuse * np.maximum(0.0, n_c @ ldir)
        out: list[tuple[np.ndarray, tuple]] = []
        for h in (0, 1):
            if not facing[h]:
                out.append((halves[h], tuple(float(c) * 0.6 for c in self.config.plate_back_bgr)))
        if facing[0] and facing[1]:
            # the union first, so that the shared fold edge has no anti-aliasing seam
            e3 = 3 * self.config.edge_points
            union = np.concatenate([halves[0][:e3], halves[1][:e3]])
            out.append((union, tuple(float(c) * 0.5 * (shade[0] + shade[1])
                                     for c in m.plate_bgr)))
        for h in (0, 1):
            if facing[h]:
                col = tuple(float(c) * shade[h] for c in m.plate_bgr)
                out.append((halves[h], col))
                dcol = tuple(float(c) * shade[h] for c in m.dot_bgr)
                for k in np.flatnonzero(self._dot_half == h):
                    out.append((dots[k], dcol))
        return out

    def _draw_marker(self, frame: np.ndarray, T0: np.ndarray, T1: np.ndarray | None,
                     light: Lighting) -> None:
        cfg = self.config
        if T0[2, 3] <= 0.01:
            return
        n = 1
        if T1 is not None:
            d = np.linalg.norm(self.project_dots(T1) - self.project_dots(T0), axis=1).max()
            n = int(min(cfg.blur_max_substeps, max(1, math.ceil(d / cfg.blur_px_per_substep))))
        poses = [T0] if T1 is None else [interpolate(T0, T1, (k + 0.5) / n) for k in range(n)]
        geoms = [self._marker_geometry(T, light) for T in poses]
        allpts = np.concatenate([g[0] for geom in geoms for g in geom])
        x0 = int(max(0, math.floor(allpts[:, 0].min()) - 2))
        y0 = int(max(0, math.floor(allpts[:, 1].min()) - 2))
        x1 = int(min(self.W, math.ceil(allpts[:, 0].max()) + 3))
        y1 = int(min(self.H, math.ceil(allpts[:, 1].max()) + 3))
        self.last_substeps = n
        if x1 <= x0 or y1 <= y0:
            self.last_roi = None
            return
        self.last_roi = (x0, y0, x1 - x0, y1 - y0)
        roi = frame[y0:y1, x0:x1]
        line = cv2.LINE_AA if cfg.antialias else cv2.LINE_8
        off = np.array([x0, y0], float)
        if n == 1:
            for poly, col in geoms[0]:
                p = np.round((poly - off) * _SCALE).astype(np.int32)
                cv2.fillPoly(roi, [p], col, line, _SHIFT)
            return
        base = roi.copy()
        acc = np.zeros(roi.shape, np.uint16)
        layer = np.empty_like(base)
        for geom in geoms:
            np.copyto(layer, base)
            for poly, col in geom:
                p = np.round((poly - off) * _SCALE).astype(np.int32)
                cv2.fillPoly(layer, [p], col, line, _SHIFT)
            cv2.add(acc, layer, dst=acc, dtype=cv2.CV_16U)
        cv2.convertScaleAbs(acc, dst=roi, alpha=1.0 / n)

    # ------------------------------------------------------------------ planes / occluders
    def normalized_map(self) -> np.ndarray:
        """(H, W, 2) float32 undistorted normalised coordinates of every pixel centre (cached)."""
        if self._nmap is None:
            yy, xx = np.mgrid[0:self.H, 0:self.W].astype(np.float64)
            uv = np.stack([xx.ravel(), yy.ravel()], axis=1)
            if self.config.distort and self.camera.has_distortion:
                nrm = self.camera.normalized(uv)
            else:
                K = self.camera.K
                nrm = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]],
                               axis=1)
            self._nmap = nrm.reshape(self.H, self.W, 2).astype(np.float32)
        return self._nmap

    def _draw_plane(self, frame: np.ndarray, pl: TexturedPlane, light: Lighting) -> None:
        T = np.asarray(pl.c_T_p, float)
        hw, hh = pl.width_m / 2, pl.height_m / 2
        corners = np.array([[-hw, hh, 0], [hw, hh, 0], [hw, -hh, 0], [-hw, -hh, 0]], float)
        e = np.linspace(0, 1, 8, endpoint=False)
        outline = np.array([corners[k] + (corners[(k + 1) % 4] - corners[k]) * t
                            for k in range(4) for t in e])
        uv = self._project(outline, T)
        x0 = int(max(0, math.floor(uv[:, 0].min()) - 1))
        y0 = int(max(0, math.floor(uv[:, 1].min()) - 1))
        x1 = int(min(self.W, math.ceil(uv[:, 0].max()) + 2))
        y1 = int(min(self.H, math.ceil(uv[:, 1].max()) + 2))
        if x1 <= x0 or y1 <= y0:
            return
        nm = self.normalized_map()[y0:y1, x0:x1]
        R, t = T[:3, :3], T[:3, 3]
        nrm = R[:, 2]
        denom = nm[..., 0] * nrm[0] + nm[..., 1] * nrm[1] + nrm[2]
        lam = float(nrm @ t) / np.where(np.abs(denom) < 1e-9, 1e-9, denom)
        px = lam * nm[..., 0] - t[0]
        py = lam * nm[..., 1] - t[1]
        pz = lam - t[2]
        qx = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz
        qy = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
        th, tw = pl.texture.shape[:2]
        mapx = ((qx / pl.width_m + 0.5) * tw - 0.5).astype(np.float32)
        mapy = ((0.5 - qy / pl.height_m) * th - 0.5).astype(np.float32)
        mapx[lam <= 0] = -10.0
        tex = pl.texture if pl.texture.ndim == 3 else cv2.cvtColor(pl.texture, cv2.COLOR_GRAY2BGR)
        shade = light.ambient + light.diffuse * max(
            0.0, float((R[:, 2]) @ (np.asarray(light.light_dir_c) /
                                    np.linalg.norm(light.light_dir_c))))
        if shade != 1.0:
            tex = cv2.convertScaleAbs(tex, alpha=shade)
        roi = frame[y0:y1, x0:x1]
        cv2.remap(tex, mapx, mapy, cv2.INTER_LINEAR, dst=roi,
                  borderMode=cv2.BORDER_TRANSPARENT)

    def _draw_occluder(self, frame: np.ndarray, occ: ImageRect | PlanarRect) -> None:
        if isinstance(occ, ImageRect):
            p = np.array([[occ.x0, occ.y0], [occ.x1, occ.y0], [occ.x1, occ.y1],
                          [occ.x0, occ.y1]])
        else:
            hw, hh = occ.width_m / 2, occ.height_m / 2
            c = np.array([[-hw, -hh, 0], [hw, -hh, 0], [hw, hh, 0], [-hw, hh, 0]], float)
            e = np.linspace(0, 1, 6, endpoint=False)
            outline = np.array([c[k] + (c[(k + 1) % 4] - c[k]) * t for k in range(4) for t in e])
            if np.any((outline @ occ.c_T_o[:3, :3].T + occ.c_T_o[:3, 3])[:, 2] <= 1e-3):
                return
            p = self._project(outline, np.asarray(occ.c_T_o, float))
        cv2.fillPoly(frame, [np.round(p * _SCALE).astype(np.int32)], occ.bgr, cv2.LINE_AA, _SHIFT)

    # ------------------------------------------------------------------ lighting / noise
    def _apply_lighting(self, frame: np.ndarray, light: Lighting) -> None:
        key = (light.gain, *light.white_balance_bgr)
        if all(abs(k - 1.0) < 1e-12 for k in key):
            return
        if key != self._lut_key:
            x = np.arange(256, dtype=float)
            lut = np.stack([np.clip(x * light.gain * wb + 0.5, 0, 255)
                            for wb in light.white_balance_bgr], axis=1)
            self._lut = lut.astype(np.uint8).reshape(1, 256, 3)
            self._lut_key = key
        cv2.LUT(frame, self._lut, dst=frame)

    def _add_noise(self, frame: np.ndarray) -> None:
        sigma = self.config.noise_sigma_dn
        pad = 64
        if self._noise_pos is None or sigma != self._noise_sigma:
            noise = self.rng.normal(0.0, sigma, (self.H + pad, self.W + pad, 3))
            noise = np.clip(np.round(noise), -255, 255)
            self._noise_pos = np.maximum(noise, 0).astype(np.uint8)
            self._noise_neg = np.maximum(-noise, 0).astype(np.uint8)
            self._noise_sigma = sigma
        oy, ox = (int(v) for v in self.rng.integers(0, pad, 2))
        assert self._noise_neg is not None
        cv2.add(frame, self._noise_pos[oy:oy + self.H, ox:ox + self.W], dst=frame)
        cv2.subtract(frame, self._noise_neg[oy:oy + self.H, ox:ox + self.W], dst=frame)


def bayer_mosaic_rggb(bgr: np.ndarray) -> np.ndarray:
    """(H, W) uint8 RGGB mosaic of a BGR image: R at (even, even), G at (even, odd) and
    (odd, even), B at (odd, odd) -- OpenCV names this layout ``BayerBG``."""
    h, w = bgr.shape[:2]
    out = np.empty((h, w), np.uint8)
    out[0::2, 0::2] = bgr[0::2, 0::2, 2]
    out[0::2, 1::2] = bgr[0::2, 1::2, 1]
    out[1::2, 0::2] = bgr[1::2, 0::2, 1]
    out[1::2, 1::2] = bgr[1::2, 1::2, 0]
    return out


# ---------------------------------------------------------------------- backgrounds
def _rand_hsv_bgr(rng: np.random.Generator, h: float, s: float, v: float) -> tuple[int, int, int]:
    px = np.uint8([[[int(h) % 180, int(s), int(v)]]])
    b, g, r = cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0]
    return (int(b), int(g), int(r))


def make_background(scene: str, W: int, H: int, seed: int, n_distractors: int = 40
                    ) -> np.ndarray:
    """Seeded background (H, W, 3) uint8.

    ``plain``: smooth grey gradient. ``office``: gradient + low-frequency texture + random
    neutral and coloured boxes. ``distractors``: office + many magenta/pink/red/yellow/olive
    shapes, magenta patches carrying random yellow dots (3..12 of them, 8 included) and
    yellow circles on non-magenta backgrounds: everything the colour detector must reject.
    """
    rng = np.random.default_rng(seed + 7919)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    g0 = rng.uniform(70, 150)
    grad = g0 + rng.uniform(-40, 40) * xx / W + rng.uniform(-40, 40) * yy / H
    img = np.repeat(grad[..., None], 3, axis=2)
    img *= np.array(rng.uniform(0.85, 1.15, 3), np.float32)
    if scene != "plain":
        lo = rng.normal(0, 18, (H // 40 + 2, W // 40 + 2, 3)).astype(np.float32)
        img += cv2.resize(lo, (W, H), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if scene == "plain":
        return img
    for _ in range(25):
        x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
        w, h = int(rng.integers(20, 300)), int(rng.integers(20, 250))
        col = _rand_hsv_bgr(rng, rng.uniform(0, 180), rng.uniform(0, 120), rng.uniform(40, 230))
        cv2.rectangle(img, (x, y), (x + w, y + h), col, -1, cv2.LINE_AA)
    if scene == "distractors":
        for _ in range(n_distractors):
            kind = int(rng.integers(0, 6))
            x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
            if kind == 0:  # magenta-ish blob
                col = _rand_hsv_bgr(rng, rng.choice([rng.uniform(140, 179), rng.uniform(0, 6)]),
                                    rng.uniform(90, 255), rng.uniform(90, 255))
                cv2.ellipse(img, (x, y), (int(rng.integers(5, 90)), int(rng.integers(5, 90))),
                            float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
            elif kind == 1:  # yellow / olive / brown thing
                col = _rand_hsv_bgr(rng, rng.uniform(10, 40), rng.uniform(60, 255),
                                    rng.uniform(60, 255))
                cv2.circle(img, (x, y), int(rng.integers(3, 40)), col, -1, cv2.LINE_AA)
            elif kind in (2, 3):  # magenta patch with random yellow dots: a fake marker
                w, h = int(rng.integers(40, 260)), int(rng.integers(30, 180))
                mag = _rand_hsv_bgr(rng, rng.uniform(148, 165), rng.uniform(150, 230),
                                    rng.uniform(150, 240))
                cv2.rectangle(img, (x, y), (x + w, y + h), mag, -1, cv2.LINE_AA)
                k = int(rng.choice([3, 5, 7, 8, 8, 8, 9, 12]))
                r = max(2, int(min(w, h) * rng.uniform(0.04, 0.1)))
                yel = _rand_hsv_bgr(rng, rng.uniform(22, 32), rng.uniform(170, 255),
                                    rng.uniform(180, 255))
                for _ in range(k):
                    cx = x + int(rng.uniform(r + 2, max(r + 3, w - r - 2)))
                    cy = y + int(rng.uniform(r + 2, max(r + 3, h - r - 2)))
                    cv2.circle(img, (cx, cy), r, yel, -1, cv2.LINE_AA)
            elif kind == 4:  # yellow dots on a non-magenta plate
                w, h = int(rng.integers(40, 200)), int(rng.integers(30, 150))
                col = _rand_hsv_bgr(rng, rng.uniform(60, 130), rng.uniform(50, 255),
                                    rng.uniform(80, 255))
                cv2.rectangle(img, (x, y), (x + w, y + h), col, -1)
                for _ in range(8):
                    cv2.circle(img, (x + int(rng.uniform(0, w)), y + int(rng.uniform(0, h))),
                               max(2, int(min(w, h) * 0.07)), (30, 220, 240), -1, cv2.LINE_AA)
            else:  # pink / red stripes
                col = _rand_hsv_bgr(rng, rng.choice([rng.uniform(160, 179), rng.uniform(0, 8)]),
                                    rng.uniform(100, 255), rng.uniform(100, 255))
                cv2.line(img, (x, y), (x + int(rng.integers(-200, 200)),
                                       y + int(rng.integers(-200, 200))), col,
                         int(rng.integers(2, 12)), cv2.LINE_AA)
    return img
