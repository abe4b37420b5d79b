"""Camera capture: OpenCV V4L2 (UVC webcams) or a video file, stamped at mid-exposure.

V4L2 buffers carry the driver's timestamp on CLOCK_MONOTONIC, which OpenCV's V4L2 backend
returns as ``CAP_PROP_POS_MSEC``; it is mapped to the wall clock (``time.time_ns``) and half
the exposure is subtracted, so ``stamp_ns`` is the middle of the exposure as the rest of
duav expects.  A buffer time that is not plausibly monotonic (another backend, a driver
without timestamps) falls back to the read time, counted as ``stamp_fallback``.
A read that fails means the device went away: :class:`DeviceNotConnectedError` (the node
reconnects).  A missing device or calibration is a clear error at :meth:`Camera.connect`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from duav.devices.camera.config import CameraConfig
from duav.devices.errors import (
    CalibrationMissingError,
    DeviceAlreadyConnectedError,
    DeviceNotConnectedError,
    DeviceNotFoundError,
)
from duav.vision.camera import CameraModel, CameraModelError


@dataclass
class Frame:
    """One frame, ``stamp_ns`` mid-exposure on the wall clock: ``bgr`` (H, W, 3) uint8
    pixels, or with ``passthrough_jpeg`` the camera's JPEG bytes in ``jpeg`` (``bgr`` None)."""

    bgr: np.ndarray | None
    stamp_ns: int
    read_ns: int
    index: int
    jpeg: bytes | None = None


@dataclass
class CameraStats:
    frames: int = 0
    stamp_fallback: int = 0
    file_loops: int = 0
    settings: dict[str, float | str] = field(default_factory=dict)


def mid_exposure_stamp(buffer_ms: float, read_mono_ns: int, read_wall_ns: int,
                       exposure_s: float, offset_s: float = 0.0) -> tuple[int, bool]:
    """Wall-clock ns of mid-exposure from a V4L2 buffer time (CLOCK_MONOTONIC, ms): the
    buffer time on the wall clock minus half the exposure minus ``offset_s``.

    Returns ``(stamp_ns, from_buffer)``; a buffer time that is not within the last second
    before the read (no driver timestamp, another clock) falls back to the read time.
    """
    buf_ns = int(round(buffer_ms * 1e6))
    from_buffer = 0 <= read_mono_ns - buf_ns < 1_000_000_000
    mono = buf_ns if from_buffer else read_mono_ns
    stamp = mono + (read_wall_ns - read_mono_ns) - int(round((0.5 * exposure_s + offset_s) * 1e9))
    return stamp, from_buffer


def load_calibration(path: str, width: int, height: int) -> CameraModel:
    """The camera's calibration, checked against the capture size."""
    if not Path(path).is_file():
        raise CalibrationMissingError(
            f"camera calibration {path!r} is missing: make it with python -m "
            f"duav.vision.calibrate --camera 0 --board 9x6 --square 0.025 --out {path} "
            "(docs/hardware.md)")
    try:
        cam = CameraModel.load(path)
    except CameraModelError as exc:
        raise CalibrationMissingError(f"camera calibration unusable: {exc}") from None
    if (cam.width, cam.height) != (width, height):
        raise CalibrationMissingError(
            f"{path}: calibrated at {cam.width}x{cam.height} but the camera delivers "
            f"{width}x{height}; calibrate at the capture size")
    return cam


