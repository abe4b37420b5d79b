"""Simulated IMU + AHRS (Xsens-class), driven by :class:`duav.sim.drone.DroneTruth`.

Error model per sample at rate ``f`` (``dt = 1/f``):

* accelerometer ``accel_i = LPF_a(f_i + n_a) + b_a``, gyro ``gyro_i = LPF_g(omega_i + n_g) + b_g``
  with white noise of continuous-time density ``N`` (per-sample sigma ``N * sqrt(f)``),
  first-order low-pass at the profile bandwidth (``alpha = 1 - exp(-2 pi f_c dt)``, unity DC
  gain so the Allan deviation at long tau is untouched);
* biases start at ``N(0, stability)`` per axis and random-walk with intensity
  ``K = stability / sqrt(bias_wander_time_s)`` (default 100 s): after ``T`` seconds the bias
  has wandered by ``K sqrt(T)`` per axis, i.e. by the datasheet stability over 100 s.
  For the MTi-28: accel ``K = 0.002 m/s^2/sqrt(s)``, gyro ``K = 9.7e-6 rad/s/sqrt(s)``;
* AHRS orientation ``q_w_i`` (w, x, y, z) = ``Rz(yaw_offset + heading_err) Exp(tilt_err) g_R_i``
  where ``yaw_offset`` is a fixed unknown angle between the magnetic world frame w and the
  arm base g (seeded uniform), ``heading_err`` a Gauss-Markov process, and the tilt error
  (about the horizontal axes of g) = a static offset + a slow Gauss-Markov drift + a
  *dynamic* part: the AHRS's vertical is pulled toward the measured specific force, low-pass
  filtered with ``ahrs_tau_s`` and scaled by ``ahrs_dynamic_gain`` (acceleration rejection).
  For the MTi-28 this gives < 0.5 deg static and ~1-2 deg under the thesis's accelerations.

Samples must be requested in increasing time (the filters and random walks are stateful).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.geometry import R_from_rpy, exp_so3, quat_from_R
from duav.sim.drone import GRAVITY_MPS2, DroneTruth

_DEG = math.pi / 180.0


class ImuProfile(BaseModel):
    """Datasheet figures of one IMU (SI units; densities are continuous-time)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    accel_noise_density: float = Field(gt=0.0, description="m/s^2/sqrt(Hz)")
    gyro_noise_density: float = Field(gt=0.0, description="rad/s/sqrt(Hz)")
    accel_bias_stability: float = Field(ge=0.0, description="m/s^2")
    gyro_bias_stability: float = Field(ge=0.0, description="rad/s")
    accel_bandwidth_hz: float = Field(gt=0.0)
    gyro_bandwidth_hz: float = Field(gt=0.0)
    max_rate_hz: float = Field(gt=0.0)
    ahrs_static_tilt_rad: float = Field(ge=0.0, description="1-sigma static roll/pitch error")
    ahrs_drift_tilt_rad: float = Field(ge=0.0, description="1-sigma slow tilt drift")
    ahrs_drift_tau_s: float = Field(30.0, gt=0.0)
    ahrs_dynamic_gain: float = Field(ge=0.0, le=1.0)
    ahrs_tau_s: float = Field(1.0, gt=0.0)
    ahrs_heading_rad: float = Field(ge=0.0, description="1-sigma heading error")

    def accel_bias_rw(self, wander_time_s: float = 100.0) -> float:
        """Accel bias random-walk intensity K [m/s^2/sqrt(s)]."""
        return self.accel_bias_stability / math.sqrt(wander_time_s)

    def gyro_bias_rw(self, wander_time_s: float = 100.0) -> float:
        """Gyro bias random-walk intensity K [rad/s/sqrt(s)]."""
        return self.gyro_bias_stability / math.sqrt(wander_time_s)


