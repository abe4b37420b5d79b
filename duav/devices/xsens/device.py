"""Xsens MT driver over a serial port: bring-up, streaming, stamping, frame conversion.

``XsensMT(cfg).connect()`` puts the device in Config state (GoToConfig, answering a WakeUp
if one comes), writes the output configuration (legacy: SetOutputMode, SetOutputSettings,
SetPeriod, SetOutputSkipFactor, then ReqDataLength to check; MTData2:
SetOutputConfiguration) and starts it (GoToMeasurement).  ``read()`` returns the samples
that arrived, each stamped from device time (SampleTimeFine, or the sample counter times
the period) through :class:`~duav.devices.clock.DriftFit`, rotated into the IMU frame FLU by
the configured mounting and with the orientation in duav's world frame w (north, west, up).
Garbage bytes, bad checksums, undecodable payloads and counter gaps are dropped and counted.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

import numpy as np
import serial

from duav.devices.clock import DriftFit, Unwrapper
from duav.devices.errors import (
    DeviceAlreadyConnectedError,
    DeviceNotConnectedError,
    DeviceNotFoundError,
    DeviceProtocolError,
    DeviceTimeoutError,
)
from duav.devices.mounting import Mounting
from duav.devices.xsens import xbus
from duav.devices.xsens.config import XsensConfig
from duav.devices.xsens.xbus import MID, XDI, Mode, Settings
from duav.geometry import quat_from_R

LEGACY_MODE = Mode.CALIB | Mode.ORIENT  # calibrated acc, gyr, mag + orientation
LEGACY_SETTINGS = Settings.SAMPLE_COUNTER  # quaternion, float32, sample counter (54 bytes)


def mtdata2_request(rate_hz: int) -> list[tuple[int, int]]:
    """The MTData2 output configuration duav asks for (ENU, float32)."""
    return [(XDI.PacketCounter, 0xFFFF), (XDI.SampleTimeFine, 0xFFFF),
            (XDI.Quaternion | XDI.ENU, rate_hz), (XDI.Acceleration, rate_hz),
            (XDI.RateOfTurn, rate_hz)]


@dataclass
class ImuReading:
    """One sample in duav's conventions: ``stamp_ns`` wall clock of the measurement,
    ``accel_i``/``gyro_i`` (3,) in the IMU frame FLU, ``q_w_i`` (4,) (w, x, y, z)."""

    stamp_ns: int
    accel_i: np.ndarray
    gyro_i: np.ndarray
    q_w_i: np.ndarray
    counter: int | None = None
    device_s: float | None = None


@dataclass
class XsensStats:
    samples: int = 0
    counter_gaps: int = 0
    decode_errors: int = 0
    incomplete: int = 0
    device_errors: int = 0
    other_messages: int = 0
    no_device_time: int = 0
    clock_resets: int = 0
    stamp_clamped: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class XsensMT:
    """One Xsens MT device (see the module docstring)."""

    def __init__(self, cfg: XsensConfig) -> None:
        self.cfg = cfg
        self.port: serial.Serial | None = None
        self.framer = xbus.XbusFramer()
        self.stats = XsensStats()
        self.mounting = Mounting.from_config(cfg.mounting)
        self.clock = DriftFit(window_s=cfg.clock_window_s)
        self._last_stamp_ns = 0
        self._byte_s = 10.0 / cfg.baud  # 8N1: 10 bits a byte
        self._mode = LEGACY_MODE
        self._settings = LEGACY_SETTINGS
        self._period_s = 1.0 / cfg.rate_hz
        self._time_unwrap = Unwrapper(2**32, step=0)
        self._count_unwrap = Unwrapper(2**16, step=1)
        self.device_id: int | None = None

    # -- connection ---------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self.port is not None

    def connect(self) -> None:
        """Open the port, configure the device and start measuring (raises DeviceError)."""
        if self.port is not None:
            raise DeviceAlreadyConnectedError(f"xsens on {self.cfg.port} is already connected")
        try:
            self.port = serial.Serial(self.cfg.port, self.cfg.baud, timeout=0,
                                      write_timeout=self.cfg.reply_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceNotFoundError(
                f"xsens: cannot open serial port {self.cfg.port!r}: {exc}; is the device "
                "plugged in, and may this user open it (udev rule / group dialout)? "
                "See docs/hardware.md") from None
        self.framer = xbus.XbusFramer()
        self._time_unwrap.reset()
        self._count_unwrap.reset()
        self.clock.reset()
        try:
            self._bring_up()
        except BaseException:
            self.disconnect()
            raise

    def _bring_up(self) -> None:
        cfg = self.cfg
        self.request(MID.GoToConfig)
        did = self.request(MID.ReqDID)
        self.device_id = struct.unpack(">I", did[:4])[0] if len(did) >= 4 else None
        if cfg.protocol == "mtdata":
            if cfg.configure:
                self.request(MID.SetOutputMode, struct.pack(">H", LEGACY_MODE))
                self.request(MID.SetOutputSettings, struct.pack(">I", LEGACY_SETTINGS))
                self.request(MID.SetPeriod, struct.pack(">H", 115200 // cfg.rate_hz))
                self.request(MID.SetOutputSkipFactor, struct.pack(">H", 0))
            self._mode = struct.unpack(">H", self.request(MID.SetOutputMode)[:2])[0]
            self._settings = struct.unpack(">I", self.request(MID.SetOutputSettings)[:4])[0]
            period = struct.unpack(">H", self.request(MID.SetPeriod)[:2])[0]
            skip = struct.unpack(">H", self.request(MID.SetOutputSkipFactor)[:2])[0]
            self._period_s = period * (skip + 1) / 115200.0
            n = struct.unpack(">H", self.request(MID.ReqDataLength)[:2])[0]
            want = xbus.mtdata_length(self._mode, self._settings)
            if n != want:
                raise DeviceProtocolError(
                    f"xsens on {cfg.port}: device reports MTData of {n} bytes, but mode "
                    f"0x{self._mode:04X} settings 0x{self._settings:08X} give {want}")
            if not self._settings & Settings.SAMPLE_COUNTER:
                raise DeviceProtocolError(
                    f"xsens on {cfg.port}: output settings 0x{self._settings:08X} have no "
                    "sample counter: stamps need it (set configure: true)")
        else:
            if cfg.configure:
                self.request(MID.SetOutputConfiguration,
                             xbus.output_configuration(mtdata2_request(cfg.rate_hz)))
            current = xbus.parse_output_configuration(self.request(MID.SetOutputConfiguration))
            kinds = {x & 0xFFF0 for x, _ in current}
            need = {XDI.SampleTimeFine, XDI.Quaternion, XDI.Acceleration, XDI.RateOfTurn}
            if not need <= kinds:
                missing = ", ".join(f"0x{k:04X}" for k in sorted(need - kinds))
                raise DeviceProtocolError(f"xsens on {cfg.port}: output configuration lacks "
                                          f"{missing} (set configure: true)")
        self.request(MID.GoToMeasurement)

    def disconnect(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            finally:
                self.port = None

    # -- requests -----------------------------------------------------------------------

    def write(self, mid: int, data: bytes = b"") -> None:
        if self.port is None:
            raise DeviceNotConnectedError(f"xsens on {self.cfg.port} is not connected")
        try:
            self.port.write(xbus.frame(mid, data))
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotFoundError(f"xsens on {self.cfg.port}: write failed: {exc}") from None

    def request(self, mid: int, data: bytes = b"") -> bytes:
        """Send ``mid`` and return the payload of its acknowledgement (MID + 1), retrying.

        Data frames that arrive meanwhile are skipped; an Error message raises.
        """
        for _attempt in range(self.cfg.retries):
            self.write(mid, data)
            deadline = time.monotonic() + self.cfg.reply_timeout_s
            while time.monotonic() < deadline:
                for rmid, payload, _end in self._read_frames(0.02):
                    if rmid == mid + 1:
                        return payload
                    if rmid == MID.Error:
                        code = payload[0] if payload else -1
                        raise DeviceProtocolError(
                            f"xsens on {self.cfg.port}: message 0x{mid:02X} refused: error "
                            f"0x{code:02X} ({xbus.ERROR_CODES.get(code, 'unknown')})")
                    if rmid == MID.WakeUp:
                        self.write(MID.WakeUpAck)
        raise DeviceTimeoutError(
            f"xsens on {self.cfg.port}: no answer to message 0x{mid:02X} in "
            f"{self.cfg.retries} x {self.cfg.reply_timeout_s} s; check the baud rate "
            f"({self.cfg.baud}) and that this is an Xsens MT")

    def _read_frames(self, timeout_s: float) -> list[tuple[int, bytes, int]]:
        port = self.port
        if port is None:
            raise DeviceNotConnectedError(f"xsens on {self.cfg.port} is not connected")
        try:
            data = port.read(port.in_waiting or 1) if timeout_s <= 0 else self._wait_read(
                port, timeout_s)
        except (serial.SerialException, OSError, TypeError) as exc:
            raise DeviceNotFoundError(f"xsens on {self.cfg.port}: read failed: {exc}") from None
        self._last_read_ns = time.monotonic_ns()
        return self.framer.feed(data) if data else []

    @staticmethod
    def _wait_read(port: serial.Serial, timeout_s: float) -> bytes:
        import select

        r, _, _ = select.select([port.fileno()], [], [], timeout_s)
        if not r:
            return b""
        n = port.in_waiting
        if n == 0:  # readable but nothing waiting: the device went away (EOF / hang-up)
            raise serial.SerialException("device reports readiness to read but returned no "
                                         "data (disconnected?)")
        return port.read(n)

    # -- measurement --------------------------------------------------------------------

    def read(self, timeout_s: float = 0.01) -> list[ImuReading]:
        """Samples that arrived within ``timeout_s`` (possibly none), stamped and converted."""
        frames = self._read_frames(timeout_s)
        if not frames:
            return []
        read_ns = self._last_read_ns
        fed = self.framer.fed
        out = []
        for mid, payload, end in frames:
            if mid not in (MID.MTData, MID.MTData2):
                if mid == MID.Error:
                    self.stats.device_errors += 1
                else:
                    self.stats.other_messages += 1
                continue
            # The frame's last byte arrived (fed - end) byte times before the read returned;
            # the device started sending it a frame's wire time after sampling.
            arrival_s = (read_ns / 1e9 - (fed - end) * self._byte_s
                         - (len(payload) + 5) * self._byte_s - self.cfg.latency_s)
            r = self._sample(mid, payload, arrival_s)
            if r is not None:
                out.append(r)
        return out

    def _sample(self, mid: int, payload: bytes, arrival_s: float) -> ImuReading | None:
        st = self.stats
        try:
            s = (xbus.parse_mtdata(payload, self._mode, self._settings) if mid == MID.MTData
                 else xbus.parse_mtdata2(payload))
        except xbus.XbusError:
            st.decode_errors += 1
            return None
        if s.accel_s is None or s.gyro_s is None or s.w_R_s is None:
            st.incomplete += 1
            return None
        gaps0 = self._count_unwrap.gaps
        device_s: float | None = None
        if s.time_fine is not None:
            device_s = self._time_unwrap(s.time_fine) * 1e-4
            if s.counter is not None:
                self._count_unwrap(s.counter)
        elif s.counter is not None:
            device_s = self._count_unwrap(s.counter) * self._period_s
        st.counter_gaps += self._count_unwrap.gaps - gaps0
        if device_s is None:
            st.no_device_time += 1
            host_s = arrival_s
        else:
            resets = self.clock.resets
            host_s = self.clock.add(device_s, arrival_s)
            st.clock_resets += self.clock.resets - resets
        wall_ns = int(host_s * 1e9) + (time.time_ns() - time.monotonic_ns())
        if wall_ns <= self._last_stamp_ns:  # the fit stepped back (a quicker arrival): never
            wall_ns = self._last_stamp_ns + 1_000  # publish time backwards
            self.stats.stamp_clamped += 1
        self._last_stamp_ns = wall_ns
        w_R_s = xbus.W_R_LOCAL[s.frame] @ s.w_R_s
        st.samples += 1
        return ImuReading(stamp_ns=wall_ns, accel_i=self.mounting.vector(s.accel_s),
                          gyro_i=self.mounting.vector(s.gyro_s),
                          q_w_i=quat_from_R(w_R_s @ self.mounting.s_R_i),
                          counter=s.counter, device_s=device_s)

    def counters(self) -> dict[str, int]:
        """Every counter, for the node's health."""
        f = self.framer.stats
        st = self.stats
        return {"samples": st.samples, "counter_gaps": st.counter_gaps,
                "garbage_bytes": f.garbage_bytes, "bad_checksum": f.bad_checksum,
                "decode_errors": st.decode_errors, "incomplete": st.incomplete,
                "device_errors": st.device_errors, "other_messages": st.other_messages,
                "no_device_time": st.no_device_time, "clock_resets": st.clock_resets,
                "stamp_clamped": st.stamp_clamped}