class Camera:
    """One camera (see the module docstring)."""

    def __init__(self, cfg: CameraConfig) -> None:
        self.cfg = cfg
        self.cap: cv2.VideoCapture | None = None
        self.stats = CameraStats()
        self.model: CameraModel | None = None
        self._next_due_ns = 0
        self._index = 0
        self._file_fps = cfg.fps

    @property
    def is_connected(self) -> bool:
        return self.cap is not None

    @property
    def exposure_s(self) -> float:
        c = self.cfg
        return c.exposure_s if c.exposure_s is not None else c.assumed_exposure_s

    def connect(self) -> None:
        """Open and configure the source, check the calibration (raises DeviceError)."""
        if self.cap is not None:
            raise DeviceAlreadyConnectedError(f"camera {self.cfg.source} is already open")
        cap = self._open_file() if self.cfg.is_file() else self._open_v4l2()
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        try:
            self.model = load_calibration(self.cfg.camera_file, w, h)
        except CalibrationMissingError:
            cap.release()
            raise
        self.cap = cap
        self._next_due_ns = time.monotonic_ns()

    def _open_v4l2(self) -> cv2.VideoCapture:
        c = self.cfg
        src: int | str = int(c.source) if c.source.isdigit() else c.source
        if isinstance(src, str) and not os.path.exists(src):
            raise DeviceNotFoundError(
                f"camera {src!r} does not exist: is it plugged in? (v4l2-ctl --list-devices; "
                "a udev rule can name it, docs/hardware.md)")
        if isinstance(src, str) and not os.access(src, os.R_OK | os.W_OK):
            raise DeviceNotFoundError(
                f"camera {src!r}: permission denied; add this user to group 'video' or install "
                "the udev rule in docs/hardware.md")
        cap = cv2.VideoCapture(src, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise DeviceNotFoundError(f"camera {src!r}: OpenCV's V4L2 backend cannot open it "
                                      "(in use by another program?)")
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*c.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, c.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, c.height)
        cap.set(cv2.CAP_PROP_FPS, c.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, c.buffer_size)
        if c.passthrough_jpeg:
            if c.fourcc != "MJPG":
                cap.release()
                raise DeviceNotFoundError(f"camera {src!r}: passthrough_jpeg needs fourcc MJPG, "
                                          f"not {c.fourcc}")
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # V4L2: the MJPEG buffer as it came
        if c.exposure_s is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 menu: 1 = manual
            cap.set(cv2.CAP_PROP_EXPOSURE, c.exposure_s * 1e4)  # UVC: units of 100 us
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        self.stats.settings = {
            "fourcc": "".join(chr((fourcc >> (8 * i)) & 0xFF) for i in range(4)),
            "width": cap.get(cv2.CAP_PROP_FRAME_WIDTH),
            "height": cap.get(cv2.CAP_PROP_FRAME_HEIGHT), "fps": cap.get(cv2.CAP_PROP_FPS),
            "exposure": cap.get(cv2.CAP_PROP_EXPOSURE)}
        return cap

    def _open_file(self) -> cv2.VideoCapture:
        src = self.cfg.source
        if not Path(src).is_file():
            raise DeviceNotFoundError(f"camera file {src!r} does not exist")
        cap = cv2.VideoCapture(src)
        if not cap.isOpened():
            cap.release()
            raise DeviceNotFoundError(f"camera file {src!r}: OpenCV cannot decode it")
        if self.cfg.passthrough_jpeg:
            cap.set(cv2.CAP_PROP_FORMAT, -1)  # FFMPEG: the stream's packets (MJPEG: JPEGs)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self._file_fps = fps if 0 < fps <= 240 else self.cfg.fps
        self.stats.settings = {"fps": self._file_fps,
                               "width": cap.get(cv2.CAP_PROP_FRAME_WIDTH),
                               "height": cap.get(cv2.CAP_PROP_FRAME_HEIGHT)}
        return cap

    def disconnect(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None

    def read(self, timeout_s: float = 0.05) -> Frame | None:
        """The next frame, or None if none is due within ``timeout_s`` (file pacing)."""
        cap = self.cap
        if cap is None:
            raise DeviceNotConnectedError(f"camera {self.cfg.source} is not open")
        if self.cfg.is_file():
            return self._read_file(cap, timeout_s)
        ok, img = cap.read()
        read_mono, read_wall = time.monotonic_ns(), time.time_ns()
        if not ok or img is None:
            raise DeviceNotConnectedError(f"camera {self.cfg.source}: read failed (unplugged?)")
        stamp, from_buffer = mid_exposure_stamp(
            cap.get(cv2.CAP_PROP_POS_MSEC), read_mono, read_wall,
            self.exposure_s, self.cfg.stamp_offset_s)
        self.stats.stamp_fallback += not from_buffer
        return self._frame(img, stamp, read_wall)

    def _read_file(self, cap: cv2.VideoCapture, timeout_s: float) -> Frame | None:
        wait_ns = self._next_due_ns - time.monotonic_ns()
        if wait_ns > timeout_s * 1e9:
            time.sleep(timeout_s)
            return None
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)
        self._next_due_ns = max(self._next_due_ns + int(1e9 / self._file_fps),
                                time.monotonic_ns() - int(1e9 / self._file_fps))
        ok, img = cap.read()
        if not ok:
            if not self.cfg.loop:
                raise DeviceNotConnectedError(f"camera file {self.cfg.source}: end of file")
            self.disconnect()  # start again from the top (the file may have gone: an error)
            self.stats.file_loops += 1
            self.cap = self._open_file()
            ok, img = self.cap.read()
            if not ok:
                raise DeviceNotConnectedError(f"camera file {self.cfg.source}: no frames")
        now = time.time_ns()
        return self._frame(img, now - int(self.cfg.file_delay_s * 1e9), now)

    def _frame(self, img: np.ndarray, stamp_ns: int, read_ns: int) -> Frame:
        self._index += 1
        self.stats.frames += 1
        if self.cfg.passthrough_jpeg:
            raw = np.ascontiguousarray(img).tobytes()
            if raw[:2] != b"\xff\xd8":
                raise DeviceNotConnectedError(f"camera {self.cfg.source}: passthrough frame "
                                              "is not a JPEG (is the format MJPG?)")
            return Frame(None, stamp_ns, read_ns, self._index, jpeg=raw)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return Frame(np.ascontiguousarray(img), stamp_ns, read_ns, self._index)

    def counters(self) -> dict[str, int]:
        return {"frames": self.stats.frames, "stamp_fallback": self.stats.stamp_fallback,
                "file_loops": self.stats.file_loops}
