"""Shared parts of the estimators: config, output type, input checks, counters, lifting.

Every estimator (:class:`duav.fusion.gtsam_fusion.GtsamFusion`,
:class:`duav.fusion.ekf.EkfFusion`, :class:`duav.fusion.ekf.VisionOnly`) has the same API:

``on_arm_state(stamp_ns, g_T_h)``            store the flange pose (history for lifting)
``on_imu(stamp_ns, accel_i, gyro_i, q_w_i)``  cheap; returns the :class:`Estimate` for *now*
``on_vision(exposure_ns, ok, c_T_m, cov)``    cheap; queues the (delayed) vision result
``update()``                                  the heavy part: lifts, gates, fuses, re-bases
``counters``                                  dict of every skipped/gated/reset event

``on_imu`` never waits on ``update``: they share one short lock, so a node may call
``update`` in a worker thread (but see docs/fusion.md about the GIL).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from duav.geometry import adjoint, inv, is_transform, skew
from duav.geometry.history import PoseHistory
from duav.sim.drone import DEFAULT_I_T_M, GRAVITY_MPS2
from duav.sim.imu import PROFILES

_DEFAULT_H_T_C: tuple[tuple[float, ...], ...] = (
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 0.0, 0.06),
    (0.0, 0.0, 1.0, 0.0),
    (0.0, 0.0, 0.0, 1.0),
)

COUNTER_NAMES = (
    "imu_received", "imu_duplicate", "imu_backwards", "imu_nonfinite", "imu_invalid_shape",
    "imu_out_of_range", "imu_gap", "imu_gap_reset", "ahrs_invalid",
    "arm_state_rejected",
    "vision_received", "vision_failed", "vision_invalid", "vision_duplicate",
    "vision_out_of_order", "vision_too_old", "vision_no_imu", "arm_history_missing",
    "vision_gated", "vision_fused", "keyframes", "init", "reinit", "reinit_gating",
    "reinit_lost", "reinit_stale", "smoother_error", "lost",
    "smoother_compactions", "init_imu_inconsistent",
)


class FusionConfig(BaseModel):
    """Parameters of every estimator (the fusion node validates its params against this).

    Noise figures left ``None`` are taken from the IMU profile ``imu_profile``
    (:data:`duav.sim.imu.PROFILES`): densities are continuous-time, random walks are
    ``stability / sqrt(100 s)`` as in the simulator.
    """

    model_config = ConfigDict(extra="forbid")

    estimator: Literal["gtsam", "ekf", "vision_only"] = "gtsam"
    imu_profile: str = "mti-28"
    imu_rate_hz: float = Field(200.0, gt=0.0, le=2000.0)
    accel_noise_density: float | None = Field(None, gt=0.0)
    gyro_noise_density: float | None = Field(None, gt=0.0)
    accel_bias_rw: float | None = Field(None, gt=0.0)
    gyro_bias_rw: float | None = Field(None, gt=0.0)
    accel_bias_prior_sigma: float | None = Field(None, gt=0.0)
    gyro_bias_prior_sigma: float | None = Field(None, gt=0.0)
    noise_inflation: float = Field(1.0, ge=0.5, le=100.0, description="x IMU noise densities")
    gravity_mps2: float = Field(GRAVITY_MPS2, gt=0.0)
    h_T_c: tuple[tuple[float, ...], ...] = _DEFAULT_H_T_C
    i_T_m: tuple[tuple[float, ...], ...] = DEFAULT_I_T_M
    # smoother
    smoother_lag_s: float = Field(1.0, gt=0.05, le=10.0)
    compact_slots: int = Field(
        1500, ge=100, description="rebuild the smoother from its live factors once iSAM2 "
        "holds this many factor slots (it never frees the slot of a marginalised factor)")
    init_velocity_sigma_mps: float = Field(0.1, gt=0.0)
    use_ahrs_tilt_factor: bool = False
    ahrs_tilt_sigma_rad: float = Field(0.035, gt=0.0)
    cov_every: int = Field(4, ge=1, le=100, description="covariance propagation decimation")
    # inputs
    max_accel_mps2: float = Field(160.0, gt=0.0)
    max_gyro_rps: float = Field(35.0, gt=0.0)
    max_imu_gap_s: float = Field(0.05, gt=0.0)
    imu_gap_reset_s: float = Field(0.5, gt=0.0)
    imu_buffer_s: float = Field(3.0, gt=0.5)
    arm_history_s: float = Field(2.0, gt=0.1)
    arm_max_gap_s: float = Field(0.05, gt=0.0)
    max_vision_pending_s: float = Field(1.0, gt=0.0)
    vision_cov_convention: Literal["camera", "marker"] = Field(
        "camera", description="camera: (d_rot, d_t) of c_T_m in camera axes, R=Exp(d)R, "
        "t=t+dt (PnP rvec/tvec); marker: body twist (omega, v) c_T_m exp(xi)")
    vision_cov_scale: float = Field(1.0, gt=0.0)
    vision_rot_sigma_floor_rad: float = Field(1e-4, ge=0.0)
    vision_pos_sigma_floor_m: float = Field(1e-4, ge=0.0)
    # gating, initialisation, reliability (thesis 3.1.1, improved)
    gate_chi2: float = Field(22.46, gt=0.0, description="6-dof chi2 gate, p = 0.999")
    gate_reinit_count: int = Field(15, ge=2, description="consecutive gated -> re-init")
    #: after coasting (no fused vision for gate_coast_after_s) the gate scales the IMU
    #: prediction's sigma by gate_coast_sigma_scale: the IMU-only covariance grows slower
    #: than the coasting error does (measured 2.4x over a 2 s occlusion), and a gate on it
    #: rejected the marker's true pose after an occlusion (a re-initialisation and its
    #: confirmation then took 2 s more, issue 11 item 4)
    gate_coast_after_s: float = Field(0.5, gt=0.0, le=30.0)
    gate_coast_sigma_scale: float = Field(3.0, ge=1.0, le=20.0)
    init_frames: int = Field(3, ge=2)
    init_window_s: float = Field(0.5, gt=0.0)
    init_max_speed_mps: float = Field(2.0, gt=0.0)
    init_max_rate_rps: float = Field(3.0, gt=0.0)
    success_window: int = Field(100, ge=10)
    unreliable_failure_ratio: float = Field(0.9, gt=0.0, le=1.0)
    reliable_success_ratio: float = Field(0.2, gt=0.0, le=1.0)
    max_position_sigma_m: float = Field(0.05, gt=0.0)
    #: "tracking" while the last fused vision is at most (the camera delay measured at run
    #: time from the exposure stamps + tracking_age_s) old, else "coasting"
    tracking_age_s: float = Field(0.15, gt=0.0)
    delay_window: int = Field(60, ge=5, le=10000)
    #: honest reliability: while coasting (no fresh vision) the estimate stays reliable
    #: only while reliable_k x the RMS position error (sqrt of the covariance trace) is
    #: within reliable_error_m -- the catch tolerance: it drops before the error can
    #: exceed it.  While tracking, vision bounds the error (max_position_sigma_m)
    reliable_error_m: float = Field(0.01, gt=0.0, le=1.0)
    reliable_k: float = Field(2.0, ge=0.0, le=10.0)
    #: a re-initialisation onto poses the prediction had rejected (gate_reinit_count gated
    #: in a row) is only a hypothesis: unreliable until confirmed by reinit_confirm_s of
    #: fused vision
    reinit_confirm_s: float = Field(1.5, ge=0.0, le=30.0)
    #: initialisation: the init poses must agree with the IMU's motion between them
    #: (chi2 of the position residual of a constant-bias preintegration with a fitted
    #: initial velocity, per pose, plus init_imu_slack_m)
    init_imu_chi2: float = Field(16.27, gt=0.0, description="3-dof chi2, p = 0.999")
    init_imu_slack_m: float = Field(0.003, ge=0.0)
    # EKF baseline
    ekf_tilt_sigma_rad: float = Field(0.01, ge=0.0, description="AHRS tilt error as noise")
    ekf_tilt_tau_s: float = Field(1.0, gt=0.0)
    ekf_yaw_alpha: float = Field(0.2, gt=0.0, le=1.0, description="yaw-offset low-pass")
    # vision-only
    vo_velocity_alpha: float = Field(0.3, gt=0.0, le=1.0)
    vo_max_extrapolation_s: float = Field(0.5, ge=0.0)

    @field_validator("h_T_c", "i_T_m")
    @classmethod
    def _check_T(cls, v: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        if not is_transform(np.array(v, dtype=float)):
            raise ValueError("must be a 4x4 rigid transform")
        return v

    @field_validator("imu_profile")
    @classmethod
    def _check_profile(cls, v: str) -> str:
        if v not in PROFILES:
            raise ValueError(f"unknown IMU profile {v!r}; have {list(PROFILES)}")
        return v

    def noise(self) -> dict[str, float]:
        """Resolved IMU noise figures (continuous-time densities, random walks, priors)."""
        p = PROFILES[self.imu_profile]
        k = self.noise_inflation
        return {
            "Na": k * (self.accel_noise_density or p.accel_noise_density),
            "Ng": k * (self.gyro_noise_density or p.gyro_noise_density),
            "Ka": k * (self.accel_bias_rw or p.accel_bias_rw()),
            "Kg": k * (self.gyro_bias_rw or p.gyro_bias_rw()),
            "ba0": self.accel_bias_prior_sigma or max(p.accel_bias_stability, 1e-4),
            "bg0": self.gyro_bias_prior_sigma or max(p.gyro_bias_stability, 1e-6),
        }


@dataclass(frozen=True)
class Estimate:
    """The estimate for *now* (the IMU sample's stamp), published at IMU rate.

    Attributes
    ----------
    stamp_ns : int        time the estimate is for (the IMU sample's stamp).
    g_T_m : (4, 4)        marker pose in the arm base g.
    v_g : (3,)            IMU (body) velocity in g [m/s].
    omega_i : (3,)        bias-corrected body rate [rad/s] (zeros for vision_only).
    accel_bias_i : (3,)   accelerometer bias [m/s^2] (body frame).
    gyro_bias_i : (3,)    gyro bias [rad/s] (body frame).
    pose_cov : (6, 6)     covariance of g_T_m, ROTATION FIRST, both in g axes, decoupled:
                          R = Exp(d_theta) R_hat, p = p_hat + d_p  (d_p of the marker origin).
    vel_cov : (3, 3)      covariance of v_g.
    reliable : bool       safe to act on (initialised, not lost, position sigma bounded).
    status : str          "init" | "tracking" | "coasting" | "lost".
    vision_age_s : float  stamp minus the exposure of the last fused vision pose (inf: none).
    success_rate : float  accepted vision frames / frames in the last ``success_window``.
    estimator : str       "gtsam" | "ekf" | "vision_only".
    m_T_i : (4, 4)        constant IMU-in-marker transform (for :meth:`g_T_i`).
    """

    stamp_ns: int
    g_T_m: np.ndarray
    v_g: np.ndarray
    omega_i: np.ndarray
    accel_bias_i: np.ndarray
    gyro_bias_i: np.ndarray
    pose_cov: np.ndarray
    vel_cov: np.ndarray
    reliable: bool
    status: str
    vision_age_s: float
    success_rate: float
    estimator: str
    m_T_i: np.ndarray

    def g_T_i(self) -> np.ndarray:
        """IMU pose in g (4, 4)."""
        return self.g_T_m @ self.m_T_i

    def position_sigma_m(self) -> np.ndarray:
        """1-sigma of the marker position per g axis (3,)."""
        return np.sqrt(np.diag(self.pose_cov)[3:])

    def v_m_g(self) -> np.ndarray:
        """Marker-origin velocity in g (3,)."""
        g_R_i = self.g_T_i()[:3, :3]
        r_g = self.g_T_m[:3, 3] - self.g_T_i()[:3, 3]
        return self.v_g + np.cross(g_R_i @ self.omega_i, r_g)


_new = object.__new__


def make_estimate(stamp_ns: int, g_T_m: np.ndarray, v_g: np.ndarray, omega_i: np.ndarray,
                  accel_bias_i: np.ndarray, gyro_bias_i: np.ndarray, pose_cov: np.ndarray,
                  vel_cov: np.ndarray, reliable: bool, status: str, vision_age_s: float,
                  success_rate: float, estimator: str, m_T_i: np.ndarray) -> Estimate:
    """Build an :class:`Estimate` without the frozen-dataclass per-field ``__setattr__``
    cost (2 us -> 0.4 us; this is on the IMU-rate path).  Same object as the constructor."""
    e = _new(Estimate)
    d = e.__dict__
    d["stamp_ns"] = stamp_ns
    d["g_T_m"] = g_T_m
    d["v_g"] = v_g
    d["omega_i"] = omega_i
    d["accel_bias_i"] = accel_bias_i
    d["gyro_bias_i"] = gyro_bias_i
    d["pose_cov"] = pose_cov
    d["vel_cov"] = vel_cov
    d["reliable"] = reliable
    d["status"] = status
    d["vision_age_s"] = vision_age_s
    d["success_rate"] = success_rate
    d["estimator"] = estimator
    d["m_T_i"] = m_T_i
    return e


@dataclass(frozen=True)
class LiftedVision:
    """A vision pose lifted into g and expressed on the IMU: g_T_i with a body-twist
    covariance (6, 6) (rotation first, IMU frame), ready for a PriorFactorPose3."""

    exposure_ns: int
    g_T_i: np.ndarray
    cov_i: np.ndarray


class SuccessWindow:
    """Thesis 3.1.1: success rate over the last N vision frames with hysteresis."""

    def __init__(self, n: int, lost_failure_ratio: float, ok_success_ratio: float):
        self._w: deque[bool] = deque(maxlen=n)
        self._fail_ratio = lost_failure_ratio
        self._ok_ratio = ok_success_ratio
        self.lost = False

    def push(self, success: bool) -> bool:
        """Record one frame; returns True when this frame made the estimate 'lost'."""
        self._w.append(bool(success))
        n = len(self._w)
        rate = self.rate
        became_lost = False
        if not self.lost and n >= self._w.maxlen * 0.5 and 1.0 - rate >= self._fail_ratio:
            self.lost = True
            became_lost = True
        elif self.lost and rate >= self._ok_ratio:
            self.lost = False
        return became_lost

    @property
    def rate(self) -> float:
        return sum(self._w) / len(self._w) if self._w else 0.0


def vision_cov_to_imu(cov: np.ndarray, c_T_m: np.ndarray, i_T_m: np.ndarray,
                      convention: str) -> np.ndarray:
    """Vision covariance (6, 6) -> covariance (6, 6) of the body twist of g_T_i.

    ``camera``: cov of (d_theta_c, d_t_c), R = Exp(d_theta_c) R_hat, t = t_hat + d_t_c,
    in camera axes (what a PnP rvec/tvec Jacobian gives).  ``marker``: cov of the body
    twist xi_m with c_T_m = c_T_m_hat exp(xi_m).  Both rotation first.
    """
    if convention == "camera":
        M = np.eye(6)
        M[3:, :3] = skew(c_T_m[:3, 3])
        i_T_c = i_T_m @ inv(c_T_m)
        J = adjoint(i_T_c) @ M
    else:
        J = adjoint(i_T_m)
    out = J @ cov @ J.T
    return 0.5 * (out + out.T)


class EstimatorBase:
    """Input checking, counters, arm history, vision queue and lifting for all estimators."""

    name = "base"

    def __init__(self, config: FusionConfig | None = None):
        self.config = c = config or FusionConfig()
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._lock = threading.Lock()
        self.h_T_c = np.array(c.h_T_c, dtype=float)
        self.i_T_m = np.array(c.i_T_m, dtype=float)
        self.m_T_i = inv(self.i_T_m)
        self.m_T_i.setflags(write=False)
        self._i_p_m = self.i_T_m[:3, 3].copy()
        self.noise = c.noise()
        self._arm = PoseHistory(c.arm_history_s, c.arm_max_gap_s)
        self._vision_in: deque[tuple] = deque()
        self._pending: list[LiftedVision] = []
        # IMU buffer: parallel lists + start index (appends under the lock only)
        self._imu_t: list[int] = []
        self._imu_a: list[np.ndarray] = []
        self._imu_w: list[np.ndarray] = []
        self._imu_q: list[np.ndarray | None] = []
        self._imu_start = 0
        self._last_imu_ns: int | None = None
        self._gap_ns = int(c.max_imu_gap_s * 1e9)
        self._reset_gap_ns = int(c.imu_gap_reset_s * 1e9)
        self._max_a2 = c.max_accel_mps2 ** 2
        self._max_w2 = c.max_gyro_rps ** 2
        self._success = SuccessWindow(c.success_window, c.unreliable_failure_ratio,
                                      c.reliable_success_ratio)
        self._last_vision_ns: int | None = None  # exposure of the last fused vision pose
        self._delays: deque[float] = deque(maxlen=c.delay_window)
        self._delay_s = 0.0
        self.latest: Estimate | None = None
        self._g = c.gravity_mps2

    # -- inputs ------------------------------------------------------------------------
    def on_arm_state(self, stamp_ns: int, g_T_h: np.ndarray) -> bool:
        """Store the flange pose g_T_h (4, 4) at ``stamp_ns``; False (counted) if rejected."""
        ok = self._arm.add(stamp_ns, g_T_h)
        if not ok:
            self.counters["arm_state_rejected"] += 1
        return ok

    def on_vision(self, exposure_ns: int, ok: bool, c_T_m: np.ndarray | None = None,
                  cov: np.ndarray | None = None, reason: str = "") -> None:
        """Queue one vision result (cheap; checked and fused in :meth:`update`).

        Parameters
        ----------
        exposure_ns : int   exposure time of the frame.
        ok : bool           the detector found the marker.
        c_T_m : (4, 4)      marker pose in the camera frame (when ok).
        cov : (6, 6)        its covariance, rotation first (see ``vision_cov_convention``).
        reason : str        failure reason (kept only for counting).
        """
        self.counters["vision_received"] += 1
        self._vision_in.append((int(exposure_ns), bool(ok), c_T_m, cov, reason))

    def on_imu(self, stamp_ns: int, accel_i: np.ndarray, gyro_i: np.ndarray,
               q_w_i: np.ndarray | None = None) -> Estimate | None:
        """One IMU sample (specific force (3,) m/s^2, rate (3,) rad/s, AHRS (w,x,y,z) or
        None).  Returns the estimate for ``stamp_ns`` or None (not initialised, or the
        sample was rejected -- see ``counters``)."""
        with self._lock:
            self.counters["imu_received"] += 1
            stamp_ns = int(stamp_ns)
            last = self._last_imu_ns
            if last is not None and stamp_ns <= last:
                self.counters["imu_duplicate" if stamp_ns == last else "imu_backwards"] += 1
                return None
            a = np.asarray(accel_i, dtype=float)
            w = np.asarray(gyro_i, dtype=float)
            if a.shape != (3,) or w.shape != (3,):
                self.counters["imu_invalid_shape"] += 1
                return None
            al, wl = a.tolist(), w.tolist()
            a2 = al[0] * al[0] + al[1] * al[1] + al[2] * al[2]
            w2 = wl[0] * wl[0] + wl[1] * wl[1] + wl[2] * wl[2]
            # one comparison each on the common path (NaN fails it too), sorted out after
            if not (a2 <= self._max_a2 and w2 <= self._max_w2):
                finite = math.isfinite(a2) and math.isfinite(w2)
                self.counters["imu_out_of_range" if finite else "imu_nonfinite"] += 1
                return None
            q = q_w_i  # checked where used (valid_q), not on every sample
            if last is not None and stamp_ns - last > self._gap_ns:
                self.counters["imu_gap"] += 1
                if stamp_ns - last > self._reset_gap_ns:
                    self.counters["imu_gap_reset"] += 1
                    self._imu_gap_reset()
            self._imu_t.append(stamp_ns)
            self._imu_a.append(a)
            self._imu_w.append(w)
            self._imu_q.append(q)
            self._last_imu_ns = stamp_ns
            est = self._predict_now(stamp_ns, a, w, q, al, wl)
            if est is not None:
                self.latest = est
            return est

    def estimate_now(self) -> Estimate | None:
        """The estimate for the newest IMU sample as it stands now: after :meth:`update`
        fused a vision result, the corrected state at that sample's stamp (the one
        :meth:`on_imu` returned for it predates the correction), without waiting for the
        next sample.  None before the estimator is initialised."""
        with self._lock:
            est = self._estimate_latest()
            if est is not None:
                self.latest = est
            return est

    # -- helpers for subclasses ----------------------------------------------------------
    def _estimate_latest(self) -> Estimate | None:
        """Hook (under the lock): the estimate at the newest integrated IMU sample from the
        current state, changing nothing; None if there is none."""
        raise NotImplementedError

    def valid_q(self, q: np.ndarray | None) -> np.ndarray | None:
        """The AHRS quaternion as a unit (4,) array, or None (counted) if unusable."""
        if q is None:
            return None
        try:
            qa = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            qa = np.zeros(0)
        qn = float(qa @ qa) if qa.shape == (4,) else math.nan
        if not abs(qn - 1.0) <= 1e-3:  # also catches NaN
            self.counters["ahrs_invalid"] += 1
            return None
        return qa

    def _imu_gap_reset(self) -> None:
        """Called under the lock on a gap too long to bridge: drop the IMU buffer."""
        self._imu_start = len(self._imu_t)

    def _predict_now(self, stamp_ns: int, a: np.ndarray, w: np.ndarray,
                     q: np.ndarray | None, al: list[float] | None = None,
                     wl: list[float] | None = None) -> Estimate | None:
        """Hook (under the lock): the checked sample -- accel ``a`` (3,), gyro ``w`` (3,),
        AHRS ``q`` (4,) or None, and ``al``, ``wl`` the same accel and gyro as lists of
        floats (:meth:`on_imu` made them for its checks; None from other callers) -- into
        the estimate for ``stamp_ns``, or None."""
        raise NotImplementedError

    def _trim_imu(self) -> None:
        """Drop samples older than the buffer horizon (called from update, under lock)."""
        if self._last_imu_ns is None:
            return
        cutoff = self._last_imu_ns - int(self.config.imu_buffer_s * 1e9)
        j = bisect.bisect_left(self._imu_t, cutoff, lo=self._imu_start)
        self._imu_start = max(self._imu_start, j - 1, 0)
        if self._imu_start > 2048:
            k = self._imu_start
            del self._imu_t[:k], self._imu_a[:k], self._imu_w[:k], self._imu_q[:k]
            self._imu_start = 0

    def _status(self, stamp_ns: int) -> tuple[float, str]:
        age = (stamp_ns - self._last_vision_ns) * 1e-9 if self._last_vision_ns else math.inf
        if self._success.lost:
            return age, "lost"
        return age, ("tracking" if age <= self._delay_s + self.config.tracking_age_s
                     else "coasting")

    def _note_delay(self, exposure_ns: int) -> None:
        """Camera delay measured at run time: newest IMU stamp - exposure when a vision
        result is handled (p90 over the last ``delay_window`` frames)."""
        if self._last_imu_ns is None or exposure_ns > self._last_imu_ns:
            return
        self._delays.append((self._last_imu_ns - exposure_ns) * 1e-9)
        if len(self._delays) >= 5:
            self._delay_s = float(np.percentile(np.fromiter(self._delays, float), 90))

    def _honest(self, status: str, pose_cov: np.ndarray) -> bool:
        """Coasting: reliable only while k x RMS position error <= reliable_error_m."""
        if status != "coasting":
            return True
        c = self.config
        var = float(pose_cov[3, 3] + pose_cov[4, 4] + pose_cov[5, 5])
        return c.reliable_k * math.sqrt(max(var, 0.0)) <= c.reliable_error_m

    def _drain_vision(self) -> list[LiftedVision]:
        """Check and lift the queued vision results; failures go to the success window."""
        out: list[LiftedVision] = []
        while self._vision_in:
            exposure_ns, ok, c_T_m, cov, _reason = self._vision_in.popleft()
            self._note_delay(exposure_ns)
            if not ok:
                self.counters["vision_failed"] += 1
                self._push_success(False)
                continue
            lifted = self._lift(exposure_ns, c_T_m, cov)
            if lifted is None:
                self._push_success(False)
                continue
            out.append(lifted)
        return out

    def _push_success(self, success: bool) -> None:
        if self._success.push(success):
            self.counters["lost"] += 1
            self._on_lost()

    def _on_lost(self) -> None:
        """Hook: the success window says 'lost'."""

    def _lift(self, exposure_ns: int, c_T_m: np.ndarray | None,
              cov: np.ndarray | None) -> LiftedVision | None:
        try:
            T = np.asarray(c_T_m, dtype=float)
            C = np.asarray(cov, dtype=float)
        except (TypeError, ValueError):
            self.counters["vision_invalid"] += 1
            return None
        if T.shape != (4, 4) or C.shape != (6, 6) or not is_transform(T, 1e-5) or \
                not np.all(np.isfinite(C)):
            self.counters["vision_invalid"] += 1
            return None
        C = 0.5 * (C + C.T) * self.config.vision_cov_scale
        try:
            np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            self.counters["vision_invalid"] += 1
            return None
        g_T_h = self._arm.at(exposure_ns)
        if g_T_h is None:
            self.counters["arm_history_missing"] += 1
            return None
        g_T_m = g_T_h @ self.h_T_c @ T
        g_T_i = g_T_m @ self.m_T_i
        cov_i = vision_cov_to_imu(C, T, self.i_T_m, self.config.vision_cov_convention)
        c = self.config
        floor = np.array([c.vision_rot_sigma_floor_rad] * 3 + [c.vision_pos_sigma_floor_m] * 3)
        cov_i = cov_i + np.diag(floor ** 2)
        return LiftedVision(int(exposure_ns), g_T_i, cov_i)

    def _marker_cov(self, R: np.ndarray, P_tp: np.ndarray) -> np.ndarray:
        """(6, 6) cov of the IMU (d_theta_g, d_p_g) -> cov of the marker pose, same form."""
        J = np.eye(6)
        J[3:, :3] = -skew(R @ self._i_p_m)
        return J @ P_tp @ J.T
