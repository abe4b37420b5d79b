"""The passive clock-offset estimate: skew of either sign drops out, transit delay stays."""

from __future__ import annotations

import numpy as np
import pytest

from duav.runtime.clock import ClockOffset

MS = 1_000_000


@pytest.mark.parametrize("skew_ns", [-2_000 * MS, 0, 2_000 * MS])
def test_skew_drops_out_and_transit_delay_stays(skew_ns: int) -> None:
    rng = np.random.default_rng(7)
    c = ClockOffset(window_s=4.0)
    t = 10**18  # local receipt clock
    for _ in range(500):  # 10 s at 50 Hz, delays 0.2..5 ms
        t += 20 * MS
        delay = int(rng.uniform(0.2, 5.0) * MS)
        pub = t - delay + skew_ns  # the remote clock reads skew_ns ahead
        c.update(t, pub)  # as the runtime does: update with this message, then map it
        local = c.to_local(pub, t)
        # On our clock, no later than the receipt, and at most the delay spread early.
        assert t - 5 * MS <= local <= t
    # A setpoint that spent 500 ms in transit keeps (nearly) its true age.
    t += 20 * MS
    pub = t - 500 * MS + skew_ns
    c.update(t, pub)
    assert 499 * MS <= t - c.to_local(pub, t) <= 501 * MS


def test_forward_step_at_once_backward_step_within_the_window() -> None:
    c = ClockOffset(window_s=2.0)
    t = 0
    for _ in range(100):
        t += 10 * MS
        c.update(t, t - MS)
    assert c.offset_ns == MS
    c.update(t + 10 * MS, t + 10 * MS + 3_000 * MS)  # remote clock jumps 3 s ahead
    assert c.offset_ns == -3_000 * MS
    t += 10 * MS
    # Remote clock jumps back 3 s (stamps look 3 s old): stale until the window forgets.
    ages = []
    for _ in range(400):
        t += 10 * MS
        c.update(t, t - MS)
        ages.append(t - c.to_local(t - MS, t))
    assert ages[0] > 2_900 * MS
    first_ok = next(i for i, a in enumerate(ages) if a <= MS)
    assert first_ok * 10 * MS <= 2_000 * MS + 10 * MS
    assert all(a <= MS for a in ages[first_ok:])


def test_no_sample_yet_means_receipt_time() -> None:
    c = ClockOffset()
    assert c.offset_ns is None and c.to_local(123, 456) == 456
    with pytest.raises(ValueError, match="window_s"):
        ClockOffset(window_s=0)
