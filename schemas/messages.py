"""Message models: the contract between duav nodes.

Every message carries ``stamp_ns`` (when the measurement was taken, ``time.time_ns()``
clock), ``seq`` (per-publisher counter) and ``trace`` (stage name -> ns, copied
forward from the input a message derives from so that latency can be measured end
to end: exposure -> image -> detection -> estimate -> setpoint -> FRI command).

Arrays are numpy arrays with a fixed dtype and shape (checked on decode); poses
are 4x4 float64 named target_T_source, twists and 6x6 covariances are ordered
(omega, v) -- see :mod:`duav.geometry`.  Bump ``SCHEMA_VERSION`` of a model when
its fields change: a reader drops (and counts) a message of another version.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from schemas.codec import register
from schemas.image import (
    COMPRESSED_ENCODINGS,
    ImageCodecError,
    check_data,
    decode_pixels,
    encode_pixels,
    with_huffman_tables,
)


def _array(dtype: Any, shape: tuple[int | None, ...]) -> Any:
    dt = np.dtype(dtype)

    def check(v: Any) -> np.ndarray:
        a = np.asarray(v)
        if a.dtype != dt:
            if a.dtype.kind not in "biuf" or (dt.kind in "iu" and a.dtype.kind == "f"):
                raise ValueError(f"array of dtype {a.dtype}, expected {dt}")
            a = a.astype(dt)
        if a.ndim != len(shape) or any(s is not None and s != n
                                       for s, n in zip(shape, a.shape, strict=True)):
            raise ValueError(f"array of shape {a.shape}, expected {shape}")
        return a

    check.duav_array = (dt, shape)  # type: ignore[attr-defined]  # for schemas.compiled
    return Annotated[np.ndarray, BeforeValidator(check)]


Pose = _array(np.float64, (4, 4))
Vec3 = _array(np.float64, (3,))
Vec6 = _array(np.float64, (6,))
Cov6 = _array(np.float64, (6, 6))


class Message(BaseModel):
    """Base of every message: header fields and strict validation."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    SCHEMA_VERSION: ClassVar[int] = 1

    stamp_ns: int = Field(ge=0)
    seq: int = Field(default=0, ge=0)
    trace: dict[str, int] = Field(default_factory=dict)


def _bytes_or_pixels(v: Any) -> np.ndarray:
    a = np.frombuffer(v, np.uint8) if isinstance(v, bytes | bytearray | memoryview) else \
        np.asarray(v)
    if a.dtype != np.uint8:
        raise ValueError(f"array of dtype {a.dtype}, expected uint8")
    return a


