"""Device time -> host time: counter unwrapping and a drift-tracking clock fit.

A device stamps each sample with its own clock (Xsens SampleTimeFine or sample counter,
MAVLink ``time_usec``/``time_boot_ms``); the host sees the sample arrive some time later,
after a delay that is never negative (transmission, USB polling, scheduling) and jitters.
:class:`DriftFit` fits ``host = offset + rate * device`` over a sliding window:

* ``rate`` (the device clock's drift, e.g. 1 + 100e-6) from the lower convex hull of the
  window's pairs (once it spans 2 s): delayed arrivals lie above it and do not count, and
* ``offset`` from the lower envelope: the smallest residual in the window, because the
  least delayed arrival is the best bound on when the sample was taken.

So the mapped stamp is the sample instant plus the *minimum* transport delay (subtract a
known wire time with ``latency_s``), not the mean arrival; arrival jitter does not enter.
A jump of the device clock (a reset, a reconnect) larger than ``reset_s`` restarts the fit.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np


class Unwrapper:
    """Unwraps a counter of ``modulus`` (e.g. 2**16, 2**32) into an ever-increasing int.

    ``gaps`` counts the values skipped between consecutive samples (lost samples) when the
    counter is expected to advance by ``step`` per sample; ``backwards`` counts values that
    went back (a device reset or a duplicate), after which unwrapping restarts there.
    """

    def __init__(self, modulus: int, step: int = 1) -> None:
        self.modulus = modulus
        self.step = step
        self.last: int | None = None
        self.base = 0
        self.gaps = 0
        self.backwards = 0

    def reset(self) -> None:
        self.last = None
        self.base = 0

    def __call__(self, raw: int) -> int:
        raw = int(raw) % self.modulus
        if self.last is None:
            self.last = raw
            self.base = 0
            return raw
        d = (raw - self.last) % self.modulus
        if d == 0 or d > self.modulus // 2:
            self.backwards += 1
            self.last = raw
            self.base = 0
            return raw
        if self.step and d > self.step:
            self.gaps += d // self.step - 1
        if raw < self.last:
            self.base += self.modulus
        self.last = raw
        return self.base + raw


def _envelope_rate(x: np.ndarray, y: np.ndarray, x_mid: float, bins: int = 200) -> float:
    """Slope of the lower convex hull of (x, y) at ``x_mid``.

    Of all lines below every point, the one through the hull edge spanning the mean x is
    closest to the points on average (a linear programme whose optimum is that edge):
    delayed points lie above the hull and do not move it.  The points are first thinned to
    the least delayed one per bin (x is increasing, so a bin is a slice).
    """
    edges = np.searchsorted(x, np.linspace(x[0], x[-1], bins + 1)[1:-1])
    starts = np.unique(np.r_[0, edges])
    starts = starts[starts < len(x)]
    r = y - x
    idx = [a + int(np.argmin(r[a:b])) for a, b in zip(starts, np.r_[starts[1:], len(x)],
                                                       strict=True)]
    px, py = x[idx], y[idx]
    hull: list[int] = []  # Andrew's monotone chain, lower hull
    for i in range(len(px)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (px[b] - px[a]) * (py[i] - py[a]) - (py[b] - py[a]) * (px[i] - px[a]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    if len(hull) < 2:
        return 1.0
    j = next((k for k in range(1, len(hull)) if px[hull[k]] >= x_mid), len(hull) - 1)
    a, b = hull[j - 1], hull[j]
    return float((py[b] - py[a]) / (px[b] - px[a]))


@dataclass
class FitState:
    device0_s: float
    host0_s: float
    offset_s: float
    rate: float


class DriftFit:
    """Sliding-window fit of host time against device time (see the module docstring).

    Parameters
    ----------
    window_s : float
        Device-time length of the window of (device, arrival) pairs.
    refit_every : int
        Refit after this many new pairs (the fit is O(window) numpy work).
    reset_s : float
        A pair whose arrival is further than this from the prediction restarts the fit.
    max_points : int
        Cap on the window (a 1 kHz device over 30 s keeps the newest 30 000).
    """

    MAX_DRIFT = 500e-6  # crystals are within ~100 ppm; a larger fit is jitter, not drift

    def __init__(self, window_s: float = 30.0, refit_every: int = 25, reset_s: float = 0.5,
                 max_points: int = 30_000) -> None:
        self.window_s = window_s
        self.refit_every = refit_every
        self.reset_s = reset_s
        self._dev: collections.deque[float] = collections.deque(maxlen=max_points)
        self._host: collections.deque[float] = collections.deque(maxlen=max_points)
        self._state: FitState | None = None
        self._since_fit = 0
        self.resets = 0

    @property
    def state(self) -> FitState | None:
        return self._state

    @property
    def rate(self) -> float:
        return self._state.rate if self._state else 1.0

    def reset(self) -> None:
        self._dev.clear()
        self._host.clear()
        self._state = None
        self._since_fit = 0

    def add(self, device_s: float, arrival_s: float) -> float:
        """Add one (device time, host arrival time) pair; return the sample's host time [s]."""
        st = self._state
        if st is not None:
            pred = self.host_of(device_s)
            if abs(arrival_s - pred) > self.reset_s:
                self.resets += 1
                self.reset()
                st = None
        if st is None:
            self._state = FitState(device_s, arrival_s, 0.0, 1.0)
        st = self._state
        assert st is not None
        self._dev.append(device_s - st.device0_s)
        self._host.append(arrival_s - st.host0_s)
        while self._dev and self._dev[-1] - self._dev[0] > self.window_s:
            self._dev.popleft()
            self._host.popleft()
        # A pair below the current line moves the envelope down at once (no wait for a refit).
        resid = self._host[-1] - st.rate * self._dev[-1]
        if resid < st.offset_s:
            st.offset_s = resid
        self._since_fit += 1
        if self._since_fit >= self.refit_every or len(self._dev) < self.refit_every:
            self._fit()
        return self.host_of(device_s)

    def _fit(self) -> None:
        st = self._state
        assert st is not None
        self._since_fit = 0
        x = np.fromiter(self._dev, float, len(self._dev))
        y = np.fromiter(self._host, float, len(self._host))
        rate = 1.0
        span = x[-1] - x[0] if len(x) else 0.0
        if span > 2.0 and len(x) >= 20:
            rate = _envelope_rate(x, y, float(x.mean()))
            rate = min(max(rate, 1 - self.MAX_DRIFT), 1 + self.MAX_DRIFT)
        st.rate = rate
        st.offset_s = float(np.min(y - rate * x))

    def host_of(self, device_s: float) -> float:
        """Host time [s] of a device time [s] by the current fit (the fit must exist)."""
        st = self._state
        if st is None:
            raise RuntimeError("DriftFit.host_of before the first add()")
        return st.host0_s + st.offset_s + st.rate * (device_s - st.device0_s)
