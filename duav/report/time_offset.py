"""``python -m duav.report.time_offset RUN.mcap``: the camera-IMU time offset of a run.

Reads ``vision/marker`` (successful poses) and ``imu`` from the recording and prints how
late the camera's stamps are against the IMU's (see :mod:`duav.devices.time_offset`).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from duav.devices.time_offset import estimate_offset
from duav.runtime.recording import RecordingError, iter_recording
from schemas import DecodeError, ImuSample, MarkerDetection, decode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.report.time_offset", description=__doc__)
    ap.add_argument("recording")
    ap.add_argument("--prefix", default="duav")
    ap.add_argument("--max-lag", type=float, default=0.25, help="search +- this [s]")
    a = ap.parse_args(argv)
    vt, vR, it, g = [], [], [], []
    try:
        for key, _l, _p, payload in iter_recording(a.recording, [f"{a.prefix}/vision/marker",
                                                                  f"{a.prefix}/imu"]):
            try:
                if key.endswith("/imu"):
                    m = decode(payload, ImuSample)
                    it.append(m.stamp_ns)
                    g.append(m.gyro_i)
                else:
                    d = decode(payload, MarkerDetection)
                    if d.ok and d.c_T_m is not None:
                        vt.append(d.stamp_ns)
                        vR.append(d.c_T_m[:3, :3])
            except DecodeError:
                continue
        est = estimate_offset(np.array(vt), np.array(vR), np.array(it), np.array(g),
                              max_lag_s=a.max_lag)
    except (RecordingError, ValueError) as exc:
        print(f"error: {a.recording}: {exc}", file=sys.stderr)
        return 2
    print(f"camera stamps are {est.late_s * 1e3:+.1f} ms late against the IMU "
          f"(correlation {est.correlation:.3f} over {est.n_vision} vision rates); "
          f"add {est.late_s:+.4f} to camera.stamp_offset_s")
    return 0 if est.correlation > 0.8 else 1


if __name__ == "__main__":
    raise SystemExit(main())
