"""IMU simulator: seeded, noise statistics match the profile, bias wander, AHRS errors."""

import math

import numpy as np
import pytest

from duav.geometry import R_from_quat, rpy_from_R
from duav.sim.drone import DroneConfig, DroneSim
from duav.sim.imu import PROFILES, ImuConfig, ImuSim

T0 = 10**12


def _static_record(cfg: ImuConfig, seconds: float):
    sim = DroneSim(DroneConfig(motion="hover", gust_amplitude_m=0.0), T0)
    imu = ImuSim(cfg)
    tr = sim.truth(T0)
    n = int(seconds * cfg.rate_hz)
    acc, gyr, q = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        s = imu.sample(T0 + round(k * 1e9 / cfg.rate_hz), tr)
        acc[k], gyr[k], q[k] = s.accel_i, s.gyro_i, s.q_w_i
    return acc, gyr, q, imu


def _adev(x: np.ndarray, m: int) -> np.ndarray:
    """Non-overlapping Allan deviation per column at cluster size m samples."""
    k = len(x) // m
    means = x[: k * m].reshape(k, m, -1).mean(axis=1)
    return np.sqrt(0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0))


def test_seeded_determinism():
    a = _static_record(ImuConfig(seed=5), 0.5)
    b = _static_record(ImuConfig(seed=5), 0.5)
    c = _static_record(ImuConfig(seed=6), 0.5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[2], b[2])
    assert not np.allclose(a[0], c[0])


@pytest.mark.parametrize("profile", ["mti-28", "mti-630"])
def test_allan_deviation_at_1s_matches_density(profile):
    cfg = ImuConfig(profile=profile, seed=2, bias_walk=False)
    acc, gyr, _, _ = _static_record(cfg, 150.0)
    p = PROFILES[profile]
    m = int(cfg.rate_hz)  # tau = 1 s
    ad_a, ad_g = _adev(acc, m), _adev(gyr, m)
    assert np.all(np.abs(ad_a / p.accel_noise_density - 1.0) < 0.2), ad_a
    assert np.all(np.abs(ad_g / p.gyro_noise_density - 1.0) < 0.2), ad_g


def test_bias_wanders_by_stability_over_100s():
    p = PROFILES["mti-28"]
    sim = DroneSim(DroneConfig(motion="hover", gust_amplitude_m=0.0), T0)
    tr = sim.truth(T0)
    d_a, d_g = [], []
    for seed in range(40):
        imu = ImuSim(ImuConfig(seed=seed, rate_hz=5.0, noise=False, ahrs_errors=False))
        ba0, bg0 = imu.b_a.copy(), imu.b_g.copy()
        for k in range(1, 501):
            imu.sample(T0 + k * 200_000_000, tr)
        d_a.append(imu.b_a - ba0)
        d_g.append(imu.b_g - bg0)
    assert np.std(d_a) == pytest.approx(p.accel_bias_stability, rel=0.25)
    assert np.std(d_g) == pytest.approx(p.gyro_bias_stability, rel=0.25)


def test_ahrs_static_tilt_small_and_yaw_offset_fixed():
    cfg = ImuConfig(seed=1)
    _, _, q, imu = _static_record(cfg, 5.0)
    sim = DroneSim(DroneConfig(motion="hover", gust_amplitude_m=0.0), T0)
    R_true = sim.truth(T0).g_T_i[:3, :3]
    for qk in q[::100]:
        R = R_from_quat(qk)
        up_err = math.degrees(math.acos(min(1.0, R[:, 2] @ np.array([0, 0, 1.0]))))
        assert up_err < 0.5
        yaw_off = rpy_from_R(R @ R_true.T)[2]
        d = math.atan2(math.sin(yaw_off - imu.yaw_offset_rad),
                       math.cos(yaw_off - imu.yaw_offset_rad))
        assert abs(d) < math.radians(2.0)


def test_rate_above_profile_maximum_rejected():
    with pytest.raises(ValueError):
        ImuSim(ImuConfig(profile="mti-28", rate_hz=1000.0))
    with pytest.raises(ValueError):
        ImuSim(ImuConfig(profile="nope"))
