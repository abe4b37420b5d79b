"""Xsens Xbus low-level protocol: framing, checksum, resynchronisation, MTData/MTData2 parsing.

Frame: ``FA`` preamble, ``FF`` bus id, MID, LEN (``FF`` then a big-endian uint16 when the
payload is 255 bytes or more), DATA, CS with ``CS = -(sum of bytes from BID to the last data
byte) & 0xFF``.  All fields are big-endian, floats included.  Reference:
``shared/reference/imu-protocols.md`` section A (from the Xsens low-level protocol manual and
the ethz-asl xsens driver).  Pure byte work: no serial port here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

PREAMBLE = 0xFA
BID = 0xFF
MAX_PAYLOAD = 2048  # larger lengths are garbage (the largest real message is a few hundred)


class MID:
    """Message identifiers (a reply or acknowledgement is MID + 1)."""

    ReqDID = 0x00
    DeviceID = 0x01
    SetPeriod = 0x04
    ReqDataLength = 0x0A
    DataLength = 0x0B
    ReqConfiguration = 0x0C
    Configuration = 0x0D
    GoToMeasurement = 0x10
    GoToMeasurementAck = 0x11
    ReqFWRev = 0x12
    FirmwareRev = 0x13
    SetBaudrate = 0x18
    ReqProductCode = 0x1C
    ProductCode = 0x1D
    GoToConfig = 0x30
    GoToConfigAck = 0x31
    MTData = 0x32
    ReqData = 0x34
    MTData2 = 0x36
    WakeUp = 0x3E
    WakeUpAck = 0x3F
    Reset = 0x40
    Error = 0x42
    SetOutputConfiguration = 0xC0
    SetOutputMode = 0xD0
    SetOutputSettings = 0xD2
    SetOutputSkipFactor = 0xD4


ERROR_CODES = {0x03: "invalid period", 0x04: "invalid message", 0x1E: "timer overflow",
               0x20: "invalid baud rate", 0x21: "invalid parameter", 0x28: "device error"}


# Legacy OutputMode bits (MTi/MTx, e.g. the thesis's MTi-28) and OutputSettings bits.
class Mode:
    TEMP = 0x0001
    CALIB = 0x0002
    ORIENT = 0x0004
    AUXILIARY = 0x0008
    POSITION = 0x0010
    VELOCITY = 0x0020
    STATUS = 0x0800
    RAW = 0x4000


class Settings:
    SAMPLE_COUNTER = 0x00000001
    ORIENT_MASK = 0x0000000C  # 0x0 quaternion, 0x4 Euler (deg), 0x8 matrix
    ORIENT_EULER = 0x00000004
    ORIENT_MATRIX = 0x00000008
    NO_ACC = 0x00000010
    NO_GYR = 0x00000020
    NO_MAG = 0x00000040
    FORMAT_MASK = 0x00000300  # 0x0 float32; fixed-point formats are not supported here
    NO_AUX1 = 0x00000400
    NO_AUX2 = 0x00000800
    NED = 0x80000000


# MTData2 data identifiers (XDI with the format bits cleared).
class XDI:
    PacketCounter = 0x1020
    SampleTimeFine = 0x1060
    SampleTimeCoarse = 0x1070
    Quaternion = 0x2010
    RotationMatrix = 0x2020
    EulerAngles = 0x2030
    Acceleration = 0x4020
    FreeAcceleration = 0x4030
    AccelerationHR = 0x4040
    RateOfTurn = 0x8020
    RateOfTurnHR = 0x8040
    MagneticField = 0xC020
    StatusWord = 0xE020

    FORMAT_MASK = 0x000F
    COORD_MASK = 0x000C
    PRECISION_MASK = 0x0003
    ENU, NED, NWU = 0x0, 0x4, 0x8
    FLOAT32, FP1220, FP1632, FLOAT64 = 0, 1, 2, 3


class XbusError(ValueError):
    """A payload that does not decode (wrong length for its layout, unknown format)."""


def checksum(body: bytes) -> int:
    """CS over BID..last data byte: the byte that makes their sum 0 mod 256."""
    return (-sum(body)) & 0xFF


def frame(mid: int, data: bytes = b"", bid: int = BID) -> bytes:
    """One Xbus message: ``FA BID MID LEN [EXT] DATA CS``."""
    n = len(data)
    ext = n >= 255  # LEN = FF, then a big-endian uint16
    head = bytes([bid, mid, 0xFF]) + struct.pack(">H", n) if ext else bytes([bid, mid, n])
    body = head + data
    return bytes([PREAMBLE]) + body + bytes([checksum(body)])


@dataclass
class FramerStats:
    frames: int = 0
    garbage_bytes: int = 0
    bad_checksum: int = 0
    oversize: int = 0


class XbusFramer:
    """Incremental parser: feed bytes, get ``(mid, data)`` of every valid frame.

    Bytes before a preamble are garbage (counted).  A frame with a bad checksum, a bus id
    other than ``FF``/``01`` or an absurd length is dropped by skipping only its preamble
    byte, so a real frame that starts inside it is still found (resynchronisation).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0  # stream position of _buf[0]
        self.stats = FramerStats()

    @property
    def fed(self) -> int:
        """Bytes fed so far."""
        return self._pos + len(self._buf)

    def feed(self, data: bytes) -> list[tuple[int, bytes, int]]:
        """Frames completed by ``data``: ``(mid, payload, end)`` with ``end`` the stream
        position (bytes fed so far, counted from the first) just after the frame."""
        self._buf += data
        out: list[tuple[int, bytes, int]] = []
        buf = self._buf
        st = self.stats
        while True:
            i = buf.find(PREAMBLE)
            if i < 0:
                st.garbage_bytes += len(buf)
                self._pos += len(buf)
                buf.clear()
                break
            if i:
                st.garbage_bytes += i
                self._pos += i
                del buf[:i]
            if len(buf) < 4:
                break
            if buf[1] not in (0xFF, 0x01):
                st.garbage_bytes += 1
                self._pos += 1
                del buf[:1]
                continue
            n, head = buf[3], 4
            if n == 0xFF:
                if len(buf) < 6:
                    break
                n, head = (buf[4] << 8) | buf[5], 6
                if n > MAX_PAYLOAD:
                    st.oversize += 1
                    st.garbage_bytes += 1
                    self._pos += 1
                    del buf[:1]
                    continue
            total = head + n + 1
            if len(buf) < total:
                break
            if sum(memoryview(buf)[1:total]) & 0xFF:
                st.bad_checksum += 1
                st.garbage_bytes += 1
                self._pos += 1
                del buf[:1]
                continue
            self._pos += total
            out.append((buf[2], bytes(buf[head:head + n]), self._pos))
            st.frames += 1
            del buf[:total]
        return out


