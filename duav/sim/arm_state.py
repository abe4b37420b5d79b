"""The simulated arm's joints kept outside the KRC simulator's process.

A real arm outlives its controller: when the KRC dies, the brakes hold the arm where it is,
and a rebooted KRC finds it there.  The simulator models that by writing the joints to a
small memory-mapped file every control cycle (1 kHz); a restarted krc_sim starts from them.

Layout: two slots of ``[seq: u64, stamp_ns: i64, q_rad: 7 x f64, crc32: u32]`` (little
endian), written alternately, so a process killed in the middle of a write leaves the
other slot whole; :meth:`ArmStateFile.read` returns the valid slot with the higher ``seq``.
A write costs a few microseconds (no system call: the page is shared memory).
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from pathlib import Path

import numpy as np

_BODY = struct.Struct("<Qq7d")
_SLOT = struct.Struct("<Qq7dI")
_N_SLOTS = 2


class ArmStateFile:
    """Joints of the simulated arm in a memory-mapped file (see the module doc).

    Parameters
    ----------
    path : the file; created (zeroed: no valid state) if missing or of another size.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        size = _SLOT.size * _N_SLOTS
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            if os.fstat(fd).st_size != size:
                os.ftruncate(fd, 0)
                os.ftruncate(fd, size)
            self._mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        last = self._valid()
        self._seq = max((s for s, _t, _q in last), default=0)

    def _valid(self) -> list[tuple[int, int, np.ndarray]]:
        out = []
        for i in range(_N_SLOTS):
            off = i * _SLOT.size
            *body, crc = _SLOT.unpack_from(self._mm, off)
            if body[0] == 0 or zlib.crc32(self._mm[off:off + _BODY.size]) != crc:
                continue
            out.append((int(body[0]), int(body[1]), np.array(body[2:], dtype=float)))
        return out

    def write(self, stamp_ns: int, q_rad: np.ndarray) -> None:
        """Keep ``q_rad`` (7,) [rad] at wall time ``stamp_ns``."""
        self._seq += 1
        off = (self._seq % _N_SLOTS) * _SLOT.size
        body = _BODY.pack(self._seq, stamp_ns, *(float(x) for x in q_rad))
        self._mm[off:off + _BODY.size] = body
        struct.pack_into("<I", self._mm, off + _BODY.size, zlib.crc32(body))

    def read(self) -> tuple[int, np.ndarray] | None:
        """``(stamp_ns, q_rad (7,))`` of the newest whole write, or None."""
        valid = self._valid()
        if not valid:
            return None
        _seq, stamp, q = max(valid, key=lambda v: v[0])
        return stamp, q

    def close(self, remove: bool = False) -> None:
        self._mm.close()
        if remove:
            self.path.unlink(missing_ok=True)
