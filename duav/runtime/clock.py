"""Clock offsets between hosts, measured passively from the messages themselves.

Every duav payload carries its publish time ``pub_ns`` on the publisher's wall clock
(:func:`schemas.codec.encode`).  On receipt, ``recv_ns - pub_ns`` is the clock offset between
the two hosts plus the transport delay.  The smallest value seen recently is the offset plus
the *minimum* delay, so::

    local_ns = remote_stamp_ns + offset_ns        # the remote stamp on our clock

maps any stamp from that publisher onto the receiving host's clock, never later than the
receipt (the delay the minimum hides, ~0.1-1 ms, is counted as age: conservative).  A
message delayed in transit, or a stamp older than its publication, keeps its true age; the
skew between the hosts, whatever its size and sign, drops out.

The minimum is taken over a sliding window (two half-window buckets), so the estimate
follows drift and a forward step of the remote clock at once, and forgets a backward step
(remote stamps suddenly older) after at most ``window_s``: until then that publisher's
messages look older than they are, i.e. stale (the safe side).  Pure Python, no transport.
"""

from __future__ import annotations

from dataclasses import dataclass, field

DEFAULT_WINDOW_S = 4.0


@dataclass(slots=True)
class ClockOffset:
    """Windowed minimum of ``recv_ns - pub_ns`` for one publisher (one input key).

    Parameters
    ----------
    window_s : the minimum is over the samples received in the last ``window_s`` to
        ``window_s / 2`` seconds (two buckets of ``window_s / 2``).
    """

    window_s: float = DEFAULT_WINDOW_S
    samples: int = 0
    _half_ns: int = field(init=False, default=0)
    _bucket_start_ns: int = field(init=False, default=0)
    _cur: int | None = field(init=False, default=None)
    _prev: int | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise ValueError(f"window_s must be > 0, got {self.window_s!r}")
        self._half_ns = max(1, int(self.window_s * 0.5e9))

    def update(self, recv_ns: int, pub_ns: int) -> int:
        """Add one sample (local receipt time, remote publish time); returns the offset."""
        d = recv_ns - pub_ns
        cur = self._cur
        self.samples += 1
        if cur is not None and recv_ns - self._bucket_start_ns < self._half_ns:
            if d < cur:
                self._cur = cur = d
            prev = self._prev  # (the common case, once per message: no property call)
            return cur if prev is None or cur < prev else prev
        # Start a new bucket; the previous one only counts if it is recent enough.
        recent = cur is not None and recv_ns - self._bucket_start_ns < 2 * self._half_ns
        self._prev = cur if recent else None
        self._cur = d
        self._bucket_start_ns = recv_ns
        return self.offset_ns  # type: ignore[return-value]

    @property
    def offset_ns(self) -> int | None:
        """``recv - pub`` minimum over the window (None before the first sample)."""
        if self._cur is None:
            return None
        return self._cur if self._prev is None else min(self._cur, self._prev)

    def to_local(self, remote_ns: int, recv_ns: int) -> int:
        """``remote_ns`` (a stamp on the publisher's clock) on the local clock.

        Without any sample yet the receipt time ``recv_ns`` is the best bound.
        """
        off = self.offset_ns
        return recv_ns if off is None else remote_ns + off


@dataclass(slots=True)
class ClockMapping:
    """Whether two clocks differ enough to map stamps between them, with hysteresis.

    :meth:`shift_ns` returns the measured difference once its size exceeds ``enter_ms``
    and until it falls below ``leave_ms``, else 0.  On one host the difference is only the
    minimum transport delay (~0.1-1 ms; tens of ms for a starved process on a loaded
    machine), and stamps are used exactly as without mapping; across skewed hosts they
    are mapped.
    """

    enter_ms: float = 50.0
    leave_ms: float = 25.0
    active: bool = False

    def shift_ns(self, diff_ns: int | None) -> int:
        """``diff_ns`` (e.g. :attr:`ClockOffset.offset_ns`) if mapping, else 0."""
        if diff_ns is None:
            return 0
        a = abs(diff_ns)
        if self.active and a < self.leave_ms * 1e6:
            self.active = False
        elif not self.active and a > self.enter_ms * 1e6:
            self.active = True
        return diff_ns if self.active else 0
