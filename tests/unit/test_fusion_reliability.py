"""Issue 11 item 5: an honest reliability flag, checked against simulation truth.

* During an occlusion (vision fails) or a frozen camera (no vision at all), ``reliable``
  drops before the position error can exceed the catch tolerance (1 cm): from the
  covariance (k x RMS error <= reliable_error_m), which must therefore grow on the IMU
  path too.
* A (re-)initialisation needs poses consistent with each other and with the IMU's
  motion: a burst of 20 consistent 1 m outliers never becomes a reliable estimate.
"""

from __future__ import annotations

import numpy as np

from duav.fusion import FusionConfig, make_estimator
from duav.fusion.simdata import Scenario, run
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig

T0 = 1_000_000_000_000
TOL_M = 0.01


def _sc(seed: int, **kw) -> Scenario:
    return Scenario(drone=DroneConfig(motion="hover", seed=seed, gust_amplitude_m=0.01),
                    imu=ImuConfig(seed=seed), seed=seed, **kw)


def _err(rec) -> np.ndarray:
    return np.linalg.norm(rec.err_p, axis=1)


def test_reliable_drops_before_the_error_exceeds_the_catch_tolerance_in_occlusion() -> None:
    sc = _sc(3, duration_s=13.0, occlusions=[(6.0, 5.0)])
    rec = run(make_estimator(FusionConfig()), sc)
    e, t = _err(rec), rec.t_s
    assert e[(t > 9.0) & (t < 11.0)].max() > 0.03  # the IMU alone does drift away
    assert not (rec.reliable & (e > TOL_M)).any()  # ... but never while flagged reliable
    occl = (t > 6.0) & (t < 11.0)
    assert 0.2 < rec.reliable[occl].sum() / 200.0 < 1.5  # coasted a little, then dropped
    assert rec.reliable[t > 12.5].all()  # back after the occlusion


def test_frozen_camera_no_messages_at_all_still_drops_reliable() -> None:
    """No vision result arrives (camera frozen): update() is never called, the IMU path
    must grow the covariance itself."""
    def inject(kind, pl):
        if kind == "vision" and 6.0 <= (pl[0] - T0) * 1e-9 < 10.0:
            return []
        return [(kind, pl)]

    rec = run(make_estimator(FusionConfig()), _sc(4, duration_s=12.0), inject=inject)
    e, t = _err(rec), rec.t_s
    assert not (rec.reliable & (e > TOL_M)).any()
    assert not rec.reliable[(t > 8.0) & (t < 10.0)].any()
    assert rec.reliable[t > 11.5].all()


def _outlier_burst(n: int, offset_m: np.ndarray, start_s: float):
    state = {"n": 0}

    def inject(kind, pl):
        if kind == "vision" and pl[1] and (pl[0] - T0) * 1e-9 >= start_s and state["n"] < n:
            state["n"] += 1
            exp, ok, c_T_m, cov, reason = pl
            T = c_T_m.copy()
            T[:3, 3] += offset_m  # consistent with each other: all 1 m off
            return [(kind, (exp, ok, T, cov, reason))]
        return [(kind, pl)]

    return inject


def test_a_burst_of_consistent_outliers_never_becomes_reliable() -> None:
    rec = run(make_estimator(FusionConfig()), _sc(5, duration_s=11.0),
              inject=_outlier_burst(20, np.array([0.0, 1.0, 0.0]), 6.0))
    e, t = _err(rec), rec.t_s
    assert rec.counters["vision_gated"] >= 15  # the outliers were noticed
    assert not (rec.reliable & (e > TOL_M)).any()
    assert rec.reliable[t > 9.5].all() and e[t > 9.5].max() < 0.005  # back on truth


def test_init_refuses_poses_that_disagree_with_the_imu() -> None:
    """Init poses that move while the IMU says the drone hovers (a detector flipping
    between two markers 5 cm apart) do not initialise; consistent ones do."""
    state = {"k": 0}

    def flip(kind, pl):
        if kind == "vision" and pl[1] and (pl[0] - T0) * 1e-9 < 3.0:
            state["k"] += 1
            exp, ok, c_T_m, cov, reason = pl
            T = c_T_m.copy()
            T[1, 3] += 0.05 * (state["k"] % 2)
            return [(kind, (exp, ok, T, cov, reason))]
        return [(kind, pl)]

    rec = run(make_estimator(FusionConfig(init_max_speed_mps=5.0)), _sc(6, duration_s=5.0),
              inject=flip)
    assert rec.counters["init_imu_inconsistent"] > 10
    t = rec.t_s
    assert not rec.reliable[t < 3.0].any()
    assert rec.reliable[t > 4.0].all() and _err(rec)[t > 4.0].max() < 0.005
