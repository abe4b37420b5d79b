"""``estimate_now``: the corrected estimate of the newest IMU sample right after a vision
result is fused (the fusion node publishes it then, not with the next IMU sample: issue
15's image -> setpoint latency).

Judged on a seeded known-truth stream (a Y move with occlusions and a re-initialisation),
for every estimator: it is the estimate for the newest sample's stamp, it changes nothing
(the IMU-rate estimates of a run that asks for it are bit-identical to one that does not),
it is None until the estimator is initialised, GtsamFusion's equals its readable reference
form, and -- against truth -- the corrected estimate is closer than the one ``on_imu`` gave
for the same stamp before the correction.
"""

from __future__ import annotations

import numpy as np
import pytest

from duav.fusion import FusionConfig, make_estimator
from duav.fusion.core import Estimate
from duav.fusion.reference import ReferenceGtsamFusion
from duav.fusion.simdata import Scenario
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig

ESTIMATORS = ("gtsam", "ekf", "vision_only")


@pytest.fixture(scope="module")
def events() -> list:
    sc = Scenario(drone=DroneConfig(motion="y_move", seed=7), imu=ImuConfig(seed=7), seed=7,
                  duration_s=12.0, occlusions=[(5.0, 0.8), (7.0, 3.0)])
    return [(kind, pl) for _arr, kind, pl in sc.events()]


def _run(f, events: list, ask: bool) -> tuple[list, list]:
    """(every on_imu result, [(newest IMU stamp, its on_imu estimate, estimate_now, truth
    g_T_m)] after each update that fused a vision result); ``ask``: call estimate_now."""
    imu_out: list[Estimate | None] = []
    after: list = []
    newest: tuple[int, Estimate | None, np.ndarray] | None = None
    for kind, pl in events:
        if kind == "arm":
            f.on_arm_state(*pl)
        elif kind == "imu":
            s, truth = pl
            est = f.on_imu(s.stamp_ns, s.accel_i, s.gyro_i, s.q_w_i)
            imu_out.append(est)
            newest = (s.stamp_ns, est, truth.g_T_m)
        else:
            f.on_vision(*pl)
            added = f.update()
            if ask and added and newest is not None:
                after.append((newest[0], newest[1], f.estimate_now(), newest[2]))
    return imu_out, after


def _same(a: Estimate | None, b: Estimate | None) -> bool:
    if a is None or b is None:
        return a is b
    return (a.stamp_ns == b.stamp_ns and a.reliable == b.reliable and a.status == b.status
            and all(np.array_equal(getattr(a, k), getattr(b, k))
                    for k in ("g_T_m", "v_g", "pose_cov", "vel_cov", "accel_bias_i")))


@pytest.mark.parametrize("name", ESTIMATORS)
def test_estimate_now_is_the_newest_sample_corrected_and_changes_nothing(
        events: list, name: str) -> None:
    plain, _ = _run(make_estimator(FusionConfig(estimator=name)), events, ask=False)
    asked, after = _run(make_estimator(FusionConfig(estimator=name)), events, ask=True)
    assert len(after) > 150, len(after)  # keyframes at 30 Hz outside the occlusions
    # no side effect: every IMU-rate estimate as without the calls
    assert len(plain) == len(asked)
    assert all(_same(p, a) for p, a in zip(plain, asked, strict=True))
    # the estimate of the newest sample, once initialised
    got = [(t, pre, now) for t, pre, now, _ in after if now is not None]
    assert len(got) > 0.9 * len(after)
    assert all(now.stamp_ns == t for t, _pre, now in got)
    assert all(np.isfinite(now.g_T_m).all() and np.isfinite(now.pose_cov).all()
               for _t, _pre, now in got)


def test_estimate_now_is_none_before_initialisation() -> None:
    for name in ESTIMATORS:
        f = make_estimator(FusionConfig(estimator=name))
        assert f.estimate_now() is None, name
        f.on_imu(10**18, np.array([0.0, 0.0, 9.81]), np.zeros(3), None)
        assert f.estimate_now() is None, name


@pytest.mark.parametrize("name", ("gtsam", "ekf"))
def test_the_corrected_estimate_is_closer_to_the_truth(events: list, name: str) -> None:
    """A fused frame moves the estimate of now toward the truth: over the run, the corrected
    estimate's position error is smaller than the pre-correction one for the same stamp."""
    _, after = _run(make_estimator(FusionConfig(estimator=name)), events, ask=True)
    pairs = [(float(np.linalg.norm(pre.g_T_m[:3, 3] - g[:3, 3])),
              float(np.linalg.norm(now.g_T_m[:3, 3] - g[:3, 3])))
             for _t, pre, now, g in after
             if pre is not None and now is not None and pre.status != "init"]
    assert len(pairs) > 150
    e_pre, e_now = np.array(pairs).T
    rms_pre, rms_now = np.sqrt(np.mean(e_pre ** 2)), np.sqrt(np.mean(e_now ** 2))
    assert rms_now < rms_pre, (rms_now, rms_pre)
    assert np.mean(e_now < e_pre) > 0.5, np.mean(e_now < e_pre)


def test_gtsam_estimate_now_equals_its_reference_form(events: list) -> None:
    _, fast = _run(make_estimator(FusionConfig(estimator="gtsam")), events, ask=True)
    _, ref = _run(ReferenceGtsamFusion(FusionConfig()), events, ask=True)
    assert len(fast) == len(ref)
    for (_t, _p, a, _g), (_t2, _p2, b, _g2) in zip(fast, ref, strict=True):
        assert (a is None) == (b is None)
        if a is None:
            continue
        assert (a.stamp_ns, a.reliable, a.status) == (b.stamp_ns, b.reliable, b.status)
        for k in ("g_T_m", "v_g", "omega_i", "pose_cov", "vel_cov"):
            assert np.allclose(getattr(a, k), getattr(b, k), atol=1e-12, rtol=1e-12), k
