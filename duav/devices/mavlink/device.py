"""MAVLink IMU driver: heartbeat, rate requests, device-time stamps, FRD/NED -> FLU/w.

``MavlinkImu(cfg).connect()`` waits for the vehicle's heartbeat, then asks for the IMU
message and ATTITUDE_QUATERNION at the configured rates (COMMAND_LONG
MAV_CMD_SET_MESSAGE_INTERVAL, answered by COMMAND_ACK).  ``read()`` returns samples with
``stamp_ns`` from the device's own time (``time_usec`` or ``time_boot_ms``) mapped to the
host by a drift fit on arrival (:class:`~duav.devices.clock.DriftFit`) or by TIMESYNC
round trips (:class:`TimesyncFit`).

Frames (shared/reference/imu-protocols.md B5): MAVLink bodies are FRD with z acceleration
-9.81 at rest and attitude FRD -> NED.  duav's IMU frame is FLU and its world frame w is
north-west-up: ``v_FLU = (x, -y, -z)`` and ``w_R_FLU = F @ NED_R_FRD @ F`` with
``F = diag(1, -1, -1)``.  The newest attitude is carried to each IMU sample's time by
that sample's gyro (the two messages come at different rates).  Units: SCALED_IMU* (and
ArduPilot's RAW_IMU) are mG and mrad/s.
"""

from __future__ import annotations

import collections
import errno
import os
import select
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from duav.devices.clock import DriftFit, Unwrapper  # noqa: E402
from duav.devices.errors import (  # noqa: E402
    DeviceAlreadyConnectedError,
    DeviceNotConnectedError,
    DeviceNotFoundError,
    DeviceTimeoutError,
)
from duav.devices.mavlink.config import MavlinkConfig  # noqa: E402
from duav.devices.mounting import Mounting  # noqa: E402
from duav.devices.xsens.device import ImuReading  # noqa: E402
from duav.geometry import R_from_quat, exp_so3, quat_from_R  # noqa: E402

F = np.diag([1.0, -1.0, -1.0])  # FRD <-> FLU and NED <-> NWU (both ways: F = F.T = F^-1)
G_PER_MG = 9.80665e-3
MSG_IDS = {"HIGHRES_IMU": 105, "SCALED_IMU": 26, "SCALED_IMU2": 116, "SCALED_IMU3": 129,
           "RAW_IMU": 27, "ATTITUDE_QUATERNION": 31}


SO_TIMESTAMPNS = 35  # Linux asm-generic (not exported by Python's socket module)


class KernelStampedUdp(mavutil.mavudp):
    """pymavlink's UDP link, with each datagram's kernel receive time (SO_TIMESTAMPNS).

    The kernel stamps a datagram when it arrives, so the driver's own scheduling delay
    (a loaded robot PC) does not enter the arrival times the clock fit sees.
    ``kernel_mono_ns`` is the arrival of the datagram the last message came from, on
    CLOCK_MONOTONIC, or None if the kernel gave no stamp.
    """

    def __init__(self, device: str, input: bool, **kw: object) -> None:  # noqa: A002
        super().__init__(device, input=input, **kw)
        self.kernel_mono_ns: int | None = None
        try:
            self.port.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.stamped = True
        except OSError:
            self.stamped = False

    def recv(self, n: int | None = None) -> bytes | str:
        try:
            data, anc, _flags, addr = self.port.recvmsg(65535, 64)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        for level, kind, cdata in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
                sec, nsec = struct.unpack("qq", cdata[:16])
                self.kernel_mono_ns = sec * 1_000_000_000 + nsec - (
                    time.time_ns() - time.monotonic_ns())
        if self.udp_server:  # what mavudp.recv does: remember the peer to answer it
            self.clients.add(addr)
            self.clients_last_alive[addr] = time.time()
        elif self.broadcast:
            self.last_address = addr
        return data


def open_link(cfg: MavlinkConfig) -> mavutil.mavfile:
    """A pymavlink connection; UDP links get kernel receive stamps."""
    kw = {"source_system": cfg.source_system, "source_component": cfg.source_component}
    for prefix, inp in (("udpin:", True), ("udpout:", False), ("udp:", True)):
        if cfg.url.startswith(prefix):
            return KernelStampedUdp(cfg.url[len(prefix):], input=inp, **kw)
    return mavutil.mavlink_connection(cfg.url, baud=cfg.baud, **kw)


