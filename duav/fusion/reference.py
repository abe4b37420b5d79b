"""The GTSAM estimator's IMU-rate path in its plain form: the specification of the fast one.

:class:`ReferenceGtsamFusion` is :class:`duav.fusion.gtsam_fusion.GtsamFusion` with the
per-sample path as it was written before it was optimised (issue 15): the base
preintegrated with ``PreintegratedCombinedMeasurements``, new midpoint arrays per sample,
and the estimate's status and reliability recomputed from the estimator's state on every
sample.  Everything else (the smoother, the keyframes, the covariance) is shared.

It is kept for two readers only: ``tests/unit/test_fusion_fast_path.py`` checks that the
fast path gives the same estimates on seeded known-truth scenarios, and
``python -m duav.bench fusion`` times both paths interleaved in one process (the
before/after figure).  The graph never uses it.
"""

from __future__ import annotations

import gtsam
import numpy as np

from duav.fusion.core import Estimate, make_estimate
from duav.fusion.gtsam_fusion import _COV_IMU_NS, GtsamFusion, _Base, propagate_cov


class ReferenceGtsamFusion(GtsamFusion):
    """GtsamFusion with the straightforward IMU-rate path (same outputs, slower)."""

    def _new_base_pim(self, bias: gtsam.imuBias.ConstantBias):
        return gtsam.PreintegratedCombinedMeasurements(self._pparams, bias)

    def _predict_now(self, stamp_ns, a, w, q, al=None, wl=None) -> Estimate | None:
        b = self._base
        if b is None or stamp_ns <= b.last_ns:
            return None
        dt = (stamp_ns - b.last_ns) * 1e-9
        b.pim.integrateMeasurement((b.last_a + a) * 0.5, (b.last_w + w) * 0.5, dt)
        b.last_ns, b.last_a, b.last_w = stamp_ns, a, w  # (its own path: no float lists)
        nav = b.pim.predict(b.nav, b.bias)
        b.nav_now = nav
        if stamp_ns - b.cov_ns >= _COV_IMU_NS:
            R = nav.attitude().matrix()
            b.P = propagate_cov(b.P, R, a - b.bias_a, (stamp_ns - b.cov_ns) * 1e-9, self.noise)
            b.cov_ns = stamp_ns
            self._publish_cov(b, R)
        return self._estimate(stamp_ns, nav, w, b)

    def _estimate_latest(self) -> Estimate | None:
        b = self._base_at_newest()
        return None if b is None else self._estimate(b.last_ns, b.nav_now, b.last_w, b)

    def _estimate(self, stamp_ns: int, nav: gtsam.NavState, w: np.ndarray, b: _Base) -> Estimate:
        g_T_m = nav.pose().compose(self._P_im).matrix()
        age, status = self._status(stamp_ns)
        reliable = (self._initialised and status != "lost"
                    and b.pos_sigma_max <= self.config.max_position_sigma_m
                    and self._honest(status, b.pose_cov)
                    and (self._confirm_until_ns is None
                         or (self._last_vision_ns or 0) >= self._confirm_until_ns))
        if not self._initialised:
            status = "init" if status != "lost" else status
        return make_estimate(stamp_ns, g_T_m, nav.velocity(), w - b.bias_g, b.bias_a,
                             b.bias_g, b.pose_cov, b.vel_cov, reliable, status, age,
                             self._success.rate, self.name, self.m_T_i)
