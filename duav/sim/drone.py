"""Simulated drone: the marker and the IMU as one rigid body, with analytic truth.

The body moves along a smooth analytic path ``g_p_i(t)`` (position of the IMU in the arm
base ``g``) with analytic velocity and acceleration.  Its attitude is that of a
multicopter: the body z axis is along the thrust, i.e. along the specific force
``a + g e_z`` (a quadrotor must tilt to accelerate), with a commanded heading.  Angular
velocity is the exact derivative of that attitude, evaluated by a central difference of
the rotation with a 10 µs step (error ~1e-9 rad/s), so that integrating noiseless IMU
samples reproduces the trajectory (tested).

Motions (``DroneConfig.motion``):

``hover``      hover at ``center_g`` with gusts: band-limited (filtered) random displacement
               of RMS ``gust_amplitude_m`` and bandwidth ``gust_bandwidth_hz``;
``y_move``     the thesis experiment 4.2.2: hold at A, move to B (``y_move_distance_m``
               along +y of g) with a minimum-jerk profile, hold, move back, repeat (or
               stop after ``y_move_count`` moves);
``waypoints``  minimum-jerk segments through ``waypoints`` ``[(t_s, x, y, z), ...]``;
``random``     seeded random smooth motion (band-limited, RMS ``random_amplitude_m``).

Gusts are added on top of every motion when ``gust_amplitude_m > 0``.  ``overlay`` adds
the ``random`` motion and/or the ``y_move`` displacement (from 0 to +y and back) on top of
the base motion from ``overlay_start_s`` on (random: amplitude ramped in smoothly over
``overlay_ramp_s``), or from :meth:`DroneSim.start_overlay` (e.g. a scenario that starts
the thesis Y move once the arm is in Prey).  Everything is seeded: the same config and
seed give the same motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from duav.geometry import inv, is_transform, log_so3, make_T

GRAVITY_MPS2 = 9.80665
_E_Z = np.array([0.0, 0.0, 1.0])
_E_Y = np.array([0.0, 1.0, 0.0])
_DIFF_H_S = 1e-5

#: Default IMU-from-marker transform (scene conventions): the marker on the drone's front
#: face 8 cm ahead of the IMU, marker +z = drone +x, marker +y = drone +z.
DEFAULT_I_T_M: tuple[tuple[float, ...], ...] = (
    (0.0, 0.0, 1.0, 0.08),
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 1.0),
)


def default_i_T_m() -> np.ndarray:
    """The scene's default IMU-from-marker transform (4, 4)."""
    return np.array(DEFAULT_I_T_M, dtype=float)