PROFILES: dict[str, ImuProfile] = {
    "mti-28": ImuProfile(
        name="mti-28", accel_noise_density=0.002, gyro_noise_density=0.05 * _DEG,
        accel_bias_stability=0.02, gyro_bias_stability=20.0 * _DEG / 3600.0,
        accel_bandwidth_hz=30.0, gyro_bandwidth_hz=40.0, max_rate_hz=512.0,
        ahrs_static_tilt_rad=0.25 * _DEG, ahrs_drift_tilt_rad=0.15 * _DEG,
        ahrs_dynamic_gain=1.0, ahrs_tau_s=1.0, ahrs_heading_rad=0.5 * _DEG),
    "mti-630": ImuProfile(
        name="mti-630", accel_noise_density=60e-6 * GRAVITY_MPS2,
        gyro_noise_density=0.007 * _DEG, accel_bias_stability=15e-6 * GRAVITY_MPS2,
        gyro_bias_stability=8.0 * _DEG / 3600.0, accel_bandwidth_hz=500.0,
        gyro_bandwidth_hz=520.0, max_rate_hz=400.0,
        ahrs_static_tilt_rad=0.1 * _DEG, ahrs_drift_tilt_rad=0.05 * _DEG,
        ahrs_dynamic_gain=0.15, ahrs_tau_s=1.0, ahrs_heading_rad=0.5 * _DEG),
}


class ImuConfig(BaseModel):
    """Simulated IMU configuration."""

    model_config = ConfigDict(extra="forbid")

    profile: str = Field("mti-28", description="key of duav.sim.imu.PROFILES")
    rate_hz: float = Field(200.0, gt=0.0, le=2000.0)
    seed: int = 0
    yaw_offset_rad: float | None = Field(None, description="w-to-g yaw; None = seeded random")
    bias_wander_time_s: float = Field(100.0, gt=0.0)
    noise: bool = True
    bias: bool = True
    bias_walk: bool = True
    lowpass: bool = True
    ahrs_errors: bool = True
    gravity_mps2: float = Field(GRAVITY_MPS2, gt=0.0)

    def get_profile(self) -> ImuProfile:
        try:
            return PROFILES[self.profile]
        except KeyError as exc:
            raise ValueError(f"unknown IMU profile {self.profile!r}; have {list(PROFILES)}") \
                from exc


@dataclass(frozen=True)
class ImuSample:
    """One IMU message.  accel_i (3,) m/s^2 specific force, gyro_i (3,) rad/s (body FLU),
    q_w_i (4,) AHRS orientation (w, x, y, z) of the body in the magnetic world frame w."""

    stamp_ns: int
    accel_i: np.ndarray
    gyro_i: np.ndarray
    q_w_i: np.ndarray


