"""The camera driver with a generated video file; errors for a missing device or calibration."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from duav.devices.camera import Camera, CameraConfig
from duav.devices.camera.capture import mid_exposure_stamp
from duav.devices.errors import CalibrationMissingError, DeviceError, DeviceNotFoundError
from tests.fixtures.video import frame_index, write_calibration, write_video


@pytest.fixture
def video(tmp_path: Path) -> tuple[Path, Path]:
    return write_video(tmp_path / "v.avi"), write_calibration(tmp_path / "cam.yaml")


def test_file_source_delivers_every_frame_paced_and_stamped(video: tuple[Path, Path]) -> None:
    v, cal = video
    cam = Camera(CameraConfig(source=str(v), camera_file=str(cal), file_delay_s=0.05,
                              loop=True))
    cam.connect()
    frames = []
    t0 = time.monotonic()
    deadline = t0 + 10
    while len(frames) < 60 and time.monotonic() < deadline:
        f = cam.read(0.05)
        if f is not None:
            frames.append(f)
    elapsed = time.monotonic() - t0
    cam.disconnect()
    assert len(frames) == 60
    assert frames[0].bgr.shape == (240, 320, 3) and frames[0].bgr.dtype == np.uint8
    idx = [frame_index(f.bgr, 320) for f in frames]
    assert idx == [i % 45 for i in range(60)]  # every frame, in order, then looped
    assert cam.stats.file_loops == 1
    assert 59 / 30 * 0.9 < elapsed < 59 / 30 + 1.5  # paced at the file's 30 fps
    delays = [(f.read_ns - f.stamp_ns) / 1e6 for f in frames]
    assert np.allclose(delays, 50.0, atol=0.01)
    assert all(b.stamp_ns > a.stamp_ns for a, b in zip(frames, frames[1:], strict=False))


def test_v4l2_buffer_time_maps_to_mid_exposure_on_the_wall_clock() -> None:
    read_mono, read_wall = 5_000_000_000, 1_700_000_000_000_000_000
    # buffer stamped 12.5 ms before the read, 10 ms exposure, 2 ms measured extra delay
    stamp, ok = mid_exposure_stamp(4987.5, read_mono, read_wall, 0.010, 0.002)
    assert ok and stamp == read_wall - 12_500_000 - 5_000_000 - 2_000_000
    # no driver timestamp (0) or another clock: fall back to the read time
    stamp, ok = mid_exposure_stamp(0.0, read_mono, read_wall, 0.010)
    assert not ok and stamp == read_wall - 5_000_000


def test_missing_device_is_a_clear_error(tmp_path: Path) -> None:
    cam = Camera(CameraConfig(source="/dev/video_duav_none", camera_file=str(tmp_path / "c")))
    with pytest.raises(DeviceNotFoundError, match="video_duav_none.*plugged in"):
        cam.connect()


def test_missing_or_mismatched_calibration_is_a_clear_error(
        video: tuple[Path, Path], tmp_path: Path) -> None:
    v, _ = video
    cam = Camera(CameraConfig(source=str(v), camera_file=str(tmp_path / "nope.yaml")))
    with pytest.raises(CalibrationMissingError, match="nope.yaml.*duav.vision.calibrate"):
        cam.connect()
    other = write_calibration(tmp_path / "big.yaml", 640, 480)
    cam = Camera(CameraConfig(source=str(v), camera_file=str(other)))
    with pytest.raises(CalibrationMissingError, match="640x480 but the camera delivers 320x240"):
        cam.connect()
    assert not cam.is_connected


def test_a_source_that_goes_away_raises_and_reconnects(video: tuple[Path, Path]) -> None:
    v, cal = video
    cam = Camera(CameraConfig(source=str(v), camera_file=str(cal)))
    cam.connect()
    gone = v.with_suffix(".gone")
    v.rename(gone)  # the open capture keeps reading; at the end it cannot start again
    deadline = time.monotonic() + 10
    with pytest.raises(DeviceError):
        while time.monotonic() < deadline:
            cam.read(0.05)
    cam.disconnect()
    with pytest.raises(DeviceNotFoundError):
        cam.connect()
    gone.rename(v)
    cam.connect()
    assert cam.read(0.5) is not None or cam.read(0.5) is not None


def test_mjpeg_frames_pass_through_undecoded(video: tuple[Path, Path]) -> None:
    from schemas import Image, decode, encode

    v, cal = video
    cam = Camera(CameraConfig(source=str(v), camera_file=str(cal), passthrough_jpeg=True))
    cam.connect()
    frames = []
    deadline = time.monotonic() + 10
    while len(frames) < 10 and time.monotonic() < deadline:
        f = cam.read(0.05)
        if f is not None:
            frames.append(f)
    cam.disconnect()
    assert len(frames) == 10 and all(f.bgr is None and f.jpeg[:2] == b"\xff\xd8" for f in frames)
    msgs = [decode(encode(Image.from_jpeg(f.jpeg, f.stamp_ns)), Image) for f in frames]
    assert all(m.encoding == "jpeg" for m in msgs)
    assert [frame_index(m.pixels(), 320) for m in msgs] == list(range(10))
    assert len(frames[0].jpeg) < 320 * 240 * 3 / 4  # compressed on the wire
