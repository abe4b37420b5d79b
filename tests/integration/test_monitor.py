"""The laptop monitor as a separate client process against a running graph on loopback."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, LauncherProc, free_port, write_graph

pytestmark = pytest.mark.integration

A = {"id": "a", "run": "ticker", "outputs": {"tick": "a/tick"}, "params": {"rate_hz": 50}}
B = {"id": "b", "run": "ticker", "inputs": {"echo_in": "a/tick"},
     "outputs": {"tick": "b/tick", "echo": "b/echo"}, "params": {"rate_hz": 20}}


@pytest.fixture(scope="module")
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    port = free_port()
    g = write_graph(tmp_path_factory.mktemp("mon") / "g.yaml", [A, B], port)
    lp = LauncherProc(str(g), "--status-period", "0")
    try:
        lp.wait_for("ready in", timeout=30)
        yield port
    finally:
        lp.stop()


def monitor(port: int, *args: str, timeout: float = 20) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "duav.monitor", "--connect", f"tcp/127.0.0.1:{port}",
         "--prefix", "t", *args], capture_output=True, text=True, timeout=timeout, cwd=REPO,
        stdin=subprocess.DEVNULL)


def test_once_shows_nodes_alive_with_rates(graph: int) -> None:
    r = monitor(graph, "--once", "--wait", "2.5")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 alive" in r.stdout
    rows = {m[0]: m for m in re.findall(r"^\s+(\w+)\s+(alive)\s+([\d.]+)\s+([\d.]+)\s.*$",
                                        r.stdout, re.M)}
    assert set(rows) == {"a", "b"}, r.stdout
    rate_a = float(re.search(r"^\s+a\s+alive.*out\.tick=([\d.]+)", r.stdout, re.M).group(1))
    rate_b_in = float(re.search(r"^\s+b\s+alive.*in\.echo_in=([\d.]+)", r.stdout, re.M).group(1))
    assert 35 <= rate_a <= 65 and 35 <= rate_b_in <= 65, r.stdout
    for section in ("STRATEGY", "ESTIMATE", "ARM/FRI", "EVENTS"):
        assert section in r.stdout  # empty sections say what key they wait for
    assert "nothing on t/fusion/estimate" in r.stdout


def test_once_without_nodes_fails(graph: int) -> None:
    r = monitor(graph, "--prefix", "nobody", "--once", "--wait", "0.5")
    assert r.returncode == 1
    assert "0 alive" in r.stdout


def test_echo_decodes_count_messages(graph: int) -> None:
    r = monitor(graph, "--echo", "a/tick", "--count", "3", "--duration", "10")
    assert r.returncode == 0, r.stderr
    heads = re.findall(r"^--- t/a/tick\s+Event", r.stdout, re.M)
    assert len(heads) == 3
    ns = [int(x) for x in re.findall(r"data: \{n: (\d+)\}", r.stdout)]
    assert len(ns) == 3 and np.all(np.diff(ns) == 1)  # consecutive ticks, in order


def test_echo_nothing_is_bounded_and_fails(graph: int) -> None:
    r = monitor(graph, "--echo", "no/such/key", "--duration", "0.5")
    assert r.returncode == 1 and "no message on t/no/such/key" in r.stderr


def test_hz_measures_rate(graph: int) -> None:
    r = monitor(graph, "--hz", "t/a/tick", "--duration", "2.2", "--window", "2")
    assert r.returncode == 0, r.stderr
    rates = [float(x) for x in re.findall(r"rate\s+([\d.]+) Hz", r.stdout)]
    assert rates, r.stdout
    assert 40 <= rates[-1] <= 60, r.stdout
    assert re.search(r"jitter [\d.]+ ms .* [\d.]+ kB/s", r.stdout)


def test_set_accepted_rejected_and_get(graph: int) -> None:
    r = monitor(graph, "set", "b.label", "hello")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("ok: b.label")
    assert "label: hello" in r.stdout
    r = monitor(graph, "set", "b.rate_hz", "-3")
    assert r.returncode == 1
    assert "rejected" in r.stdout and "rate_hz" in r.stdout and "greater than 0" in r.stdout
    r = monitor(graph, "set", "b.label", "forbidden")  # refused by the node's on_config
    assert r.returncode == 1 and "refused by this node" in r.stdout
    r = monitor(graph, "set", "b.no_such", "1")
    assert r.returncode == 1 and "no_such" in r.stdout
    r = monitor(graph, "get", "b")
    assert r.returncode == 0 and "label: hello" in r.stdout and "rate_hz: 20.0" in r.stdout
    r = monitor(graph, "get")
    assert r.returncode == 0 and "a:" in r.stdout and "b:" in r.stdout


def test_set_unknown_node_names_alive_ones(graph: int) -> None:
    r = monitor(graph, "--timeout", "1", "set", "zz.rate_hz", "3")
    assert r.returncode == 2
    assert "no node answered on t/config/zz" in r.stderr and "a, b" in r.stderr


def test_unreachable_endpoint_is_a_clear_error(tmp_path: Path) -> None:
    r = monitor(free_port(), "--once")
    assert r.returncode == 2 and "cannot open Zenoh client" in r.stderr


def test_state_renders_strategy_estimate_arm_events() -> None:
    """The view's content for the mission keys (fed directly: no process needed)."""
    from duav.monitor.app import MonitorState, position_sigma_g
    from schemas import ArmState, Estimate, Event, StrategyState, encode

    st = MonitorState("t")
    t0 = 1_700_000_000_000_000_000
    st.on_alive("t/alive/fusion", True)
    st.on_sample("t/strategy/state", encode(StrategyState(stamp_ns=t0, strategy="watch")), t0)
    st.on_sample("t/strategy/state", encode(StrategyState(
        stamp_ns=t0 + 10**9, strategy="stalk", previous="watch", reason="estimate reliable",
        catch={"success": True, "reason": "grabbed"})), t0 + 10**9)
    # Rotated 90 deg about z: a variance along the marker's x shows on g's y.
    g_T_m = np.eye(4)
    g_T_m[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    g_T_m[:3, 3] = [0.5, -0.25, 0.75]
    cov = np.diag([1e-4, 1e-4, 1e-4, 0.002**2, 0.010**2, 0.003**2])
    sig = position_sigma_g(g_T_m, cov)
    np.testing.assert_allclose(sig, [0.010, 0.002, 0.003], atol=1e-12)
    for i in range(10):
        st.on_sample("t/fusion/estimate", encode(Estimate(
            stamp_ns=t0 + i * 10**7, estimator="gtsam", g_T_m=g_T_m, v_g=np.zeros(3), cov=cov,
            reliable=True, vision_age_s=0.12)), t0 + 10**9 + i * 10**8)
    st.on_sample("t/arm/state", encode(ArmState(
        stamp_ns=t0, g_T_h=np.eye(4), g_T_h_cmd=np.eye(4), joints=np.zeros(7), fri_state=2,
        quality=3, remote_state="CMD", counters={"missed": 4})), t0 + 2 * 10**9)
    st.on_sample("t/events/strategy", encode(Event(stamp_ns=t0, node="strategy",
                                                    text="-> stalk")), t0)
    st.on_sample("t/health/x", b"garbage", t0)
    text = "\n".join(st.render(now_ns=t0 + 2 * 10**9))
    assert "STRATEGY  stalk" in text and "(from watch: estimate reliable)" in text
    assert "transitions seen 1" in text and "grabbed" in text
    assert "gtsam" in text and "RELIABLE" in text and "vision age 0.12 s" in text
    assert "x +0.5000 ±0.0100" in text and "y -0.2500 ±0.0020" in text
    assert "remote CMD" in text and "quality PERFECT" in text and "missed=4" in text
    assert "-> stalk" in text and "decode errors 1" in text
    assert re.search(r"fusion\s+alive", text)