class TimesyncFit:
    """host = offset + rate * device from TIMESYNC round trips (ts1 host, tc1 device).

    A round trip bounds the device instant tc1 between the request and the reply; its
    midpoint is the estimate, with an error of at most half the round trip.  The fit uses
    the quickest quarter of the round trips in the window (least squares, rate clamped).
    """

    def __init__(self, window: int = 200) -> None:
        self._pts: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=window)
        self.rate = 1.0
        self._d0 = 0.0
        self._h0 = 0.0
        self.bound_s = float("inf")
        self.ready = False

    def add(self, device_s: float, sent_s: float, recv_s: float) -> None:
        self._pts.append((device_s, 0.5 * (sent_s + recv_s), recv_s - sent_s))
        d = np.array(self._pts)
        keep = d[:, 2] <= np.quantile(d[:, 2], 0.25)  # the quickest round trips
        x, y = d[keep, 0], d[keep, 1]
        rate = 1.0
        if len(x) >= 5 and x.max() - x.min() > 1.0:
            xm = x - x.mean()
            rate = float(np.clip(np.dot(xm, y - y.mean()) / np.dot(xm, xm), 1 - 5e-4, 1 + 5e-4))
        self.rate = rate
        self._d0, self._h0 = float(x.mean()), float(y.mean())
        self.bound_s = float(d[keep, 2].max()) / 2  # each used midpoint is within this
        self.ready = True

    def host_of(self, device_s: float) -> float:
        return self._h0 + self.rate * (device_s - self._d0)


@dataclass
class MavlinkStats:
    samples: int = 0
    attitudes: int = 0
    no_attitude: int = 0
    stale_attitude: int = 0
    bad_data: int = 0
    time_gaps: int = 0
    acks: int = 0
    nacks: int = 0
    timesyncs: int = 0
    clock_resets: int = 0
    stamp_clamped: int = 0


