"""Set-point generator and reachable space (thesis 2.2.2, fig. 3.4): camera centring, follow
frames, Watch search, and no setpoint ever outside the reachable space (seeded property)."""

from __future__ import annotations

import numpy as np
import pytest

from duav.geometry import R_from_rpy, inv, make_T
from duav.strategy import (
    ReachableSpace,
    SetpointGenerator,
    Sphere,
    StrategyConfig,
    StrategyOperator,
    catch_error,
)
from duav.strategy.closed_loop import marker_pose

CFG = StrategyConfig()
COV = np.diag([0.01**2] * 3 + [0.003**2] * 3)


def test_default_reachable_space_matches_the_lwr4_conventions() -> None:
    s = ReachableSpace.from_config(CFG)
    sh = np.array([0.0, 0.0, 0.31])
    assert s.contains(sh + [0.77, 0, 0]) and not s.contains(sh + [0.79, 0, 0])
    assert not s.contains(sh + [0.2, 0, 0])  # inner sphere (the arm's own body)
    assert not s.contains(np.array([0.5, 0.0, 0.09]))  # floor
    assert s.contains(np.array([0.5, 0.0, 0.11]))
    assert s.contains(np.array(CFG.spot_position_m))
    assert not s.contains(np.array([np.nan, 0.0, 0.5]))
    assert s.signed_margin(sh + [0.70, 0, 0]) == pytest.approx(0.08)


def test_union_of_spheres() -> None:
    cfg = StrategyConfig(reach_spheres=(Sphere(center_m=(0, 0, 0.31), radius_m=0.78),
                                        Sphere(center_m=(0.8, 0, 0.5), radius_m=0.3)))
    s = ReachableSpace.from_config(cfg)
    assert s.contains(np.array([1.0, 0.0, 0.5]))
    assert not ReachableSpace.from_config(CFG).contains(np.array([1.0, 0.0, 0.5]))


def test_projection_lands_inside_and_is_radial_outside_the_outer_sphere() -> None:
    s = ReachableSpace.from_config(CFG)
    rng = np.random.default_rng(7)
    for _ in range(500):
        p = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 1.5])
        q = s.project(p)
        assert q is not None and s.contains(q)
        if s.contains(p):
            np.testing.assert_array_equal(q, p)
    p = np.array([1.5, 0.0, 0.31])
    np.testing.assert_allclose(s.project(p), [0.78 - 1e-3, 0, 0.31], atol=1e-12)


@pytest.mark.parametrize("frame", ["marker", "camera", "global"])
def test_follow_pose_centres_the_marker_on_the_optical_axis(frame: str) -> None:
    rng = np.random.default_rng(11)
    sp = SetpointGenerator(CFG)
    h_T_c = CFG.h_T_c()
    for _ in range(200):
        g_T_m = make_T(R_from_rpy(*rng.uniform(-0.4, 0.4, 3)) @ marker_pose(np.zeros(3))[:3, :3],
                       rng.uniform([0.6, -0.4, 0.3], [1.4, 0.4, 0.9]))
        g_T_h_now = CFG.g_T_spot()
        d = rng.uniform(0.2, 1.0)
        t = sp.follow(g_T_m, d, frame, g_T_h_now)
        np.testing.assert_allclose(t.g_T_h @ h_T_c, t.g_T_c, atol=1e-12)
        c_T_m = inv(t.g_T_c) @ g_T_m
        np.testing.assert_allclose(c_T_m[:3, 3], [0.0, 0.0, d], atol=1e-9)  # on the axis
        if frame == "marker":  # docking alignment: camera z = -marker z
            np.testing.assert_allclose(t.g_T_c[:3, 2], -g_T_m[:3, 2], atol=1e-12)
        else:  # image upright: camera x horizontal, camera y pointing down-ish
            assert abs(t.g_T_c[2, 0]) < 1e-9 and t.g_T_c[2, 1] <= 0.0
        if frame == "global":
            u = np.asarray(CFG.d_global_dir) / np.linalg.norm(CFG.d_global_dir)
            np.testing.assert_allclose(t.g_T_c[:3, 3], g_T_m[:3, 3] + d * u, atol=1e-12)


def test_default_camera_offset_puts_the_flange_above_the_camera() -> None:
    sp = SetpointGenerator(CFG)
    t = sp.follow(marker_pose(np.array([0.95, 0.0, 0.55])), 0.6, "global", None)
    np.testing.assert_allclose(t.g_T_c[:3, 3], [0.35, 0.0, 0.55], atol=1e-12)
    np.testing.assert_allclose(t.g_T_h[:3, 3], [0.35, 0.0, 0.61], atol=1e-12)
    np.testing.assert_allclose(t.g_T_h[:3, :3], CFG.g_T_spot()[:3, :3], atol=1e-12)


def test_watch_uses_the_closest_reachable_distance_on_the_line_of_sight() -> None:
    sp = SetpointGenerator(CFG)
    far = marker_pose(np.array([1.6, 0.1, 0.55]))
    t = sp.watch(far, "global", CFG.g_T_spot())
    assert t.found and t.method == "search"
    assert t.margin_m > CFG.reach_margin_m
    # one search step closer to the marker would leave the margin
    closer = sp.follow(far, t.d_m - CFG.d_search_step_m, "global", None)
    assert closer.margin_m <= CFG.reach_margin_m
    # camera axis still through the marker
    np.testing.assert_allclose((inv(t.g_T_c) @ far)[:2, 3], 0.0, atol=1e-9)
    # reachable at d_stalk: Watch uses exactly d_stalk
    mid = marker_pose(np.array([0.95, 0.0, 0.55]))
    assert sp.watch(mid, "global", None).d_m == pytest.approx(CFG.d_stalk_m)


