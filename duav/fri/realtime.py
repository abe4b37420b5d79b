"""Put the calling process into realtime mode, in the order that worked on this machine.

``/work/shared/reference/realtime-notes.md``: imports, buffers, sockets and shared memory
first; then ``gc.collect(); gc.freeze(); gc.disable()``; then ``mlockall``; then CPU affinity
and SCHED_FIFO; hold ``/dev/cpu_dma_latency`` at 0.  Every step that the OS refuses becomes a
WARNING in the returned :class:`RealtimeReport` (logged too), never an exception: the loop still
runs, only less deterministically.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import struct
from dataclasses import dataclass
from typing import Literal

log = logging.getLogger(__name__)

MCL_CURRENT = 1
MCL_FUTURE = 2
_dma_fd: int | None = None


@dataclass(frozen=True)
class RealtimeReport:
    """What :func:`enter_realtime` achieved: ``done`` steps, ``warnings`` for refused ones."""

    done: tuple[str, ...]
    warnings: tuple[str, ...]
    cpu: tuple[int, ...] | None
    policy: str
    priority: int

    @property
    def ok(self) -> bool:
        return not self.warnings


def _mlockall() -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def enter_realtime(
    cpu: list[int] | None = None,
    policy: Literal["fifo", "rr", "other"] = "fifo",
    priority: int = 80,
    lock_memory: bool = True,
    freeze_gc: bool = True,
    dma_latency: bool = True,
) -> RealtimeReport:
    """Realtime set-up of the calling process (call after imports, buffers, sockets, shm).

    Parameters
    ----------
    cpu : CPUs to pin to (``os.sched_setaffinity``); None leaves the affinity alone.
    policy : ``"fifo"`` (SCHED_FIFO), ``"rr"`` or ``"other"`` (no realtime scheduling).
    priority : realtime priority 1..99 for fifo/rr.
    lock_memory : ``mlockall(MCL_CURRENT | MCL_FUTURE)``.
    freeze_gc : ``gc.collect(); gc.freeze(); gc.disable()`` (the loop must not create cycles).
    dma_latency : open ``/dev/cpu_dma_latency`` and hold it at 0 for the process lifetime.
    """
    global _dma_fd
    done: list[str] = []
    warns: list[str] = []

    def warn(msg: str) -> None:
        log.warning(msg)
        warns.append(msg)

    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        done.append("gc frozen and disabled")
    if lock_memory:
        try:
            _mlockall()
            done.append("mlockall(MCL_CURRENT|MCL_FUTURE)")
        except OSError as e:
            warn(f"WARNING mlockall refused ({e}); raise `ulimit -l` (memlock) or grant "
                 "CAP_IPC_LOCK: page faults may stall the loop")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, set(cpu))
            done.append(f"affinity {sorted(cpu)}")
        except (OSError, ValueError) as e:
            warn(f"WARNING sched_setaffinity({cpu}) refused ({e}); running unpinned")
    if policy != "other":
        pol = os.SCHED_FIFO if policy == "fifo" else os.SCHED_RR
        try:
            os.sched_setscheduler(0, pol, os.sched_param(priority))
            done.append(f"SCHED_{policy.upper()} priority {priority}")
        except (OSError, ValueError) as e:
            warn(f"WARNING SCHED_{policy.upper()} {priority} refused ({e}); set `rtprio` in "
                 "/etc/security/limits.conf or grant CAP_SYS_NICE: expect missed cycles "
                 "under load")
    if dma_latency:
        if _dma_fd is not None:
            done.append("cpu_dma_latency 0 (already held)")
        else:
            try:
                fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
                os.write(fd, struct.pack("i", 0))
                _dma_fd = fd
                done.append("cpu_dma_latency held at 0")
            except OSError as e:
                warn(f"WARNING /dev/cpu_dma_latency not available ({e}); idle CPUs may halt "
                     "and wake slowly")
    try:
        aff = tuple(sorted(os.sched_getaffinity(0)))
    except OSError:
        aff = None
    return RealtimeReport(tuple(done), tuple(warns), aff, policy, priority)


def leave_realtime() -> None:
    """Release ``/dev/cpu_dma_latency``, re-enable the GC and return to SCHED_OTHER."""
    global _dma_fd
    if _dma_fd is not None:
        os.close(_dma_fd)
        _dma_fd = None
    gc.enable()
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as e:
        log.warning("could not return to SCHED_OTHER: %s", e)
