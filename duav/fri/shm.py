"""Shared-memory bridge between the realtime FRI loop and the (Zenoh) bridge process.

One ``multiprocessing.shared_memory`` segment, fixed little-endian binary layout::

    offset 0     header   : magic u64, version u32, ring capacity u32, record size u32, pad
    offset 64    setpoint : seqlock u64 + SETPOINT payload          (bridge -> loop)
    offset 512   ring     : write_count u64, pad, then capacity slots of
                            [seqlock u64 + ARM_STATE record]        (loop -> bridge)

Seqlock protocol (single writer per block): the writer increments ``seq`` to an odd value,
writes the payload, increments ``seq`` to the next even value.  A reader reads ``seq``, retries
while it is odd, copies the payload (``struct.unpack_from``), reads ``seq`` again and retries if
it changed.  Readers never block the writer; the loop's reader gives up after a bounded number
of retries (the bridge was preempted mid-write) and keeps the previous setpoint.  On x86 (TSO)
stores become visible in program order, which is what the seqlock needs from Python.

API::

    shm = FriShm.create("duav_fri")        # the fri loop (owner; unlinks on close)
    shm = FriShm.attach("duav_fri")        # the bridge
    shm.write_setpoint(g_T_h12, stamp_ns, seq, mode=20, request=20, ...)   # bridge
    ok = shm.read_setpoint(sp)             # loop: fills a reused Setpoint in place
    shm.write_arm_state(values)            # loop: values = list of ARM_FIELDS, appended to ring
    recs, next_index, lost = shm.read_since(index)   # bridge: list of tuples (ARM_FIELDS order)
    ArmState.from_values(recs[i])          # a frozen dataclass, named fields
"""

from __future__ import annotations

import contextlib
import struct
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from typing import Any

MAGIC = 0x4455_4156_4652_4931  # "DUAVFRI1"
VERSION = 1
HEADER = struct.Struct("<QIII")
SEQ = struct.Struct("<Q")
OFF_SETPOINT = 64
OFF_RING = 512
RING_SLOTS_OFFSET = 64  # inside the ring region, after write_count
DEFAULT_CAPACITY = 4096  # >= 4 s at 1 kHz, every cycle
DEFAULT_NAME = "duav_fri"
READ_RETRIES = 64


# --------------------------------------------------------------------------- setpoint block

SETPOINT_FIELDS: list[tuple[str, str, int]] = [
    ("stamp_ns", "q", 1),  # when the setpoint was produced, on THIS host's time.time_ns() clock
    ("seq", "Q", 1),  # setpoint sequence number (message seq)
    ("mode", "i", 1),  # ControlMode code 10/20/30, 0 = keep the configured mode
    ("request", "i", 1),  # KrlRequest code: 0 none/10 monitor/20 command/30 close
    ("params_version", "I", 1),  # bump to apply the stiffness/damping below
    ("g_T_h", "d", 12),  # flange setpoint, 3x4 row-major
    ("q", "d", 7),  # joint setpoint [rad] (joint modes)
    ("cart_stiffness", "d", 6),
    ("cart_damping", "d", 6),
    ("jnt_stiffness", "d", 7),
    ("jnt_damping", "d", 7),
]
SETPOINT = struct.Struct("<" + "".join(f"{n}{c}" for _, c, n in SETPOINT_FIELDS))


class Setpoint:
    """Reusable, mutable setpoint filled in place by :meth:`FriShm.read_setpoint`.

    ``valid`` is False until a bridge has written the block at least once.
    """

    __slots__ = ("valid", "stamp_ns", "seq", "mode", "request", "params_version", "g_T_h",
                 "q", "cart_stiffness", "cart_damping", "jnt_stiffness", "jnt_damping",
                 "busy_count")

    def __init__(self) -> None:
        self.valid = False
        self.stamp_ns = 0
        self.seq = 0
        self.mode = 0
        self.request = 0
        self.params_version = 0
        self.g_T_h = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        self.q = [0.0] * 7
        self.cart_stiffness = [0.0] * 6
        self.cart_damping = [0.0] * 6
        self.jnt_stiffness = [0.0] * 7
        self.jnt_damping = [0.0] * 7
        self.busy_count = 0  # reads abandoned because the writer was mid-write


