"""Pinhole + OpenCV-distortion camera model with OpenCV/ROS ``camera_info`` YAML I/O.

The YAML layout is the one written by ROS ``camera_calibration`` and read by
``camera_info_manager``::

    image_width: 1280
    image_height: 720
    camera_name: duav_sim
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import yaml

DEFAULT_CAMERA_PATH = Path(__file__).resolve().parent.parent / "data" / "camera_sim.yaml"

_UNDIST_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)


class CameraModelError(ValueError):
    """Camera calibration missing, malformed or degenerate; ``path``/``field`` name the culprit."""

    def __init__(self, path: str | Path, field_name: str, message: str) -> None:
        self.path = str(path)
        self.field = field_name
        super().__init__(f"{self.path}: field '{field_name}': {message}")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics ``K`` (3, 3), distortion ``dist`` (k,) (OpenCV order), image size in px."""

    width: int
    height: int
    K: np.ndarray = field(repr=False)
    dist: np.ndarray = field(repr=False)
    name: str = "camera"
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        validate_camera(self, "<CameraModel>")
        K = np.array(self.K, dtype=float)
        dist = np.array(self.dist, dtype=float).ravel()
        K.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        # K and dist are read-only: whether there is distortion is known once
        object.__setattr__(self, "_has_distortion", bool(np.any(dist != 0.0)))

    # ------------------------------------------------------------------ accessors
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in px."""
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        return self._has_distortion

    # ------------------------------------------------------------------ projection
    def project(self, p_c: np.ndarray, distort: bool = True) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points ``p_c`` (N, 3) [m], z > 0."""
        p = np.asarray(p_c, dtype=float).reshape(-1, 3)
        if not distort or not self.has_distortion:
            z = p[:, 2:3]
            return (p[:, :2] / z) * [self.fx, self.fy] + [self.cx, self.cy] + \
                (self.K[0, 1] * p[:, 1:2] / z) * [1.0, 0.0]
        uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K,
                                  self.dist)
        return uv.reshape(-1, 2)

    def undistort_px(self, uv: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixel coordinates (N, 2) of distorted image points ``uv`` (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not self.has_distortion:
            return uv.reshape(-1, 2).copy()
        out = cv2.undistortPoints(uv, self.K, self.dist, None, None, self.K, _UNDIST_CRIT)
        return out.reshape(-1, 2)

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """Normalised (x/z, y/z) coordinates (N, 2) of distorted image points (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(uv, self.K, self.dist, None, None, None, _UNDIST_CRIT)
        return out.reshape(-1, 2)

    def with_size(self, width: int, height: int) -> CameraModel:
        """The same camera at another resolution (intrinsics scaled)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return CameraModel(width, height, K, self.dist.copy(), self.name, self.distortion_model)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        return {
            "image_width": int(self.width),
            "image_height": int(self.height),
            "camera_name": self.name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in self.K.ravel()]},
            "distortion_model": self.distortion_model,
            "distortion_coefficients": {"rows": 1, "cols": int(self.dist.size),
                                        "data": [float(x) for x in self.dist]},
            "rectification_matrix": {"rows": 3, "cols": 3,
                                     "data": [float(x) for x in np.eye(3).ravel()]},
            "projection_matrix": {"rows": 3, "cols": 4, "data": [float(x) for x in P.ravel()]},
        }

    def save(self, path: str | Path) -> None:
        """Write OpenCV/ROS camera_info YAML."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False,
                                             default_flow_style=None))

    @staticmethod
    def from_dict(d: Any, source: str | Path = "<dict>") -> CameraModel:
        """Parse and validate a camera_info mapping; raises :class:`CameraModelError`."""
        p = source
        if not isinstance(d, dict):
            raise CameraModelError(p, "<root>", "expected a mapping")
        for key in ("image_width", "image_height", "camera_matrix", "distortion_coefficients"):
            if key not in d:
                raise CameraModelError(p, key, "missing")
        w, h = d["image_width"], d["image_height"]
        for key, v in (("image_width", w), ("image_height", h)):
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 32768:
                raise CameraModelError(p, key, f"expected an integer 16..32768, got {v!r}")
        K = _matrix(d["camera_matrix"], p, "camera_matrix", (3, 3))
        dist_d = d["distortion_coefficients"]
        dist = _matrix(dist_d, p, "distortion_coefficients", None).ravel()
        if dist.size not in (0, 4, 5, 8, 12, 14):
            raise CameraModelError(p, "distortion_coefficients",
                                   f"expected 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        model = str(d.get("distortion_model", "plumb_bob"))
        if model not in ("plumb_bob", "rational_polynomial"):
            raise CameraModelError(p, "distortion_model", f"unsupported model {model!r}")
        name_s = str(d.get("camera_name", "camera"))
        validate_camera(SimpleNamespace(width=w, height=h, K=K, dist=dist), p)
        return CameraModel(w, h, K, dist if dist.size else np.zeros(5), name_s, model)

    @staticmethod
    def load(path: str | Path | None = None) -> CameraModel:
        """Load camera_info YAML (default: ``duav/data/camera_sim.yaml``)."""
        p = Path(path) if path is not None else DEFAULT_CAMERA_PATH
        try:
            text = p.read_text()
        except OSError as exc:
            raise CameraModelError(p, "<file>", f"cannot read: {exc.strerror or exc}") from exc
        try:
            d = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise CameraModelError(p, "<file>", f"not valid YAML: {exc}") from exc
        return CameraModel.from_dict(d, p)


def _matrix(d: Any, p: str | Path, name: str, shape: tuple[int, int] | None) -> np.ndarray:
    if not isinstance(d, dict) or "data" not in d:
        raise CameraModelError(p, name, "expected a mapping with rows, cols, data")
    data = d["data"]
    if not isinstance(data, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in data):
        raise CameraModelError(p, name + ".data", "expected a list of numbers")
    a = np.array(data, dtype=float)
    rows, cols = d.get("rows"), d.get("cols")
    if shape is not None:
        if (rows, cols) != shape or a.size != shape[0] * shape[1]:
            raise CameraModelError(p, name, f"expected {shape[0]}x{shape[1]}, got "
                                            f"rows={rows} cols={cols} with {a.size} values")
        a = a.reshape(shape)
    elif isinstance(rows, int) and isinstance(cols, int) and rows * cols != a.size:
        raise CameraModelError(p, name, f"rows*cols={rows * cols} but {a.size} values")
    if not np.all(np.isfinite(a)):
        raise CameraModelError(p, name + ".data", "contains NaN or infinity")
    return a


def validate_camera(cam: Any, source: str | Path) -> None:
    """Raise :class:`CameraModelError` on NaN, degenerate or implausible intrinsics."""
    K = np.asarray(cam.K, dtype=float)
    dist = np.asarray(cam.dist, dtype=float).ravel()
    if K.shape != (3, 3):
        raise CameraModelError(source, "camera_matrix", f"expected shape (3, 3), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise CameraModelError(source, "camera_matrix", "contains NaN or infinity")
    if not np.all(np.isfinite(dist)):
        raise CameraModelError(source, "distortion_coefficients", "contains NaN or infinity")
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise CameraModelError(source, "distortion_coefficients",
                               f"expected 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
    w, h = int(cam.width), int(cam.height)
    if not (16 <= w <= 32768 and 16 <= h <= 32768):
        raise CameraModelError(source, "image_width/image_height", f"implausible size {w}x{h}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 1.0 and fy > 1.0):
        raise CameraModelError(source, "camera_matrix", f"focal lengths must be > 1 px, got "
                                                        f"fx={fx}, fy={fy}")
    if not 0.2 < fx / fy < 5.0:
        raise CameraModelError(source, "camera_matrix", f"aspect fx/fy={fx / fy:.3g} implausible")
    if abs(K[0, 1]) > 0.1 * fx:
        raise CameraModelError(source, "camera_matrix", f"skew {K[0, 1]} implausible")
    if not (0.0 < cx < w and 0.0 < cy < h):
        raise CameraModelError(source, "camera_matrix",
                               f"principal point ({cx}, {cy}) outside the {w}x{h} image")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise CameraModelError(source, "camera_matrix", "last row must be [0, 0, 1]")
    if dist.size and float(np.max(np.abs(dist))) > 50.0:
        raise CameraModelError(source, "distortion_coefficients", "implausibly large")
    if not math.isfinite(fx * fy):
        raise CameraModelError(source, "camera_matrix", "overflow")
