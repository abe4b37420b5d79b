"""The grabber command of the strategy: open until the grab, released on request (once);
release_after_s validated.  (Engaged at the grab, never by an aborted attempt: in
test_mission_repeat.py, on the whole chain.)"""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from duav.strategy import StrategyConfig, StrategyOperator

T = 1_700_000_000 * 10**9


def test_release_command_opens_the_grabber_once() -> None:
    op = StrategyOperator()
    assert not op.grabber_engaged  # open until a grab
    assert op.request({"cmd": "release"}, T) == (True, "already released")
    op.grabber_engaged = True  # as after a grab
    ok, why = op.request({"cmd": "release"}, T)
    assert ok and why == "released" and not op.grabber_engaged
    out = op.step(T + 10_000_000)
    assert not out.grabber_engaged
    assert [(e, r) for _, e, r in out.grabber_events] == [(False, "released by user")]
    assert op.step(T + 20_000_000).grabber_events == ()  # reported once
    assert op.request({"cmd": "release"}, T + 30_000_000) == (True, "already released")
    assert op.counters.releases == 1
    assert not op.request({"cmd": "release", "now": 1}, T)[0]  # exact keys only


def test_release_after_s_is_validated() -> None:
    assert StrategyConfig(release_after_s=2.0).release_after_s == 2.0
    assert StrategyConfig().release_after_s is None
    with pytest.raises(ValidationError):
        StrategyConfig(release_after_s=-1.0)