def test_watch_falls_back_to_looking_from_the_current_position() -> None:
    sp = SetpointGenerator(CFG)
    above = marker_pose(np.array([0.0, 0.0, 2.0]))  # above the shoulder: global line fails
    t = sp.watch(above, "global", CFG.g_T_spot())
    assert t.found and t.method == "toward_base"  # ... the line toward the shoulder works
    assert (inv(t.g_T_c) @ above)[:2, 3] == pytest.approx([0.0, 0.0], abs=1e-9)
    above = marker_pose(np.array([4.0, 0.0, 0.5]))  # beyond d_watch_max on both lines
    t = sp.watch(above, "global", CFG.g_T_spot())
    assert not t.found and t.method == "look_at"
    assert sp.space.contains(t.g_T_h[:3, 3])
    view = above[:3, 3] - t.g_T_c[:3, 3]
    assert view @ t.g_T_c[:3, 2] / np.linalg.norm(view) == pytest.approx(1.0, abs=1e-9)


def test_dock_pose_has_zero_catch_error() -> None:
    rng = np.random.default_rng(3)
    sp = SetpointGenerator(CFG)
    for _ in range(50):
        g_T_m = make_T(R_from_rpy(*rng.uniform(-3, 3, 3)), rng.uniform(-1, 1, 3))
        pos, ang = catch_error(sp.dock(g_T_m).g_T_h, g_T_m)
        assert pos == pytest.approx(0.0, abs=1e-12) and ang == pytest.approx(0.0, abs=1e-6)


def test_catch_error_measures_position_and_tilt() -> None:
    g_T_m = marker_pose(np.array([0.7, 0.0, 0.5]))
    g_T_h = SetpointGenerator(CFG).dock(g_T_m).g_T_h.copy()
    g_T_h[:3, 3] += [0.003, 0.004, 0.0]
    pos, ang = catch_error(g_T_h, g_T_m)
    assert pos == pytest.approx(0.005)
    tilt = g_T_h @ make_T(R_from_rpy(0.1, 0.0, 0.0))
    assert catch_error(tilt, g_T_m)[1] == pytest.approx(0.1)
    roll = g_T_h @ make_T(R_from_rpy(0.0, 0.0, 1.0))  # about the grabber axis: no error
    assert catch_error(roll, g_T_m)[1] == pytest.approx(0.0, abs=1e-7)


def test_no_setpoint_ever_outside_the_reachable_space_random_marker_poses() -> None:
    """Property: random marker poses (anywhere, any orientation, jumping every 0.3 s), the
    arm following perfectly: every g_T_s and every target is inside the space."""
    rng = np.random.default_rng(2024)
    op = StrategyOperator(StrategyConfig(min_dwell_s=0.0, advance_hold_s=0.0))
    space = op.sp.space
    op.request({"cmd": "start"})
    g_T_h = CFG.g_T_spot()
    now = 1_000_000_000_000
    n_set = 0
    strategies = set()
    for k in range(2000):
        if k % 30 == 0:
            p = rng.uniform([-1.5, -1.5, -0.3], [2.0, 1.5, 1.8])
            g_T_m = make_T(R_from_rpy(*rng.uniform(-np.pi, np.pi, 3)), p)
            v = rng.normal(0, 0.1, 3)
        now += 10_000_000
        op.on_arm_state(now, g_T_h)
        op.on_estimate(now, g_T_m, v, COV, True, 0.05)
        out = op.step(now)
        strategies.add(out.strategy)
        if out.g_T_target is not None and out.target_method not in ("catch",):
            assert space.contains(out.g_T_target[:3, 3]), (out.strategy, out.target_method)
        if out.g_T_s is not None:
            n_set += 1
            assert space.contains(out.g_T_s[:3, 3]), (k, out.strategy, out.g_T_s[:3, 3])
            g_T_h = np.array(out.g_T_s)
    assert n_set > 1700
    assert len(strategies) >= 3  # the property covered several strategies


def test_one_point_margin_is_the_array_paths_to_the_bit() -> None:
    """signed_margin of one point takes a float path (a step asks for single points); it
    must give the array path's value exactly, inside, outside, at the floor, in an excluded
    sphere and for non-finite points (seeded)."""
    rng = np.random.default_rng(12)
    for space in (ReachableSpace.from_config(CFG), ReachableSpace.from_config(StrategyConfig(
            reach_spheres=(Sphere(center_m=(0, 0, 0.31), radius_m=0.78),
                           Sphere(center_m=(0.8, 0, 0.5), radius_m=0.3))))):
        P = np.concatenate([rng.uniform(-1.2, 1.2, (2000, 3)),
                            [[np.nan, 0, 0.5], [0.5, np.inf, 0.5], [0.3, 0.0, 0.1]]])
        batch = space.signed_margin(P)
        one = np.array([space.signed_margin(p) for p in P])
        assert np.array_equal(batch, one)  # -inf for the non-finite ones in both
        assert np.isneginf(one[-3]) and np.isneginf(one[-2])
        assert isinstance(space.signed_margin(P[0]), np.floating)
        assert (batch > 0).any() and (batch < 0).any()