@register
class Image(Message):
    """A camera frame; ``stamp_ns`` is the exposure time (mid-exposure).

    ``encoding`` says what ``data`` holds (see :mod:`schemas.image`): ``bgr8``/``mono8``
    -- the (H, W, C) pixels; ``jpeg``/``png`` -- the (N,) bytes of the complete file.
    Readers call :meth:`pixels` and get (H, W, C) BGR/mono pixels whatever arrived.
    Version 1 is unchanged for raw frames (older recordings still read); a reader built
    before the compressed encodings drops a ``jpeg`` frame as a validation error.
    """

    encoding: Literal["bgr8", "mono8", "jpeg", "png"] = "bgr8"
    data: Annotated[np.ndarray, BeforeValidator(_bytes_or_pixels)]
    frame_id: str = "camera"

    @model_validator(mode="after")
    def _data_fits_encoding(self) -> Image:
        check_data(self.encoding, self.data)
        return self

    @property
    def compressed(self) -> bool:
        return self.encoding in COMPRESSED_ENCODINGS

    def pixels(self) -> np.ndarray:
        """(H, W, C) uint8 pixels, decoded if compressed (raises ``ImageCodecError``)."""
        return decode_pixels(self.data, self.encoding)

    def compress(self, encoding: str = "jpeg", quality: int = 90,
                 optimize: bool | None = None) -> Image:
        """This frame re-encoded (same stamp, seq, trace, frame_id); a frame already in
        ``encoding`` is returned as is.  ``bgr8``/``mono8`` decodes.  ``optimize``: JPEG's
        optimised Huffman tables (:func:`schemas.image.encode_pixels`; None: its default)."""
        if encoding == self.encoding:
            return self
        if encoding in COMPRESSED_ENCODINGS:
            data = encode_pixels(self.pixels(), encoding, quality, optimize=optimize)
        else:
            data = self.pixels()
            want = 3 if encoding == "bgr8" else 1
            if data.shape[2] != want:
                raise ImageCodecError(f"cannot turn a {data.shape[2]}-channel image into "
                                      f"{encoding}")
        return Image(stamp_ns=self.stamp_ns, seq=self.seq, trace=self.trace,
                     encoding=encoding, data=data, frame_id=self.frame_id)  # type: ignore[arg-type]

    @classmethod
    def from_jpeg(cls, jpeg: bytes | bytearray | memoryview, stamp_ns: int,
                  **fields: Any) -> Image:
        """A JPEG frame straight from its bytes -- a UVC camera's MJPEG frame, no decode.

        A Motion-JPEG frame without Huffman tables gets the standard ones (T.81 Annex K.3)
        so that every decoder reads it; the pixels are never touched.  ``fields`` are the
        other Image fields (``seq``, ``trace``, ``frame_id``).
        """
        return cls(stamp_ns=stamp_ns, encoding="jpeg",
                   data=np.frombuffer(with_huffman_tables(jpeg), np.uint8), **fields)


@register
class ImuSample(Message):
    """Raw IMU sample in the IMU body frame i (FLU) plus the IMU's own AHRS output."""

    accel_i: Vec3  # specific force [m/s^2]
    gyro_i: Vec3  # angular rate [rad/s]
    q_w_i: _array(np.float64, (4,))  # AHRS orientation (w, x, y, z), w = magnetic north, z up


@register
class MarkerDetection(Message):
    """Vision result for one frame; ``stamp_ns`` is the frame's exposure time."""

    ok: bool
    reason: str = ""
    detector: str = "dots"
    c_T_m: Pose | None = None
    cov: Cov6 | None = None  # right perturbation of c_T_m, (omega, v)
    image_points: _array(np.float64, (None, 2)) = Field(
        default_factory=lambda: np.zeros((0, 2)))
    reproj_rms_px: float = float("nan")
    roi: tuple[int, int, int, int] | None = None  # x, y, w, h
    process_ms: float = 0.0


@register
class ArmState(Message):
    """Measured arm state from the FRI remote (``stamp_ns`` = receipt of the MSR datagram)."""

    g_T_h: Pose
    g_T_h_cmd: Pose
    joints: _array(np.float64, (7,))
    fri_state: int  # FRI_STATE of the KRC: -1 invalid, 0 off, 1 monitor, 2 command
    quality: int  # FRI_QUALITY: 0 unacceptable, 1 bad, 2 ok, 3 perfect
    remote_state: str  # IDLE, INIT, MON, PRECMD, CMD, ENDCMD, KILL
    power: int = 0
    krc_seq: int = 0
    counters: dict[str, int] = Field(default_factory=dict)
    reply_latency_us: dict[str, float] = Field(default_factory=dict)


@register
class Estimate(Message):
    """Fused estimate of the marker for ``stamp_ns`` (now), at IMU rate."""

    estimator: str
    g_T_m: Pose
    v_g: Vec3  # marker velocity in g [m/s]
    bias_acc: Vec3 = Field(default_factory=lambda: np.zeros(3))
    bias_gyro: Vec3 = Field(default_factory=lambda: np.zeros(3))
    cov: Cov6  # pose covariance (rotation, position) in g axes: R = Exp(dθ)·R̂, p = p̂ + dp
    reliable: bool
    vision_age_s: float
    success_rate: float = 0.0


