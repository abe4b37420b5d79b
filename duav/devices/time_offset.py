"""Camera-IMU time offset from a recorded run, by correlating rotation rates.

Rock the drone by hand in front of the still camera (arm not moving) for ten seconds or
more, recording the run.  The camera sees the marker turn at ``|omega|`` (from consecutive
vision poses); the gyro measures the same magnitude (frame-independent).  If the camera's
stamps are ``d`` seconds late, the vision rate at stamp ``t`` matches the gyro at
``t - d``: the lag that maximises the correlation gives ``d``, to be added to the camera
node's ``stamp_offset_s``.  ``python -m duav.report.time_offset RUN.mcap`` runs it on a
recording.  Pure numpy: no file or transport here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from duav.geometry import log_so3


@dataclass(frozen=True)
class OffsetEstimate:
    """``late_s``: how late the camera stamps are against the IMU's (add it to
    ``camera.stamp_offset_s``); ``correlation`` at that lag (near 1: trustworthy);
    ``n_vision``: rate samples used."""

    late_s: float
    correlation: float
    n_vision: int


def vision_rates(t_ns: np.ndarray, R: np.ndarray, max_dt_s: float = 0.1) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """Rotation-rate magnitudes (M,) [rad/s] at mid-times (M,) [s] of consecutive poses.

    ``t_ns`` (N,) stamps, ``R`` (N, 3, 3) rotations of the marker in the camera frame.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    mids, rates = [], []
    for i in range(len(t) - 1):
        dt = (t[i + 1] - t[i]) / 1e9
        if 0 < dt <= max_dt_s:
            rates.append(float(np.linalg.norm(log_so3(R[i].T @ R[i + 1]))) / dt)
            mids.append((t[i] + t[i + 1]) / 2e9)
    return np.asarray(mids), np.asarray(rates)


def estimate_offset(vision_t_ns: np.ndarray, vision_R: np.ndarray, imu_t_ns: np.ndarray,
                    gyro: np.ndarray, max_lag_s: float = 0.25,
                    step_s: float = 0.0005) -> OffsetEstimate:
    """The camera's stamp lateness against the IMU (see the module docstring).

    ``vision_t_ns`` (N,), ``vision_R`` (N, 3, 3), ``imu_t_ns`` (K,), ``gyro`` (K, 3) rad/s.
    """
    tv, wv = vision_rates(vision_t_ns, vision_R)
    ti = np.asarray(imu_t_ns, dtype=np.int64) / 1e9
    order = np.argsort(ti)
    ti, wi = ti[order], np.linalg.norm(np.asarray(gyro, float), axis=1)[order]
    if len(tv) < 20 or len(ti) < 20:
        raise ValueError(f"too little data: {len(tv)} vision rates, {len(ti)} IMU samples "
                         "(record 10 s or more of the drone rocked in view)")
    t0 = ti[0]
    tv, ti = tv - t0, ti - t0
    # Smooth the gyro to the camera's sampling (a boxcar of one frame period) so the two
    # signals have the same bandwidth before they are compared.
    frame = float(np.median(np.diff(tv)))
    k = max(1, int(round(frame / float(np.median(np.diff(ti))))))
    wi_s = np.convolve(wi, np.ones(k) / k, mode="same")
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    corr = np.full(len(lags), -np.inf)
    for j, lag in enumerate(lags):
        tq = tv - lag  # the gyro at the true instant of each vision rate
        ok = (tq > ti[0]) & (tq < ti[-1])
        if ok.sum() < 20:
            continue
        g = np.interp(tq[ok], ti, wi_s)
        v = wv[ok]
        if np.std(g) > 0 and np.std(v) > 0:
            corr[j] = float(np.corrcoef(g, v)[0, 1])
    best = int(np.argmax(corr))
    late = float(lags[best])
    if 0 < best < len(lags) - 1 and np.all(np.isfinite(corr[best - 1:best + 2])):
        a, b, c = corr[best - 1:best + 2]
        den = a - 2 * b + c
        if den < 0:
            late += float(0.5 * (a - c) / den) * step_s
    return OffsetEstimate(late, float(corr[best]), len(tv))
