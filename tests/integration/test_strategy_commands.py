"""The strategy node over Zenoh: force Idle, allow/disallow, refusals with reasons, state."""

from __future__ import annotations

import json
import threading

import pytest

from schemas import StrategyState, decode
from tests.conftest import REPO, LauncherProc, client_session, free_port

pytestmark = pytest.mark.integration


def test_user_controls_the_strategy_at_runtime(launcher_proc: list[LauncherProc]) -> None:
    zport = free_port()
    lp = LauncherProc(str(REPO / "graph.yaml"), "--only", "strategy", "--listen",
                      f"tcp/127.0.0.1:{zport}", "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    s = client_session(zport, user="operator")  # graph.yaml has security on
    states: list[StrategyState] = []
    idle = threading.Event()

    def on_state(sample: object) -> None:
        m = decode(sample.payload.to_bytes(), StrategyState)  # type: ignore[attr-defined]
        states.append(m)
        if m.strategy == "idle":
            idle.set()

    sub = s.declare_subscriber("duav/strategy/state", on_state)

    def command(cmd: dict) -> dict:
        replies = list(s.get("duav/strategy/command", payload=json.dumps(cmd).encode(),
                             timeout=5.0))
        assert replies and replies[0].ok is not None
        return json.loads(replies[0].ok.payload.to_bytes())

    try:
        r = command({"cmd": "disallow", "strategy": "warp"})
        assert not r["ok"] and "warp" in r["reason"]
        r = command({"cmd": "disallow", "strategy": "catch"})
        assert r["ok"], r
        r = command({"cmd": "idle"})
        assert r["ok"], r
        assert idle.wait(10), [m.strategy for m in states]
        assert "catch" not in states[-1].allowed
        r = command({"cmd": "start"})
        assert r["ok"], r
        # A bad parameter change through the config queryable is refused, config unchanged.
        rep = list(s.get("duav/config/strategy", payload=json.dumps({"d_prey_m": 5.0}).encode(),
                         timeout=5.0))
        body = json.loads(rep[0].ok.payload.to_bytes())
        assert not body["ok"] and body["params"]["d_prey_m"] == 0.25
        assert command({"cmd": "nonsense"})["ok"] is False
        raw = list(s.get("duav/strategy/command", payload=b"not json", timeout=5.0))
        assert json.loads(raw[0].ok.payload.to_bytes())["ok"] is False
    finally:
        sub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output