@register
class Setpoint(Message):
    """Intermediate pose for the arm (path-generator output), flange in g."""

    g_T_s: Pose
    strategy: str = ""
    twist: Vec6 = Field(default_factory=lambda: np.zeros(6))


@register
class StrategyState(Message):
    """The strategy machine's state; published on change and at a low rate."""

    strategy: str
    previous: str = ""
    reason: str = ""
    allowed: list[str] = Field(default_factory=list)
    catch: dict[str, Any] | None = None
    counters: dict[str, int] = Field(default_factory=dict)


@register
class Health(Message):
    """Per-node health, published about once a second."""

    node: str
    pid: int
    uptime_s: float
    rates_hz: dict[str, float] = Field(default_factory=dict)
    counts: dict[str, int] = Field(default_factory=dict)
    decode_errors: dict[str, int] = Field(default_factory=dict)
    drops: dict[str, int] = Field(default_factory=dict)
    latency_ms: dict[str, float] = Field(default_factory=dict)  # per input: p50 of stamp->receipt
    rss_mb: float = 0.0  # VmRSS: shared-memory pages the node has read included
    # its own memory (RssAnon: what a leak grows) and its resident shared memory (RssShmem:
    # e.g. a publisher's Zenoh frame pool, bounded by its size); 0: not reported
    rss_anon_mb: float = 0.0
    rss_shmem_mb: float = 0.0
    cpu_pct: float = 0.0
    extra: dict[str, Any] = Field(default_factory=dict)


@register
class SimDrone(Message):
    """Simulation truth of the drone (OptiTrack of the thesis). Never read by operators.

    ``grabber``: the grabber's physics is simulated (then ``attached`` is the verdict of a
    grab); ``attached``: the drone is held by the grabber (it moves with the flange);
    ``releases``: how many times it has been released so far (its return flights).
    """

    SCHEMA_VERSION: ClassVar[int] = 2
    g_T_m: Pose
    g_T_i: Pose
    v_g: Vec3
    a_g: Vec3
    omega_i: Vec3
    occluded: bool = False
    grabber: bool = False
    attached: bool = False
    releases: int = Field(default=0, ge=0)


@register
class GrabberCommand(Message):
    """The grabber at the flange (the thesis's magnetic grabber), commanded by the strategy.

    ``engaged``: magnet on -- a marker brought within the grabber's tolerance is held;
    False: released -- whatever it holds falls free, nothing is grabbed.  Published on every
    change and periodically, so a late subscriber learns the state.
    """

    engaged: bool
    reason: str = ""


@register
class SimArm(Message):
    """Simulation truth of the arm from krc_sim. Never read by operators."""

    g_T_h: Pose
    joints: _array(np.float64, (7,))
    power: int
    fri_state: int
    quality: int
    krl_state: int = 0
    counters: dict[str, int] = Field(default_factory=dict)
    latency_hist_us: dict[str, int] = Field(default_factory=dict)


@register
class Event(Message):
    """A human-readable event (transition, warning, catch result) for logs and the monitor."""

    node: str
    level: Literal["info", "warning", "error"] = "info"
    text: str
    data: dict[str, Any] = Field(default_factory=dict)


class ConfigReply(BaseModel):
    """Reply of a node's parameter queryable ``<prefix>/config/<node>`` (JSON, for people and
    laptops).  A query's payload -- the *config update* -- is a JSON object of parameter
    changes, validated against that node's own config model; an empty payload reads."""

    model_config = ConfigDict(extra="forbid")
    SCHEMA_VERSION: ClassVar[int] = 1
    ok: bool
    reason: str = ""
    params: dict[str, Any]


ALL_MESSAGES = (Image, ImuSample, MarkerDetection, ArmState, Estimate, Setpoint, StrategyState,
                Health, SimDrone, SimArm, Event, GrabberCommand)
