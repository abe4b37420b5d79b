"""FRI 1.0 (KUKA LWR4+ / KRC2) datagram codec.

Two datagrams (``/work/shared/reference/fri-1.0-protocol.md``), little-endian, float32,
no padding:

* MSR, KRC -> remote: 916 bytes, ``datagramId`` 0x2006, :data:`MSR_STRUCT`;
* CMD, remote -> KRC: 376 bytes, ``datagramId`` 0x1005, :data:`CMD_STRUCT`.

Hot path
--------
Encoding and decoding work on *preallocated* buffers: :class:`CmdWriter` / :class:`MsrWriter`
own a ``bytearray`` and a list of field values and pack them with
``struct.Struct.pack_into``; decoding is ``MSR_STRUCT.unpack_from(buf)`` which returns one
tuple of 235 values that the caller indexes with the ``MSR_I_*`` / ``CMD_I_*`` constants (slices
``MSR_S_*``).  Nothing else is allocated per cycle.  :func:`validate_msr` / :func:`validate_cmd`
return a :class:`Reject` code (``Reject.OK`` == 0) instead of raising, so the caller counts the
rejects; :func:`decode_msr` / :func:`decode_cmd` are the convenient (allocating) forms for tests
and tools and raise :class:`FriFormatError`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

# --------------------------------------------------------------------------- constants

MSR_SIZE = 916
CMD_SIZE = 376
MSR_ID = 0x2006
CMD_ID = 0x1005
BYTE_ORDER_CHECK = 0x40490FDB  # pi as float32
SEQ_MOD = 65536
DEFAULT_PORT = 49938


class FriState(IntEnum):
    """``intf.state`` (FRI_STATE)."""

    INVALID = -1
    OFF = 0
    MON = 1
    CMD = 2


class FriQuality(IntEnum):
    """``intf.quality`` (FRI_QUALITY)."""

    INVALID = -1
    UNACCEPTABLE = 0
    BAD = 1
    OK = 2
    PERFECT = 3


class FriCtrl(IntEnum):
    """``robot.control`` (FRI_CTRL)."""

    OTHER = 0
    POSITION = 1
    CART_IMP = 2
    JNT_IMP = 3


class ControlMode(IntEnum):
    """KRL ``$stiffness.strategy`` code, carried in ``cmd.krl.intData[14]``."""

    JOINT_POSITION = 10
    CART_IMPEDANCE = 20
    JOINT_IMPEDANCE = 30


class CmdFlags(IntFlag):
    """``cmd.cmdFlags`` bits."""

    NONE = 0
    JNTPOS = 0x0001
    JNTTRQ = 0x0004
    JNTSTIFF = 0x0010
    JNTDAMP = 0x0020
    CARTPOS = 0x0100
    TCPFT = 0x0400
    CARTSTIFF = 0x1000
    CARTDAMP = 0x2000


#: cmdFlags for each control mode (fixed; change only in monitor mode).
FLAGS_FOR_MODE: dict[ControlMode, int] = {
    ControlMode.JOINT_POSITION: int(CmdFlags.JNTPOS),
    ControlMode.CART_IMPEDANCE: int(
        CmdFlags.CARTPOS | CmdFlags.TCPFT | CmdFlags.CARTSTIFF | CmdFlags.CARTDAMP
    ),
    ControlMode.JOINT_IMPEDANCE: int(
        CmdFlags.JNTPOS | CmdFlags.JNTSTIFF | CmdFlags.JNTDAMP | CmdFlags.JNTTRQ
    ),
}

#: robot.control reported by the KRC for each strategy.
CTRL_FOR_MODE: dict[ControlMode, FriCtrl] = {
    ControlMode.JOINT_POSITION: FriCtrl.POSITION,
    ControlMode.CART_IMPEDANCE: FriCtrl.CART_IMP,
    ControlMode.JOINT_IMPEDANCE: FriCtrl.JNT_IMP,
}

# Handshake convention (Stanford FRILibrary style KRL program), see docs/fri.md.
KRL_INT_STRATEGY = 14  # cmd.krl.intData[14]: control strategy 10/20/30
KRL_INT_REQUEST = 15  # cmd.krl.intData[15]: request 10 monitor / 20 command / 30 close
KRL_INT_REMOTE_STATE = 13  # cmd.krl.intData[13]: remote state machine state (diagnostic)
KRL_INT_STATE = 15  # msr.krl.intData[15]: KRL state 10 monitor / 20 command / 30 closed


class KrlRequest(IntEnum):
    """Request the remote writes into ``cmd.krl.intData[15]``."""

    NONE = 0
    MONITOR = 10
    COMMAND = 20
    CLOSE = 30


class KrlState(IntEnum):
    """KRL program state the KRC reports in ``msr.krl.intData[15]``."""

    NONE = 0
    MONITOR = 10
    COMMAND = 20
    CLOSED = 30


class Reject(IntEnum):
    """Why a datagram was dropped (0 = accepted)."""

    OK = 0
    SIZE = 1  # datagram length != expected size
    PACKET_SIZE_FIELD = 2  # head.packetSize != expected size
    DATAGRAM_ID = 3  # head.datagramId wrong
    FOREIGN_ADDRESS = 4  # not from the configured peer (counted by the caller)


class FriFormatError(ValueError):
    """A datagram that is not a valid FRI 1.0 MSR/CMD datagram."""

    def __init__(self, reason: Reject, detail: str) -> None:
        super().__init__(f"{reason.name}: {detail}")
        self.reason = reason


# --------------------------------------------------------------------------- layouts

# (name, struct char, count)
_HEAD_KRL = [
    ("sendSeqCount", "H", 1),
    ("reflSeqCount", "H", 1),
    ("packetSize", "H", 1),
    ("datagramId", "H", 1),
    ("krl.realData", "f", 16),
    ("krl.intData", "i", 16),
    ("krl.boolData", "H", 1),
    ("krl.fill", "H", 1),
]

MSR_FIELDS: list[tuple[str, str, int]] = _HEAD_KRL + [
    ("intf.timestamp", "f", 1),
    ("intf.state", "H", 1),
    ("intf.quality", "H", 1),
    ("intf.desiredMsrSampleTime", "f", 1),
    ("intf.desiredCmdSampleTime", "f", 1),
    ("intf.safetyLimits", "f", 1),
    ("intf.stat.answerRate", "f", 1),
    ("intf.stat.latency", "f", 1),
    ("intf.stat.jitter", "f", 1),
    ("intf.stat.missRate", "f", 1),
    ("intf.stat.missCounter", "I", 1),
    ("robot.power", "H", 1),
    ("robot.control", "H", 1),
    ("robot.error", "H", 1),
    ("robot.warning", "H", 1),
    ("robot.temperature", "f", 7),
    ("data.msrJntPos", "f", 7),
    ("data.msrCartPos", "f", 12),
    ("data.cmdJntPos", "f", 7),
    ("data.cmdJntPosFriOffset", "f", 7),
    ("data.cmdCartPos", "f", 12),
    ("data.cmdCartPosFriOffset", "f", 12),
    ("data.msrJntTrq", "f", 7),
    ("data.estExtJntTrq", "f", 7),
    ("data.estExtTcpFT", "f", 6),
    ("data.jacobian", "f", 42),
    ("data.massMatrix", "f", 49),
    ("data.gravity", "f", 7),
]

CMD_FIELDS: list[tuple[str, str, int]] = _HEAD_KRL + [
    ("cmd.cmdFlags", "I", 1),
    ("cmd.jntPos", "f", 7),
    ("cmd.cartPos", "f", 12),
    ("cmd.addJntTrq", "f", 7),
    ("cmd.addTcpFT", "f", 6),
    ("cmd.jntStiffness", "f", 7),
    ("cmd.jntDamping", "f", 7),
    ("cmd.cartStiffness", "f", 6),
    ("cmd.cartDamping", "f", 6),
]


def _fmt(fields: list[tuple[str, str, int]]) -> str:
    return "<" + "".join(f"{n}{c}" if n > 1 else c for _, c, n in fields)


def _layout(fields: list[tuple[str, str, int]]) -> dict[str, tuple[int, int, int]]:
    """name -> (byte offset, first tuple index, count)."""
    out: dict[str, tuple[int, int, int]] = {}
    off = 0
    idx = 0
    for name, c, n in fields:
        out[name] = (off, idx, n)
        off += struct.calcsize("<" + c) * n
        idx += n
    return out


MSR_FORMAT = "<HHHH16f16iHHfHHfffffffIHHHH7f7f12f7f7f12f12f7f7f6f42f49f7f"
CMD_FORMAT = "<HHHH16f16iHHI7f12f7f6f7f7f6f6f"
assert _fmt(MSR_FIELDS) == MSR_FORMAT and _fmt(CMD_FIELDS) == CMD_FORMAT
MSR_STRUCT = struct.Struct(MSR_FORMAT)
CMD_STRUCT = struct.Struct(CMD_FORMAT)
assert MSR_STRUCT.size == MSR_SIZE and CMD_STRUCT.size == CMD_SIZE

MSR_LAYOUT = _layout(MSR_FIELDS)
CMD_LAYOUT = _layout(CMD_FIELDS)
MSR_NVALUES = sum(n for _, _, n in MSR_FIELDS)  # 235
CMD_NVALUES = sum(n for _, _, n in CMD_FIELDS)  # 97


def _idx(layout: dict[str, tuple[int, int, int]], name: str) -> int:
    return layout[name][1]


def _sl(layout: dict[str, tuple[int, int, int]], name: str) -> slice:
    _, i, n = layout[name]
    return slice(i, i + n)


# Tuple indices / slices of decoded values (shared header part is identical in both).
I_SEND_SEQ = 0
I_REFL_SEQ = 1
I_PACKET_SIZE = 2
I_DATAGRAM_ID = 3
S_KRL_REAL = slice(4, 20)
S_KRL_INT = slice(20, 36)
I_KRL_INT0 = 20
I_KRL_BOOL = 36

MSR_I_TIMESTAMP = _idx(MSR_LAYOUT, "intf.timestamp")
MSR_I_STATE = _idx(MSR_LAYOUT, "intf.state")
MSR_I_QUALITY = _idx(MSR_LAYOUT, "intf.quality")
MSR_I_MSR_T = _idx(MSR_LAYOUT, "intf.desiredMsrSampleTime")
MSR_I_CMD_T = _idx(MSR_LAYOUT, "intf.desiredCmdSampleTime")
MSR_I_SAFETY = _idx(MSR_LAYOUT, "intf.safetyLimits")
MSR_I_ANSWER_RATE = _idx(MSR_LAYOUT, "intf.stat.answerRate")
MSR_I_LATENCY = _idx(MSR_LAYOUT, "intf.stat.latency")
MSR_I_JITTER = _idx(MSR_LAYOUT, "intf.stat.jitter")
MSR_I_MISS_RATE = _idx(MSR_LAYOUT, "intf.stat.missRate")
MSR_I_MISS_COUNTER = _idx(MSR_LAYOUT, "intf.stat.missCounter")
MSR_I_POWER = _idx(MSR_LAYOUT, "robot.power")
MSR_I_CONTROL = _idx(MSR_LAYOUT, "robot.control")
MSR_I_ERROR = _idx(MSR_LAYOUT, "robot.error")
MSR_I_WARNING = _idx(MSR_LAYOUT, "robot.warning")
MSR_S_TEMPERATURE = _sl(MSR_LAYOUT, "robot.temperature")
MSR_S_MSR_JNT = _sl(MSR_LAYOUT, "data.msrJntPos")
MSR_S_MSR_CART = _sl(MSR_LAYOUT, "data.msrCartPos")
MSR_S_CMD_JNT = _sl(MSR_LAYOUT, "data.cmdJntPos")
MSR_S_CMD_JNT_OFS = _sl(MSR_LAYOUT, "data.cmdJntPosFriOffset")
MSR_S_CMD_CART = _sl(MSR_LAYOUT, "data.cmdCartPos")
MSR_S_CMD_CART_OFS = _sl(MSR_LAYOUT, "data.cmdCartPosFriOffset")
MSR_S_MSR_TRQ = _sl(MSR_LAYOUT, "data.msrJntTrq")
MSR_S_EXT_TRQ = _sl(MSR_LAYOUT, "data.estExtJntTrq")
MSR_S_EXT_FT = _sl(MSR_LAYOUT, "data.estExtTcpFT")
MSR_S_JACOBIAN = _sl(MSR_LAYOUT, "data.jacobian")
MSR_S_MASS = _sl(MSR_LAYOUT, "data.massMatrix")
MSR_S_GRAVITY = _sl(MSR_LAYOUT, "data.gravity")

CMD_I_FLAGS = _idx(CMD_LAYOUT, "cmd.cmdFlags")
CMD_S_JNT = _sl(CMD_LAYOUT, "cmd.jntPos")
CMD_S_CART = _sl(CMD_LAYOUT, "cmd.cartPos")
CMD_S_ADD_TRQ = _sl(CMD_LAYOUT, "cmd.addJntTrq")
CMD_S_ADD_FT = _sl(CMD_LAYOUT, "cmd.addTcpFT")
CMD_S_JNT_STIFF = _sl(CMD_LAYOUT, "cmd.jntStiffness")
CMD_S_JNT_DAMP = _sl(CMD_LAYOUT, "cmd.jntDamping")
CMD_S_CART_STIFF = _sl(CMD_LAYOUT, "cmd.cartStiffness")
CMD_S_CART_DAMP = _sl(CMD_LAYOUT, "cmd.cartDamping")

_HEAD = struct.Struct("<HHHH")


# --------------------------------------------------------------------------- validation


def seq_next(seq: int) -> int:
    """Next 16-bit sequence counter value (65535 -> 0)."""
    return (seq + 1) & 0xFFFF


def seq_diff(new: int, old: int) -> int:
    """Signed distance ``new - old`` on the 16-bit ring, in [-32768, 32767]."""
    d = (new - old) & 0xFFFF
    return d - SEQ_MOD if d >= 32768 else d


def _validate(buf: bytes | bytearray | memoryview, nbytes: int, size: int, dgid: int) -> Reject:
    if nbytes != size:
        return Reject.SIZE
    _, _, psize, did = _HEAD.unpack_from(buf, 0)
    if psize != size:
        return Reject.PACKET_SIZE_FIELD
    if did != dgid:
        return Reject.DATAGRAM_ID
    return Reject.OK


def validate_msr(buf: bytes | bytearray | memoryview, nbytes: int) -> Reject:
    """Check length, ``packetSize`` and ``datagramId`` of a received MSR datagram.

    Parameters
    ----------
    buf : buffer holding at least ``min(nbytes, len(buf))`` received bytes.
    nbytes : number of bytes received (from ``recvfrom_into``; a datagram larger than the
        buffer is reported by the caller with ``nbytes > MSR_SIZE``).
    """
    return _validate(buf, nbytes, MSR_SIZE, MSR_ID)


def validate_cmd(buf: bytes | bytearray | memoryview, nbytes: int) -> Reject:
    """As :func:`validate_msr` for a CMD datagram (376 bytes, id 0x1005)."""
    return _validate(buf, nbytes, CMD_SIZE, CMD_ID)


# --------------------------------------------------------------------------- writers


class _Writer:
    _struct: struct.Struct
    _layout: dict[str, tuple[int, int, int]]
    _size: int
    _id: int

    def __init__(self) -> None:
        self.buf = bytearray(self._size)
        self.view = memoryview(self.buf)
        fields = MSR_FIELDS if self._size == MSR_SIZE else CMD_FIELDS
        self.values: list[float | int] = [
            0.0 if c == "f" else 0 for _, c, n in fields for _ in range(n)
        ]
        self.values[I_PACKET_SIZE] = self._size
        self.values[I_DATAGRAM_ID] = self._id

    def set(self, name: str, value: float | int | list[float] | tuple[float, ...]) -> None:
        """Set a field by its table name (convenience, not for the hot path)."""
        _, i, n = self._layout[name]
        if n == 1:
            self.values[i] = value  # type: ignore[assignment]
        else:
            vals = list(value)  # type: ignore[arg-type]
            if len(vals) != n:
                raise ValueError(f"{name} needs {n} values, got {len(vals)}")
            self.values[i:i + n] = vals

    def pack(self) -> memoryview:
        """Pack :attr:`values` into :attr:`buf`; returns the reused memoryview of it."""
        self._struct.pack_into(self.buf, 0, *self.values)
        return self.view


class CmdWriter(_Writer):
    """Preallocated CMD datagram (remote -> KRC): edit :attr:`values`, call :meth:`pack`."""

    _struct = CMD_STRUCT
    _layout = CMD_LAYOUT
    _size = CMD_SIZE
    _id = CMD_ID


class MsrWriter(_Writer):
    """Preallocated MSR datagram (KRC -> remote): edit :attr:`values`, call :meth:`pack`."""

    _struct = MSR_STRUCT
    _layout = MSR_LAYOUT
    _size = MSR_SIZE
    _id = MSR_ID


# --------------------------------------------------------------------------- decoded views


@dataclass(frozen=True)
class Datagram:
    """A decoded datagram: ``get(name)`` by table name (allocating; tools and tests)."""

    values: tuple[float | int, ...]
    layout: dict[str, tuple[int, int, int]]

    def get(self, name: str) -> float | int | tuple[float | int, ...]:
        _, i, n = self.layout[name]
        return self.values[i] if n == 1 else self.values[i:i + n]

    @property
    def send_seq(self) -> int:
        return int(self.values[I_SEND_SEQ])

    @property
    def refl_seq(self) -> int:
        return int(self.values[I_REFL_SEQ])


def decode_msr(data: bytes | bytearray | memoryview) -> Datagram:
    """Validate and decode an MSR datagram; raises :class:`FriFormatError`."""
    r = validate_msr(data, len(data))
    if r != Reject.OK:
        raise FriFormatError(r, f"not an MSR datagram ({len(data)} bytes)")
    return Datagram(MSR_STRUCT.unpack_from(data), MSR_LAYOUT)


def decode_cmd(data: bytes | bytearray | memoryview) -> Datagram:
    """Validate and decode a CMD datagram; raises :class:`FriFormatError`."""
    r = validate_cmd(data, len(data))
    if r != Reject.OK:
        raise FriFormatError(r, f"not a CMD datagram ({len(data)} bytes)")
    return Datagram(CMD_STRUCT.unpack_from(data), CMD_LAYOUT)