class ImuSim:
    """Stateful seeded IMU simulator; call :meth:`sample` with increasing ``stamp_ns``."""

    def __init__(self, config: ImuConfig | None = None):
        self.config = config or ImuConfig()
        c = self.config
        self.profile = c.get_profile()
        if c.rate_hz > self.profile.max_rate_hz:
            raise ValueError(f"rate {c.rate_hz} Hz above the {self.profile.name} maximum")
        pr = self.profile
        self._rng = np.random.default_rng(c.seed)
        rng = self._rng
        self.dt_s = 1.0 / c.rate_hz
        self._sig_a = pr.accel_noise_density * math.sqrt(c.rate_hz) if c.noise else 0.0
        self._sig_g = pr.gyro_noise_density * math.sqrt(c.rate_hz) if c.noise else 0.0
        self._alpha_a = 1.0 - math.exp(-2.0 * math.pi * pr.accel_bandwidth_hz * self.dt_s)
        self._alpha_g = 1.0 - math.exp(-2.0 * math.pi * pr.gyro_bandwidth_hz * self.dt_s)
        self.K_a = pr.accel_bias_rw(c.bias_wander_time_s) if c.bias_walk else 0.0
        self.K_g = pr.gyro_bias_rw(c.bias_wander_time_s) if c.bias_walk else 0.0
        on = 1.0 if c.bias else 0.0
        self.b_a = on * rng.normal(0.0, pr.accel_bias_stability, 3)
        self.b_g = on * rng.normal(0.0, pr.gyro_bias_stability, 3)
        self.yaw_offset_rad = (float(rng.uniform(-math.pi, math.pi))
                               if c.yaw_offset_rad is None else float(c.yaw_offset_rad))
        e = 1.0 if c.ahrs_errors else 0.0
        self._tilt_static = e * rng.normal(0.0, pr.ahrs_static_tilt_rad, 2)
        self._tilt_drift = e * rng.normal(0.0, pr.ahrs_drift_tilt_rad, 2)
        self._heading_err = e * float(rng.normal(0.0, pr.ahrs_heading_rad))
        self._tilt_dyn = np.zeros(2)
        self._la: np.ndarray | None = None
        self._lg: np.ndarray | None = None
        self._last_ns: int | None = None

    def tilt_error_rad(self) -> np.ndarray:
        """Current AHRS tilt error (2,) about the x and y axes of g [rad]."""
        return self._tilt_static + self._tilt_drift + self._tilt_dyn

    def sample(self, stamp_ns: int, truth: DroneTruth) -> ImuSample:
        """One IMU sample at ``stamp_ns`` for the given truth (same instant)."""
        c, pr, rng = self.config, self.profile, self._rng
        stamp_ns = int(stamp_ns)
        if self._last_ns is not None and stamp_ns <= self._last_ns:
            raise ValueError("ImuSim.sample needs strictly increasing stamps")
        dt = self.dt_s if self._last_ns is None else (stamp_ns - self._last_ns) * 1e-9
        self._last_ns = stamp_ns
        # Bias random walks (advance first so a sample uses the bias of its instant).
        if self.K_a > 0.0:
            self.b_a = self.b_a + self.K_a * math.sqrt(dt) * rng.standard_normal(3)
        if self.K_g > 0.0:
            self.b_g = self.b_g + self.K_g * math.sqrt(dt) * rng.standard_normal(3)
        a_raw = truth.f_i + self._sig_a * rng.standard_normal(3)
        g_raw = truth.omega_i + self._sig_g * rng.standard_normal(3)
        if c.lowpass and self._la is not None and self._lg is not None:
            self._la = self._la + self._alpha_a * (a_raw - self._la)
            self._lg = self._lg + self._alpha_g * (g_raw - self._lg)
        else:
            self._la, self._lg = a_raw, g_raw
        accel = self._la + self.b_a
        gyro = self._lg + self.b_g
        # AHRS.
        R = truth.g_T_i[:3, :3]
        if c.ahrs_errors:
            rho = math.exp(-dt / pr.ahrs_drift_tau_s)
            self._tilt_drift = rho * self._tilt_drift + pr.ahrs_drift_tilt_rad * math.sqrt(
                1.0 - rho * rho) * rng.standard_normal(2)
            self._heading_err = rho * self._heading_err + pr.ahrs_heading_rad * math.sqrt(
                1.0 - rho * rho) * float(rng.standard_normal())
            f_g = truth.a_g + np.array([0.0, 0.0, c.gravity_mps2])
            fz = max(f_g[2], 1e-3)
            # rotation taking the true vertical toward the specific force: (-f_y, f_x)/f_z
            apparent = np.array([-f_g[1] / fz, f_g[0] / fz])
            beta = 1.0 - math.exp(-dt / pr.ahrs_tau_s)
            self._tilt_dyn = self._tilt_dyn + beta * (pr.ahrs_dynamic_gain * apparent
                                                      - self._tilt_dyn)
            tilt = self.tilt_error_rad()
            R_err = exp_so3(np.array([tilt[0], tilt[1], 0.0]))
        else:
            R_err = np.eye(3)
        w_R_g = R_from_rpy(0.0, 0.0, self.yaw_offset_rad + self._heading_err)
        q = quat_from_R(w_R_g @ R_err @ R)
        return ImuSample(stamp_ns, accel, gyro, q)