# -- MTData (legacy) --------------------------------------------------------------------

@dataclass
class XsensSample:
    """One decoded measurement in the sensor frame ``s``.

    ``accel_s`` m/s^2 (specific force), ``gyro_s`` rad/s, ``w_R_s`` (3, 3) the orientation of
    the sensor in the device's local frame (``frame`` says which: "ENU", "NED", "NWU"),
    ``counter`` the raw sample counter or packet counter, ``time_fine`` SampleTimeFine ticks
    (100 us) when present.
    """

    accel_s: np.ndarray | None = None
    gyro_s: np.ndarray | None = None
    w_R_s: np.ndarray | None = None
    frame: str = "NWU"
    counter: int | None = None
    time_fine: int | None = None
    temperature_c: float | None = None
    extra: dict[str, object] = field(default_factory=dict)


def _quat_R(w: float, x: float, y: float, z: float) -> np.ndarray:
    n = float(np.sqrt(w * w + x * x + y * y + z * z))
    if not n > 0.0 or not np.isfinite(n):
        raise XbusError(f"degenerate quaternion ({w}, {x}, {y}, {z})")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _euler_R(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def mtdata_length(mode: int, settings: int) -> int:
    """Payload length of legacy MTData for an OutputMode/OutputSettings pair."""
    if mode & Mode.RAW:
        n = 20
    else:
        n = 4 if mode & Mode.TEMP else 0
        if mode & Mode.CALIB:
            n += 12 * sum(not settings & b for b in (Settings.NO_ACC, Settings.NO_GYR,
                                                     Settings.NO_MAG))
        if mode & Mode.ORIENT:
            n += {0: 16, Settings.ORIENT_EULER: 12, Settings.ORIENT_MATRIX: 36}.get(
                settings & Settings.ORIENT_MASK, 16)
        if mode & Mode.AUXILIARY:
            n += 2 * sum(not settings & b for b in (Settings.NO_AUX1, Settings.NO_AUX2))
        n += 12 if mode & Mode.POSITION else 0
        n += 12 if mode & Mode.VELOCITY else 0
    n += 1 if mode & Mode.STATUS else 0
    n += 2 if settings & Settings.SAMPLE_COUNTER else 0
    return n


def parse_mtdata(data: bytes, mode: int, settings: int) -> XsensSample:
    """Decode legacy MTData (0x32) laid out by ``mode``/``settings`` (field order of A3)."""
    if settings & Settings.FORMAT_MASK:
        raise XbusError(f"output settings 0x{settings:08X}: only float32 output is supported")
    want = mtdata_length(mode, settings)
    if len(data) != want:
        raise XbusError(f"MTData of {len(data)} bytes, expected {want} for mode 0x{mode:04X} "
                        f"settings 0x{settings:08X}")
    s = XsensSample(frame="NED" if settings & Settings.NED else "NWU")
    o = 0

    def floats(k: int) -> tuple[float, ...]:
        nonlocal o
        v = struct.unpack_from(f">{k}f", data, o)
        o += 4 * k
        return v

    if mode & Mode.RAW:
        s.extra["raw"] = struct.unpack_from(">10H", data, 0)
        o = 20
    else:
        if mode & Mode.TEMP:
            s.temperature_c = floats(1)[0]
        if mode & Mode.CALIB:
            if not settings & Settings.NO_ACC:
                s.accel_s = np.array(floats(3))
            if not settings & Settings.NO_GYR:
                s.gyro_s = np.array(floats(3))
            if not settings & Settings.NO_MAG:
                s.extra["mag"] = floats(3)
        if mode & Mode.ORIENT:
            form = settings & Settings.ORIENT_MASK
            if form == Settings.ORIENT_EULER:
                s.w_R_s = _euler_R(*floats(3))
            elif form == Settings.ORIENT_MATRIX:
                # Xsens sends the matrix column by column (ethz mtdevice: reshape then .T).
                s.w_R_s = np.array(floats(9)).reshape(3, 3).T
            else:
                s.w_R_s = _quat_R(*floats(4))
        if mode & Mode.AUXILIARY:
            for bit in (Settings.NO_AUX1, Settings.NO_AUX2):
                if not settings & bit:
                    o += 2
        if mode & Mode.POSITION:
            s.extra["position"] = floats(3)
        if mode & Mode.VELOCITY:
            s.extra["velocity"] = floats(3)
    if mode & Mode.STATUS:
        s.extra["status"] = data[o]
        o += 1
    if settings & Settings.SAMPLE_COUNTER:
        s.counter = struct.unpack_from(">H", data, o)[0]
    return s


# -- MTData2 -----------------------------------------------------------------------------

_COORD = {XDI.ENU: "ENU", XDI.NED: "NED", XDI.NWU: "NWU"}


def _reals(raw: bytes, precision: int, k: int) -> tuple[float, ...]:
    if precision == XDI.FLOAT32:
        return struct.unpack(f">{k}f", raw)
    if precision == XDI.FLOAT64:
        return struct.unpack(f">{k}d", raw)
    if precision == XDI.FP1220:
        return tuple(v / 2**20 for v in struct.unpack(f">{k}i", raw))
    vals = []  # fp16.32: uint32 fraction then int16 integer part
    for j in range(k):
        frac, whole = struct.unpack_from(">Ih", raw, 6 * j)
        vals.append(whole + frac / 2**32)
    return tuple(vals)


_SIZE = {XDI.FLOAT32: 4, XDI.FP1220: 4, XDI.FP1632: 6, XDI.FLOAT64: 8}


def parse_mtdata2(data: bytes) -> XsensSample:
    """Decode MTData2 (0x36): a sequence of {XDI uint16, size uint8, data}."""
    s = XsensSample(frame="ENU")
    o, n = 0, len(data)
    while o < n:
        if o + 3 > n:
            raise XbusError(f"MTData2 truncated in a packet header at byte {o} of {n}")
        xdi, size = struct.unpack_from(">HB", data, o)
        o += 3
        if o + size > n:
            raise XbusError(f"MTData2 packet 0x{xdi:04X} of {size} bytes overruns the payload")
        raw = data[o:o + size]
        o += size
        kind = xdi & ~XDI.FORMAT_MASK & 0xFFFF
        prec = xdi & XDI.PRECISION_MASK
        coord = _COORD.get(xdi & XDI.COORD_MASK, "ENU")

        def vec(k: int, raw: bytes = raw, prec: int = prec, xdi: int = xdi) -> tuple[float, ...]:
            if len(raw) != k * _SIZE[prec]:
                raise XbusError(f"MTData2 packet 0x{xdi:04X}: {len(raw)} bytes, expected "
                                f"{k * _SIZE[prec]}")
            return _reals(raw, prec, k)

        if kind == XDI.PacketCounter and size == 2:
            s.counter = struct.unpack(">H", raw)[0]
        elif kind == XDI.SampleTimeFine and size == 4:
            s.time_fine = struct.unpack(">I", raw)[0]
        elif kind == XDI.Quaternion:
            s.w_R_s, s.frame = _quat_R(*vec(4)), coord
        elif kind == XDI.RotationMatrix:
            s.w_R_s, s.frame = np.array(vec(9)).reshape(3, 3).T, coord
        elif kind == XDI.EulerAngles:
            s.w_R_s, s.frame = _euler_R(*vec(3)), coord
        elif kind in (XDI.Acceleration, XDI.AccelerationHR):
            if s.accel_s is None or kind == XDI.AccelerationHR:
                s.accel_s = np.array(vec(3))
        elif kind in (XDI.RateOfTurn, XDI.RateOfTurnHR):
            if s.gyro_s is None or kind == XDI.RateOfTurnHR:
                s.gyro_s = np.array(vec(3))
        elif kind == XDI.StatusWord and size == 4:
            s.extra["status"] = struct.unpack(">I", raw)[0]
        else:
            s.extra.setdefault("unknown_xdi", []).append(xdi)  # type: ignore[union-attr]
    return s


# -- building requests and payloads (the driver and the emulator share these) ------------

def output_configuration(items: list[tuple[int, int]]) -> bytes:
    """SetOutputConfiguration payload: ``[(xdi_with_format_bits, rate_hz), ...]``."""
    return b"".join(struct.pack(">HH", x, r) for x, r in items)


def parse_output_configuration(data: bytes) -> list[tuple[int, int]]:
    if len(data) % 4:
        raise XbusError(f"output configuration of {len(data)} bytes is not N x 4")
    return [struct.unpack_from(">HH", data, i) for i in range(0, len(data), 4)]


# Frames from the local frame the device reports in to duav's world frame w (north, west, up).
W_R_LOCAL = {
    "NWU": np.eye(3),
    "ENU": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "NED": np.diag([1.0, -1.0, -1.0]),
}
