"""GTSAM fusion: IMU preintegration + delayed vision pose factors, estimate for *now*.

Structure (see docs/fusion.md):

* Keyframes at vision **exposure** times.  Between consecutive keyframes a
  ``CombinedImuFactor`` built from the raw accel/gyro samples (trapezoidal integration of
  the piecewise-linear signal; the sample interval straddling an exposure time is split at
  the exposure).  On each keyframe a ``PriorFactorPose3`` on the IMU pose
  ``g_T_i = g_T_h(t_exp) h_T_c c_T_m m_T_i`` with the vision covariance carried to the IMU
  body twist (Pose3 order: rotation first).  Optional ``AttitudeFactorPose3`` (roll/pitch
  from the AHRS, yaw-free).  Full orientation, velocity, accel and gyro biases estimated
  in an ``IncrementalFixedLagSmoother`` (every key timestamped).
* Vision arrives ~150 ms late and possibly out of order: IMU is buffered; a pose newer
  than the last keyframe appends a keyframe; an older one (still inside the lag) is
  *inserted*: the IMU factor across it is removed and replaced by two.
* Output: after each smoother update the newest keyframe state + bias + joint covariance
  become the *base*; IMU samples since are re-integrated, and every new sample is
  integrated into the base's preintegration and predicted (``NavState``), so
  ``on_imu`` costs one ``integrateMeasurement`` + one ``predict``.  The covariance
  (15-state error model, g axes) is propagated over the buffered samples in ``update``
  (every ``cov_every`` samples per step), so on the IMU path it lags by at most one
  ``update`` period (one vision frame, 33 ms).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from duav.fusion.core import (
    Estimate,
    EstimatorBase,
    FusionConfig,
    LiftedVision,
    make_estimate,
)
from duav.geometry import log_so3, skew

_E_Z = np.array([0.0, 0.0, 1.0])
_DUP_NS = 500_000  # two exposures closer than 0.5 ms are the same frame
_COV_IMU_NS = 50_000_000  # the IMU path propagates a covariance older than this
_GRAVITY_DIR = np.array([0.0, 0.0, -1.0])


@dataclass(slots=True)
class _Base:
    """Prediction base: state at keyframe time + preintegration up to the last sample."""

    nav: gtsam.NavState
    bias: gtsam.imuBias.ConstantBias
    bias_a: np.ndarray
    bias_g: np.ndarray
    pim: gtsam.PreintegratedImuMeasurements  # (combined in ReferenceGtsamFusion)
    kf_ns: int
    last_ns: int
    last_a: np.ndarray  # the last integrated sample (accel, gyro): see set_last
    last_w: np.ndarray
    P: np.ndarray  # (15, 15) error state (theta_g, p_g, v_g, b_a, b_g) at last_ns
    cov_dt: float
    n: int
    cov_ns: int  # time the covariance P refers to (advanced in update, not on_imu)
    nav_now: gtsam.NavState
    pose_cov: np.ndarray
    vel_cov: np.ndarray
    pos_sigma_max: float
    #: the reliability terms of pose_cov (kept with it): position sigma bounded, and the
    #: coasting test of :meth:`EstimatorBase._honest`
    sigma_ok: bool = False
    honest_ok: bool = False
    #: last_a, last_w as lists of floats (the IMU path's midpoint sums)
    last_al: list[float] | None = None
    last_wl: list[float] | None = None
    #: pim.integrateMeasurement and pim.predict, bound once (the IMU-rate path)
    integrate: Callable[..., None] | None = None
    predict: Callable[..., gtsam.NavState] | None = None

    def __post_init__(self) -> None:
        self.integrate = self.pim.integrateMeasurement
        self.predict = self.pim.predict
        self.set_last(self.last_ns, self.last_a, self.last_w)

    def set_last(self, t_ns: int, a: np.ndarray, w: np.ndarray) -> None:
        """The last integrated sample: stamp, accel (3,), gyro (3,)."""
        self.last_ns, self.last_a, self.last_w = t_ns, a, w
        self.last_al, self.last_wl = a.tolist(), w.tolist()


#: (row, column) offsets of the diagonal 3x3 blocks of propagate_cov's process noise:
#: theta, p, p-v, v-p, v, b_a, b_g (flat indices into the 15 x 15 covariance)
_Q_BLOCKS = ((0, 0), (3, 3), (3, 6), (6, 3), (6, 6), (9, 9), (12, 12))
_Q_FLAT = np.array([(r + i) * 15 + c + i for r, c in _Q_BLOCKS for i in range(3)])


def propagate_cov(P: np.ndarray, R: np.ndarray, f_i: np.ndarray, dt: float,
                  noise: dict[str, float]) -> np.ndarray:
    """Propagate a (15, 15) error-state covariance over ``dt``.

    Error state (theta_g, p_g, v_g, b_a, b_g): R = Exp(theta_g) R_hat, g axes for the first
    three blocks, body axes for the biases.  ``f_i`` is the bias-corrected specific force.
    Transition F = I + A dt + (A dt)^2 / 2 written out blockwise (this runs on the IMU-rate
    path every ``cov_every`` samples).
    """
    Rdt = R * dt
    Sdt = skew(R @ f_i) * dt
    F = np.eye(15)
    F[0:3, 12:15] = -Rdt
    F[3:6, 6:9] = np.eye(3) * dt
    F[3:6, 0:3] = -0.5 * dt * Sdt
    F[3:6, 9:12] = -0.5 * dt * Rdt
    F[6:9, 0:3] = -Sdt
    F[6:9, 9:12] = -Rdt
    F[6:9, 12:15] = 0.5 * Sdt @ Rdt
    F[3:6, 12:15] = (dt / 6.0) * (Sdt @ Rdt)  # third-order term, keeps the tilt coupling
    out = F @ P @ F.T
    Na2, Ng2 = noise["Na"] ** 2, noise["Ng"] ** 2
    q_pv = Na2 * dt ** 2 / 2.0
    # the process noise, added entry by entry in one indexed add (blocks as in _Q_BLOCKS)
    out.reshape(-1)[_Q_FLAT] += np.repeat(
        (Ng2 * dt, Na2 * dt ** 3 / 3.0, q_pv, q_pv, Na2 * dt, noise["Ka"] ** 2 * dt,
         noise["Kg"] ** 2 * dt), 3)
    return out


class GtsamFusion(EstimatorBase):
    """IMU preintegration + delayed vision factors in a fixed-lag smoother."""

    name = "gtsam"

    def __init__(self, config: FusionConfig | None = None):
        super().__init__(config)
        c, n = self.config, self.noise
        p = gtsam.PreintegrationCombinedParams.MakeSharedU(self._g)
        # Continuous-time covariances (density^2): GTSAM divides by dt itself.
        p.setAccelerometerCovariance(np.eye(3) * n["Na"] ** 2)
        p.setGyroscopeCovariance(np.eye(3) * n["Ng"] ** 2)
        p.setIntegrationCovariance(np.eye(3) * 1e-10)
        p.setBiasAccCovariance(np.eye(3) * n["Ka"] ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * n["Kg"] ** 2)
        self._pparams = p
        self._P_im = gtsam.Pose3(self.i_T_m)
        self._X_im = gtsam.NavState(self._P_im, np.zeros(3))  # see _pose_velocity
        self._base: _Base | None = None
        self._reset_requested = False
        #: after a re-initialisation from gated poses: unreliable until vision is fused
        #: up to this exposure (reinit_confirm_s later)
        self._confirm_until_ns: int | None = None
        self._reinit_from_gating = False
        self._t0_ns: int | None = None
        self._lag_ns = int(c.smoother_lag_s * 1e9)
        self._reset_smoother()
        self._refresh_output()

    # -- smoother lifecycle ----------------------------------------------------------------
    def _new_smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        return gtsam.IncrementalFixedLagSmoother(self.config.smoother_lag_s, params)

    def _reset_smoother(self) -> None:
        self._smoother = self._new_smoother()
        self._kf_t: list[int] = []
        self._kf_key: list[int] = []
        self._imu_factor_idx: dict[int, int] = {}
        self._next_key = 0
        self._initialised = False
        self._init_buf: list[LiftedVision] = []
        self._gated: list[LiftedVision] = []
        self._kf_nav: gtsam.NavState | None = None
        self._kf_bias = gtsam.imuBias.ConstantBias()
        self._kf_P: np.ndarray | None = None

    def _imu_gap_reset(self) -> None:  # under the lock, from on_imu
        super()._imu_gap_reset()
        self._base = None
        self._reset_requested = True

    def _on_lost(self) -> None:
        self.counters["reinit_lost"] += 1
        self._reset_smoother()

    def _ts(self, t_ns: int) -> float:
        if self._t0_ns is None:
            self._t0_ns = t_ns
        return (t_ns - self._t0_ns) * 1e-9

    # -- IMU integration -------------------------------------------------------------------
    def _interp(self, j: int, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """accel, gyro linearly interpolated at t in [S[j-1], S[j]]."""
        S, A, W = self._imu_t, self._imu_a, self._imu_w
        t0, t1 = S[j - 1], S[j]
        if t_ns <= t0:
            return A[j - 1], W[j - 1]
        if t_ns >= t1:
            return A[j], W[j]
        u = (t_ns - t0) / (t1 - t0)
        return A[j - 1] + u * (A[j] - A[j - 1]), W[j - 1] + u * (W[j] - W[j - 1])

    def _segments(self, t0_ns: int, t1_ns: int, n: int):
        """Yield (a_mid, w_mid, dt_s, t_end_ns, a_end, w_end) trapezoid pieces over
        [t0, t1] of the piecewise-linear IMU signal; the straddling intervals are split.
        Returns None (no iteration) if the buffer does not cover [t0, t1]."""
        S, A, W = self._imu_t, self._imu_a, self._imu_w
        lo = self._imu_start
        j = bisect.bisect_right(S, t0_ns, lo, n)
        if j >= n:
            a0, w0 = A[n - 1], W[n - 1]
        else:
            a0, w0 = self._interp(j, t0_ns)
        tp = t0_ns
        while tp < t1_ns:
            if j < n and S[j] < t1_ns:
                tn, an, wn = S[j], A[j], W[j]
            else:
                tn = t1_ns
                an, wn = self._interp(j, t1_ns) if j < n else (A[n - 1], W[n - 1])
            yield 0.5 * (a0 + an), 0.5 * (w0 + wn), (tn - tp) * 1e-9, tn, an, wn
            a0, w0, tp = an, wn, tn
            j += 1

    def _covered(self, t0_ns: int, t1_ns: int, n: int) -> bool:
        lo = self._imu_start
        return n > lo and self._imu_t[lo] <= t0_ns and t1_ns <= self._imu_t[n - 1]

    def _preintegrate(self, t0_ns: int, t1_ns: int, n: int,
                      bias: gtsam.imuBias.ConstantBias):
        if not self._covered(t0_ns, t1_ns, n):
            return None
        pim = gtsam.PreintegratedCombinedMeasurements(self._pparams, bias)
        for a, w, dt, *_ in self._segments(t0_ns, t1_ns, n):
            if dt > 0.0:
                pim.integrateMeasurement(a, w, dt)
        return pim

    # -- the IMU-rate path (under the lock) ----------------------------------------------------
    def _new_base_pim(self, bias: gtsam.imuBias.ConstantBias):
        """The base's preintegration, used only to predict: the 9-state
        ``PreintegratedImuMeasurements`` integrates the same deltas as the combined one
        (the same ``update`` of the same preintegration type, so the same predictions) and
        skips the 15 x 15 covariance step nothing reads here (the base propagates its own
        covariance, :func:`propagate_cov`)."""
        return gtsam.PreintegratedImuMeasurements(self._pparams, bias)

    def _predict_now(self, stamp_ns: int, a: np.ndarray, w: np.ndarray,
                     q: np.ndarray | None, al: list[float] | None = None,
                     wl: list[float] | None = None) -> Estimate | None:
        """Integrate one sample into the base and return the estimate for ``stamp_ns``.

        The same figures as :class:`duav.fusion.reference.ReferenceGtsamFusion` (its
        readable form, tested equal) for less: the midpoint sums in floats (``al``, ``wl``:
        the sample as :meth:`on_imu` checked it), the 9-state preintegration
        (:meth:`_new_base_pim`), bound ``pim`` methods, the pose and velocity read from one
        ``NavState`` (:meth:`_pose_velocity`), and the reliability terms that change only
        in ``update`` taken from its snapshot (:meth:`_refresh_output`) instead of being
        recomputed per sample.
        """
        b = self._base
        if b is None or stamp_ns <= b.last_ns:
            return None
        # the trapezoid's midpoints in floats (the same IEEE sums as (b.last_a + a) * 0.5);
        # the binding converts the lists as it copies arrays
        la, lw = b.last_al, b.last_wl
        if al is None or wl is None:
            al, wl = a.tolist(), w.tolist()
        b.integrate([(la[0] + al[0]) * 0.5, (la[1] + al[1]) * 0.5, (la[2] + al[2]) * 0.5],
                    [(lw[0] + wl[0]) * 0.5, (lw[1] + wl[1]) * 0.5, (lw[2] + wl[2]) * 0.5],
                    (stamp_ns - b.last_ns) * 1e-9)
        b.last_ns, b.last_a, b.last_w, b.last_al, b.last_wl = stamp_ns, a, w, al, wl
        nav = b.predict(b.nav, b.bias)
        b.nav_now = nav
        if stamp_ns - b.cov_ns >= _COV_IMU_NS:
            # no update() for a while (a frozen camera sends nothing): the covariance
            # must grow on the IMU path too, or a drifting estimate would stay reliable
            R = nav.attitude().matrix()
            b.P = propagate_cov(b.P, R, a - b.bias_a, (stamp_ns - b.cov_ns) * 1e-9, self.noise)
            b.cov_ns = stamp_ns
            self._publish_cov(b, R)
        return self._estimate_of(b, nav, stamp_ns, w)

    def _estimate_latest(self) -> Estimate | None:
        b = self._base_at_newest()
        return None if b is None else self._estimate_of(b, b.nav_now, b.last_ns, b.last_w)

    def _base_at_newest(self) -> _Base | None:
        """The prediction base if it has integrated the newest buffered IMU sample."""
        b = self._base
        if b is None or self._imu_start >= len(self._imu_t) or b.last_ns != self._last_imu_ns:
            return None
        return b

    def _estimate_of(self, b: _Base, nav: gtsam.NavState, stamp_ns: int,
                     w: np.ndarray) -> Estimate:
        """The estimate of IMU state ``nav`` at ``stamp_ns`` (gyro sample ``w`` (3,)): the
        status and reliability from :meth:`_refresh_output`'s snapshot."""
        lv = self._out_last_vision_ns
        age = (stamp_ns - lv) * 1e-9 if lv else math.inf
        if self._out_lost:
            status, reliable = "lost", False
        elif age <= self._out_tracking_s:
            status, reliable = "tracking", self._out_ok and b.sigma_ok
        else:
            status, reliable = "coasting", self._out_ok and b.sigma_ok and b.honest_ok
        if not self._out_initialised and status != "lost":
            status = "init"
        g_T_m, v_g = self._pose_velocity(nav)
        return make_estimate(stamp_ns, g_T_m, v_g, w - b.bias_g, b.bias_a, b.bias_g,
                             b.pose_cov, b.vel_cov, reliable, status, age, self._out_rate,
                             self.name, self.m_T_i)

    def _pose_velocity(self, nav: gtsam.NavState) -> tuple[np.ndarray, np.ndarray]:
        """The marker pose g_T_m (4, 4) and the IMU velocity v_g (3,) of an IMU state.

        One composition with the constant ``NavState(i_T_m, 0)`` and one matrix: the
        (5, 5) ``[[R, p, v], [0, 1, 0], [0, 0, 1]]`` of ``(g_R_m, g_p_m, v_g)`` holds both;
        the same numbers as ``nav.pose().compose(i_T_m).matrix()`` and ``nav.velocity()``
        (the group law composes the pose as Pose3 does and adds ``R 0`` to v), for two
        binding calls instead of four.  Both are views of that fresh matrix (disjoint
        parts of it, not C-contiguous).
        """
        M = nav.compose(self._X_im).matrix()
        return M[:4, :4], M[:3, 4]

    def _refresh_output(self) -> None:
        """Snapshot the terms of the estimate's status and reliability that only ``update``
        changes (the success window, the last fused exposure, the measured camera delay,
        initialisation and re-init confirmation); called at the end of ``update``."""
        s = self._success
        self._out_lost = s.lost
        self._out_rate = s.rate
        self._out_last_vision_ns = self._last_vision_ns
        self._out_tracking_s = self._delay_s + self.config.tracking_age_s
        self._out_initialised = self._initialised
        self._out_ok = self._initialised and (
            self._confirm_until_ns is None
            or (self._last_vision_ns or 0) >= self._confirm_until_ns)

    def _step_cov(self, b: _Base, nav: gtsam.NavState, a: np.ndarray) -> np.ndarray:
        """Propagate the base covariance over the samples since the last step; returns the
        attitude (3, 3) it used (for :meth:`_publish_cov`)."""
        R = nav.attitude().matrix()
        b.P = propagate_cov(b.P, R, a - b.bias_a, b.cov_dt, self.noise)
        b.cov_dt, b.n = 0.0, 0
        return R

    def _publish_cov(self, b: _Base, R: np.ndarray) -> None:
        pc = self._marker_cov(R, b.P[:6, :6])
        vc = b.P[6:9, 6:9].copy()
        self._set_cov(b, pc, vc, math.sqrt(max(float(np.max(np.diag(pc)[3:])), 0.0)))

    def _set_cov(self, b: _Base, pc: np.ndarray, vc: np.ndarray, sigma_max: float) -> None:
        """The base's output covariances and the reliability terms that depend on them."""
        pc.setflags(write=False)
        vc.setflags(write=False)
        b.pose_cov, b.vel_cov, b.pos_sigma_max = pc, vc, sigma_max
        b.sigma_ok = sigma_max <= self.config.max_position_sigma_m
        b.honest_ok = self._honest("coasting", pc)

    # -- the smoother path -------------------------------------------------------------------
    def update(self) -> int:
        """Fuse the queued vision results; returns the number of keyframes added."""
        if self._reset_requested:
            self._reset_requested = False
            self.counters["reinit"] += 1
            self._reset_smoother()
        for m in self._drain_vision():
            if any(abs(p.exposure_ns - m.exposure_ns) < _DUP_NS for p in self._pending):
                self.counters["vision_duplicate"] += 1
                continue
            bisect.insort(self._pending, m, key=lambda v: v.exposure_ns)
        with self._lock:
            last_imu = self._last_imu_ns
            n_imu = len(self._imu_t)
        added = 0
        keep: list[LiftedVision] = []
        max_pend = int(self.config.max_vision_pending_s * 1e9)
        for m in self._pending:
            if last_imu is None or m.exposure_ns > last_imu:
                if last_imu is not None and m.exposure_ns - last_imu > max_pend:
                    self.counters["vision_no_imu"] += 1
                else:
                    keep.append(m)
                continue
            try:
                added += int(self._process(m, n_imu))
            except RuntimeError:  # gtsam: indeterminant system, missing key, ...
                self.counters["smoother_error"] += 1
                self.counters["reinit"] += 1
                self._reset_smoother()
        self._pending = keep
        if added:
            try:
                self._rebase(n_imu)
            except RuntimeError:
                self.counters["smoother_error"] += 1
                self.counters["reinit"] += 1
                self._reset_smoother()
        else:
            self._advance_cov()
        with self._lock:
            self._trim_imu()
            self._refresh_output()
        return added

    def _process(self, m: LiftedVision, n: int) -> bool:
        if not self._initialised:
            return self._try_init(m, n)
        t = m.exposure_ns
        k = bisect.bisect_left(self._kf_t, t)
        near = [self._kf_t[i] for i in (k - 1, k) if 0 <= i < len(self._kf_t)]
        if any(abs(tk - t) < _DUP_NS for tk in near):
            self.counters["vision_duplicate"] += 1
            return False
        if k < len(self._kf_t):
            self.counters["vision_out_of_order"] += 1
            newest = self._kf_t[-1]
            if k == 0 or self._kf_t[k - 1] < newest - self._lag_ns + 100_000_000:
                self.counters["vision_too_old"] += 1
                return False
        # gating against the prediction at the exposure time
        ka = self._kf_key[k - 1]
        if k == len(self._kf_t):
            nav_a, bias_a = self._kf_nav, self._kf_bias
        else:
            nav_a = gtsam.NavState(self._smoother.calculateEstimatePose3(X(ka)),
                                   self._smoother.calculateEstimateVector(V(ka)))
            bias_a = self._smoother.calculateEstimateConstantBias(B(ka))
        pim1 = self._preintegrate(self._kf_t[k - 1], t, n, bias_a)
        if pim1 is None:
            self.counters["vision_no_imu"] += 1
            lo = self._imu_start
            if k == len(self._kf_t) and (n <= lo or self._imu_t[lo] > self._kf_t[-1]):
                # The IMU that would bridge the newest keyframe to this frame has left the
                # buffer (no usable vision or arm state for longer than imu_buffer_s, e.g. a
                # restarted KRC or camera): the smoother can never be extended again.
                # Re-initialise from this and the next consistent poses.
                self.counters["reinit_stale"] += 1
                self.counters["reinit"] += 1
                self._reset_smoother()
                return self._try_init(m, n)
            return False
        pred = pim1.predict(nav_a, bias_a)
        if not self._gate(m, pred, (t - self._kf_t[k - 1]) * 1e-9):
            return False
        self._gated.clear()
        kn = self._next_key
        self._next_key += 1
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.CombinedImuFactor(X(ka), V(ka), X(kn), V(kn), B(ka), B(kn), pim1))
        remove: list[int] = []
        if k < len(self._kf_t):  # insert between ka and kb
            kb = self._kf_key[k]
            pim2 = self._preintegrate(t, self._kf_t[k], n, bias_a)
            if pim2 is None or kb not in self._imu_factor_idx:
                self.counters["vision_too_old"] += 1
                return False
            graph.add(gtsam.CombinedImuFactor(X(kn), V(kn), X(kb), V(kb), B(kn), B(kb), pim2))
            remove = [self._imu_factor_idx[kb]]
        graph.add(gtsam.PriorFactorPose3(X(kn), gtsam.Pose3(m.g_T_i),
                                         gtsam.noiseModel.Gaussian.Covariance(m.cov_i)))
        self._add_tilt_factor(graph, X(kn), t, n)
        values.insert(X(kn), pred.pose())
        values.insert(V(kn), pred.velocity())
        values.insert(B(kn), bias_a)
        ts = self._ts(t)
        self._smoother.update(graph, values, {X(kn): ts, V(kn): ts, B(kn): ts}, remove)
        idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())
        self._imu_factor_idx[kn] = idx[0]
        if remove:
            self._imu_factor_idx[self._kf_key[k]] = idx[1]
        self._kf_t.insert(k, t)
        self._kf_key.insert(k, kn)
        self._after_keyframe(m)
        return True

    def _add_tilt_factor(self, graph: gtsam.NonlinearFactorGraph, key: int, t_ns: int,
                         n: int) -> None:
        if not self.config.use_ahrs_tilt_factor:
            return
        j = bisect.bisect_left(self._imu_t, t_ns, self._imu_start, n)
        j = min(max(j, self._imu_start), n - 1)
        q = self.valid_q(self._imu_q[j])
        if q is None:
            return
        w, x, y, z = q
        # third row of w_R_i = body-frame "up" measured by the AHRS (yaw-free)
        up_i = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
        graph.add(gtsam.AttitudeFactorPose3(
            key, gtsam.Unit3(_E_Z), gtsam.noiseModel.Isotropic.Sigma(
                2, self.config.ahrs_tilt_sigma_rad), gtsam.Unit3(up_i)))

    def _gate(self, m: LiftedVision, pred: gtsam.NavState, horizon_s: float) -> bool:
        P = self._kf_P
        R = pred.attitude().matrix()
        if P is None:
            return True
        P = propagate_cov(P, R, R.T @ (self._g * _E_Z), max(horizon_s, 0.0), self.noise)
        Jb = np.zeros((6, 6))
        Jb[:3, :3] = R.T
        Jb[3:, 3:] = R.T
        k2 = (self.config.gate_coast_sigma_scale ** 2
              if horizon_s > self.config.gate_coast_after_s else 1.0)
        S = k2 * (Jb @ P[:6, :6] @ Jb.T) + m.cov_i
        Tp = pred.pose().matrix()
        Rr = Tp[:3, :3].T @ m.g_T_i[:3, :3]
        r = np.concatenate([log_so3(Rr), Tp[:3, :3].T @ (m.g_T_i[:3, 3] - Tp[:3, 3])])
        d2 = float(r @ np.linalg.solve(S, r))
        if d2 <= self.config.gate_chi2:
            return True
        self.counters["vision_gated"] += 1
        self._push_success(False)
        self._gated.append(m)
        if len(self._gated) >= self.config.gate_reinit_count:
            self.counters["reinit_gating"] += 1
            self.counters["reinit"] += 1
            recent = self._gated[-self.config.init_frames:]
            self._reset_smoother()
            self._init_buf = recent[:-1]
            self._reinit_from_gating = True
        return False

    def _after_keyframe(self, m: LiftedVision) -> None:
        kn = self._kf_key[-1]
        self._kf_nav = gtsam.NavState(self._smoother.calculateEstimatePose3(X(kn)),
                                      self._smoother.calculateEstimateVector(V(kn)))
        self._kf_bias = self._smoother.calculateEstimateConstantBias(B(kn))
        self.counters["vision_fused"] += 1
        self.counters["keyframes"] += 1
        self._push_success(True)
        if self._last_vision_ns is None or m.exposure_ns > self._last_vision_ns:
            self._last_vision_ns = m.exposure_ns
        # forget keyframes that left the smoother window
        cutoff = self._kf_t[-1] - self._lag_ns
        while len(self._kf_t) > 2 and self._kf_t[0] < cutoff:
            self._kf_t.pop(0)
            self._imu_factor_idx.pop(self._kf_key.pop(0), None)
        if self._smoother.getFactors().size() >= self.config.compact_slots:
            self._compact()

    def _compact(self) -> None:
        """Carry the live factors over to a fresh smoother, so memory stays flat.

        iSAM2 keeps a slot for every factor it ever held: marginalising a keyframe out of
        the window nulls its factors' slots but never frees them (53 911 slots for 62 live
        factors after 10 minutes, 0.37 MB/min).  The live factors -- the marginal
        ``LinearContainerFactor`` of everything that left the window included -- carry all
        the information, so a smoother rebuilt from them at the current estimate, with the
        same key timestamps, is the same smoother minus the empty slots.
        """
        old = self._smoother.getFactors()
        graph = gtsam.NonlinearFactorGraph()
        live = [i for i in range(old.size()) if old.exists(i)]
        for i in live:
            graph.add(old.at(i))
        values = self._smoother.calculateEstimate()
        stamps = self._smoother.timestamps()
        fresh = self._new_smoother()
        fresh.update(graph, values, stamps)
        new_idx = list(fresh.getISAM2Result().getNewFactorsIndices())
        remap = dict(zip(live, new_idx, strict=True))
        self._smoother = fresh
        self._imu_factor_idx = {k: remap[i] for k, i in self._imu_factor_idx.items()
                                if i in remap}
        self.counters["smoother_compactions"] += 1

    def _try_init(self, m: LiftedVision, n: int) -> bool:
        c = self.config
        if n <= self._imu_start or self._imu_t[self._imu_start] > m.exposure_ns:
            self.counters["vision_no_imu"] += 1  # e.g. exposed during an IMU outage
            return False
        buf = self._init_buf
        buf.append(m)
        buf[:] = [b for b in buf if m.exposure_ns - b.exposure_ns <= c.init_window_s * 1e9]
        self._push_success(True)
        if len(buf) < c.init_frames:
            return False
        last = buf[-c.init_frames:]
        for m0, m1 in zip(last, last[1:], strict=False):
            dt = (m1.exposure_ns - m0.exposure_ns) * 1e-9
            if dt <= 0:
                buf[:] = buf[-1:]
                return False
            s0 = math.sqrt(max(np.max(np.diag(m0.cov_i)[3:]), 0.0))
            s1 = math.sqrt(max(np.max(np.diag(m1.cov_i)[3:]), 0.0))
            dp = float(np.linalg.norm(m1.g_T_i[:3, 3] - m0.g_T_i[:3, 3]))
            ang = float(np.linalg.norm(log_so3(m0.g_T_i[:3, :3].T @ m1.g_T_i[:3, :3])))
            if dp > c.init_max_speed_mps * dt + 4.0 * (s0 + s1) + 0.005 or \
                    ang > c.init_max_rate_rps * dt + 0.05:
                buf[:] = buf[-1:]
                return False
        v0 = self._imu_consistent(last, n)
        if v0 is None:
            self.counters["init_imu_inconsistent"] += 1
            buf[:] = buf[-1:]
            return False
        n_ = self.noise
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(m.g_T_i),
                                         gtsam.noiseModel.Gaussian.Covariance(m.cov_i)))
        graph.add(gtsam.PriorFactorVector(V(0), v0, gtsam.noiseModel.Isotropic.Sigma(
            3, c.init_velocity_sigma_mps)))
        bsig = np.array([n_["ba0"]] * 3 + [n_["bg0"]] * 3)
        graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                                gtsam.noiseModel.Diagonal.Sigmas(bsig)))
        self._add_tilt_factor(graph, X(0), m.exposure_ns, n)
        values.insert(X(0), gtsam.Pose3(m.g_T_i))
        values.insert(V(0), v0)
        values.insert(B(0), gtsam.imuBias.ConstantBias())
        ts = self._ts(m.exposure_ns)
        self._smoother.update(graph, values, {X(0): ts, V(0): ts, B(0): ts})
        self._next_key = 1
        self._kf_t, self._kf_key = [m.exposure_ns], [0]
        self._initialised = True
        self.counters["init"] += 1
        if self._reinit_from_gating:
            self._reinit_from_gating = False
            self._confirm_until_ns = m.exposure_ns + int(c.reinit_confirm_s * 1e9)
        self._init_buf = []
        self._kf_nav = gtsam.NavState(gtsam.Pose3(m.g_T_i), v0)
        self._kf_bias = gtsam.imuBias.ConstantBias()
        self.counters["keyframes"] += 1
        self.counters["vision_fused"] += 1
        if self._last_vision_ns is None or m.exposure_ns > self._last_vision_ns:
            self._last_vision_ns = m.exposure_ns
        return True

    def _imu_consistent(self, poses: list[LiftedVision], n: int) -> np.ndarray | None:
        """The init poses must agree with the IMU's motion between them.

        Positions: ``p_k = p_0 + v_0 dt_k + g dt_k^2 / 2 + R_0 dP_0k`` (zero-bias
        preintegration from the first pose), ``v_0`` fitted by least squares; each residual
        must pass a chi2 test against the vision covariance + the accel-bias prior over dt
        + ``init_imu_slack_m``.  Rotations: ``R_k`` against ``R_0 dR_0k``.  Returns the
        velocity (3,) at the last pose, or None if inconsistent (or no IMU to check).
        """
        c = self.config
        p0, R0 = poses[0].g_T_i[:3, 3], poses[0].g_T_i[:3, :3]
        t0 = poses[0].exposure_ns
        rows = []
        for m in poses[1:]:
            pim = self._preintegrate(t0, m.exposure_ns, n, gtsam.imuBias.ConstantBias())
            if pim is None:
                return None
            dt = (m.exposure_ns - t0) * 1e-9
            r = m.g_T_i[:3, 3] - p0 - 0.5 * self._g * _GRAVITY_DIR * dt * dt \
                - R0 @ pim.deltaPij()
            rows.append((dt, r, pim, m))
        den = sum(dt * dt for dt, *_ in rows)
        v0 = sum(dt * r for dt, r, *_ in rows) / den
        s0 = poses[0].cov_i
        for dt, r, pim, m in rows:
            e = r - v0 * dt
            Rk = m.g_T_i[:3, :3]
            cov = (Rk @ m.cov_i[3:, 3:] @ Rk.T + R0 @ s0[3:, 3:] @ R0.T
                   + np.eye(3) * ((0.5 * self.noise["ba0"] * dt * dt) ** 2
                                  + c.init_imu_slack_m ** 2))
            if float(e @ np.linalg.solve(cov, e)) > c.init_imu_chi2:
                return None
            dR = log_so3((R0 @ pim.deltaRij().matrix()).T @ Rk)
            sr = math.sqrt(float(np.trace(m.cov_i[:3, :3]) + np.trace(s0[:3, :3])))
            if float(np.linalg.norm(dR)) > 4.0 * sr + self.noise["bg0"] * dt + 0.02:
                return None
        dt, _r, pim, _m = rows[-1]
        return v0 + self._g * _GRAVITY_DIR * dt + R0 @ pim.deltaVij()

    def _joint_P(self, key: int, R: np.ndarray) -> np.ndarray:
        isam = self._smoother.getISAM2()
        keys = [X(key), V(key), B(key)]
        jm = isam.jointMarginalCovariance(keys)
        Pn = np.zeros((15, 15))
        sl = {X(key): slice(0, 6), V(key): slice(6, 9), B(key): slice(9, 15)}
        for ki in keys:
            for kj in keys:
                Pn[sl[ki], sl[kj]] = jm.at(ki, kj)
        J = np.eye(15)
        J[0:3, 0:3] = R
        J[3:6, 3:6] = R
        P = J @ Pn @ J.T
        return 0.5 * (P + P.T)

    def _rebase(self, n: int) -> None:
        """New prediction base from the newest keyframe; re-integrate IMU up to now."""
        key, t_k = self._kf_key[-1], self._kf_t[-1]
        nav, bias = self._kf_nav, self._kf_bias
        R = nav.attitude().matrix()
        P = self._joint_P(key, R)
        self._kf_P = P
        bv = bias.vector()
        b = _Base(nav=nav, bias=bias, bias_a=bv[:3].copy(), bias_g=bv[3:].copy(),
                  pim=self._new_base_pim(bias),
                  kf_ns=t_k, last_ns=t_k, last_a=np.zeros(3), last_w=np.zeros(3), P=P,
                  cov_dt=0.0, n=0, cov_ns=t_k, nav_now=nav, pose_cov=np.zeros((6, 6)),
                  vel_cov=np.zeros((3, 3)), pos_sigma_max=math.inf)
        self._set_cov(b, b.pose_cov, b.vel_cov, b.pos_sigma_max)
        for _b_set in (b.bias_a, b.bias_g):
            _b_set.setflags(write=False)
        self._reintegrate(b, n)
        with self._lock:
            n_now = len(self._imu_t)
            if self._base is None and self._reset_requested:
                return
            self._reintegrate(b, n_now, start_ns=b.last_ns)
            self._base = b

    def _advance_cov(self) -> None:
        """Propagate the base covariance up to the newest IMU sample (coasting)."""
        with self._lock:
            b = self._base
            n = len(self._imu_t)
        if b is None or n <= self._imu_start or self._imu_t[n - 1] <= b.cov_ns:
            return
        t1 = self._imu_t[n - 1]
        R = b.nav_now.attitude().matrix()
        P = b.P
        j0 = bisect.bisect_right(self._imu_t, b.cov_ns, self._imu_start, n)
        step = self.config.cov_every
        t_prev = b.cov_ns
        for j in range(j0, n, step):
            je = min(j + step, n) - 1
            tn = self._imu_t[je]
            f = self._imu_a[je] - b.bias_a
            P = propagate_cov(P, R, f, (tn - t_prev) * 1e-9, self.noise)
            t_prev = tn
        pc = self._marker_cov(R, P[:6, :6])
        vc = P[6:9, 6:9].copy()
        sig = math.sqrt(max(float(np.max(np.diag(pc)[3:])), 0.0))
        with self._lock:
            if self._base is b:
                b.P, b.cov_ns = P, t1
                self._set_cov(b, pc, vc, sig)

    def _reintegrate(self, b: _Base, n: int, start_ns: int | None = None) -> None:
        """Integrate buffered samples into the base from ``start_ns`` (default: the
        keyframe) to sample n-1, propagating its covariance on the way."""
        t0 = b.kf_ns if start_ns is None else start_ns
        t1 = self._imu_t[n - 1] if n > self._imu_start else t0
        if t1 <= t0 or not self._covered(t0, t1, n):
            if start_ns is None:
                j = bisect.bisect_right(self._imu_t, t0, self._imu_start, n)
                a0, w0 = self._interp(j, t0) if 0 < j < n else (np.zeros(3), np.zeros(3))
                b.set_last(b.last_ns, a0, w0)
                self._publish_cov(b, b.nav.attitude().matrix())
            return
        nav = b.nav
        R_pub = None  # the output covariances are made once, from the last step (b is not
        # the estimator's base yet: nothing reads the intermediate ones)
        every = self.config.cov_every
        for a, w, dt, tn, an, wn in self._segments(t0, t1, n):
            if dt <= 0.0:
                continue
            b.integrate(a, w, dt)
            b.cov_dt += dt
            b.n += 1
            b.last_ns, b.last_a, b.last_w = tn, an, wn
            if b.n >= every:
                nav = b.predict(b.nav, b.bias)
                R_pub = self._step_cov(b, nav, an)
                b.cov_ns = tn
        b.set_last(b.last_ns, b.last_a, b.last_w)
        nav = b.predict(b.nav, b.bias)
        if b.n > 0:
            R_pub = self._step_cov(b, nav, b.last_a)
            b.cov_ns = b.last_ns
        elif start_ns is None and R_pub is None:
            R_pub = nav.attitude().matrix()
        if R_pub is not None:
            self._publish_cov(b, R_pub)
        b.nav_now = nav
