"""An Xsens MT emulator on a pseudo-terminal: a full fake that speaks Xbus.

    python -m duav.devices.xsens.emulator --protocol mtdata2 --truth truth.jsonl

prints ``pty /dev/pts/N`` and then behaves like a device on that port: it answers
GoToConfig, ReqDID, SetOutputMode/Settings/Period/SkipFactor (set, or read with an empty
payload), ReqDataLength, SetOutputConfiguration and GoToMeasurement, and in Measurement
state streams legacy MTData (calibrated acc/gyr/mag, quaternion, sample counter; NWU) or
MTData2 (PacketCounter, SampleTimeFine, Quaternion, Acceleration, RateOfTurn; ENU) with
the layout it was configured with.

Known truth: the IMU frame ``i`` turns about the world vertical at ``--yaw-rate-dps`` with a
fixed ``--tilt-deg`` (roll, pitch), and the sensor is mounted in it by ``--mount-rpy-deg``.
The device clock runs ``--drift-ppm`` fast; each frame leaves a wire time (at the baud
rate) plus a random delay (``--jitter-ms``, exponential) after its sample instant.  Garbage
bytes (``--garbage-every``), frames with a bad checksum (``--bad-checksum-every``) and
skipped samples (``--drop-every``) are injected.  Every sample is written to ``--truth``
as a JSON line: counter, host wall-clock ns of the sample instant, whether it was sent
intact, and the IMU-frame truth (accel_i, gyro_i, q_w_i in w = north-west-up); and every
write as ``{"n", "late_ns"}``: how much later than its modelled delivery the frame really
left (scheduling on a loaded machine; no receiver can see below it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import signal
import struct
import sys
import time
import tty
from dataclasses import dataclass

import numpy as np

from duav.devices.xsens import xbus
from duav.devices.xsens.xbus import MID, XDI, Mode, Settings
from duav.geometry import R_from_rpy, quat_from_R

GRAVITY = 9.81
_DEG = math.pi / 180.0


@dataclass
class Truth:
    accel_i: np.ndarray
    gyro_i: np.ndarray
    w_R_i: np.ndarray


class Motion:
    """The IMU frame turning about the world vertical at a constant rate, tilted."""

    def __init__(self, yaw_rate_rps: float, tilt_rad: tuple[float, float]) -> None:
        self.rate = yaw_rate_rps
        self.R_tilt = R_from_rpy(tilt_rad[0], tilt_rad[1], 0.0)

    def at(self, t_s: float) -> Truth:
        w_R_i = R_from_rpy(0.0, 0.0, self.rate * t_s) @ self.R_tilt
        accel_i = w_R_i.T @ np.array([0.0, 0.0, GRAVITY])  # specific force at rest: up
        gyro_i = self.R_tilt.T @ np.array([0.0, 0.0, self.rate])
        return Truth(accel_i, gyro_i, w_R_i)


class XsensEmulator:
    """Protocol state of one device; :meth:`handle` answers a message, :meth:`sample` makes
    one data frame."""

    def __init__(self, protocol: str, i_R_s: np.ndarray, device_id: int = 0x00A01234) -> None:
        self.protocol = protocol
        self.i_R_s = i_R_s
        self.device_id = device_id
        self.measuring = False
        self.mode = Mode.CALIB | Mode.ORIENT
        self.settings = Settings.SAMPLE_COUNTER
        self.period = 1152  # 100 Hz
        self.skip = 0
        self.out_cfg: list[tuple[int, int]] = [(XDI.PacketCounter, 0xFFFF),
                                                (XDI.SampleTimeFine, 0xFFFF),
                                                (XDI.Quaternion, 100), (XDI.Acceleration, 100),
                                                (XDI.RateOfTurn, 100)]
        self.handled: list[int] = []

    @property
    def rate_hz(self) -> float:
        if self.protocol == "mtdata":
            return 115200.0 / (self.period * (self.skip + 1))
        rates = [r for x, r in self.out_cfg if r != 0xFFFF and x & 0xFFF0 != XDI.SampleTimeFine]
        return float(max(rates)) if rates else 100.0

    def handle(self, mid: int, data: bytes) -> bytes:
        """The reply frame(s) to one received message."""
        self.handled.append(mid)
        ack = mid + 1

        def u16(v: int) -> bytes:
            return struct.pack(">H", v)

        if mid == MID.GoToConfig:
            self.measuring = False
            return xbus.frame(ack)
        if mid == MID.GoToMeasurement:
            self.measuring = True
            return xbus.frame(ack)
        if self.measuring and mid not in (MID.ReqDID, MID.Reset):
            return xbus.frame(MID.Error, bytes([0x04]))  # configuration only in Config state
        if mid == MID.ReqDID:
            return xbus.frame(ack, struct.pack(">I", self.device_id))
        if mid == MID.SetOutputMode:
            if data:
                self.mode = struct.unpack(">H", data)[0]
            return xbus.frame(ack, b"" if data else u16(self.mode))
        if mid == MID.SetOutputSettings:
            if data:
                self.settings = struct.unpack(">I", data)[0]
            return xbus.frame(ack, b"" if data else struct.pack(">I", self.settings))
        if mid == MID.SetPeriod:
            if data:
                p = struct.unpack(">H", data)[0]
                if p < 225:
                    return xbus.frame(MID.Error, bytes([0x03]))
                self.period = p
            return xbus.frame(ack, b"" if data else u16(self.period))
        if mid == MID.SetOutputSkipFactor:
            if data:
                self.skip = struct.unpack(">H", data)[0]
            return xbus.frame(ack, b"" if data else u16(self.skip))
        if mid == MID.ReqDataLength:
            return xbus.frame(ack, u16(xbus.mtdata_length(self.mode, self.settings)))
        if mid == MID.SetOutputConfiguration:
            if data:
                self.out_cfg = xbus.parse_output_configuration(data)
            return xbus.frame(ack, xbus.output_configuration(self.out_cfg))
        if mid == MID.WakeUpAck:
            return b""
        return xbus.frame(MID.Error, bytes([0x04]))

    def sample(self, k: int, device_s: float, tr: Truth) -> bytes:
        """Data frame of sample ``k`` taken at device time ``device_s`` with truth ``tr``."""
        w_R_s = tr.w_R_i @ self.i_R_s
        s_R_i = self.i_R_s.T
        acc_s, gyr_s = s_R_i @ tr.accel_i, s_R_i @ tr.gyro_i
        if self.protocol == "mtdata":
            local = "NED" if self.settings & Settings.NED else "NWU"
            q = quat_from_R(xbus.W_R_LOCAL[local].T @ w_R_s)
            return xbus.frame(MID.MTData, self._mtdata(k, acc_s, gyr_s, q))
        parts = []
        for x, _rate in self.out_cfg:
            kind, fmt = x & 0xFFF0, x & 0x000F
            if kind == XDI.PacketCounter:
                parts.append(struct.pack(">HBH", x, 2, k % 65536))
            elif kind == XDI.SampleTimeFine:
                parts.append(struct.pack(">HBI", x, 4, int(round(device_s * 1e4)) % 2**32))
            elif kind == XDI.Quaternion:
                local = {XDI.ENU: "ENU", XDI.NED: "NED", XDI.NWU: "NWU"}[fmt & XDI.COORD_MASK]
                q = quat_from_R(xbus.W_R_LOCAL[local].T @ w_R_s)
                parts.append(struct.pack(">HB4f", x, 16, *q))
            elif kind == XDI.Acceleration:
                parts.append(struct.pack(">HB3f", x, 12, *acc_s))
            elif kind == XDI.RateOfTurn:
                parts.append(struct.pack(">HB3f", x, 12, *gyr_s))
        return xbus.frame(MID.MTData2, b"".join(parts))

    def _mtdata(self, k: int, acc: np.ndarray, gyr: np.ndarray, q: np.ndarray) -> bytes:
        m, s = self.mode, self.settings
        out = b""
        if m & Mode.TEMP:
            out += struct.pack(">f", 25.0)
        if m & Mode.CALIB:
            if not s & Settings.NO_ACC:
                out += struct.pack(">3f", *acc)
            if not s & Settings.NO_GYR:
                out += struct.pack(">3f", *gyr)
            if not s & Settings.NO_MAG:
                out += struct.pack(">3f", 0.4, 0.0, -0.9)
        if m & Mode.ORIENT:
            out += struct.pack(">4f", *q)
        if s & Settings.SAMPLE_COUNTER:
            out += struct.pack(">H", k % 65536)
        return out


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m duav.devices.xsens.emulator",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--protocol", choices=("mtdata", "mtdata2"), default="mtdata")
    ap.add_argument("--truth", help="JSON-lines file of every sample's truth")
    ap.add_argument("--baud", type=int, default=115200, help="emulated wire speed")
    ap.add_argument("--drift-ppm", type=float, default=100.0)
    ap.add_argument("--jitter-ms", type=float, default=1.0, help="mean extra delay")
    ap.add_argument("--yaw-rate-dps", type=float, default=20.0)
    ap.add_argument("--tilt-deg", type=float, nargs=2, default=(0.0, 0.0))
    ap.add_argument("--mount-rpy-deg", type=float, nargs=3, default=(0.0, 0.0, 0.0))
    ap.add_argument("--garbage-every", type=int, default=0, help="garbage after every Nth frame")
    ap.add_argument("--bad-checksum-every", type=int, default=0)
    ap.add_argument("--drop-every", type=int, default=0, help="skip every Nth sample")
    ap.add_argument("--counter-start", type=int, default=65000, help="first sample counter")
    ap.add_argument("--duration", type=float, default=120.0, help="exit after [s]")
    ap.add_argument("--seed", type=int, default=1)
    return ap.parse_args(argv)


def _send(fd: int, data: bytes) -> None:
    """Write to the pty master; bytes nobody reads (the port closed) are lost, as on a wire."""
    with contextlib.suppress(OSError):  # BlockingIOError included
        os.write(fd, data)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    rng = np.random.default_rng(a.seed)
    i_R_s = R_from_rpy(*(v * _DEG for v in a.mount_rpy_deg))
    emu = XsensEmulator(a.protocol, i_R_s)
    motion = Motion(a.yaw_rate_dps * _DEG, (a.tilt_deg[0] * _DEG, a.tilt_deg[1] * _DEG))
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: bytes in, bytes out
    os.set_blocking(master, False)  # a UART nobody listens to still sends: never block
    print(f"pty {os.ttyname(slave)}", flush=True)
    truth = open(a.truth, "w", buffering=1) if a.truth else None  # noqa: SIM115
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    framer = xbus.XbusFramer()
    byte_s = 10.0 / a.baud
    wall_minus_mono = time.time_ns() - time.monotonic_ns()
    t_end = time.monotonic() + a.duration
    k = a.counter_start
    dev0_s = 2**32 / 1e4 - 3.0  # SampleTimeFine wraps 3 s into the stream
    t0 = None  # host monotonic time of the first sample of this measurement period
    n = 0
    pending: list[tuple[float, bytes, int]] = []  # (host due time, bytes, sample n)
    wire_free = 0.0  # when the emulated UART has sent everything queued
    try:
        while not stop and time.monotonic() < t_end:
            now = time.monotonic()
            if emu.measuring:
                if t0 is None:
                    t0, n = now + 0.01, 0
                period_host = 1.0 / emu.rate_hz / (1.0 + a.drift_ppm * 1e-6)
                t_sample = t0 + n * period_host
                while t_sample <= now:
                    n += 1
                    k += 1
                    device_s = dev0_s + (t_sample - t0) * (1.0 + a.drift_ppm * 1e-6)
                    tr = motion.at(t_sample - t0)
                    dropped = bool(a.drop_every and n % a.drop_every == 0)
                    bad = bool(a.bad_checksum_every and n % a.bad_checksum_every == 0)
                    if not dropped:
                        fr = bytearray(emu.sample(k, device_s, tr))
                        if bad:
                            fr[-1] ^= 0x5A
                        if a.garbage_every and n % a.garbage_every == 0:
                            g = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)
                            fr += bytes(b for b in g.tobytes() if b != xbus.PREAMBLE)
                            # false starts: a bad bus id, an absurd extended length
                            fr += bytes([0xFA, 0x12]) + bytes([0xFA, 0xFF, 0x36, 0xFF, 0x7F])
                        # The UART sends a frame when the previous one is out; the host
                        # sees it after the wire time plus a random delay (USB, scheduling).
                        wire_end = max(t_sample, wire_free) + len(fr) * byte_s
                        wire_free = wire_end
                        due = wire_end + float(rng.exponential(a.jitter_ms * 1e-3))
                        pending.append((max(due, pending[-1][0] if pending else due), bytes(fr), n))
                    if truth is not None:
                        truth.write(json.dumps({
                            "counter": k % 65536, "n": n,
                            "stamp_ns": int(t_sample * 1e9) + wall_minus_mono,
                            "sent": not dropped and not bad, "device_s": device_s,
                            "accel_i": tr.accel_i.tolist(), "gyro_i": tr.gyro_i.tolist(),
                            "q_w_i": quat_from_R(tr.w_R_i).tolist()}) + "\n")
                    t_sample = t0 + n * period_host
                next_t = min(t_sample, pending[0][0]) if pending else t_sample
            else:
                t0 = None
                next_t = pending[0][0] if pending else now + 0.05
            while pending and pending[0][0] <= time.monotonic():
                due, fr, n_sent = pending.pop(0)
                _send(master, fr)
                if truth is not None:  # lateness beyond the model (a loaded machine)
                    truth.write(json.dumps({"n": n_sent,
                                            "late_ns": int((time.monotonic() - due) * 1e9)})
                                + "\n")
            r, _, _ = select.select([master], [], [], max(0.0, next_t - time.monotonic()))
            if r:
                for mid, data, _end in framer.feed(os.read(master, 4096)):
                    reply = emu.handle(mid, data)
                    if reply:
                        _send(master, reply)
    finally:
        if truth is not None:
            truth.close()
        os.close(master)
        os.close(slave)
    return 0


if __name__ == "__main__":
    sys.exit(main())
