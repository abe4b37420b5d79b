"""duav messages -> Foxglove messages: the pure conversion behind the live view and the export.

No transport, no server, no file: :class:`FoxgloveConverter` takes decoded duav messages
(:mod:`schemas.messages`) and returns ``(topic, message)`` pairs, where a message is a
``foxglove.messages`` object (protobuf channels) or a dict (JSON channels with the JSON schema
in :data:`TOPICS`).  The same converter feeds the live WebSocket server (``nodes/foxglove_view.py``)
and the MCAP export (:mod:`duav.view.export`), so both have the same channels.

Frames (Foxglove ``FrameTransform``: the pose of the child in the parent, i.e. ``parent_T_child``)::

    g --g_T_h (ArmState)--> h --h_T_c (calibration)--> c
    g --g_T_m (Estimate)--> m
    g --g_T_m (SimDrone, truth where present)--> m_true

Channels (:data:`TOPICS`): ``/tf`` FrameTransforms; ``/scene`` SceneUpdate (estimate with its
2σ position ellipsoid, true drone, camera frustum, reachable space, strategy label);
``/camera/image`` CompressedImage (JPEG, decimated to ``image_hz``, scaled by ``image_scale``);
``/camera/calibration`` CameraCalibration; ``/camera/annotations`` ImageAnnotations (the
detected dots of the frame shown); ``/plot/estimate`` and ``/plot/fri`` JSON (estimate vs
truth, FRI reply latency and counters); ``/log`` Log (strategy transitions and events).
Times: every Foxglove ``timestamp`` is the duav ``stamp_ns`` (the measurement time).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from foxglove.messages import (
    CameraCalibration,
    CircleAnnotation,
    Color,
    CompressedImage,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point2,
    Point3,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from foxglove.messages import Duration as FgDuration
from pydantic import BaseModel, ConfigDict, Field

from duav.geometry import is_transform
from duav.strategy.config import StrategyConfig
from duav.strategy.reachable import ReachableSpace
from duav.vision.camera import DEFAULT_CAMERA_PATH, CameraModel
from schemas import ArmState, Estimate, Event, Image, MarkerDetection, SimDrone, StrategyState

TF = "/tf"
SCENE = "/scene"
IMAGE = "/camera/image"
CALIBRATION = "/camera/calibration"
ANNOTATIONS = "/camera/annotations"
PLOT_ESTIMATE = "/plot/estimate"
PLOT_FRI = "/plot/fri"
LOG = "/log"

_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"},
        "required": ["x", "y", "z"]}
_STAMP = {"type": "object", "properties": {"sec": {"type": "integer"},
                                           "nsec": {"type": "integer"}},
          "required": ["sec", "nsec"]}
#: JSON schema of ``/plot/estimate``: the estimate, truth (when present) and their difference.
ESTIMATE_PLOT_SCHEMA: dict[str, Any] = {
    "title": "duav.EstimatePlot", "type": "object",
    "properties": {
        "timestamp": _STAMP, "estimator": {"type": "string"},
        "estimate_m": _XYZ, "sigma2_m": _XYZ,
        "truth_m": _XYZ, "error_m": _XYZ, "error_norm_m": {"type": "number"},
        "error_angle_rad": {"type": "number"},
        "reliable": {"type": "boolean"}, "vision_age_s": {"type": "number"},
        "success_rate": {"type": "number"},
    },
    "required": ["timestamp", "estimator", "estimate_m", "sigma2_m", "reliable",
                 "vision_age_s"],
}
#: JSON schema of ``/plot/fri``: the FRI loop's reply latency [us], quality and counters.
FRI_PLOT_SCHEMA: dict[str, Any] = {
    "title": "duav.FriPlot", "type": "object",
    "properties": {
        "timestamp": _STAMP,
        "reply_latency_us": {"type": "object", "additionalProperties": {"type": "number"}},
        "quality": {"type": "integer"}, "fri_state": {"type": "integer"},
        "remote_state": {"type": "string"},
        "counters": {"type": "object", "additionalProperties": {"type": "integer"}},
    },
    "required": ["timestamp", "reply_latency_us", "quality", "fri_state", "remote_state",
                 "counters"],
}
#: every channel: topic -> Foxglove message class (protobuf) or JSON schema (json)
TOPICS: dict[str, Any] = {
    TF: FrameTransforms, SCENE: SceneUpdate, IMAGE: CompressedImage,
    CALIBRATION: CameraCalibration, ANNOTATIONS: ImageAnnotations,
    PLOT_ESTIMATE: ESTIMATE_PLOT_SCHEMA, PLOT_FRI: FRI_PLOT_SCHEMA, LOG: Log,
}

_LEVELS = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}
_TRUTH_MATCH_NS = 25_000_000  # estimate and truth paired when their stamps are this close
_MARKER_SIZE_M = (0.12, 0.08, 0.004)  # plate (duav/data/marker.yaml), x across the fold
_DRONE_SIZE_M = (0.30, 0.30, 0.06)


class ViewConfig(BaseModel):
    """What the view shows and how much it costs (node params; ``--set`` on the laptop)."""

    model_config = ConfigDict(extra="forbid")
    image_hz: float = Field(default=2.0, ge=0.0, le=30.0,
                            description="camera frames per second sent (0: none)")
    image_scale: float = Field(default=0.5, gt=0.0, le=1.0,
                               description="scale of a raw frame before JPEG encoding")
    jpeg_quality: int = Field(default=75, ge=10, le=100)
    frustum_depth_m: float = Field(default=0.6, gt=0.0, le=5.0)
    static_period_s: float = Field(default=2.0, gt=0.0, le=60.0,
                                   description="resend of static entities for late viewers")
    entity_lifetime_s: float = Field(default=1.0, gt=0.0, le=60.0,
                                     description="a moving entity not updated this long goes")
    camera_file: str = Field(default=str(DEFAULT_CAMERA_PATH),
                             description="camera calibration (frustum, CameraCalibration)")
    strategy: dict[str, Any] = Field(
        default_factory=dict,
        description="StrategyConfig overrides: reachable space and h_T_c (defaults: the "
                    "strategy node's defaults)")


def ts(stamp_ns: int) -> Timestamp:
    """Foxglove timestamp of a ``time.time_ns()`` stamp."""
    s, ns = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(s, ns)


def _stamp_json(stamp_ns: int) -> dict[str, int]:
    s, ns = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": s, "nsec": ns}


def _q(R: np.ndarray) -> Quaternion:
    """Foxglove quaternion of a rotation matrix: :func:`duav.geometry.quat_from_R` on Python
    floats (the view converts a few hundred rotations a second; numpy calls dominate there)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 1e-12))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 1e-12))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 1e-12))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = -n if w < 0.0 else n
    return Quaternion(x=x / n, y=y / n, z=z / n, w=w / n)


