"""A MAVLink vehicle emitter over UDP (pymavlink): a full fake of a PX4-style IMU stream.

    python -m duav.devices.mavlink.emulator --port P --truth truth.jsonl

sends to ``udpout:127.0.0.1:P`` (where the driver listens with ``udpin``): HEARTBEAT at
1 Hz, the IMU message (HIGHRES_IMU, or SCALED_IMU in mG and mrad/s) and
ATTITUDE_QUATERNION, each at a low default rate until a COMMAND_LONG
MAV_CMD_SET_MESSAGE_INTERVAL asks for another (answered with COMMAND_ACK); answers
TIMESYNC requests with its own clock.  Body FRD, attitude FRD -> NED.

Known truth as in the Xsens emulator: the IMU frame (FLU) turns about the vertical at
``--yaw-rate-dps`` with a fixed ``--tilt-deg``; the vehicle clock (boot time) runs
``--drift-ppm`` fast; each message leaves after a random delay (``--jitter-ms``,
exponential); ``--garbage-every`` N sends a datagram of random bytes and a HIGHRES_IMU
with a broken CRC after every Nth sample.  Each sample goes to ``--truth`` as a JSON line
(``time_usec``, host wall ns of the sample instant, IMU-frame truth), each send as
``{"time_usec", "late_ns"}`` (lateness beyond the delay model on a loaded machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from duav.devices.xsens.emulator import Motion  # noqa: E402
from duav.geometry import quat_from_R  # noqa: E402

F = np.diag([1.0, -1.0, -1.0])
_DEG = math.pi / 180.0


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m duav.devices.mavlink.emulator",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, required=True, help="the driver's UDP port")
    ap.add_argument("--imu", choices=("HIGHRES_IMU", "SCALED_IMU"), default="HIGHRES_IMU")
    ap.add_argument("--truth")
    ap.add_argument("--default-rate-hz", type=float, default=10.0)
    ap.add_argument("--drift-ppm", type=float, default=100.0)
    ap.add_argument("--jitter-ms", type=float, default=1.0)
    ap.add_argument("--yaw-rate-dps", type=float, default=20.0)
    ap.add_argument("--tilt-deg", type=float, nargs=2, default=(0.0, 0.0))
    ap.add_argument("--garbage-every", type=int, default=0)
    ap.add_argument("--boot-s", type=float, default=123.0, help="vehicle uptime at start")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=1)
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    rng = np.random.default_rng(a.seed)
    motion = Motion(a.yaw_rate_dps * _DEG, (a.tilt_deg[0] * _DEG, a.tilt_deg[1] * _DEG))
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{a.port}", source_system=1,
                                      source_component=1)
    mav = conn.mav
    imu_id = 105 if a.imu == "HIGHRES_IMU" else 26
    interval = {imu_id: 1.0 / a.default_rate_hz, 31: 1.0 / a.default_rate_hz}
    truth = open(a.truth, "w", buffering=1) if a.truth else None  # noqa: SIM115
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    wall_minus_mono = time.time_ns() - time.monotonic_ns()
    drift = 1.0 + a.drift_ppm * 1e-6
    t0 = time.monotonic()
    next_due = {k: t0 for k in interval}
    next_hb = t0
    pending: list[tuple[float, str, tuple, int]] = []  # (send at, kind, fields, time_usec)
    n = 0
    print(f"emitting to 127.0.0.1:{a.port}", flush=True)

    def boot_s(t: float) -> float:
        return a.boot_s + (t - t0) * drift

    try:
        while not stop and time.monotonic() - t0 < a.duration:
            now = time.monotonic()
            if now >= next_hb:
                mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                   mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                   mavutil.mavlink.MAV_STATE_ACTIVE)
                next_hb += 1.0
            for mid in interval:
                while next_due[mid] <= now:
                    t = next_due[mid]
                    # the vehicle samples on its own clock: host period = interval / drift
                    next_due[mid] = t + interval[mid] / drift
                    tr = motion.at(t - t0)
                    send_at = t + float(rng.exponential(a.jitter_ms * 1e-3))
                    if pending:
                        send_at = max(send_at, pending[-1][0])
                    us = int(round(boot_s(t) * 1e6))
                    if mid == 31:
                        q = quat_from_R(F @ tr.w_R_i @ F)  # FRD -> NED
                        w = F @ tr.gyro_i
                        pending.append((send_at, "att", (us // 1000, *q, *w), us))
                        continue
                    n += 1
                    acc, gyr = F @ tr.accel_i, F @ tr.gyro_i
                    pending.append((send_at, "imu", (us, *acc, *gyr), us))
                    if truth is not None:
                        truth.write(json.dumps({
                            "time_usec": us, "stamp_ns": int(t * 1e9) + wall_minus_mono,
                            "accel_i": tr.accel_i.tolist(), "gyro_i": tr.gyro_i.tolist(),
                            "q_w_i": quat_from_R(tr.w_R_i).tolist()}) + "\n")
                    if a.garbage_every and n % a.garbage_every == 0:
                        pending.append((send_at, "garbage", (), us))
            while pending and pending[0][0] <= time.monotonic():
                due, kind, f, us = pending.pop(0)
                if kind == "imu":
                    _send_imu(mav, a.imu, f)
                    if truth is not None:
                        truth.write(json.dumps({"time_usec": us, "late_ns": int(
                            (time.monotonic() - due) * 1e9)}) + "\n")
                elif kind == "att":
                    mav.attitude_quaternion_send(*f)
                else:
                    conn.write(rng.integers(0, 256, 40, dtype=np.uint8).tobytes())
                    bad = bytearray(mav.highres_imu_encode(us, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                           0, 0, 0).pack(mav))
                    bad[-1] ^= 0xFF
                    conn.write(bytes(bad))
            _answer(conn, interval, next_due, lambda: int(boot_s(time.monotonic()) * 1e9))
            wake = min([*next_due.values(), next_hb] + ([pending[0][0]] if pending else []))
            conn.select(max(0.0, min(0.05, wake - time.monotonic())))
    finally:
        if truth is not None:
            truth.close()
        conn.close()
    return 0


def _send_imu(mav: object, kind: str, f: tuple) -> None:
    us, ax, ay, az, gx, gy, gz = f
    if kind == "HIGHRES_IMU":
        mav.highres_imu_send(us, ax, ay, az, gx, gy, gz, 0.2, 0.0, 0.4,  # type: ignore
                             1013.0, 0.0, 10.0, 25.0, 0x1FFF, id=0)
    else:
        mg = [int(round(v / 9.80665e-3)) for v in (ax, ay, az)]
        mr = [int(round(v * 1e3)) for v in (gx, gy, gz)]
        mav.scaled_imu_send(us // 1000, *mg, *mr, 200, 0, 400, 2500)  # type: ignore


def _answer(conn: object, interval: dict[int, float], next_due: dict[int, float],
            clock_ns: Callable[[], int]) -> None:
    while True:
        m = conn.recv_match(blocking=False)  # type: ignore[attr-defined]
        if m is None:
            return
        kind = m.get_type()
        if kind == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(m.param1), m.param2
            ok = mid in interval and us > 0
            if ok:
                interval[mid] = us * 1e-6
                next_due[mid] = time.monotonic()
            conn.mav.command_ack_send(  # type: ignore[attr-defined]
                m.command, mavutil.mavlink.MAV_RESULT_ACCEPTED if ok
                else mavutil.mavlink.MAV_RESULT_UNSUPPORTED)
        elif kind == "TIMESYNC" and m.tc1 == 0:
            conn.mav.timesync_send(clock_ns(), m.ts1)  # type: ignore[attr-defined]


if __name__ == "__main__":
    sys.exit(main())
