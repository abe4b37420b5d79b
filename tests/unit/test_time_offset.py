"""Camera-IMU time offset: a known lag between vision poses and gyro is recovered."""

from __future__ import annotations

import numpy as np
import pytest

from duav.devices.time_offset import estimate_offset
from duav.geometry import exp_so3


def _rocking(seed: int, late_s: float) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.3, 1.5, 3)
    amp = rng.uniform(0.5, 1.5, 3)

    def omega(t: np.ndarray) -> np.ndarray:  # body rate of the drone, rad/s
        return (amp * np.sin(2 * np.pi * f * t[:, None] + np.arange(3))).reshape(-1, 3)

    ti = np.arange(0.0, 15.0, 0.005)  # IMU 200 Hz
    gyro = omega(ti) + rng.normal(0, 0.01, (len(ti), 3))
    R = [np.eye(3)]
    for w in omega(ti[:-1] + 0.0025):  # midpoint rule: R[k] is the attitude at ti[k]
        R.append(R[-1] @ exp_so3(w * 0.005))
    frames = np.arange(0, len(ti), 7)[5:-5]  # ~28.6 fps
    vR = np.array([R[k] @ exp_so3(rng.normal(0, 0.002, 3)) for k in frames])
    vt = ((ti[frames] + late_s) * 1e9).astype(np.int64)  # stamps late by late_s
    return vt, vR, (ti * 1e9).astype(np.int64), gyro


@pytest.mark.parametrize("seed,late_s", [(1, 0.030), (2, -0.012), (3, 0.0), (4, 0.110)])
def test_a_known_camera_lag_is_recovered_within_2ms(seed: int, late_s: float) -> None:
    est = estimate_offset(*_rocking(seed, late_s))
    assert est.late_s == pytest.approx(late_s, abs=0.002)
    assert est.correlation > 0.9


def test_too_little_data_is_an_error() -> None:
    vt, vR, it, g = _rocking(1, 0.0)
    with pytest.raises(ValueError, match="too little data"):
        estimate_offset(vt[:5], vR[:5], it, g)


def test_the_command_reads_a_recording(tmp_path, capsys) -> None:  # noqa: ANN001
    from duav.geometry import make_T
    from duav.report.time_offset import main
    from duav.runtime.recording import McapRecorder
    from schemas import ImuSample, MarkerDetection, encode

    vt, vR, it, g = _rocking(5, 0.040)
    base = 1_700_000_000_000_000_000
    rec = McapRecorder(tmp_path / "run.mcap")
    for t, w in zip(it, g, strict=True):
        rec.write("duav/imu", encode(ImuSample(stamp_ns=base + int(t), accel_i=np.zeros(3),
                                               gyro_i=w, q_w_i=np.array([1.0, 0, 0, 0]))),
                  base + int(t), base + int(t))
    for t, R in zip(vt, vR, strict=True):
        T = make_T(R, np.array([0.0, 0.0, 0.6]))
        rec.write("duav/vision/marker", encode(MarkerDetection(
            stamp_ns=base + int(t), ok=True, c_T_m=T, cov=np.eye(6))), base + int(t),
            base + int(t))
    rec.close()
    assert main([str(tmp_path / "run.mcap")]) == 0
    out = capsys.readouterr().out
    late_ms = float(out.split("camera stamps are ")[1].split(" ms")[0])
    assert late_ms == pytest.approx(40.0, abs=2.0) and "camera.stamp_offset_s" in out
