"""Grabber physics: grab decided on truth, the held drone moves with the flange (and its IMU
sees it), a release sends it on a seeded flight and back."""

from __future__ import annotations

import math

import numpy as np

from duav.geometry import R_from_rpy, exp_so3, inv, log_so3, make_T
from duav.sim.drone import GRAVITY_MPS2, DroneConfig
from duav.sim.grabber import DockedDrone, GrabberConfig, ReturnFlightConfig, seated
from duav.strategy.catch import catch_error
from duav.strategy.setpoint import dock_pose

T0 = 10**12
HOVER = (0.76, 0.0, 0.45)


def _drone(**kw: object) -> DockedDrone:
    """A drone under a grabber that is on from the start (a permanent magnet)."""
    cfg = DroneConfig(motion="hover", center_g=HOVER, gust_amplitude_m=0.0, seed=5)
    return DockedDrone(cfg, GrabberConfig(**{"engaged_at_start": True, **kw}),
                       ReturnFlightConfig(), t0_ns=T0)


def _approach(d: DockedDrone, offset_m: np.ndarray, steps: int = 100) -> None:
    """Flange truth at 100 Hz moving straight onto the dock pose of the marker + offset."""
    target = dock_pose(d.free.truth(T0).g_T_m, 0.0)
    target[:3, 3] += offset_m
    start = target.copy()
    start[:3, 3] -= 0.10 * target[:3, 2]
    for k in range(steps + 1):
        s = min(k / (steps - 20), 1.0)
        T = start.copy()
        T[:3, 3] = (1 - s) * start[:3, 3] + s * target[:3, 3]
        t = T0 + k * 10_000_000
        d.on_flange(t, T)
        d.truth(t + 2_000_000)


def test_grab_is_decided_on_truth_within_the_grabber_tolerance() -> None:
    hit = _drone()
    _approach(hit, np.array([0.0, 0.006, 0.0]))  # ends 6 mm off the marker: within 1 cm
    assert hit.attached and hit.grabs == 1
    t = T0 + 2_000_000_000
    hit.on_flange(t - 1_000_000, hit.track._s[-1][1])
    tr = hit.truth(t)
    g_T_h = hit.track._s[-1][1]
    pe, ae = catch_error(g_T_h, tr.g_T_m)
    assert pe < 1e-6 and ae < 1e-6  # the magnet seated it on the dock pose

    miss = _drone()
    _approach(miss, np.array([0.0, 0.015, 0.0]))  # 1.5 cm off: the grab misses
    assert not miss.attached and miss.grabs == 0
    assert np.allclose(miss.truth(T0 + 3_000_000_000).g_T_m[:3, 3],
                       miss.free.truth(T0 + 3_000_000_000).g_T_m[:3, 3])

    off = _drone(engaged_at_start=False)
    _approach(off, np.zeros(3))  # exactly on it, but the magnet is off
    assert not off.attached


def test_the_magnet_switched_on_at_the_grab_holds_only_then() -> None:
    d = _drone(engaged_at_start=False)  # the strategy's grabber: open until it grabs
    _approach(d, np.array([0.004, 0.0, 0.0]))  # on the marker (4 mm), the magnet off
    assert not d.attached
    t = T0 + 1_010_000_000
    d.command(True, t)  # the grab
    d.on_flange(t, d.track._s[-1][1])
    d.truth(t + 2_000_000)
    assert d.attached and d.grabs == 1
    late = _drone(engaged_at_start=False)
    _approach(late, np.zeros(3))
    far = late.track._s[-1][1].copy()
    far[:3, 3] -= 0.03 * far[:3, 2]  # the flange already 3 cm back when the magnet goes on
    late.on_flange(T0 + 1_010_000_000, far)
    late.command(True, T0 + 1_010_000_000)
    late.truth(T0 + 1_012_000_000)
    assert not late.attached and late.grabs == 0


def test_seated_keeps_roll_and_puts_the_marker_on_the_dock_point() -> None:
    h_T_m = make_T(R_from_rpy(math.pi + 0.1, 0.05, 0.7), np.array([0.004, -0.003, 0.002]))
    s = seated(h_T_m, 0.0)
    assert np.allclose(s[:3, 2], [0.0, 0.0, -1.0]) and np.allclose(s[:3, 3], 0.0)
    # the rotation applied is the smallest one: the marker x axis stays near where it was
    assert float(np.linalg.norm(log_so3(h_T_m[:3, :3].T @ s[:3, :3]))) < 0.12


