"""Baselines with the same API as :class:`duav.fusion.gtsam_fusion.GtsamFusion`.

:class:`EkfFusion` -- the thesis's 9-state EKF (2.6.4): position and velocity of the IMU in
g and the accelerometer bias (body frame).  Orientation is *not* estimated: the AHRS
quaternion ``w_R_i`` gives roll/pitch, and the yaw between the magnetic world frame w and g
comes from vision (``g_R_i_vision w_R_i^T``, low-passed), i.e. ``g_R_i = Rz(psi_wg) w_R_i``.
Thesis matrices:  ``A = [[I, T I, 0], [0, I, -T R], [0, 0, I]]``, input
``R (a_imu - b_a) - g``, measurement ``C = [I 0 0]`` (vision position of the IMU).  Improved
over the thesis where it keeps the comparison fair: the vision position is fused at its
*exposure* time (the filter state is kept there and the IMU replayed to now), and AHRS tilt
error is modelled as extra accelerometer noise (``ekf_tilt_sigma_rad``).

:class:`VisionOnly` -- the lifted vision pose, extrapolated to now at constant velocity (the
thesis experiment's "without IMU" arm, but delay-compensated).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from duav.fusion.core import (
    Estimate,
    EstimatorBase,
    FusionConfig,
    LiftedVision,
    make_estimate,
)
from duav.geometry import R_from_quat, adjoint, log_so3, make_T

_E_Z = np.array([0.0, 0.0, 1.0])
_CHI2_3 = 16.27  # p = 0.999


def _yaw(R: np.ndarray) -> float:
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


def _Rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def consistent(frames: list[LiftedVision], config: FusionConfig) -> bool:
    """Consecutive lifted poses agree with a bounded speed and rate (initialisation)."""
    for m0, m1 in zip(frames, frames[1:], strict=False):
        dt = (m1.exposure_ns - m0.exposure_ns) * 1e-9
        if dt <= 0:
            return False
        s = math.sqrt(max(np.max(np.diag(m0.cov_i)[3:]), 0.0)) + math.sqrt(
            max(np.max(np.diag(m1.cov_i)[3:]), 0.0))
        dp = float(np.linalg.norm(m1.g_T_i[:3, 3] - m0.g_T_i[:3, 3]))
        ang = float(np.linalg.norm(log_so3(m0.g_T_i[:3, :3].T @ m1.g_T_i[:3, :3])))
        if dp > config.init_max_speed_mps * dt + 4.0 * s + 0.005 or \
                ang > config.init_max_rate_rps * dt + 0.05:
            return False
    return True


class _InitMixin:
    """Collect lifted frames until ``init_frames`` consistent ones are in the window."""

    def _init_ready(self, m: LiftedVision) -> list[LiftedVision] | None:
        c = self.config
        buf = self._init_buf
        buf.append(m)
        buf[:] = [b for b in buf if m.exposure_ns - b.exposure_ns <= c.init_window_s * 1e9]
        if len(buf) < c.init_frames:
            return None
        last = buf[-c.init_frames:]
        if not consistent(last, c):
            buf[:] = buf[-1:]
            return None
        self._init_buf = []
        return last


class EkfFusion(_InitMixin, EstimatorBase):
    """Thesis 9-state EKF (p, v in g; accelerometer bias in i), delay-compensated."""

    name = "ekf"

    def __init__(self, config: FusionConfig | None = None):
        super().__init__(config)
        c, n = self.config, self.noise
        # accel noise density^2 + AHRS tilt error as a Gauss-Markov -> white equivalent
        self._qa = n["Na"] ** 2 + (self._g * c.ekf_tilt_sigma_rad) ** 2 * 2.0 * c.ekf_tilt_tau_s
        self._qb = n["Ka"] ** 2
        self._reset()

    def _reset(self) -> None:
        self._initialised = False
        self._init_buf: list[LiftedVision] = []
        self._f_ns: int | None = None  # filter time (exposure of the last fused pose)
        self._x = np.zeros(9)
        self._P = np.eye(9)
        self._psi: float | None = None  # yaw of g relative to w
        self._base = None  # (last_ns, p, v, a_g_last, b_a, R_last, pose_cov, vel_cov, sig)
        self._now = None  # (t_ns, x, P) filter state propagated to the newest sample
        self._gated = 0
        self._R_fallback = np.eye(3)

    def _on_lost(self) -> None:
        self.counters["reinit_lost"] += 1
        self._initialised = False
        self._init_buf = []

    def _imu_gap_reset(self) -> None:
        super()._imu_gap_reset()
        self._base = None
        self._initialised = False

    def _R_of(self, q) -> np.ndarray | None:
        qa = self.valid_q(q)
        if qa is None or self._psi is None:
            return None
        return _Rz(self._psi) @ R_from_quat(qa)

    # -- IMU-rate path ---------------------------------------------------------------------
    def _predict_now(self, stamp_ns, a, w, q, al=None, wl=None) -> Estimate | None:
        b = self._base
        if b is None or stamp_ns <= b[0]:
            return None
        last_ns, p, v, ag0, ba, R0, pc, vc, sig = b
        R = self._R_of(q)
        if R is None:
            R = R0
        ag = R @ (a - ba) - self._g * _E_Z
        dt = (stamp_ns - last_ns) * 1e-9
        am = 0.5 * (ag0 + ag)
        p = p + v * dt + 0.5 * dt * dt * am
        v = v + am * dt
        self._base = (stamp_ns, p, v, ag, ba, R, pc, vc, sig)
        return self._estimate_of(stamp_ns, p, v, R, ba, pc, vc, sig, w)

    def _estimate_latest(self) -> Estimate | None:
        b = self._base
        if b is None or b[0] != self._last_imu_ns or self._imu_start >= len(self._imu_w):
            return None
        stamp_ns, p, v, _ag, ba, R, pc, vc, sig = b
        return self._estimate_of(stamp_ns, p, v, R, ba, pc, vc, sig, self._imu_w[-1])

    def _estimate_of(self, stamp_ns: int, p: np.ndarray, v: np.ndarray, R: np.ndarray,
                     ba: np.ndarray, pc: np.ndarray, vc: np.ndarray, sig: float,
                     w: np.ndarray) -> Estimate:
        """The estimate at ``stamp_ns`` of IMU position ``p`` (3,), velocity ``v`` (3,) and
        attitude ``R`` (3, 3) in g, accel bias ``ba`` (3,), marker pose and velocity
        covariances ``pc`` (6, 6), ``vc`` (3, 3), their largest position std ``sig`` [m],
        gyro sample ``w`` (3,)."""
        age, status = self._status(stamp_ns)
        reliable = (self._initialised and status != "lost" and self._honest(status, pc)
                    and sig <= self.config.max_position_sigma_m)
        if not self._initialised and status != "lost":
            status = "init"
        g_T_m = make_T(R, p) @ self.i_T_m
        return make_estimate(stamp_ns, g_T_m, v, w, ba, np.zeros(3), pc, vc, reliable, status,
                             age, self._success.rate, self.name, self.m_T_i)

    # -- filter ----------------------------------------------------------------------------
    def _propagate(self, x: np.ndarray, P: np.ndarray, t0: int, t1: int, n: int,
                   with_cov: bool = True):
        """Propagate (x, P) over buffered samples from t0 to t1 (ZOH per sample)."""
        S, A, Q = self._imu_t, self._imu_a, self._imu_q
        j = bisect.bisect_right(S, t0, self._imu_start, n) - 1
        j = max(j, self._imu_start)
        t = t0
        R = None
        while t < t1 and j < n:
            t_next = min(S[j + 1], t1) if j + 1 < n else t1
            dt = (t_next - t) * 1e-9
            Rj = self._R_of(Q[j])
            R = Rj if Rj is not None else (R if R is not None else self._R_fallback)
            ag = R @ (A[j] - x[6:9]) - self._g * _E_Z
            x = x.copy()
            x[0:3] += x[3:6] * dt + 0.5 * dt * dt * ag
            x[3:6] += ag * dt
            if with_cov and dt > 0:
                F = np.eye(9)
                F[0:3, 3:6] = np.eye(3) * dt
                F[0:3, 6:9] = -0.5 * dt * dt * R
                F[3:6, 6:9] = -dt * R
                P = F @ P @ F.T
                P[0:3, 0:3] += np.eye(3) * self._qa * dt ** 3 / 3.0
                P[0:3, 3:6] += np.eye(3) * self._qa * dt ** 2 / 2.0
                P[3:6, 0:3] += np.eye(3) * self._qa * dt ** 2 / 2.0
                P[3:6, 3:6] += np.eye(3) * self._qa * dt
                P[6:9, 6:9] += np.eye(3) * self._qb * dt
            t = t_next
            j += 1
        if R is not None:
            self._R_fallback = R
        return x, P

    def update(self) -> int:
        lifted = sorted(self._drain_vision(), key=lambda m: m.exposure_ns)
        with self._lock:
            n = len(self._imu_t)
            last_imu = self._last_imu_ns
        fused = 0
        for m in lifted:
            if last_imu is None or m.exposure_ns > last_imu:
                self.counters["vision_no_imu"] += 1
                continue
            if self._f_ns is not None and m.exposure_ns <= self._f_ns:
                self.counters["vision_duplicate" if m.exposure_ns == self._f_ns
                              else "vision_out_of_order"] += 1
                continue
            fused += int(self._fuse(m, n))
        if fused or self._base is not None:
            self._rebase(n, refilter=bool(fused))
        with self._lock:
            self._trim_imu()
        return fused

    def _ahrs_at(self, t_ns: int, n: int) -> np.ndarray | None:
        j = bisect.bisect_left(self._imu_t, t_ns, self._imu_start, n)
        j = min(max(j, self._imu_start), n - 1)
        return self.valid_q(self._imu_q[j]) if n > self._imu_start else None

    def _fuse(self, m: LiftedVision, n: int) -> bool:
        c = self.config
        q = self._ahrs_at(m.exposure_ns, n)
        if q is None:
            self.counters["vision_no_imu"] += 1
            return False
        R_vis = m.g_T_i[:3, :3]
        psi_meas = _yaw(R_vis @ R_from_quat(q).T)
        Rp = R_vis @ m.cov_i[3:, 3:] @ R_vis.T
        z = m.g_T_i[:3, 3]
        if not self._initialised:
            frames = self._init_ready(m)
            self._push_success(True)
            if frames is None:
                return False
            dt = (frames[-1].exposure_ns - frames[0].exposure_ns) * 1e-9
            v0 = (frames[-1].g_T_i[:3, 3] - frames[0].g_T_i[:3, 3]) / dt
            self._x = np.concatenate([z, v0, np.zeros(3)])
            self._P = np.diag(np.concatenate([np.diag(Rp), [c.init_velocity_sigma_mps ** 2] * 3,
                                              [self.noise["ba0"] ** 2] * 3]))
            self._psi = psi_meas
            self._R_fallback = R_vis
            self._f_ns = m.exposure_ns
            self._initialised = True
            self.counters["init"] += 1
            self._last_vision_ns = m.exposure_ns
            self.counters["vision_fused"] += 1
            return True
        x, P = self._propagate(self._x, self._P, self._f_ns, m.exposure_ns, n)
        r = z - x[0:3]
        S = P[0:3, 0:3] + Rp
        d2 = float(r @ np.linalg.solve(S, r))
        if d2 > _CHI2_3:
            self.counters["vision_gated"] += 1
            self._push_success(False)
            self._gated += 1
            if self._gated >= c.gate_reinit_count:
                self.counters["reinit_gating"] += 1
                self.counters["reinit"] += 1
                self._initialised = False
                self._gated = 0
            return False
        self._gated = 0
        K = np.linalg.solve(S, P[0:3, :]).T  # P H^T S^-1
        x = x + K @ r
        P = (np.eye(9) - K[:, :3] @ np.eye(3, 9)) @ P
        self._x, self._P = x, 0.5 * (P + P.T)
        self._f_ns = m.exposure_ns
        d = math.atan2(math.sin(psi_meas - self._psi), math.cos(psi_meas - self._psi))
        self._psi += c.ekf_yaw_alpha * d
        self._last_vision_ns = m.exposure_ns
        self.counters["vision_fused"] += 1
        self.counters["keyframes"] += 1
        self._push_success(True)
        return True

    def _rebase(self, n: int, refilter: bool) -> None:
        if not self._initialised or self._f_ns is None or n <= self._imu_start:
            return
        t1 = self._imu_t[n - 1]
        if refilter or self._now is None:
            x, P = self._propagate(self._x, self._P, self._f_ns, t1, n)
        else:  # coasting: advance the previous 'now' state incrementally
            t_prev, x, P = self._now
            x, P = self._propagate(x, P, t_prev, t1, n)
        self._now = (t1, x, P)
        q = self.valid_q(self._imu_q[n - 1])
        R = _Rz(self._psi) @ R_from_quat(q) if q is not None else self._R_fallback
        ag = R @ (self._imu_a[n - 1] - x[6:9]) - self._g * _E_Z
        c = self.config
        rot_var = np.array([c.ekf_tilt_sigma_rad ** 2] * 2 + [(2.0 * math.pi / 180) ** 2])
        Ptp = np.zeros((6, 6))
        Ptp[:3, :3] = np.diag(rot_var)
        Ptp[3:, 3:] = P[0:3, 0:3]
        pc = self._marker_cov(R, Ptp)
        vc = P[3:6, 3:6].copy()
        sig = math.sqrt(float(np.max(np.diag(pc)[3:])))
        ba = x[6:9].copy()
        with self._lock:
            b = (t1, x[0:3].copy(), x[3:6].copy(), ag, ba, R, pc, vc, sig)
            # replay samples that arrived meanwhile (mean only)
            for j in range(n, len(self._imu_t)):
                self._base = b
                self._predict_now(self._imu_t[j], self._imu_a[j], self._imu_w[j],
                                  self._imu_q[j])
                b = self._base
            self._base = b


class VisionOnly(_InitMixin, EstimatorBase):
    """Lifted vision pose, constant-velocity extrapolation to now (no IMU information)."""

    name = "vision_only"

    def __init__(self, config: FusionConfig | None = None):
        super().__init__(config)
        self._base = None  # (t_e, g_T_m, v, pose_cov)
        self._v = np.zeros(3)
        self._prev: LiftedVision | None = None
        self._initialised = False
        self._init_buf: list[LiftedVision] = []
        self._zero3 = np.zeros(3)
        self._zero3.setflags(write=False)

    def _on_lost(self) -> None:
        self.counters["reinit_lost"] += 1

    def _predict_now(self, stamp_ns, a, w, q, al=None, wl=None) -> Estimate | None:
        b = self._base
        if b is None:
            return None
        t_e, g_T_m, v, pc, vc = b
        c = self.config
        h = min(max((stamp_ns - t_e) * 1e-9, 0.0), c.vo_max_extrapolation_s)
        T = g_T_m.copy()
        T[:3, 3] += v * h
        pc_now = pc.copy()
        pc_now[3:, 3:] += vc * h * h
        age, status = self._status(stamp_ns)
        sig = math.sqrt(float(np.max(np.diag(pc_now)[3:])))
        reliable = status != "lost" and sig <= c.max_position_sigma_m and age < 1.0
        return make_estimate(stamp_ns, T, v, self._zero3, self._zero3, self._zero3, pc_now,
                             vc, reliable, status, age, self._success.rate, self.name,
                             self.m_T_i)

    def _estimate_latest(self) -> Estimate | None:
        if self._base is None or self._last_imu_ns is None:
            return None
        return self._predict_now(self._last_imu_ns, self._zero3, self._zero3, None)

    def update(self) -> int:
        lifted = sorted(self._drain_vision(), key=lambda m: m.exposure_ns)
        c = self.config
        k = 0
        for m in lifted:
            if self._prev is not None and m.exposure_ns <= self._prev.exposure_ns:
                self.counters["vision_out_of_order"] += 1
                continue
            g_T_m = m.g_T_i @ self.i_T_m
            R = g_T_m[:3, :3]
            if self._prev is None or not consistent([self._prev, m], c):
                self._v = np.zeros(3)
                vc = np.eye(3) * c.init_velocity_sigma_mps ** 2
                if self._prev is not None:
                    self.counters["reinit"] += 1
            else:
                dt = (m.exposure_ns - self._prev.exposure_ns) * 1e-9
                v_meas = (m.g_T_i[:3, 3] - self._prev.g_T_i[:3, 3]) / dt
                a = c.vo_velocity_alpha
                self._v = (1 - a) * self._v + a * v_meas
                s2 = float(np.trace(m.cov_i[3:, 3:])) / 3.0
                vc = np.eye(3) * (2.0 * s2 / dt ** 2 * a / (2 - a) + 0.05 ** 2)
            if not self._initialised:
                self._initialised = True
                self.counters["init"] += 1
            # marker pose covariance in g (rot first): IMU body twist -> marker body -> g
            J = adjoint(self.m_T_i)
            Cm = J @ m.cov_i @ J.T
            G = np.zeros((6, 6))
            G[:3, :3] = R
            G[3:, 3:] = R
            pc = G @ Cm @ G.T
            with self._lock:
                self._base = (m.exposure_ns, g_T_m, self._v.copy(), pc, vc)
            self._prev = m
            self._last_vision_ns = m.exposure_ns
            self.counters["vision_fused"] += 1
            self._push_success(True)
            k += 1
        return k
