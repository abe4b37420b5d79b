"""Issue 14 item 4: the lean tracked path (``VisionConfig.roi_lean``, ``MarkerPipeline._track``).

Seeded moving-marker sequences with known truth. On every tracked frame the lean path runs
from the same tracking state as the general ROI search (``roi_lean=False``) and as the full
frame: the same outcome and the same pose to a tight tolerance (it measures the same dots with
the same functions; only what it skips differs), and a frame it cannot decide cleanly goes to
the general search, whose answer is then the frame's."""

import math

import numpy as np
import pytest

from duav.bench.vision import _graze_one_dot, _pose, is_wrong_absolute
from duav.geometry import exp_se3
from duav.sim.camera import RenderConfig, Renderer
from duav.vision import pose as pnp
from duav.vision.detector import MarkerPipeline, VisionConfig


def _state(det: MarkerPipeline) -> tuple:
    return (det._last_pts, det._prev_pts, det._last_T, det._prev_T, det._last_info)


def _set_state(det: MarkerPipeline, st: tuple) -> None:
    det._last_pts, det._prev_pts, det._last_T, det._prev_T, det._last_info = st


def _sequences(cam, marker, seed: int, n_seq: int, n_frames: int, occlude: bool = False):
    """(frame, truth) of moving-marker sequences (30 fps, up to 0.3 m/s and 40 deg/s)."""
    r = Renderer(RenderConfig(scene="office", seed=seed), cam, marker)
    rng = np.random.default_rng(seed)
    for _ in range(n_seq):
        T = _pose(rng, 0.35, 1.1, 35.0)
        xi = np.concatenate([rng.uniform(-1, 1, 3) * math.radians(40.0) / 30.0,
                             rng.uniform(-1, 1, 3) * 0.3 / 30.0 / math.sqrt(3)])
        step = exp_se3(xi)
        frames = []
        for k in range(n_frames):
            occ = [_graze_one_dot(r, T, rng)] if occlude and k == n_frames - 1 else []
            frames.append((r.render(T, occluders=occ).copy(), T.copy()))
            T = T @ step
        yield frames


@pytest.mark.parametrize("seed", [31, 32])
def test_lean_path_gives_the_general_and_the_full_frame_pose(cam, marker, seed):
    lean = MarkerPipeline(VisionConfig(), cam, marker)
    general = MarkerPipeline(VisionConfig(roi_lean=False), cam, marker)
    full = MarkerPipeline(VisionConfig(roi_tracking=False), cam, marker)
    n_lean = 0
    for frames in _sequences(cam, marker, seed, 4, 8):
        lean.reset_tracking()
        for img, T in frames:
            st = _state(lean)
            n0 = lean.roi_lean_frames
            a = lean.process(img)
            _set_state(general, st)
            b = general.process(img)
            c = full.process(img)
            assert a.ok == b.ok == c.ok
            if not a.ok:
                continue
            assert not is_wrong_absolute(T, a.c_T_m)
            if lean.roi_lean_frames == n0:
                # the first frame of a sequence (a full-frame search), or handed over (moved
                # more than the tracked-order bound before the velocity is known): the
                # general search's own answer
                dt, dr = pnp.pose_errors(b.c_T_m, a.c_T_m)
                assert dt < 1e-9 and dr < 1e-9
                continue
            n_lean += 1
            # the lean crop is the dots' and the plate's, smaller than the predicted ROI
            assert a.roi is not None and a.roi[2] * a.roi[3] < b.roi[2] * b.roi[3]
            # the same dots measured by the same functions: the same centres and the same fit
            np.testing.assert_allclose(a.image_points, b.image_points, rtol=0, atol=1e-9)
            rng_m = float(np.linalg.norm(T[:3, 3]))
            dt, dr = pnp.pose_errors(b.c_T_m, a.c_T_m)
            assert dt < 1e-7 * rng_m and dr < 1e-7
            # the full frame's fit starts elsewhere (no previous pose) and converges to within
            # 2e-5 x range / 1e-4 rad (the pose's own noise here: ~3e-4 x range, ~2e-3 rad)
            dt, dr = pnp.pose_errors(c.c_T_m, a.c_T_m)
            assert dt < 2e-5 * rng_m and dr < 1e-4
            np.testing.assert_allclose(a.cov, b.cov, rtol=1e-5, atol=1e-14)
    assert n_lean >= 20 and lean.roi_lean_handovers <= 4


def test_a_frame_the_lean_path_cannot_decide_goes_to_the_general_search(cam, marker):
    """The last frame of each sequence has one dot grazed by an occluder: the lean path hands
    it over, and the frame's outcome is the general ROI search's (with its full-frame
    fallback), never a lean guess."""
    lean = MarkerPipeline(VisionConfig(), cam, marker)
    general = MarkerPipeline(VisionConfig(roi_lean=False), cam, marker)
    n_handed = 0
    for frames in _sequences(cam, marker, 33, 6, 5, occlude=True):
        lean.reset_tracking()
        for img, T in frames:
            st = _state(lean)
            h0 = lean.roi_lean_handovers
            a = lean.process(img)
            _set_state(general, st)
            b = general.process(img)
            assert (a.ok, a.reason) == (b.ok, b.reason)
            if a.ok:
                assert not is_wrong_absolute(T, a.c_T_m)
            if lean.roi_lean_handovers > h0:
                n_handed += 1
                if a.ok:
                    dt, dr = pnp.pose_errors(b.c_T_m, a.c_T_m)
                    assert dt < 1e-9 and dr < 1e-9  # the general search's own pose
    assert n_handed >= 3