# --------------------------------------------------------------------------- arm-state ring

#: The remote's link counters, declared once: (name in the ring record, ArmState.counters,
#: health and LoopResult; attribute of :class:`duav.fri.remote.FriRemote`).  They are
#: contiguous in the ring record, so the loop copies them in one slice assignment.
LINK_COUNTERS: tuple[tuple[str, str], ...] = (
    ("rx", "rx"), ("tx", "tx_count"), ("malformed", "malformed"), ("foreign", "foreign"),
    ("out_of_order", "out_of_order"), ("seq_gaps", "seq_gaps"), ("late", "late"),
    ("timeouts", "timeouts"), ("rejected_setpoints", "rejected_setpoints"),
    ("stale_cycles", "stale_cycles"),
    # compute-ahead (FriConfig.compute_ahead): replies sent from the command prepared before
    # the datagram came, and datagrams that needed the full path instead
    ("fast_hits", "fast_hits"), ("fast_misses", "fast_misses"),
)

ARM_FIELDS: list[tuple[str, str, int]] = [
    ("index", "Q", 1),  # ring index of this record (= cycle count of the loop)
    ("stamp_ns", "q", 1),  # time.time_ns() when the MSR datagram was received
    ("msr_seq", "I", 1),  # MSR sendSeqCount
    ("fri_state", "i", 1),  # FriState of the KRC
    ("quality", "i", 1),  # FriQuality
    ("remote_state", "i", 1),  # RemoteState of the remote state machine
    ("power", "i", 1),
    ("control", "i", 1),  # FriCtrl reported by the KRC
    ("krl_state", "i", 1),  # msr krl.intData[15]
    ("error", "i", 1),  # robot.error
    ("link_ok", "i", 1),  # 0 after a timeout until re-synchronised
    ("setpoint_status", "i", 1),  # SetpointStatus
    ("msr_g_T_h", "d", 12),
    ("msr_q", "d", 7),
    ("cmd_g_T_h", "d", 12),
    ("cmd_q", "d", 7),
    ("ext_tcp_ft", "d", 6),
    *[(name, "Q", 1) for name, _attr in LINK_COUNTERS],
    ("krc_miss_counter", "Q", 1),
    ("answer_rate", "d", 1),
    ("krc_latency_s", "d", 1),
    ("latency_us", "d", 1),  # this cycle's receive->send latency of the previous reply
    ("latency_max_us", "d", 1),
]
ARM = struct.Struct("<" + "".join(f"{n}{c}" for _, c, n in ARM_FIELDS))
ARM_NVALUES = sum(n for _, _, n in ARM_FIELDS)


def _index_map(fields: list[tuple[str, str, int]]) -> dict[str, slice | int]:
    out: dict[str, slice | int] = {}
    i = 0
    for name, _, n in fields:
        out[name] = i if n == 1 else slice(i, i + n)
        i += n
    return out


ARM_INDEX = _index_map(ARM_FIELDS)
SETPOINT_INDEX = _index_map(SETPOINT_FIELDS)


def new_arm_values() -> list[Any]:
    """A preallocated value list for :meth:`FriShm.write_arm_state` (zeros of the right type)."""
    return [0.0 if c == "d" else 0 for _, c, n in ARM_FIELDS for _ in range(n)]


@dataclass(frozen=True)
class ArmState:
    """One arm-state record with named fields (``g_T_h`` as 12-tuples row-major 3x4)."""

    index: int
    stamp_ns: int
    msr_seq: int
    fri_state: int
    quality: int
    remote_state: int
    power: int
    control: int
    krl_state: int
    error: int
    link_ok: int
    setpoint_status: int
    msr_g_T_h: tuple[float, ...]
    msr_q: tuple[float, ...]
    cmd_g_T_h: tuple[float, ...]
    cmd_q: tuple[float, ...]
    ext_tcp_ft: tuple[float, ...]
    rx: int
    tx: int
    malformed: int
    foreign: int
    out_of_order: int
    seq_gaps: int
    late: int
    timeouts: int
    rejected_setpoints: int
    stale_cycles: int
    fast_hits: int
    fast_misses: int
    krc_miss_counter: int
    answer_rate: float
    krc_latency_s: float
    latency_us: float
    latency_max_us: float

    @staticmethod
    def from_values(v: tuple[Any, ...] | list[Any]) -> ArmState:
        kw = {name: v[ix] for name, ix in ARM_INDEX.items()}
        for name, ix in ARM_INDEX.items():
            if isinstance(ix, slice):
                kw[name] = tuple(v[ix])
        return ArmState(**kw)


