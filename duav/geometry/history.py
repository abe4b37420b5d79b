"""Stamped pose history (e.g. of the arm flange), interpolated at any recent time.

The camera's frames are exposed ~150 ms before they reach fusion; lifting a marker pose
into g must use the flange pose *at the exposure time* (thesis 3.1.1 "Perception"), so the
fusion keeps a short ring of ``(stamp_ns, g_T_h)`` from the arm state and interpolates on
SE(3) (geodesic, :func:`duav.geometry.interpolate`).  Lookup is a binary search, O(log n).
"""

from __future__ import annotations

import bisect

import numpy as np

from duav.geometry import interpolate, is_transform


class PoseHistory:
    """Ring buffer of stamped poses with geodesic interpolation.

    Parameters
    ----------
    horizon_s : float
        Poses older than ``newest - horizon_s`` are dropped.
    max_gap_s : float
        Interpolation is refused (``None``) between two stored poses further apart than
        this (the arm state stream had a hole there).
    max_extrapolation_s : float
        A query up to this much after the newest pose returns the newest pose (the arm
        state stream runs at 1 kHz-ish, so a query a few ms ahead is normal); later is
        'missing'.
    """

    def __init__(self, horizon_s: float = 2.0, max_gap_s: float = 0.05,
                 max_extrapolation_s: float = 0.01):
        self.horizon_ns = int(horizon_s * 1e9)
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.max_extrap_ns = int(max_extrapolation_s * 1e9)
        # Plain lists with a moving start index (compacted now and then): append O(1),
        # lookup O(log n) by bisect, no copy per query.
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._start = 0

    def __len__(self) -> int:
        return len(self._stamps) - self._start

    @property
    def span_ns(self) -> tuple[int, int] | None:
        if len(self) == 0:
            return None
        return self._stamps[self._start], self._stamps[-1]

    def add(self, stamp_ns: int, g_T_h: np.ndarray) -> bool:
        """Append a pose; returns False (and stores nothing) for a non-increasing stamp or a
        non-rigid / non-finite transform."""
        stamp_ns = int(stamp_ns)
        if len(self) and stamp_ns <= self._stamps[-1]:
            return False
        T = np.asarray(g_T_h, dtype=float)
        if T.shape != (4, 4) or not is_transform(T, tol=1e-5):
            return False
        self._stamps.append(stamp_ns)
        self._poses.append(T.copy())
        cutoff = stamp_ns - self.horizon_ns
        while len(self) > 2 and self._stamps[self._start] < cutoff:
            self._start += 1
        if self._start > 1024 and self._start > len(self._stamps) // 2:
            del self._stamps[: self._start]
            del self._poses[: self._start]
            self._start = 0
        return True

    def at(self, stamp_ns: int) -> np.ndarray | None:
        """g_T_h (4, 4) at ``stamp_ns``, or ``None`` when the time is not covered."""
        if len(self) == 0:
            return None
        stamp_ns = int(stamp_ns)
        first, last = self._stamps[self._start], self._stamps[-1]
        if stamp_ns < first:
            return None
        if stamp_ns >= last:
            return self._poses[-1].copy() if stamp_ns - last <= self.max_extrap_ns else None
        j = bisect.bisect_right(self._stamps, stamp_ns, lo=self._start)  # first stamp > t
        t0, t1 = self._stamps[j - 1], self._stamps[j]
        if t1 - t0 > self.max_gap_ns:
            return None
        if stamp_ns == t0:
            return self._poses[j - 1].copy()
        return interpolate(self._poses[j - 1], self._poses[j], (stamp_ns - t0) / (t1 - t0))
