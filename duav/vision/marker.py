"""The bent-plate dot marker of the thesis (section 2.5.2), loaded from ONE data file.

The renderer (:mod:`duav.sim.camera`) and the detector (:mod:`duav.vision.detector`) both
build their geometry from :func:`load_marker`, so the two cannot disagree.

Marker frame ``m``: origin at the middle of the fold line, x across the fold, y along it, z
toward the camera (out of the printed face). Each half falls back by
``(180 - fold_inside_angle_deg) / 2``. A dot at plate coordinates ``(s, v)`` (``s`` measured
along the plate from the fold, signed; ``v`` along the fold) is at ``(s cos a, v, -|s| sin a)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

DEFAULT_MARKER_PATH = Path(__file__).resolve().parent.parent / "data" / "marker.yaml"


class MarkerModelError(ValueError):
    """The marker file is missing or malformed. ``path`` and ``field`` name the culprit."""

    def __init__(self, path: str | Path, field_name: str, message: str) -> None:
        self.path = str(path)
        self.field = field_name
        super().__init__(f"{self.path}: field '{field_name}': {message}")


@dataclass(frozen=True)
class MarkerModel:
    """Geometry of the marker; all arrays float64, metres, in the marker frame ``m``.

    Attributes
    ----------
    names : tuple of str, the dot names in model order (length N).
    dots_m : (N, 3) dot centres.
    dot_normals_m : (N, 3) unit normal of the plate half each dot lies on.
    dot_axes_m : (N, 2, 3) two orthonormal in-plane axes per dot (along-plate, along-fold).
    dot_radius_m : dot radius.
    half_polygons_m : (2, 4, 3) the plate halves (+x half first) as 3-D quadrilaterals.
    half_normals_m : (2, 3) unit normals of the two halves.
    hull_idx : (4,) indices of the convex-hull dots in their front-view winding.
    inner_idx : (N-4,) the other dots.
    """

    name: str
    plate_width_m: float
    plate_height_m: float
    fold_inside_angle_deg: float
    dot_radius_m: float
    plate_bgr: tuple[int, int, int]
    dot_bgr: tuple[int, int, int]
    names: tuple[str, ...]
    plate_sv_m: np.ndarray = field(repr=False)
    dots_m: np.ndarray = field(repr=False)
    dot_normals_m: np.ndarray = field(repr=False)
    dot_axes_m: np.ndarray = field(repr=False)
    half_polygons_m: np.ndarray = field(repr=False)
    half_normals_m: np.ndarray = field(repr=False)
    hull_idx: np.ndarray = field(repr=False)
    inner_idx: np.ndarray = field(repr=False)
    source: str = ""

    @property
    def n_dots(self) -> int:
        return len(self.names)

    @property
    def fall_back_rad(self) -> float:
        """Angle by which each half falls back from the x-y plane [rad]."""
        return math.radians(0.5 * (180.0 - self.fold_inside_angle_deg))

    def plate_to_m(self, s_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """Marker-frame points (..., 3) of plate coordinates ``s`` (along plate), ``v``."""
        a = self.fall_back_rad
        s = np.asarray(s_m, dtype=float)
        v = np.asarray(v_m, dtype=float)
        return np.stack([s * math.cos(a), v, -np.abs(s) * math.sin(a)], axis=-1)

    def dot_outline_m(self, n: int = 24) -> np.ndarray:
        """Outline points (N, n, 3) of every dot circle on its plate half."""
        phi = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        ring = np.stack([np.cos(phi), np.sin(phi)], axis=1) * self.dot_radius_m  # (n, 2)
        return self.dots_m[:, None, :] + ring @ self.dot_axes_m  # (N, n, 3)


def _req(d: dict[str, Any], key: str, path: str | Path, where: str = "") -> Any:
    if not isinstance(d, dict) or key not in d:
        raise MarkerModelError(path, where + key, "missing")
    return d[key]


def _num(x: Any, path: str | Path, name: str, lo: float, hi: float) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise MarkerModelError(path, name, f"expected a number, got {x!r}")
    v = float(x)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise MarkerModelError(path, name, f"{v!r} outside [{lo}, {hi}]")
    return v


def _bgr(x: Any, path: str | Path, name: str) -> tuple[int, int, int]:
    if (not isinstance(x, list) or len(x) != 3
            or not all(isinstance(c, int) and 0 <= c <= 255 for c in x)):
        raise MarkerModelError(path, name, f"expected [b, g, r] integers 0..255, got {x!r}")
    return (int(x[0]), int(x[1]), int(x[2]))


def marker_from_dict(d: Any, source: str | Path = "<dict>") -> MarkerModel:
    """Build and validate a :class:`MarkerModel` from the parsed YAML mapping."""
    p = source
    if not isinstance(d, dict):
        raise MarkerModelError(p, "<root>", "expected a mapping")
    w = _num(_req(d, "plate_width_m", p), p, "plate_width_m", 1e-3, 2.0)
    h = _num(_req(d, "plate_height_m", p), p, "plate_height_m", 1e-3, 2.0)
    fold = _num(_req(d, "fold_inside_angle_deg", p), p, "fold_inside_angle_deg", 90.0, 180.0)
    diam = _num(_req(d, "dot_diameter_m", p), p, "dot_diameter_m", 1e-4, 0.5)
    colors = _req(d, "colors_bgr", p)
    plate_bgr = _bgr(_req(colors, "plate", p, "colors_bgr."), p, "colors_bgr.plate")
    dot_bgr = _bgr(_req(colors, "dot", p, "colors_bgr."), p, "colors_bgr.dot")
    dots = _req(d, "dots", p)
    if not isinstance(dots, list) or len(dots) < 6:
        raise MarkerModelError(p, "dots", "expected a list of at least 6 dots")
    names: list[str] = []
    sv = []
    r = 0.5 * diam
    for k, dot in enumerate(dots):
        where = f"dots[{k}]."
        nm = _req(dot, "name", p, where)
        if not isinstance(nm, str) or not nm or nm in names:
            raise MarkerModelError(p, where + "name", f"expected a unique string, got {nm!r}")
        s = _num(_req(dot, "s_m", p, where), p, where + "s_m", -w / 2 + r, w / 2 - r)
        v = _num(_req(dot, "v_m", p, where), p, where + "v_m", -h / 2 + r, h / 2 - r)
        if abs(s) < r:
            raise MarkerModelError(p, where + "s_m", "dot straddles the fold line")
        names.append(nm)
        sv.append((s, v))
    sv_a = np.array(sv, dtype=float)
    for i in range(len(sv)):
        for j in range(i + 1, len(sv)):
            if np.linalg.norm(sv_a[i] - sv_a[j]) < diam * 1.25:
                raise MarkerModelError(p, "dots", f"dots {names[i]} and {names[j]} overlap")
    hull_names = _req(d, "hull_dots", p)
    if (not isinstance(hull_names, list) or len(hull_names) != 4
            or any(n not in names for n in hull_names) or len(set(hull_names)) != 4):
        raise MarkerModelError(p, "hull_dots", f"expected 4 distinct dot names, got {hull_names!r}")
    hull_idx = np.array([names.index(n) for n in hull_names])
    inner_idx = np.array([i for i in range(len(names)) if i not in set(hull_idx.tolist())])

    a = math.radians(0.5 * (180.0 - fold))
    ca, sa = math.cos(a), math.sin(a)

    def to_m(s: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.stack([s * ca, v, -np.abs(s) * sa], axis=-1)

    dots_m = to_m(sv_a[:, 0], sv_a[:, 1])
    n_pos = np.array([sa, 0.0, ca])  # +x half normal (points toward the camera side)
    n_neg = np.array([-sa, 0.0, ca])
    t_pos = np.array([ca, 0.0, -sa])
    t_neg = np.array([ca, 0.0, sa])  # along +x on the -x half
    ey = np.array([0.0, 1.0, 0.0])
    on_pos = sv_a[:, 0] > 0
    normals = np.where(on_pos[:, None], n_pos, n_neg)
    axes = np.stack([np.where(on_pos[:, None], t_pos, t_neg), np.tile(ey, (len(sv), 1))], axis=1)
    hw, hh = w / 2, h / 2
    polys = np.array([
        to_m(np.array([0.0, hw, hw, 0.0]), np.array([-hh, -hh, hh, hh])),
        to_m(np.array([0.0, -hw, -hw, 0.0]), np.array([hh, hh, -hh, -hh])),
    ])
    # Hull check: the named hull dots must be the convex-hull corners in the flat (s, v) layout.
    import cv2  # local: keep import of this module light for the loaders

    hull = cv2.convexHull(sv_a.astype(np.float32), returnPoints=False).ravel()
    if set(hull.tolist()) != set(hull_idx.tolist()):
        raise MarkerModelError(p, "hull_dots", "the named dots are not the convex-hull corners")
    model = MarkerModel(
        name=str(d.get("name", "marker")), plate_width_m=w, plate_height_m=h,
        fold_inside_angle_deg=fold, dot_radius_m=r, plate_bgr=plate_bgr, dot_bgr=dot_bgr,
        names=tuple(names), plate_sv_m=sv_a, dots_m=dots_m, dot_normals_m=normals,
        dot_axes_m=axes, half_polygons_m=polys, half_normals_m=np.array([n_pos, n_neg]),
        hull_idx=hull_idx, inner_idx=inner_idx, source=str(source),
    )
    for arr in (model.plate_sv_m, model.dots_m, model.dot_normals_m, model.dot_axes_m,
                model.half_polygons_m, model.half_normals_m, model.hull_idx, model.inner_idx):
        arr.setflags(write=False)
    return model


def load_marker(path: str | Path | None = None) -> MarkerModel:
    """Load and validate the marker file (default ``duav/data/marker.yaml``).

    Raises
    ------
    MarkerModelError
        file missing, not YAML, or a field missing/out of range (the message names it).
    """
    p = Path(path) if path is not None else DEFAULT_MARKER_PATH
    try:
        text = p.read_text()
    except OSError as exc:
        raise MarkerModelError(p, "<file>", f"cannot read: {exc.strerror or exc}") from exc
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MarkerModelError(p, "<file>", f"not valid YAML: {exc}") from exc
    return marker_from_dict(d, p)
