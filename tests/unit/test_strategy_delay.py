"""Issue 11 item 3: any camera delay from 50 to 400 ms (+-30 ms jitter) without retuning.

The vision-age limits follow the delay the operator measures at run time from the
estimates (the vision age of the first estimate carrying a new frame = that frame's
exposure -> fused delay); freshness is judged on the estimate of now."""

from __future__ import annotations

import numpy as np
import pytest

from duav.strategy import Strategy
from tests.unit.test_strategy_machine import NEAR, Driver, Est


def _sawtooth(delay_s: float, jitter_s: float, seed: int = 0):
    """vision_age_s of an estimate of now at 100 Hz fed by 30 Hz frames delayed
    delay +- jitter (uniform): it drops to the new frame's delay, then grows."""
    rng = np.random.default_rng(seed)
    state = {"t_frame": -1.0, "delay": delay_s}

    def fn(t: float) -> Est:
        if t - state["t_frame"] >= 1 / 30:
            state["t_frame"] = t
            state["delay"] = delay_s + jitter_s * rng.uniform(-1, 1)
        return Est(NEAR, vision_age_s=state["delay"] + (t - state["t_frame"]))

    return fn


@pytest.mark.parametrize("delay_s", [0.05, 0.25, 0.40])
def test_catch_at_any_camera_delay_without_retuning(delay_s: float) -> None:
    d = Driver()
    d.start()
    out = d.run(20.0, _sawtooth(delay_s, 0.03), until=lambda o: o.catch_outcome is not None)
    assert out.catch_outcome is not None and out.catch_outcome.success, d.reasons()[-3:]
    # the measured delay (p90 of the frames' delays) is within the jitter of the truth
    assert delay_s - 0.005 <= out.vision_delay_s <= delay_s + 0.031


def test_fixed_limits_would_refuse_the_slow_camera_adaptive_catches_it() -> None:
    """The same 0.4 s camera with the adaptive limits off: Catch is never advised
    (vision older than catch_max_vision_age_s = 0.3 s), the machine waits in Prey."""
    d = Driver(vision_delay_adaptive=False)
    d.start()
    d.run(15.0, _sawtooth(0.40, 0.03), until=lambda o: o.catch_outcome is not None)
    assert d.outs[-1].strategy is Strategy.PREY
    assert all(o.catch_outcome is None for o in d.outs)


def test_vision_limit_still_catches_a_real_outage() -> None:
    """Adaptive limits are margins over the measured delay, not a blank cheque: vision
    that stops for longer than delay + max_vision_age_s makes the pose unusable."""
    d = Driver(max_vision_age_s=1.0)
    d.start()
    d.run(6.0, _sawtooth(0.25, 0.0), until=lambda o: o.strategy is Strategy.PREY)
    assert d.outs[-1].strategy is Strategy.PREY
    ages = iter(np.arange(0.25, 20.0, 0.01))
    d.run(8.0, lambda t: Est(NEAR, vision_age_s=float(next(ages))),
          until=lambda o: o.strategy is Strategy.SPOT)
    assert d.outs[-1].strategy is Strategy.SPOT  # re-acquisition failed: back to Spot
    assert "no vision for" in d.reasons()[-1]


def test_the_measured_delay_is_cached_until_a_new_frame_and_follows_the_config() -> None:
    """vision_delay_s (p90 of the recent frames' delays) is read several times a step and
    cached; a new frame's delay must replace the cached figure, and switching adaptation off
    must turn it off at once."""
    d = Driver()
    d.start()
    d.run(3.0, _sawtooth(0.10, 0.0))
    op = d.op
    first = op.vision_delay_s
    assert first is not None and first == pytest.approx(0.10, abs=1e-6)
    assert op.vision_delay_s is first  # cached: no new frame since
    d.run(3.0, _sawtooth(0.30, 0.0))
    assert op.vision_delay_s == pytest.approx(0.30, abs=1e-6)  # the new frames' delays count
    ok, why = op.update_config({"vision_delay_adaptive": False})
    assert ok, why
    assert op.vision_delay_s is None