# --------------------------------------------------------------------------- segment


def segment_size(capacity: int) -> int:
    return OFF_RING + RING_SLOTS_OFFSET + capacity * (8 + ARM.size)


class ShmLayoutError(RuntimeError):
    """The segment does not carry the expected magic/version/record size."""


class FriShm:
    """The shared-memory segment (see module docstring).  Not thread-safe per block writer."""

    def __init__(self, seg: shared_memory.SharedMemory, owner: bool) -> None:
        self._seg = seg
        self._owner = owner
        self.buf = seg.buf
        magic, version, cap, rsize = HEADER.unpack_from(self.buf, 0)
        if magic != MAGIC or version != VERSION or rsize != ARM.size:
            raise ShmLayoutError(f"bad segment {seg.name}: magic {magic:#x} version {version} "
                                 f"record {rsize} (want {ARM.size})")
        self.capacity = cap
        self._slot0 = OFF_RING + RING_SLOTS_OFFSET
        self._slot_size = 8 + ARM.size

    @property
    def name(self) -> str:
        return self._seg.name

    @classmethod
    def create(cls, name: str = DEFAULT_NAME, capacity: int = DEFAULT_CAPACITY,
               replace: bool = True) -> FriShm:
        """Create (owner). An existing segment of that name is replaced if ``replace``."""
        if capacity < 16:
            raise ValueError("capacity must be >= 16")
        size = segment_size(capacity)
        try:
            seg = shared_memory.SharedMemory(name=name, create=True, size=size)
        except FileExistsError:
            if not replace:
                raise
            old = shared_memory.SharedMemory(name=name)
            old.close()
            old.unlink()
            seg = shared_memory.SharedMemory(name=name, create=True, size=size)
        seg.buf[:size] = bytes(size)
        HEADER.pack_into(seg.buf, 0, MAGIC, VERSION, capacity, ARM.size)
        return cls(seg, owner=True)

    @classmethod
    def attach(cls, name: str = DEFAULT_NAME) -> FriShm:
        """Attach to an existing segment (bridge side; never unlinks it)."""
        # Python 3.11 registers attached segments with the resource tracker, which would
        # unlink the owner's segment when this process exits: attach without registering.
        register = resource_tracker.register
        resource_tracker.register = lambda *a, **k: None  # type: ignore[assignment]
        try:
            seg = shared_memory.SharedMemory(name=name)
        except ValueError:  # created but not sized yet (between shm_open and ftruncate)
            raise ShmLayoutError(f"segment {name!r} is not sized yet (being created)") from None
        finally:
            resource_tracker.register = register  # type: ignore[assignment]
        return cls(seg, owner=False)

    def close(self) -> None:
        """Release the mapping; the owner also unlinks the segment."""
        self.buf = None  # type: ignore[assignment]
        self._seg.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._seg.unlink()

    # ------------------------------------------------------------------ setpoint

    def write_setpoint(
        self,
        g_T_h: list[float] | tuple[float, ...],
        stamp_ns: int,
        seq: int,
        mode: int = 0,
        request: int = 0,
        params_version: int = 0,
        q: list[float] | tuple[float, ...] = (0.0,) * 7,
        cart_stiffness: list[float] | tuple[float, ...] = (0.0,) * 6,
        cart_damping: list[float] | tuple[float, ...] = (0.0,) * 6,
        jnt_stiffness: list[float] | tuple[float, ...] = (0.0,) * 7,
        jnt_damping: list[float] | tuple[float, ...] = (0.0,) * 7,
    ) -> None:
        """Publish a setpoint (bridge). ``g_T_h``: 12 floats row-major 3x4 (or a flat 4x4's
        first 12 values: pass ``T[:3].ravel()``)."""
        if len(g_T_h) != 12 or len(q) != 7:
            raise ValueError("g_T_h needs 12 values (3x4 row-major), q needs 7")
        b = self.buf
        s = SEQ.unpack_from(b, OFF_SETPOINT)[0]
        if s & 1:
            s += 1  # a previous writer died mid-write
        SEQ.pack_into(b, OFF_SETPOINT, s + 1)
        SETPOINT.pack_into(b, OFF_SETPOINT + 8, stamp_ns, seq, mode, request, params_version,
                           *g_T_h, *q, *cart_stiffness, *cart_damping, *jnt_stiffness,
                           *jnt_damping)
        SEQ.pack_into(b, OFF_SETPOINT, s + 2)

    def read_setpoint(self, out: Setpoint) -> bool:
        """Copy the setpoint into ``out`` (in place). False if never written or writer busy."""
        b = self.buf
        for _ in range(READ_RETRIES):
            s1 = SEQ.unpack_from(b, OFF_SETPOINT)[0]
            if s1 & 1:
                continue
            v = SETPOINT.unpack_from(b, OFF_SETPOINT + 8)
            if SEQ.unpack_from(b, OFF_SETPOINT)[0] != s1:
                continue
            if s1 == 0:
                return False
            out.valid = True
            out.stamp_ns = v[0]
            out.seq = v[1]
            out.mode = v[2]
            out.request = v[3]
            out.params_version = v[4]
            out.g_T_h[:] = v[5:17]
            out.q[:] = v[17:24]
            out.cart_stiffness[:] = v[24:30]
            out.cart_damping[:] = v[30:36]
            out.jnt_stiffness[:] = v[36:43]
            out.jnt_damping[:] = v[43:50]
            return True
        out.busy_count += 1
        return False

    # ------------------------------------------------------------------ arm state ring

    @property
    def write_count(self) -> int:
        """Number of arm-state records written so far (index of the next one)."""
        return SEQ.unpack_from(self.buf, OFF_RING)[0]

    def write_arm_state(self, values: list[Any]) -> int:
        """Append a record (loop). ``values`` in :data:`ARM_FIELDS` order; its ``index`` field
        is overwritten with the ring index, which is returned."""
        b = self.buf
        i = SEQ.unpack_from(b, OFF_RING)[0]
        off = self._slot0 + (i % self.capacity) * self._slot_size
        s = SEQ.unpack_from(b, off)[0]
        values[0] = i
        SEQ.pack_into(b, off, s + 1)
        ARM.pack_into(b, off + 8, *values)
        SEQ.pack_into(b, off, s + 2)
        SEQ.pack_into(b, OFF_RING, i + 1)
        return i

    def _read_slot(self, i: int) -> tuple[Any, ...] | None:
        b = self.buf
        off = self._slot0 + (i % self.capacity) * self._slot_size
        for _ in range(READ_RETRIES):
            s1 = SEQ.unpack_from(b, off)[0]
            if s1 & 1:
                continue
            v = ARM.unpack_from(b, off + 8)
            if SEQ.unpack_from(b, off)[0] != s1:
                continue
            return v if v[0] == i else None
        return None

    def read_latest(self) -> tuple[Any, ...] | None:
        """The newest arm-state record (tuple in ARM_FIELDS order) or None if none yet."""
        n = self.write_count
        return self._read_slot(n - 1) if n else None

    def read_since(self, index: int, max_records: int | None = None
                   ) -> tuple[list[tuple[Any, ...]], int, int]:
        """Records with ring index >= ``index``.

        Returns
        -------
        records : list of tuples in :data:`ARM_FIELDS` order (oldest first)
        next_index : pass it to the next call
        lost : records that were overwritten before they could be read
        """
        n = self.write_count
        start = max(index, n - self.capacity + 1)  # the oldest slot may be being rewritten
        lost = max(0, start - index)
        if max_records is not None:
            n = min(n, start + max_records)
        out = []
        for i in range(start, n):
            v = self._read_slot(i)
            if v is None:
                lost += 1
            else:
                out.append(v)
        return out, max(n, index), lost
