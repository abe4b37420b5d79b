"""Drone simulator: seeded, analytic truth consistent with IMU integration, multicopter tilt."""

import math

import numpy as np
import pytest

from duav.geometry import exp_so3, log_so3
from duav.sim.drone import GRAVITY_MPS2, DroneConfig, DroneSim, default_i_T_m

T0 = 10**12


def test_same_seed_same_motion_different_seed_differs():
    a = DroneSim(DroneConfig(motion="random", seed=3), T0)
    b = DroneSim(DroneConfig(motion="random", seed=3), T0)
    c = DroneSim(DroneConfig(motion="random", seed=4), T0)
    t = T0 + 1_234_567_890
    assert np.array_equal(a.truth(t).g_T_m, b.truth(t).g_T_m)
    assert not np.allclose(a.truth(t).g_T_m, c.truth(t).g_T_m)


@pytest.mark.parametrize("motion", ["hover", "y_move", "random", "overlay"])
def test_noiseless_imu_integration_reproduces_trajectory(motion):
    """Strapdown integration of f_i / omega_i (1 kHz, midpoint) follows truth over 6 s."""
    extra = {}
    if motion == "overlay":  # hover + random and Y move on top, starting (ramped) at 1 s
        motion, extra = "hover", {"overlay": ("random", "y_move"), "overlay_start_s": 1.0}
    sim = DroneSim(DroneConfig(motion=motion, seed=1, gust_amplitude_m=0.01,
                               yaw_amplitude_rad=0.2, y_move_hold_s=1.0, **extra), T0)
    dt_ns = 1_000_000
    tr = sim.truth(T0 + 500_000_000)
    R, p, v = tr.g_T_i[:3, :3].copy(), tr.g_T_i[:3, 3].copy(), tr.v_g.copy()
    g = np.array([0.0, 0.0, -GRAVITY_MPS2])
    t = T0 + 500_000_000
    for _ in range(6000):
        mid = sim.truth(t + dt_ns // 2)
        dt = dt_ns * 1e-9
        R_mid = R @ exp_so3(mid.omega_i * dt / 2)
        a = R_mid @ mid.f_i + g
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R @ exp_so3(mid.omega_i * dt)
        t += dt_ns
    end = sim.truth(t)
    assert np.linalg.norm(p - end.g_T_i[:3, 3]) < 1e-3
    assert np.linalg.norm(v - end.v_g) < 1e-3
    assert np.linalg.norm(log_so3(R.T @ end.g_T_i[:3, :3])) < 1e-4


def test_tilt_follows_lateral_acceleration():
    sim = DroneSim(DroneConfig(motion="y_move", gust_amplitude_m=0.0, y_move_hold_s=1.0), T0)
    tilts = []
    for k in range(100):
        tr = sim.truth(T0 + int(k * 0.03e9))
        f = tr.a_g + np.array([0.0, 0.0, GRAVITY_MPS2])
        z_b = tr.g_T_i[:3, 2]
        assert np.allclose(z_b, f / np.linalg.norm(f), atol=1e-9)
        assert abs(tr.f_i[0]) < 1e-9 and abs(tr.f_i[1]) < 1e-9  # thrust only
        tilts.append(math.acos(z_b[2]))
    assert max(tilts) > math.radians(2.0)  # the move does make it tilt


def test_y_move_and_marker_frame():
    c = DroneConfig(motion="y_move", gust_amplitude_m=0.0)
    sim = DroneSim(c, T0)
    at = [sim.truth(T0 + int(s * 1e9)).g_T_i[1, 3] for s in (0.5, 3.0 + 1.5 + 1.0)]
    assert at[1] - at[0] == pytest.approx(0.25, abs=1e-9)
    tr = sim.truth(T0)
    assert np.allclose(tr.g_T_m, tr.g_T_i @ default_i_T_m())
    assert tr.g_T_m[:3, 2] @ np.array([-1.0, 0.0, 0.0]) > 0.99  # marker faces the arm


@pytest.mark.parametrize("count", [1, 2, 3])
def test_y_move_count_stops_where_the_last_move_ended(count: int) -> None:
    H, T, d = 0.5, 1.5, 0.2
    c = DroneConfig(motion="y_move", gust_amplitude_m=0.0, y_move_hold_s=H,
                    y_move_duration_s=T, y_move_distance_m=d, y_move_count=count)
    sim = DroneSim(c, T0)
    a = sim.truth(T0).g_T_i[1, 3]
    end = count * (H + T)
    # still moving just before the end of the last move, then at rest for good
    assert abs(sim.truth(T0 + int((end - 0.5 * T) * 1e9)).v_g[1]) > 0.05
    for s in (end, end + 0.7, end + 10.0):
        tr = sim.truth(T0 + int(s * 1e9))
        assert tr.g_T_i[1, 3] - a == pytest.approx(d * (count % 2), abs=1e-9)
        assert np.allclose(tr.v_g, 0.0, atol=1e-12)


def test_waypoints_pass_through():
    c = DroneConfig(motion="waypoints", gust_amplitude_m=0.0,
                    waypoints=[(0.0, 0.9, 0.0, 0.5), (2.0, 0.9, 0.1, 0.5), (4.0, 1.0, 0.1, 0.6)])
    sim = DroneSim(c, T0)
    assert np.allclose(sim.truth(T0 + 2_000_000_000).g_T_i[:3, 3], [0.9, 0.1, 0.5])
    assert np.allclose(sim.truth(T0 + 9_000_000_000).g_T_i[:3, 3], [1.0, 0.1, 0.6])
    with pytest.raises(ValueError):
        DroneConfig(waypoints=[(1.0, 0, 0, 0), (0.5, 0, 0, 0)])


def test_overlay_starts_smoothly_on_trigger_and_adds_the_motions():
    c = DroneConfig(motion="hover", gust_amplitude_m=0.0, overlay=("random", "y_move"),
                    overlay_start_s=None, y_move_hold_s=1.0, random_amplitude_m=0.08)
    sim = DroneSim(c, T0)
    still = [sim.truth(T0 + int(s * 1e9)).g_T_i[:3, 3] for s in (0.0, 2.0, 4.0)]
    assert np.allclose(still[0], still[1]) and np.allclose(still[0], still[2])  # not started
    sim.start_overlay(T0 + int(4.0e9))
    sim.start_overlay(T0 + int(9.0e9))  # a second trigger changes nothing
    # continuous at the start: position, velocity (the random part ramps in)
    a, b = sim.truth(T0 + int(4.0e9)), sim.truth(T0 + int(4.001e9))
    assert np.linalg.norm(b.g_T_i[:3, 3] - a.g_T_i[:3, 3]) < 1e-6
    assert np.linalg.norm(a.v_g) < 1e-9
    # later: the random motion (RMS 8 cm in y, 4 cm in x/z) plus the 25 cm Y move
    ys = np.array([sim.truth(T0 + int(s * 1e9)).g_T_i[:3, 3] for s in np.arange(6, 60, 0.1)])
    dev = ys - still[0]
    assert 0.03 < np.std(dev[:, 1]) < 0.20
    assert 0.01 < np.std(dev[:, 0]) < 0.10
    assert 0.5 * 0.25 - 0.05 < np.mean(dev[:, 1]) < 0.5 * 0.25 + 0.05  # half the time at B
