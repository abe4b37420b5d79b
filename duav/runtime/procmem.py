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

Reading the file costs ~20 us; a node reads it once a health period.
"""

from __future__ import annotations

import os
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
    return ProcMemory(rss_mb=kb["rss"] / 1024.0, anon_mb=kb.get("anon", nan * 1024) / 1024.0,
                      shmem_mb=kb.get("shmem", nan * 1024) / 1024.0)
