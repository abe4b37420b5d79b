"""camera_sim renderer: ms per 1280x720 frame beside bare cv2 drawing of the marker.

Full frame = background + marker (blur 0-16 px) + noise + distortion.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from duav.bench.common import percentiles
from duav.geometry import R_from_rpy, exp_se3, make_T
from duav.sim.camera import RenderConfig, Renderer
from duav.vision.camera import CameraModel
from duav.vision.marker import load_marker


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (one core: 1)")


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(args.threads)
    n = 30 if args.smoke else args.frames
    cam, m = CameraModel.load(), load_marker()
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(n):
        d = rng.uniform(0.3, 1.2)
        T = make_T(R_from_rpy(np.pi + rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                              rng.uniform(-np.pi, np.pi)),
                   [rng.uniform(-0.2, 0.2) * d, rng.uniform(-0.1, 0.1) * d, d])
        blur_px = rng.uniform(0, 16)
        dv = blur_px * d / cam.fx
        poses.append((T, exp_se3(np.array([0, 0, 0, dv, 0.3 * dv, 0])) @ T))
    rows = []
    for scene in ("office", "distractors"):
        r = Renderer(RenderConfig(scene=scene), cam, m)
        r.render(*poses[0])
        full, sharp = [], []
        for T0, T1 in poses:
            t = time.perf_counter()
            r.render(T0, T1)
            full.append(time.perf_counter() - t)
        for T0, _ in poses:
            t = time.perf_counter()
            r.render(T0, noise=False)
            sharp.append(time.perf_counter() - t)
        # baseline: cv2 drawing of the bare marker (no distortion, blur, noise, lighting)
        base = []
        K = cam.K
        for T0, _ in poses:
            t = time.perf_counter()
            img = r.background.copy()
            for poly in m.half_polygons_m:
                p, _ = cv2.projectPoints(poly, cv2.Rodrigues(T0[:3, :3])[0], T0[:3, 3], K, None)
                cv2.fillPoly(img, [np.round(p.reshape(-1, 2)).astype(np.int32)], m.plate_bgr)
            uv, _ = cv2.projectPoints(m.dots_m, cv2.Rodrigues(T0[:3, :3])[0], T0[:3, 3], K, None)
            rad = int(round(cam.fx * m.dot_radius_m / T0[2, 3]))
            for u, v in uv.reshape(-1, 2):
                cv2.circle(img, (int(round(u)), int(round(v))), rad, m.dot_bgr, -1)
            base.append(time.perf_counter() - t)
        p_full, p_sharp, p_base = (percentiles(np.array(x) * 1e3) for x in (full, sharp, base))
        rows.append({"scene": scene, "case": "full: blur 0-16px + noise + distortion",
                     "p50_ms": p_full["p50"], "p99_ms": p_full["p99"],
                     "baseline_p50_ms": p_base["p50"], "ratio": p_full["p50"] / p_base["p50"]})
        rows.append({"scene": scene, "case": "sharp, no noise", "p50_ms": p_sharp["p50"],
                     "p99_ms": p_sharp["p99"], "baseline_p50_ms": p_base["p50"],
                     "ratio": p_sharp["p50"] / p_base["p50"]})
    return {"rows": rows, "frames": n, "threads": args.threads,
            "goal": "< 10 ms per frame on one core"}
