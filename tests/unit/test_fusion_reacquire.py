"""After an occlusion the estimator takes the marker back at once (issue 11 item 4).

The docking bench's 2 s occlusion during the thesis Y move re-acquired late in 2 of 10
seeds: over the occlusion the IMU-only prediction drifted ~2.4x farther than its own
covariance said (57 mm against a 23 mm RMS sigma), the chi2 gate rejected the marker's
true pose when it reappeared, and the estimator re-initialised onto it after 15 gated
frames and then waited 1.5 s to confirm the re-initialisation: the strategy's 3 s lost
timeout sent the arm to Spot.  Now the gate scales the prediction's sigma after a coast
(``gate_coast_sigma_scale``): the reappearing marker is fused, no re-initialisation.

Known truth here: an IMU whose accelerometer bias steps by more than its noise model
allows during the occlusion (so the prediction is worse than its covariance, as in the
mission), seeded; outliers while tracking still meet the normal gate
(test_fusion_reliability), and so do 1 m outliers after a coast (below).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from duav.fusion import FusionConfig, make_estimator
from duav.fusion.simdata import Scenario, run
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig

T0 = 1_000_000_000_000
OCC_START_S, OCC_LEN_S = 5.0, 2.0
END_S = OCC_START_S + OCC_LEN_S
DELAY_S = 0.15


def _scenario(seed: int) -> Scenario:
    drone = DroneConfig(motion="hover", seed=seed, gust_amplitude_m=0.004)
    return Scenario(drone=drone, imu=ImuConfig(seed=seed), seed=seed, duration_s=9.0,
                    delay_s=DELAY_S, occlusions=[(OCC_START_S, OCC_LEN_S)])


def _bias_step(bias_mps2: np.ndarray, outlier_m: float = 0.0):
    """Accelerometer bias step over the occlusion; optionally the first frames after it
    moved ``outlier_m`` (a consistent outlier burst right after the coast)."""
    state = {"n": 0}

    def inject(kind, pl):
        if kind == "imu":
            s, truth = pl
            if OCC_START_S <= (s.stamp_ns - T0) * 1e-9 < END_S:
                s = dataclasses.replace(s, accel_i=s.accel_i + bias_mps2)
            return [(kind, (s, truth))]
        if (kind == "vision" and outlier_m and pl[1] and (pl[0] - T0) * 1e-9 >= END_S
                and state["n"] < 20):
            state["n"] += 1
            exp, ok, c_T_m, cov, reason = pl
            T = c_T_m.copy()
            T[1, 3] += outlier_m
            return [(kind, (exp, ok, T, cov, reason))]
        return [(kind, pl)]

    return inject


def _bias(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    return 0.04 * d / np.linalg.norm(d)  # 0.04 m/s^2: ~8 cm after 2 s


@pytest.mark.parametrize("seed", [401, 402, 403, 404])
def test_the_marker_reappearing_after_an_occlusion_is_fused_at_once(seed: int) -> None:
    rec = run(make_estimator(FusionConfig(vision_cov_convention="marker")), _scenario(seed),
              inject=_bias_step(_bias(seed)))
    t, e = rec.t_s, np.linalg.norm(rec.err_p, axis=1)
    assert e[(t > END_S - 0.2) & (t < END_S)].max() > 0.05  # the coast drifted off
    assert rec.counters["reinit_gating"] == 0, rec.counters  # ... and was not abandoned
    back = t[(t > END_S) & rec.reliable]
    assert back.size and back[0] - END_S < DELAY_S + 0.35, back[:1]
    # once the marker is back: never reliable beyond the catch tolerance
    assert not (rec.reliable & (e > 0.01) & (t > END_S)).any()
    after = t > END_S + DELAY_S + 0.5
    assert rec.reliable[after].all() and e[after].max() < 0.01  # the catch tolerance


def test_without_the_coast_scale_the_gate_rejects_the_reappearing_marker() -> None:
    """The defect on the same scenario: the unscaled gate re-initialises, and the estimate
    is still unreliable 1.2 s after the marker came back."""
    seed = 401
    rec = run(make_estimator(FusionConfig(vision_cov_convention="marker",
                                          gate_coast_sigma_scale=1.0)),
              _scenario(seed), inject=_bias_step(_bias(seed)))
    assert rec.counters["reinit_gating"] >= 1, rec.counters
    t = rec.t_s
    assert not rec.reliable[(t > END_S) & (t < END_S + 1.2)].any()


def test_a_1m_outlier_burst_after_the_coast_is_still_gated() -> None:
    rec = run(make_estimator(FusionConfig(vision_cov_convention="marker")), _scenario(405),
              inject=_bias_step(_bias(405), outlier_m=1.0))
    e = np.linalg.norm(rec.err_p, axis=1)
    assert rec.counters["vision_gated"] >= 15
    assert not (rec.reliable & (e > 0.05)).any()  # never reliable on the outliers