def _v(p: np.ndarray) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _xyz(p: np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def pose_of(T: np.ndarray) -> Pose:
    """Foxglove pose of a 4x4 transform."""
    return Pose(position=_v(T[:3, 3]), orientation=_q(T[:3, :3]))


def frame_transform(parent: str, child: str, parent_T_child: np.ndarray,
                    stamp_ns: int) -> FrameTransform:
    return FrameTransform(timestamp=ts(stamp_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=_v(parent_T_child[:3, 3]),
                          rotation=_q(parent_T_child[:3, :3]))


def _color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def ellipsoid_2sigma(g_T_m: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (4, 4) and diameters (3,) of the 2σ position ellipsoid of an estimate.

    Parameters
    ----------
    g_T_m : (4, 4) the estimated marker pose in g.
    cov : (6, 6) its covariance, (rotation, position) in g axes (``Estimate.cov``).

    Returns
    -------
    ``(g_T_e, size_m)``: the ellipsoid's frame (centre at the estimated position, axes along
    the eigenvectors of the position block, right-handed) and its full axis lengths
    ``2 * 2σ_k`` (the points within 2σ of the estimate along each principal axis).
    """
    P = 0.5 * (cov[3:6, 3:6] + cov[3:6, 3:6].T)
    w, V = np.linalg.eigh(P)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    T = np.eye(4)
    T[:3, :3] = V
    T[:3, 3] = g_T_m[:3, 3]
    return T, 4.0 * np.sqrt(np.clip(w, 0.0, None))


def frustum_points(camera: CameraModel, depth_m: float) -> np.ndarray:
    """Line-list points (16, 3) in frame c: 4 rays from the optical centre to the image corners
    at ``depth_m`` (distortion removed), then the 4 edges of the far rectangle."""
    W, H = camera.width, camera.height
    corners_px = np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]])
    xy = camera.normalized(corners_px)
    far = np.column_stack([xy * depth_m, np.full(4, depth_m)])
    pts: list[np.ndarray] = []
    for k in range(4):
        pts += [np.zeros(3), far[k]]
    for k in range(4):
        pts += [far[k], far[(k + 1) % 4]]
    return np.array(pts)


def compressed_size(data: bytes, fmt: str) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF or a PNG's IHDR header, without decoding (None if
    the header is not found)."""
    if fmt == "png":
        if len(data) >= 24 and data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return None
    i = 2
    while i + 9 < len(data) and data[:2] == b"\xff\xd8":
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return (int.from_bytes(data[i + 7:i + 9], "big"),
                    int.from_bytes(data[i + 5:i + 7], "big"))
        i += 2 + seg
    return None


def _points3(P: np.ndarray) -> list[Point3]:
    return [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in P]


@dataclass
class ConverterStats:
    """What the converter made and refused (shown in the node's health)."""

    made: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)

    def add(self, bucket: dict[str, int], name: str) -> None:
        bucket[name] = bucket.get(name, 0) + 1


class FoxgloveConverter:
    """Turns duav messages into Foxglove messages (see the module docstring).

    Parameters
    ----------
    cfg : what to show (:class:`ViewConfig`).
    camera : the camera model; default ``cfg.camera_file``.
    """

    def __init__(self, cfg: ViewConfig | None = None, camera: CameraModel | None = None) -> None:
        self.cfg = cfg or ViewConfig()
        self.camera = camera or CameraModel.load(self.cfg.camera_file)
        scfg = StrategyConfig.model_validate(self.cfg.strategy)
        self.h_T_c = scfg.h_T_c()
        self.reach = ReachableSpace.from_config(scfg)
        self.stats = ConverterStats()
        self._truth: collections.deque[tuple[int, np.ndarray]] = collections.deque(maxlen=256)
        self._last_image_ns: int | None = None
        self._shown: collections.OrderedDict[int, float] = collections.OrderedDict()
        self._pending: collections.OrderedDict[int, MarkerDetection] = collections.OrderedDict()
        self._last_static_ns: int | None = None
        self._strategy = ""
        self._lifetime = FgDuration.from_secs(self.cfg.entity_lifetime_s)

    # -- dispatch ---------------------------------------------------------------------------

    def convert(self, msg: Any) -> list[tuple[str, Any]]:
        """Foxglove messages of one duav message (an empty list for other types)."""
        handler = _HANDLERS.get(type(msg).__name__)
        if handler is None:
            return []
        return handler(self, msg)

    def convert_latest(self, msgs: Iterable[Any]) -> list[tuple[str, Any]]:
        """Foxglove messages of a batch of sampled messages (the newest of each key), the
        truth first: an estimate is paired with the truth nearest its stamp, so the truth of
        the same moment must be known before the estimate is converted (sampled at
        ``rate_hz``, the truth converted after the estimate is a whole period newer than the
        previous one, and the plot would almost never show the estimate's error)."""
        ordered = sorted(msgs, key=lambda m: not isinstance(m, SimDrone))  # stable
        return [item for m in ordered for item in self.convert(m)]

    # -- per message type -------------------------------------------------------------------

    def arm(self, m: ArmState) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = [(PLOT_FRI, {
            "timestamp": _stamp_json(m.stamp_ns),
            "reply_latency_us": {k: float(v) for k, v in m.reply_latency_us.items()
                                 if math.isfinite(v)},
            "quality": int(m.quality), "fri_state": int(m.fri_state),
            "remote_state": m.remote_state,
            "counters": {k: int(v) for k, v in m.counters.items()}})]
        if not is_transform(m.g_T_h, tol=1e-3):  # all zeros before the first MSR datagram
            self.stats.add(self.stats.skipped, "arm_pose_invalid")
            return out
        out.append((TF, FrameTransforms(transforms=[
            frame_transform("g", "h", m.g_T_h, m.stamp_ns),
            frame_transform("h", "c", self.h_T_c, m.stamp_ns)])))
        return out

    def note_truth(self, m: SimDrone) -> None:
        """Keep a truth for pairing with estimates, without converting it (a sampled view
        sees only every few truths; the ones between two ticks are noted here)."""
        if not self._truth or m.stamp_ns > self._truth[-1][0]:
            self._truth.append((m.stamp_ns, np.array(m.g_T_m)))

    def truth(self, m: SimDrone) -> list[tuple[str, Any]]:
        self.note_truth(m)
        color = _color(0.55, 0.55, 0.6, 0.7) if not m.occluded else _color(0.9, 0.3, 0.3, 0.7)
        entity = SceneEntity(
            timestamp=ts(m.stamp_ns), frame_id="g", id="drone_true", lifetime=self._lifetime,
            cubes=[CubePrimitive(pose=pose_of(m.g_T_i), size=_v(_DRONE_SIZE_M), color=color),
                   CubePrimitive(pose=pose_of(m.g_T_m), size=_v(_MARKER_SIZE_M),
                                 color=_color(0.9, 0.16, 0.75, 0.9))])
        return [(TF, FrameTransforms(transforms=[
                    frame_transform("g", "m_true", m.g_T_m, m.stamp_ns)])),
                (SCENE, SceneUpdate(entities=[entity]))]

    def _truth_at(self, stamp_ns: int) -> np.ndarray | None:
        """The truth nearest in time to ``stamp_ns`` (within 25 ms), searched from the newest."""
        best, best_dt = None, _TRUTH_MATCH_NS + 1
        for s, T in reversed(self._truth):
            dt = abs(s - stamp_ns)
            if dt < best_dt:
                best, best_dt = T, dt
            if s <= stamp_ns:
                break  # older ones are further away
        return best

    def estimate(self, m: Estimate) -> list[tuple[str, Any]]:
        g_T_e, size = ellipsoid_2sigma(m.g_T_m, m.cov)
        ok = bool(m.reliable)
        plate = _color(0.1, 0.8, 0.2, 0.9) if ok else _color(1.0, 0.6, 0.0, 0.9)
        entity = SceneEntity(
            timestamp=ts(m.stamp_ns), frame_id="g", id="estimate", lifetime=self._lifetime,
            cubes=[CubePrimitive(pose=pose_of(m.g_T_m), size=_v(_MARKER_SIZE_M), color=plate)],
            spheres=[SpherePrimitive(pose=pose_of(g_T_e), size=_v(size),
                                     color=_color(0.1, 0.8, 0.2, 0.25) if ok
                                     else _color(1.0, 0.6, 0.0, 0.25))])
        p = m.g_T_m[:3, 3]
        sig = np.sqrt(np.clip(np.diag(m.cov)[3:6], 0.0, None))
        plot: dict[str, Any] = {
            "timestamp": _stamp_json(m.stamp_ns), "estimator": m.estimator,
            "estimate_m": _xyz(p), "sigma2_m": _xyz(2.0 * sig), "reliable": ok,
            "vision_age_s": float(m.vision_age_s) if math.isfinite(m.vision_age_s) else -1.0,
            "success_rate": float(m.success_rate)}
        truth = self._truth_at(m.stamp_ns)
        if truth is not None:
            e = p - truth[:3, 3]
            cos = (float(np.sum(truth[:3, :3] * m.g_T_m[:3, :3])) - 1.0) / 2.0  # tr(Rt^T Re)
            plot.update(truth_m=_xyz(truth[:3, 3]), error_m=_xyz(e),
                        error_norm_m=math.sqrt(float(e @ e)),
                        error_angle_rad=math.acos(max(-1.0, min(1.0, cos))))
        return [(TF, FrameTransforms(transforms=[
                    frame_transform("g", "m", m.g_T_m, m.stamp_ns)])),
                (SCENE, SceneUpdate(entities=[entity])), (PLOT_ESTIMATE, plot)]

    def image_due(self, stamp_ns: int) -> bool:
        """True if a frame stamped ``stamp_ns`` would be sent (decimation to ``image_hz``)."""
        if self.cfg.image_hz <= 0:
            return False
        last = self._last_image_ns
        return last is None or stamp_ns - last >= 1e9 / self.cfg.image_hz * 0.999 \
            or stamp_ns < last

    def image(self, m: Image) -> list[tuple[str, Any]]:
        """A compressed frame (JPEG or PNG on the wire) passes through untouched; a raw one is
        scaled by ``image_scale`` and JPEG-encoded."""
        if not self.image_due(m.stamp_ns):
            self.stats.add(self.stats.skipped, "image_decimated")
            return []
        if m.compressed:
            data, fmt = m.data.tobytes(), m.encoding
            size = compressed_size(data, fmt) or self.camera.size
            scale = 1.0
        else:
            frame = np.asarray(m.data)
            h, w = frame.shape[:2]
            if self.cfg.image_scale != 1.0:
                frame = cv2.resize(frame, (max(1, round(w * self.cfg.image_scale)),
                                           max(1, round(h * self.cfg.image_scale))),
                                   interpolation=cv2.INTER_AREA)
            ok, jpeg = cv2.imencode(".jpg", frame,
                                    [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
            if not ok:
                self.stats.add(self.stats.skipped, "image_encode_failed")
                return []
            data, fmt = jpeg.tobytes(), "jpeg"
            size, scale = (frame.shape[1], frame.shape[0]), frame.shape[1] / w
        self._last_image_ns = m.stamp_ns
        self._shown[m.stamp_ns] = scale
        while len(self._shown) > 16:
            self._shown.popitem(last=False)
        out: list[tuple[str, Any]] = [
            (IMAGE, CompressedImage(timestamp=ts(m.stamp_ns), frame_id="c", data=data,
                                    format=fmt)),
            (CALIBRATION, self.calibration(m.stamp_ns, *size))]
        early = self._pending.pop(m.stamp_ns, None)
        if early is not None:  # the detection of this frame came before the frame was sent
            out += self.detection(early)
        return out

    def calibration(self, stamp_ns: int, width: int, height: int) -> CameraCalibration:
        cam = self.camera.with_size(width, height) if (width, height) != self.camera.size \
            else self.camera
        K = cam.K
        P = np.zeros((3, 4))
        P[:, :3] = K
        return CameraCalibration(timestamp=ts(stamp_ns), frame_id="c", width=width,
                                 height=height, distortion_model=cam.distortion_model,
                                 D=[float(x) for x in cam.dist], K=[float(x) for x in K.ravel()],
                                 R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                                 P=[float(x) for x in P.ravel()])

    def detection(self, m: MarkerDetection) -> list[tuple[str, Any]]:
        """Annotations of the detected dots, for a frame that was shown (same timestamp)."""
        scale = self._shown.get(m.stamp_ns)
        if scale is None:
            # Not shown (decimated), or not yet: the frame may still be on its way.
            self._pending[m.stamp_ns] = m
            while len(self._pending) > 16:
                self._pending.popitem(last=False)
                self.stats.add(self.stats.skipped, "detection_frame_not_shown")
            return []
        t = ts(m.stamp_ns)
        pts = np.asarray(m.image_points, dtype=float).reshape(-1, 2) * scale
        color = _color(0.1, 1.0, 0.2) if m.ok else _color(1.0, 0.2, 0.2)
        points = [Point2(x=float(u), y=float(v)) for u, v in pts if math.isfinite(u + v)]
        annotations_pts = []
        if points:
            annotations_pts.append(PointsAnnotation(
                timestamp=t, type=PointsAnnotationType.Points, points=points,
                outline_color=color, thickness=6.0))
        if m.roi is not None:
            x, y, w, h = (float(v) * scale for v in m.roi)
            annotations_pts.append(PointsAnnotation(
                timestamp=t, type=PointsAnnotationType.LineLoop,
                points=[Point2(x=x, y=y), Point2(x=x + w, y=y), Point2(x=x + w, y=y + h),
                        Point2(x=x, y=y + h)], outline_color=_color(0.3, 0.6, 1.0),
                thickness=2.0))
        circles = [CircleAnnotation(timestamp=t, position=p, diameter=12.0 * max(scale, 0.5),
                                    thickness=2.0, outline_color=color) for p in points]
        label = "ok" if m.ok else (m.reason or "failed")
        if math.isfinite(m.reproj_rms_px):
            label += f"  rms {m.reproj_rms_px:.2f} px"
        texts = [TextAnnotation(timestamp=t, position=Point2(x=8.0, y=24.0),
                                text=f"{m.detector}: {label}", font_size=18.0,
                                text_color=color, background_color=_color(0, 0, 0, 0.5))]
        return [(ANNOTATIONS, ImageAnnotations(timestamp=t, circles=circles,
                                               points=annotations_pts, texts=texts))]

    def strategy(self, m: StrategyState) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        if m.strategy != self._strategy:
            prev = self._strategy or m.previous or "-"
            out.append((LOG, Log(timestamp=ts(m.stamp_ns), level=LogLevel.Info, name="strategy",
                                 message=f"{prev} -> {m.strategy}: {m.reason}")))
            self._strategy = m.strategy
        out.append((SCENE, SceneUpdate(entities=[SceneEntity(
            timestamp=ts(m.stamp_ns), frame_id="h", id="strategy", frame_locked=True,
            texts=[TextPrimitive(pose=pose_of(_translation(0.0, 0.0, -0.08)), billboard=True,
                                 font_size=14.0, scale_invariant=True,
                                 color=_color(1, 1, 1), text=m.strategy.upper())])])))
        return out

    def event(self, m: Event) -> list[tuple[str, Any]]:
        return [(LOG, Log(timestamp=ts(m.stamp_ns), level=_LEVELS.get(m.level, LogLevel.Info),
                          name=m.node, message=m.text))]

    # -- static entities --------------------------------------------------------------------

    def static_due(self, now_ns: int) -> bool:
        last = self._last_static_ns
        return last is None or now_ns - last >= self.cfg.static_period_s * 1e9 or now_ns < last

    def static(self, now_ns: int) -> list[tuple[str, Any]]:
        """The camera frustum and the reachable space, at most every ``static_period_s``."""
        if not self.static_due(now_ns):
            return []
        self._last_static_ns = now_ns
        t = ts(now_ns)
        frustum = SceneEntity(
            timestamp=t, frame_id="c", id="camera_frustum", frame_locked=True,
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=pose_of(np.eye(4)),
                                 thickness=2.0, scale_invariant=True,
                                 points=_points3(frustum_points(self.camera,
                                                                self.cfg.frustum_depth_m)),
                                 color=_color(0.2, 0.7, 1.0, 0.9))])
        r = self.reach
        spheres = [SpherePrimitive(pose=pose_of(_translation(*c)), size=_v(np.full(3, 2 * rad)),
                                   color=_color(0.2, 0.45, 1.0, 0.08))
                   for c, rad in zip(r.centers_m, r.radii_m, strict=True)]
        spheres += [SpherePrimitive(pose=pose_of(_translation(*c)), size=_v(np.full(3, 2 * rad)),
                                    color=_color(1.0, 0.2, 0.2, 0.15))
                    for c, rad in zip(r.ex_centers_m, r.ex_radii_m, strict=True)]
        extent = 2.0 * float(np.max(np.linalg.norm(r.centers_m[:, :2], axis=1) + r.radii_m))
        reach = SceneEntity(
            timestamp=t, frame_id="g", id="reachable_space", spheres=spheres,
            cubes=[CubePrimitive(pose=pose_of(_translation(0.0, 0.0, r.floor_z_m)),
                                 size=_v((extent, extent, 0.002)),
                                 color=_color(0.6, 0.6, 0.6, 0.15))])
        return [(SCENE, SceneUpdate(entities=[frustum, reach])),
                (TF, FrameTransforms(transforms=[frame_transform("h", "c", self.h_T_c,
                                                                 now_ns)]))]


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


_HANDLERS = {
    "ArmState": FoxgloveConverter.arm, "Estimate": FoxgloveConverter.estimate,
    "SimDrone": FoxgloveConverter.truth, "Image": FoxgloveConverter.image,
    "MarkerDetection": FoxgloveConverter.detection,
    "StrategyState": FoxgloveConverter.strategy, "Event": FoxgloveConverter.event,
}
#: the duav message types the view reads (others are ignored without decoding)
CONVERTED_TYPES = frozenset(_HANDLERS)