class DroneConfig(BaseModel):
    """Motion of the simulated drone (all lengths in m, times in s, angles in rad)."""

    model_config = ConfigDict(extra="forbid")

    motion: Literal["hover", "y_move", "waypoints", "random"] = "hover"
    seed: int = 0
    center_g: tuple[float, float, float] = (0.95, 0.0, 0.55)
    heading_rad: float = Field(math.pi, description="drone +x direction in g; pi = toward arm")
    yaw_amplitude_rad: float = Field(0.0, ge=0.0, le=1.0, description="slow yaw oscillation")
    yaw_period_s: float = Field(8.0, gt=0.5)
    gust_amplitude_m: float = Field(0.005, ge=0.0, le=0.5, description="RMS per horizontal axis")
    gust_bandwidth_hz: float = Field(0.8, gt=0.0, le=10.0)
    gust_vertical_ratio: float = Field(0.5, ge=0.0, le=2.0)
    y_move_distance_m: float = Field(0.25, ge=0.0, le=1.5)
    y_move_duration_s: float = Field(1.5, gt=0.1)
    y_move_hold_s: float = Field(3.0, ge=0.0)
    y_move_count: int | None = Field(
        None, ge=1, description="moves made (A->B is one, back is two), then a hover where "
        "the last ended; None: repeat for ever")
    waypoints: list[tuple[float, float, float, float]] = Field(default_factory=list)
    random_amplitude_m: float = Field(0.08, ge=0.0, le=1.0)
    random_bandwidth_hz: float = Field(0.3, gt=0.0, le=5.0)
    overlay: tuple[Literal["random", "y_move"], ...] = Field(
        (), description="motions added on top of the base motion from overlay_start_s on")
    overlay_start_s: float | None = Field(
        0.0, description="start of the overlay [s]; None: only on DroneSim.start_overlay")
    overlay_ramp_s: float = Field(1.0, gt=0.0, le=30.0,
                                  description="random overlay amplitude ramp-in time")
    i_T_m: tuple[tuple[float, ...], ...] = DEFAULT_I_T_M
    gravity_mps2: float = Field(GRAVITY_MPS2, gt=0.0)

    @field_validator("i_T_m")
    @classmethod
    def _check_T(cls, v: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        if not is_transform(np.array(v, dtype=float)):
            raise ValueError("i_T_m must be a 4x4 rigid transform")
        return v

    @field_validator("waypoints")
    @classmethod
    def _check_wp(cls, v: list[tuple[float, float, float, float]]):
        ts = [w[0] for w in v]
        if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
            raise ValueError("waypoint times must increase strictly")
        return v


@dataclass(frozen=True)
class DroneTruth:
    """Simulation truth at one instant.

    Attributes
    ----------
    stamp_ns : int
    g_T_i, g_T_m : (4, 4) IMU and marker pose in g.
    v_g, a_g : (3,) IMU velocity and acceleration in g [m/s, m/s^2].
    omega_i : (3,) angular velocity in the body (IMU) frame [rad/s].
    f_i : (3,) specific force in the IMU frame [m/s^2] (what a perfect accelerometer reads).
    v_m_g : (3,) marker-origin velocity in g [m/s].
    """

    stamp_ns: int
    g_T_i: np.ndarray
    g_T_m: np.ndarray
    v_g: np.ndarray
    a_g: np.ndarray
    omega_i: np.ndarray
    f_i: np.ndarray
    v_m_g: np.ndarray


class _Sines:
    """Band-limited random 3-D signal: a sum of sinusoids, analytic derivatives."""

    def __init__(self, rng: np.random.Generator, rms: np.ndarray, bw_hz: float, n: int = 24):
        self.w = 2.0 * math.pi * rng.uniform(0.03 * bw_hz, bw_hz, size=(3, n))
        self.phi = rng.uniform(0.0, 2.0 * math.pi, size=(3, n))
        self.amp = (np.asarray(rms, dtype=float)[:, None] * math.sqrt(2.0 / n)) * np.ones((3, n))

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = self.w * t + self.phi
        s, c = np.sin(arg), np.cos(arg)
        p = (self.amp * s).sum(axis=1)
        v = (self.amp * self.w * c).sum(axis=1)
        a = -(self.amp * self.w * self.w * s).sum(axis=1)
        return p, v, a


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross is ~10x slower on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the quintic 10t^3-15t^4+6t^5, clamped outside [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return s, ds, dds


class DroneSim:
    """Seeded analytic drone motion.  ``truth(stamp_ns)`` may be called at any time.

    Time is measured from ``t0_ns`` (default 0): ``t_s = (stamp_ns - t0_ns) * 1e-9``.
    """

    def __init__(self, config: DroneConfig | None = None, t0_ns: int = 0):
        self.config = config or DroneConfig()
        self.t0_ns = int(t0_ns)
        c = self.config
        rng = np.random.default_rng(c.seed)
        self.i_T_m = np.array(c.i_T_m, dtype=float)
        self._i_p_m = self.i_T_m[:3, 3].copy()
        self._center = np.array(c.center_g, dtype=float)
        self._g = c.gravity_mps2
        ga = c.gust_amplitude_m
        self._gust = _Sines(rng, np.array([ga, ga, ga * c.gust_vertical_ratio]),
                            c.gust_bandwidth_hz) if ga > 0 else None
        ra = c.random_amplitude_m
        self._rand = _Sines(rng, np.array([0.5 * ra, ra, 0.5 * ra]), c.random_bandwidth_hz)
        self._yaw_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        #: overlay start [s from t0] or None (not started)
        self.overlay_t0_s: float | None = c.overlay_start_s if c.overlay else None

    def start_overlay(self, stamp_ns: int) -> None:
        """Start the overlay motions at ``stamp_ns`` (no effect if already started)."""
        if self.config.overlay and self.overlay_t0_s is None:
            self.overlay_t0_s = self.t_s(stamp_ns)

    # -- translation -------------------------------------------------------------------
    def _base(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.config
        z3 = np.zeros(3)
        if c.motion == "hover":
            return self._center.copy(), z3, z3.copy()
        if c.motion == "random":
            p, v, a = self._rand.eval(t)
            return self._center + p, v, a
        if c.motion == "y_move":
            p, v, a = self._y_move(t)
            return self._center - 0.5 * c.y_move_distance_m * _E_Y + p, v, a
        # waypoints
        wps = c.waypoints
        if not wps:
            return self._center.copy(), z3, z3.copy()
        if t <= wps[0][0]:
            return np.array(wps[0][1:], dtype=float), z3, z3.copy()
        for w0, w1 in zip(wps, wps[1:], strict=False):
            if t < w1[0]:
                T = w1[0] - w0[0]
                s, ds, dds = _min_jerk((t - w0[0]) / T)
                p0, p1 = np.array(w0[1:], dtype=float), np.array(w1[1:], dtype=float)
                dp = p1 - p0
                return p0 + s * dp, ds / T * dp, dds / (T * T) * dp
        return np.array(wps[-1][1:], dtype=float), z3, z3.copy()

    def _y_move(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Displacement of the thesis Y move from A: hold, A -> B (+y), hold, back, repeat."""
        c = self.config
        d, T, H = c.y_move_distance_m, c.y_move_duration_s, c.y_move_hold_s
        if c.y_move_count is not None and t >= c.y_move_count * (H + T):
            return d * (c.y_move_count % 2) * _E_Y, np.zeros(3), np.zeros(3)
        period = 2.0 * (H + T)
        tm = t % period if t >= 0 else 0.0
        if tm < H + T:
            s, ds, dds = _min_jerk((tm - H) / T)
            sign = 1.0
        else:
            s, ds, dds = _min_jerk((tm - 2.0 * H - T) / T)
            s, sign = 1.0 - s, -1.0
        return d * s * _E_Y, sign * d * ds / T * _E_Y, sign * d * dds / (T * T) * _E_Y

    def _overlay(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        t0 = self.overlay_t0_s
        if t0 is None or t < t0:
            return None
        tau = t - t0
        p, v, a = np.zeros(3), np.zeros(3), np.zeros(3)
        if "random" in self.config.overlay:
            q, dq, ddq = self._rand.eval(t)
            T = self.config.overlay_ramp_s
            r, dr, ddr = _min_jerk(tau / T)
            dr, ddr = dr / T, ddr / (T * T)
            p, v, a = p + r * q, v + dr * q + r * dq, a + ddr * q + 2.0 * dr * dq + r * ddq
        if "y_move" in self.config.overlay:
            q, dq, ddq = self._y_move(tau)
            p, v, a = p + q, v + dq, a + ddq
        return p, v, a

    def _pva(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a = self._base(t)
        ov = self._overlay(t)
        if ov is not None:
            p, v, a = p + ov[0], v + ov[1], a + ov[2]
        if self._gust is not None:
            gp, gv, ga = self._gust.eval(t)
            p, v, a = p + gp, v + gv, a + ga
        return p, v, a

    def _heading(self, t: float) -> float:
        c = self.config
        if c.yaw_amplitude_rad == 0.0:
            return c.heading_rad
        return c.heading_rad + c.yaw_amplitude_rad * math.sin(
            2.0 * math.pi * t / c.yaw_period_s + self._yaw_phase)

    def _R(self, t: float, a: np.ndarray | None = None) -> np.ndarray:
        """Multicopter attitude g_R_i: body z along the specific force, heading psi."""
        if a is None:
            a = self._pva(t)[2]
        f = a + self._g * _E_Z
        z_b = f / np.linalg.norm(f)
        psi = self._heading(t)
        x_c = np.array([math.cos(psi), math.sin(psi), 0.0])
        y_b = _cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = _cross(y_b, z_b)
        return np.column_stack([x_b, y_b, z_b])

    # -- public ------------------------------------------------------------------------
    def t_s(self, stamp_ns: int) -> float:
        return (int(stamp_ns) - self.t0_ns) * 1e-9

    def truth(self, stamp_ns: int) -> DroneTruth:
        """Truth at ``stamp_ns`` (int ns); see :class:`DroneTruth`."""
        t = self.t_s(stamp_ns)
        p, v, a = self._pva(t)
        R = self._R(t, a)
        h = _DIFF_H_S
        omega_i = log_so3(self._R(t - h).T @ self._R(t + h)) / (2.0 * h)
        g_T_i = make_T(R, p)
        g_T_m = g_T_i @ self.i_T_m
        f_i = R.T @ (a + self._g * _E_Z)
        v_m_g = v + _cross(R @ omega_i, R @ self._i_p_m)
        return DroneTruth(int(stamp_ns), g_T_i, g_T_m, v, a, omega_i, f_i, v_m_g)

    def m_T_i(self) -> np.ndarray:
        return inv(self.i_T_m)
