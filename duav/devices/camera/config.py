"""Configuration of the camera driver (a V4L2/UVC device or a video file)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator


class CameraConfig(BaseModel):
    """A UVC camera through OpenCV's V4L2 backend, or a video file played at its frame rate.

    ``source``: ``/dev/video0`` (or a udev name such as ``/dev/duav_camera``), a device index
    (``0``), or a video file (``kind: file``, or any path not under ``/dev``).
    Stamps: mid-exposure on the wall clock = the driver's buffer time (V4L2, monotonic)
    - ``exposure_s``/2 - ``stamp_offset_s``; a file's frames are stamped when read minus
    ``file_delay_s``.
    """

    model_config = ConfigDict(extra="forbid")
    source: str = "/dev/video0"
    kind: Literal["auto", "v4l2", "file"] = "auto"
    camera_file: str = Field(default="calib/camera.yaml",
                             description="calibration written by python -m duav.vision.calibrate")
    width: int = Field(default=1280, ge=16, le=8192)
    height: int = Field(default=720, ge=16, le=8192)
    fps: float = Field(default=30.0, gt=0.0, le=240.0)
    fourcc: str = Field(default="MJPG", description="pixel format asked of the camera")
    buffer_size: int = Field(default=1, ge=1, le=32, description="driver buffers (1: newest)")
    passthrough_jpeg: bool = Field(
        default=False, description="publish the camera's MJPEG frames as they come (Image "
        "encoding jpeg, no decode here; vision decodes) instead of decoded BGR")
    exposure_s: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="set a manual exposure (auto exposure off); None: leave auto exposure")
    assumed_exposure_s: float = Field(
        default=0.010, ge=0.0, le=1.0,
        description="exposure used for the mid-exposure stamp when exposure_s is None")
    stamp_offset_s: float = Field(
        default=0.0, ge=-0.5, le=0.5,
        description="further delay subtracted from each stamp (the camera-IMU time offset "
        "measured on a recorded run, docs/hardware.md)")
    reconnect_period_s: float = Field(default=1.0, gt=0.0, le=60.0)
    loop: bool = Field(default=True, description="file: start again at the end")
    file_delay_s: float = Field(default=0.0, ge=0.0, le=2.0,
                                description="file: stamp = read time minus this")

    @field_validator("fourcc")
    @classmethod
    def _fourcc(cls, v: str) -> str:
        if len(v) != 4 or not v.isascii():
            raise ValueError(f"fourcc must be 4 ASCII characters (MJPG, YUYV), got {v!r}")
        return v

    def is_file(self) -> bool:
        if self.kind != "auto":
            return self.kind == "file"
        return not (self.source.isdigit() or self.source.startswith("/dev/"))
