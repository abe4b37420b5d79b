"""The recorder's cost per raw 720p camera frame, by the way it is stored, interleaved.

* ``jpeg``        -- the normal path: decode, JPEG q90, write into a zstd chunk (the recorder's
  default) -- the baseline;
* ``raw_plain``   -- the path taken while the recorder is behind: the frame as it came, its
  chunk written without compression (:class:`duav.runtime.recording.MessageRecorder`);
* ``raw_zstd``    -- the naive alternative: the raw frame into a zstd chunk (level 3, what the
  mcap writer uses);
* ``raw_lz4``     -- the raw frame into an lz4 chunk.

Each round writes ``--frames`` rendered frames (the office scene with sensor noise, as
``camera_sim`` renders them; 200 Hz IMU-size messages between them) through each path in
turn, to a file of its own in a temporary folder (page cache, then fsync outside the
timing), and times the whole write loop per frame (the chunk compressions included).  The
spread is over rounds.  ``python -m duav.bench recorder_write [--rounds 7 --frames 30]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

PATHS = ("jpeg", "raw_plain", "raw_zstd", "raw_lz4")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--frames", type=int, default=30, help="frames per path per round")


def _payloads(n: int) -> tuple[list[bytes], bytes]:
    from duav.sim.camera import RenderConfig, Renderer
    from duav.vision import CameraModel, load_marker
    from schemas import Image, ImuSample, encode

    r = Renderer(RenderConfig(scene="office", seed=1), CameraModel.load(), load_marker())
    frames = [encode(Image(stamp_ns=i + 1, seq=i + 1, data=r.render(None).copy()),
                     pub_ns=i + 1) for i in range(min(n, 8))]
    small = encode(ImuSample(stamp_ns=1, seq=1, accel_i=np.zeros(3), gyro_i=np.zeros(3),
                             q_w_i=np.array([1.0, 0, 0, 0])), pub_ns=1)
    return [frames[i % len(frames)] for i in range(n)], small


def _one(path_kind: str, frames: list[bytes], small: bytes, out: Path) -> tuple[float, int]:
    """(seconds per frame, bytes on disk per frame) of one path over ``frames``."""
    from duav.runtime.recording import Backlog, ImageCompressor, MessageRecorder, SplitRecorder

    comp = {"raw_lz4": "lz4"}.get(path_kind, "zstd")
    rec = SplitRecorder(out, reserve_mb=0, split_mb=None, compression=comp)
    images = None if path_kind in ("raw_zstd", "raw_lz4") else ImageCompressor("jpeg", 90)
    mrec = MessageRecorder(rec, images, Backlog(1))
    behind = 1 if path_kind == "raw_plain" else 0  # backlog bytes: 1 -> behind
    t0 = time.perf_counter()
    ns = 1
    for f in frames:
        for _ in range(6):  # ~200 Hz IMU between 30 fps frames
            ns += 1
            mrec.write("duav/imu", small, ns, behind)
        ns += 1
        mrec.write("duav/camera/image", f, ns, behind)
    rec.close()
    dt = time.perf_counter() - t0
    size = out.stat().st_size
    with open(out, "rb") as fh:
        os.fsync(fh.fileno())
    return dt / len(frames), size // len(frames)


def run(args: argparse.Namespace) -> dict[str, Any]:
    rounds, n = (2, 6) if args.smoke else (args.rounds, args.frames)
    frames, small = _payloads(n)
    tmp = Path(tempfile.mkdtemp(prefix="duav-recwrite-"))
    per: dict[str, list[float]] = {k: [] for k in PATHS}
    size: dict[str, int] = {}
    try:
        for r in range(rounds):
            order = PATHS if r % 2 == 0 else PATHS[::-1]  # interleaved, alternating order
            for k in order:
                dt, b = _one(k, frames, small, tmp / f"{k}-{r}.mcap")
                per[k].append(dt * 1e3)
                size[k] = b
                (tmp / f"{k}-{r}.mcap").unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    base = float(np.median(per["jpeg"]))
    rows = [{"path": k, "ms_per_frame_p50": round(float(np.median(v)), 2),
             "ms_min": round(float(np.min(v)), 2), "ms_max": round(float(np.max(v)), 2),
             "vs_jpeg": round(float(np.median(v)) / base, 2),
             "mb_per_frame": round(size[k] / 1e6, 3)} for k, v in per.items()]
    return {"rows": rows, "rounds": rounds, "frames_per_round": n,
            "loadavg": os.getloadavg(), "per_round_ms": per}
