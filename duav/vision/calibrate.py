"""Camera calibration from checkerboard views -> OpenCV/ROS camera_info YAML.

    python -m duav.vision.calibrate --images 'dir/*.png' --board 9x6 --square 0.025 --out cam.yaml
    python -m duav.vision.calibrate --camera 0 --board 9x6 --square 0.025 --out cam.yaml

``--board`` counts INNER corners (columns x rows), ``--square`` is the square side in metres.
"""

from __future__ import annotations

import argparse
import glob
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from duav.vision.camera import CameraModel, CameraModelError

_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


class CalibrationError(RuntimeError):
    """Not enough usable views, or the images disagree in size."""


@dataclass(frozen=True)
class Calibration:
    camera: CameraModel
    rms_px: float
    n_views: int
    n_rejected: int


def parse_board(text: str) -> tuple[int, int]:
    try:
        c, r = (int(x) for x in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"board must look like 9x6, got {text!r}") from exc
    if c < 2 or r < 2:
        raise argparse.ArgumentTypeError("board needs at least 2x2 inner corners")
    return c, r


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 1, 2) float32 of a grey image, or None."""
    ok, corners = cv2.findChessboardCorners(
        gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _SUBPIX)


def calibrate(images: Iterable[np.ndarray], board: tuple[int, int], square_m: float,
              name: str = "camera", min_views: int = 4) -> Calibration:
    """Calibrate from BGR or grey images (all the same size)."""
    obj = np.zeros((board[0] * board[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:board[0], 0:board[1]].T.reshape(-1, 2) * square_m
    obj_pts, img_pts = [], []
    size: tuple[int, int] | None = None
    rejected = 0
    for img in images:
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim not in (2, 3):
            rejected += 1
            continue
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        s = (gray.shape[1], gray.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"image size {s} differs from the first image's {size}")
        c = find_corners(gray, board)
        if c is None:
            rejected += 1
            continue
        obj_pts.append(obj)
        img_pts.append(c)
    if size is None or len(obj_pts) < min_views:
        raise CalibrationError(f"only {len(obj_pts)} views with a {board[0]}x{board[1]} board "
                               f"found ({rejected} rejected); need {min_views}")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    cam = CameraModel(size[0], size[1], K, dist.ravel()[:5], name)
    return Calibration(cam, float(rms), len(obj_pts), rejected)


def _read_images(pattern: str) -> Iterable[np.ndarray]:
    for p in sorted(glob.glob(pattern)):
        img = cv2.imread(p, cv2.IMREAD_COLOR)
        if img is None:
            print(f"warning: cannot read {p}", file=sys.stderr)
            continue
        yield img


def _live(index: int, board: tuple[int, int], n: int, timeout_s: float,
          size: tuple[int, int] = (1280, 720)) -> list[np.ndarray]:
    cap = cv2.VideoCapture(index)
    if not cap.isOpened():
        raise CalibrationError(f"cannot open camera {index}")
    # Calibrate at the size the camera node captures (MJPG 1280x720 by default): the
    # intrinsics of another mode do not apply.
    cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*"MJPG"))
    cap.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
    views: list[np.ndarray] = []
    t_end = time.monotonic() + timeout_s
    last = 0.0
    try:
        while len(views) < n and time.monotonic() < t_end:
            ok, frame = cap.read()
            if not ok:
                continue
            now = time.monotonic()
            if now - last < 0.7:  # one view per ~0.7 s: move the board between views
                continue
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            if find_corners(gray, board) is not None:
                views.append(frame)
                last = now
                print(f"view {len(views)}/{n}")
    finally:
        cap.release()
    return views


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.vision.calibrate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="glob of checkerboard images (quote it)")
    src.add_argument("--camera", type=int, help="live camera index (cv2.VideoCapture)")
    ap.add_argument("--board", type=parse_board, default=(9, 6), help="inner corners, e.g. 9x6")
    ap.add_argument("--square", type=float, required=True, help="square side [m]")
    ap.add_argument("--out", type=Path, required=True, help="camera_info YAML to write")
    ap.add_argument("--name", default="camera", help="camera_name in the YAML")
    ap.add_argument("--views", type=int, default=20, help="live: views to collect")
    ap.add_argument("--size", type=parse_board, default=(1280, 720),
                    help="live: capture size WxH (the camera node's width x height)")
    ap.add_argument("--timeout", type=float, default=120.0, help="live: give up after [s]")
    args = ap.parse_args(argv)
    if not args.square > 0:
        ap.error("--square must be > 0")
    try:
        imgs = (_read_images(args.images) if args.images is not None
                else _live(args.camera, args.board, args.views, args.timeout, args.size))
        cal = calibrate(imgs, args.board, args.square, args.name)
    except (CalibrationError, CameraModelError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cal.camera.save(args.out)
    c = cal.camera
    print(f"{cal.n_views} views ({cal.n_rejected} rejected), RMS {cal.rms_px:.3f} px: "
          f"fx={c.fx:.2f} fy={c.fy:.2f} cx={c.cx:.2f} cy={c.cy:.2f} dist={np.round(c.dist, 5)}"
          f" -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
