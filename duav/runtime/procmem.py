"""A process's resident memory, split into what it owns and what it shares.

``VmRSS`` counts every page of a process that is in RAM, its mappings of shared memory
included. A node that receives camera frames over Zenoh maps the publisher's shared-memory
pool (``/dev/shm/*.zenoh``, tens of MB) and touches its pages one frame at a time, so its
``VmRSS`` climbs for minutes until the whole pool has been read once -- with no byte leaked:
the pool has a fixed size, and the same pages are counted again in the publisher's ``VmRSS``.
A leak grows the *anonymous* memory (heap, arenas, private mappings): ``RssAnon``. So a
node's health reports all three (Linux ``/proc/<pid>/status``, kB there):

* ``rss_mb``: ``VmRSS``, what ``ps`` shows;
* ``anon_mb``: ``RssAnon``, the process's own memory, the one a growth test judges;
* ``shmem_mb``: ``RssShmem``, its resident pages of shared memory (bounded by the pools).

Reading the file costs ~20 us; a node reads it once a health period.  What processes hold
*together* is the sum of their proportional set sizes (:func:`read_pss`): the sum of their
``VmRSS`` counts every shared page (libraries, frame pools) once per process that maps it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import time
from dataclasses import dataclass

_FIELDS = {"VmRSS:": "rss", "RssAnon:": "anon", "RssShmem:": "shmem"}


@dataclass(frozen=True, slots=True)
class ProcMemory:
    """Resident memory of one process [MB = 2**20 bytes]; nan where the OS does not say."""

    rss_mb: float
    anon_mb: float
    shmem_mb: float


def read_memory(pid: int | str = "self") -> ProcMemory:
    """The resident memory of ``pid`` (default: this process).

    Parameters
    ----------
    pid
        A process id, or ``"self"``.

    Returns
    -------
    ProcMemory
        From ``/proc/<pid>/status``; where that file is missing (not Linux) or lacks a field,
        ``rss_mb`` comes from psutil and the others are nan.

    Raises
    ------
    ProcessLookupError
        ``pid`` does not exist.
    """
    kb: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/status", "rb") as f:
            for line in f:
                key = _FIELDS.get(line[:line.find(b":") + 1].decode("ascii", "replace"))
                if key is not None:
                    kb[key] = float(line.split()[1])
    except FileNotFoundError:
        if os.path.isdir("/proc/self"):  # Linux, and the process is gone
            raise ProcessLookupError(pid) from None
    if "rss" not in kb:
        import psutil

        proc = psutil.Process() if pid == "self" else psutil.Process(int(pid))
        kb["rss"] = proc.memory_info().rss / 1024.0
    nan = float("nan")
    return ProcMemory(rss_mb=kb["rss"] / 1024.0, anon_mb=kb.get("anon", nan) / 1024.0,
                      shmem_mb=kb.get("shmem", nan) / 1024.0)


@dataclass(frozen=True, slots=True)
class ProcPss:
    """Proportional resident memory of one process [MB]: each shared page counted as
    1/n of a page in each of the n processes that map it, so the sum over processes is the
    memory they hold together (``/proc/<pid>/smaps_rollup``)."""

    pss_mb: float
    pss_anon_mb: float
    pss_shmem_mb: float


_PSS_FIELDS = {b"Pss:": "pss", b"Pss_Anon:": "anon", b"Pss_Shmem:": "shmem"}


def read_pss(pid: int | str = "self") -> ProcPss:
    """The proportional set size of ``pid`` from ``/proc/<pid>/smaps_rollup``.

    The kernel walks every mapping for it: ~1 ms on an idle machine, 10-30 ms on a loaded
    one, so a node does not read it for its own health; a benchmark beside the graph samples
    it every few seconds.

    Raises
    ------
    ProcessLookupError
        ``pid`` does not exist.
    OSError
        no ``smaps_rollup`` (not Linux, or a kernel before 4.14).
    """
    kb: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/smaps_rollup", "rb") as f:
            for line in f:
                key = _PSS_FIELDS.get(line[:line.find(b":") + 1])
                if key is not None:
                    kb[key] = float(line.split()[1])
    except FileNotFoundError:
        if os.path.isdir(f"/proc/{pid}"):
            raise
        raise ProcessLookupError(pid) from None
    nan = float("nan")
    return ProcPss(pss_mb=kb.get("pss", nan) / 1024.0, pss_anon_mb=kb.get("anon", nan) / 1024.0,
                   pss_shmem_mb=kb.get("shmem", nan) / 1024.0)


#: environment variable: a node returns its heap's free pages to the OS every this many
#: seconds (glibc ``malloc_trim``); unset or 0: never
TRIM_ENV = "DUAV_MALLOC_TRIM_S"


class MallocTrimmer:
    """Periodic ``malloc_trim(0)``: glibc gives the free pages *inside* its heaps and arenas
    back to the OS (``madvise(MADV_DONTNEED)``), not only the top of the heap.

    A process that allocates and frees buffers of many sizes (camera frames, OpenCV images of
    a search region that changes with the marker's size) fragments its heap: the freed chunks
    are reused for smaller requests and the heap cannot shrink from its top, so the resident
    size climbs in steps with no object alive.  Trimming returns those pages; what it frees
    is counted (``released_mb``: the fall of ``RssAnon`` across the calls), so a soak can tell
    fragmentation (released, flat after trims) from a leak (not released, still growing).

    Parameters
    ----------
    period_s : seconds between trims (> 0).
    """

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError(f"{TRIM_ENV}={period_s!r}: allowed a number of seconds > 0")
        name = ctypes.util.find_library("c")
        libc = ctypes.CDLL(name) if name else None
        self._trim = getattr(libc, "malloc_trim", None) if libc is not None else None
        self.available = self._trim is not None  # glibc: yes; musl, macOS: no
        self.period_s = period_s
        self._next = 0.0
        self.trims = 0
        self.released_mb = 0.0
        self.last_ms = 0.0

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None) -> MallocTrimmer | None:
        """The trimmer ``DUAV_MALLOC_TRIM_S`` asks for, or None (unset, empty or 0).

        Raises
        ------
        ValueError
            naming the variable, its value and what is allowed.
        """
        raw = (os.environ if environ is None else environ).get(TRIM_ENV, "").strip()
        if not raw:
            return None
        try:
            period = float(raw)
        except ValueError:
            raise ValueError(f"{TRIM_ENV}={raw!r}: allowed a number of seconds > 0 "
                             "(0 or unset: never)") from None
        if period == 0:
            return None
        return cls(period)

    def maybe_trim(self, now_s: float) -> bool:
        """Trim if a period has passed since the last trim (``now_s``: a monotonic clock);
        True if it trimmed."""
        if not self.available or now_s < self._next:
            return False
        self._next = now_s + self.period_s
        before = read_memory().anon_mb
        t0 = time.perf_counter()
        self._trim(0)
        self.last_ms = (time.perf_counter() - t0) * 1e3
        after = read_memory().anon_mb
        self.trims += 1
        if before > after:  # nan (no RssAnon) compares False
            self.released_mb += before - after
        return True

    def stats(self) -> dict[str, float | int]:
        """For health: trims so far, MB they released, the last one's duration [ms]."""
        return {"trims": self.trims, "released_mb": round(self.released_mb, 2),
                "last_ms": round(self.last_ms, 3)}