class MavlinkImu:
    """One flight controller (see the module docstring)."""

    def __init__(self, cfg: MavlinkConfig) -> None:
        self.cfg = cfg
        self.conn: mavutil.mavfile | None = None
        self.stats = MavlinkStats()
        self.mounting = Mounting.from_config(cfg.mounting)
        self.clock = DriftFit(window_s=cfg.clock_window_s)
        self._last_stamp_ns = 0
        self.timesync = TimesyncFit()
        self._ms_unwrap = Unwrapper(2**32, step=0)
        self._att: tuple[float, np.ndarray] | None = None  # (device s, w_R_FLU)
        self._last_ts_sent = 0.0
        self._ts_pending: dict[int, float] = {}
        self.target_system = 1
        self._imu_type = cfg.imu_message

    @property
    def is_connected(self) -> bool:
        return self.conn is not None

    def connect(self) -> None:
        if self.conn is not None:
            raise DeviceAlreadyConnectedError(f"mavlink {self.cfg.url} is already connected")
        c = self.cfg
        try:
            conn = open_link(c)
        except (OSError, ValueError) as exc:
            raise DeviceNotFoundError(f"mavlink: cannot open {c.url!r}: {exc}; for serial check "
                                      "the device and its permissions (docs/hardware.md)") from None
        hb = conn.wait_heartbeat(timeout=c.heartbeat_timeout_s)
        if hb is None:
            conn.close()
            raise DeviceTimeoutError(
                f"mavlink {c.url}: no heartbeat in {c.heartbeat_timeout_s} s; is the vehicle "
                "sending to this address/port (udpin listens), and the baud rate right?")
        self.target_system = conn.target_system or hb.get_srcSystem()
        self.conn = conn
        self.clock.reset()
        self._ms_unwrap.reset()
        self._att = None
        if c.request_rates:
            self.request_interval(MSG_IDS[c.imu_message], c.imu_rate_hz)
            self.request_interval(MSG_IDS["ATTITUDE_QUATERNION"], c.attitude_rate_hz)

    def disconnect(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval in us."""
        assert self.conn is not None
        self.conn.mav.command_long_send(
            self.target_system, self.cfg.target_component,
            mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, int(1e6 / rate_hz),
            0, 0, 0, 0, 0)

    def read(self, timeout_s: float = 0.01) -> list[ImuReading]:
        conn = self.conn
        if conn is None:
            raise DeviceNotConnectedError(f"mavlink {self.cfg.url} is not connected")
        if self.cfg.time_sync == "timesync":
            self._send_timesync()
        try:
            if conn.fd is not None:
                select.select([conn.fd], [], [], timeout_s)
            out = []
            while True:
                msg = conn.recv_match(blocking=False)
                if msg is None:
                    break
                k = getattr(conn, "kernel_mono_ns", None)
                r = self._handle(msg, (k if k is not None else time.monotonic_ns()) / 1e9)
                if r is not None:
                    out.append(r)
        except OSError as exc:
            raise DeviceNotFoundError(f"mavlink {self.cfg.url}: {exc}") from None
        return out

    def _send_timesync(self) -> None:
        now = time.monotonic()
        if now - self._last_ts_sent < self.cfg.timesync_period_s:
            return
        self._last_ts_sent = now
        ts1 = time.monotonic_ns()
        self._ts_pending[ts1] = now
        if len(self._ts_pending) > 50:
            self._ts_pending.pop(next(iter(self._ts_pending)))
        assert self.conn is not None
        self.conn.mav.timesync_send(0, ts1)

    def _handle(self, msg: object, arrival_s: float) -> ImuReading | None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        st = self.stats
        if kind == "BAD_DATA":
            st.bad_data += 1
            return None
        if kind == "COMMAND_ACK":
            ok = msg.result == mavutil.mavlink.MAV_RESULT_ACCEPTED  # type: ignore[attr-defined]
            st.acks += ok
            st.nacks += not ok
            return None
        if kind == "TIMESYNC":
            return self._on_timesync(msg, arrival_s)
        if kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4])  # type: ignore[attr-defined]
            if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 0.5:
                st.bad_data += 1
                return None
            self._att = (msg.time_boot_ms * 1e-3, F @ R_from_quat(q) @ F)  # type: ignore
            st.attitudes += 1
            return None
        if kind != self._imu_type:
            return None
        return self._imu(msg, arrival_s)

    def _on_timesync(self, msg: object, arrival_s: float) -> None:
        tc1, ts1 = msg.tc1, msg.ts1  # type: ignore[attr-defined]
        if tc1 == 0:  # the vehicle asks us: answer with our time (ns)
            assert self.conn is not None
            self.conn.mav.timesync_send(time.monotonic_ns(), ts1)
            return None
        if self._ts_pending.pop(ts1, None) is None:
            return None
        self.timesync.add(tc1 * 1e-9, ts1 * 1e-9, arrival_s)
        self.stats.timesyncs += 1
        return None

    def _imu(self, m: object, arrival_s: float) -> ImuReading | None:
        st = self.stats
        if self._imu_type == "HIGHRES_IMU":
            device_s = m.time_usec * 1e-6  # type: ignore[attr-defined]
            acc = np.array([m.xacc, m.yacc, m.zacc])  # type: ignore[attr-defined]
            gyr = np.array([m.xgyro, m.ygyro, m.zgyro])  # type: ignore[attr-defined]
        else:
            if self._imu_type == "RAW_IMU":
                device_s = m.time_usec * 1e-6  # type: ignore[attr-defined]
            else:
                device_s = self._ms_unwrap(m.time_boot_ms) * 1e-3  # type: ignore[attr-defined]
            acc = np.array([m.xacc, m.yacc, m.zacc], float) * G_PER_MG  # type: ignore
            gyr = np.array([m.xgyro, m.ygyro, m.zgyro], float) * 1e-3  # type: ignore
        if not (np.all(np.isfinite(acc)) and np.all(np.isfinite(gyr))):
            st.bad_data += 1
            return None
        if self._att is None:
            st.no_attitude += 1
            return None
        att_s, w_R_b = self._att
        unix_time = device_s > 1e9  # time_usec may be Unix time: not comparable to boot ms
        if not unix_time and abs(device_s - att_s) > self.cfg.max_attitude_age_s:
            st.stale_attitude += 1
            return None
        acc_b, gyr_b = F @ acc, F @ gyr  # FRD -> FLU
        if not unix_time:  # the attitude is older than the sample: carry it on by the gyro
            w_R_b = w_R_b @ exp_so3(gyr_b * (device_s - att_s))
        if self.cfg.time_sync == "timesync" and self.timesync.ready:
            host_s = self.timesync.host_of(device_s)
        else:
            resets = self.clock.resets
            host_s = self.clock.add(device_s, arrival_s - self.cfg.latency_s)
            st.clock_resets += self.clock.resets - resets
        st.samples += 1
        wall_ns = int(host_s * 1e9) + (time.time_ns() - time.monotonic_ns())
        if wall_ns <= self._last_stamp_ns:  # the fit stepped back (a quicker arrival): never
            wall_ns = self._last_stamp_ns + 1_000  # publish time backwards
            self.stats.stamp_clamped += 1
        self._last_stamp_ns = wall_ns
        mnt = self.mounting
        return ImuReading(stamp_ns=wall_ns, accel_i=mnt.vector(acc_b),
                          gyro_i=mnt.vector(gyr_b), q_w_i=quat_from_R(w_R_b @ mnt.s_R_i),
                          counter=None, device_s=device_s)

    def counters(self) -> dict[str, int]:
        return dict(vars(self.stats))