def test_held_drone_moves_with_the_flange_and_its_imu_sees_it() -> None:
    d = _drone()
    _approach(d, np.zeros(3))
    assert d.attached
    g_T_h0 = d.track._s[-1][1].copy()
    h_T_i = inv(g_T_h0) @ d.truth(T0 + 1_020_000_000).g_T_i
    # the arm swings the drone: 5 cm, 0.5 Hz along y of g, and yaws 0.2 rad about flange z
    A, w = 0.05, 2 * math.pi * 0.5

    def flange(t_s: float) -> np.ndarray:
        T = g_T_h0.copy()
        T[:3, :3] = T[:3, :3] @ exp_so3(np.array([0.0, 0.0, 0.2 * math.sin(w * t_s)]))
        T[1, 3] += A * math.sin(w * t_s)
        return T

    t_start = T0 + 1_100_000_000
    errs_f, errs_w, errs_p = [], [], []
    for k in range(400):  # 2 s of 200 Hz IMU samples, flange truth at 100 Hz, 3 ms late
        t = t_start + k * 5_000_000
        if k % 2 == 0:
            d.on_flange(t - 3_000_000, flange((t - 3_000_000 - t_start) * 1e-9))
        tr = d.truth(t)
        ts = (t - t_start) * 1e-9
        g_T_i = flange(ts) @ h_T_i
        # expected specific force: numerical second derivative of the true IMU position
        h = 1e-3
        p = [(flange(ts + j * h) @ h_T_i)[:3, 3] for j in (-1, 0, 1)]
        a = (p[0] - 2 * p[1] + p[2]) / h**2
        f = g_T_i[:3, :3].T @ (a + np.array([0.0, 0.0, GRAVITY_MPS2]))
        if k > 20:  # past the start of the swing (the fit window holds the rest before it)
            errs_p.append(np.linalg.norm(tr.g_T_i[:3, 3] - g_T_i[:3, 3]))
            errs_f.append(np.linalg.norm(tr.f_i - f))
            Rm, Rp = flange(ts - h)[:3, :3], flange(ts + h)[:3, :3]
            om_h = log_so3(Rm.T @ Rp) / (2 * h)
            errs_w.append(np.linalg.norm(tr.omega_i - h_T_i[:3, :3].T @ om_h))
    assert max(errs_p) < 1e-3  # follows the flange (to the extrapolation of 3 ms)
    # the accelerometer sees the swing (peak 0.5 m/s^2 plus the lever arm) within a few %
    assert np.median(errs_f) < 0.03 and max(errs_f) < 0.1
    assert max(errs_w) < 0.03  # the gyro sees the yaw (peak 0.63 rad/s)


def test_the_grab_snap_is_an_impulse_the_imu_integrates() -> None:
    """At the grab the drone's velocity jumps from its own (hover: 0) to the flange's: the
    acceleration of that tick carries the step, so an IMU integrating it keeps the right
    velocity (the fusion coasting on it after the grab had drifted at the flange's speed)."""
    d = _drone()
    target = dock_pose(d.free.truth(T0).g_T_m, 0.0)
    start = target.copy()
    start[:3, 3] -= 0.10 * target[:3, 2]
    v_flange = 0.15  # m/s along the flange z, still moving through the dock pose
    t_prev, v_int, grab_tick = None, None, None
    for k in range(200):
        t = T0 + k * 5_000_000  # 200 Hz, the IMU's rate
        T = start.copy()
        T[:3, 3] = start[:3, 3] + v_flange * (k * 0.005) * target[:3, 2]
        d.on_flange(t, T)
        tr = d.truth(t + 1_000_000)
        if t_prev is not None and v_int is not None:
            v_int = v_int + tr.a_g * (tr.stamp_ns - t_prev) * 1e-9
        if d.attached and grab_tick is None:
            grab_tick = k
            assert v_int is not None
            # the tick's acceleration integrates to the step (free hover: 0 before)
            assert np.linalg.norm(v_int - tr.v_g) < 2e-3, (v_int, tr.v_g)
            # and the accelerometer reads it: specific force = R^T (a + g e_z)
            f_g = tr.g_T_i[:3, :3] @ tr.f_i - GRAVITY_MPS2 * np.array([0.0, 0.0, 1.0])
            assert np.linalg.norm(f_g - tr.a_g) < 1e-6 * np.linalg.norm(tr.a_g) + 1e-6
        if v_int is None:
            v_int = tr.v_g.copy()
        t_prev = tr.stamp_ns
    assert grab_tick is not None and 0 < grab_tick < 180
    assert np.linalg.norm(tr.v_g - v_flange * target[:3, 2]) < 2e-3  # held: the flange's
    assert np.linalg.norm(v_int - tr.v_g) < 5e-3  # and the IMU's integral still agrees


def test_release_flies_off_and_returns_seeded() -> None:
    def run(seed: int) -> tuple[DockedDrone, list[np.ndarray]]:
        cfg = DroneConfig(motion="hover", center_g=HOVER, gust_amplitude_m=0.004, seed=seed)
        d = DockedDrone(cfg, GrabberConfig(engaged_at_start=True), ReturnFlightConfig(),
                        t0_ns=T0)
        _approach(d, np.zeros(3))
        assert d.attached
        t_rel = T0 + 2_000_000_000
        before = d.truth(t_rel - 5_000_000).g_T_i[:3, 3]
        d.command(False, t_rel)
        assert not d.attached and d.releases == 1
        path = [d.truth(t_rel + int(k * 0.1e9)).g_T_i[:3, 3] for k in range(0, 140)]
        assert np.linalg.norm(path[0] - before) < 2e-3  # no jump at the release
        return d, path

    a, pa = run(5)
    b, pb = run(5)
    c, pc = run(6)
    assert np.allclose(pa, pb)  # same seed, same flight
    assert not np.allclose(pa, pc)
    f = a.flight
    far = np.array(a.last_flight[1][1:])
    assert all(lo <= x <= hi for x, (lo, hi) in zip(far, f.far_box_m, strict=True))
    assert np.linalg.norm(pa[40] - far) < 0.02  # at the far point after out_s (4 s)
    end = pa[-1]  # back near the hover point after out + via + in = 11 s (+ gusts)
    assert np.all(np.abs(end - np.array(HOVER)) < f.hover_jitter_m + 0.015)
    # released, the grabber is off: passing the flange does not re-grab it
    assert a.grabs == 1
