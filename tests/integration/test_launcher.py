"""The launcher with real processes and real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import (
    FIXTURE_NODES,
    LauncherProc,
    client_session,
    run_launcher,
    wait_until,
    write_graph,
)

pytestmark = pytest.mark.integration

A = {"id": "a", "run": "ticker", "outputs": {"tick": "a/tick"}, "params": {"rate_hz": 50}}
B = {"id": "b", "run": "ticker", "inputs": {"echo_in": "a/tick"},
     "outputs": {"tick": "b/tick", "echo": "b/echo"}}


def _pids(output: str) -> dict[str, int]:
    return {m[0]: int(m[1]) for m in re.findall(r"started (\w+) \(pid (\d+)", output)}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is not a running orphan; read its state.
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_bounded_run_is_clean_and_nodes_talk(tmp_path: Path, port: int) -> None:
    g = write_graph(tmp_path / "g.yaml", [A, B], port)
    r = run_launcher(str(g), "--duration", "2", "--status-period", "0.5")
    assert r.returncode == 0, r.stderr
    assert "all 2 node(s) ready" in r.stderr
    m = re.search(r"b\s+stopped\s+exit=0\s+restarts=0 .*echo=(\d+)", r.stderr)
    assert m and int(m.group(1)) > 20, r.stderr  # b heard a's ticks through Zenoh
    for pid in _pids(r.stderr).values():
        assert not _alive(pid)


def test_crash_at_start_names_node_and_error(tmp_path: Path, port: int) -> None:
    bad = {**A, "params": {"crash_at_start": True}}
    r = run_launcher(str(write_graph(tmp_path / "g.yaml", [bad, B], port)), "--duration", "5")
    assert r.returncode == 1
    assert "node 'a' failed: exited with status 1 before it was ready" in r.stderr
    assert "crash_at_start is set" in r.stderr  # its last error output


def test_restart_policy_then_give_up(tmp_path: Path, port: int) -> None:
    bad = {**A, "params": {"count": 3, "rate_hz": 50},
           "restart": {"policy": "always", "max_restarts": 2, "backoff_s": 0.05}}
    r = run_launcher(str(write_graph(tmp_path / "g.yaml", [bad, B], port)), "--duration", "30")
    assert r.returncode == 1, r.stderr
    assert r.stderr.count("restarting 'a'") == 2
    assert "node 'a' failed: exited with status 0 after 2 restart(s)" in r.stderr


def test_never_ready_times_out(tmp_path: Path, port: int) -> None:
    slow = {**A, "params": {"never_ready": True}, "ready_timeout_s": 2}
    t0 = time.monotonic()
    r = run_launcher(str(write_graph(tmp_path / "g.yaml", [slow], port)), "--duration", "30")
    assert r.returncode == 1
    assert "node 'a' failed: not ready after 2 s" in r.stderr
    assert time.monotonic() - t0 < 25


def test_port_in_use(tmp_path: Path, port: int, launcher_proc: list[LauncherProc]) -> None:
    g = write_graph(tmp_path / "g.yaml", [A], port)
    first = LauncherProc(str(g))
    launcher_proc.append(first)
    first.wait_for("ready", timeout=30)
    r = run_launcher(str(g), "--duration", "1")
    assert r.returncode == 2
    assert "port is in use" in r.stderr and f"127.0.0.1:{port}" in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_everything_no_orphans(tmp_path: Path, port: int, sig: int,
                                            launcher_proc: list[LauncherProc]) -> None:
    lp = LauncherProc(str(write_graph(tmp_path / "g.yaml", [A, B], port)))
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    pids = _pids(lp.output)
    assert set(pids) == {"a", "b"}
    assert lp.stop(sig) == 0, lp.output
    assert "stop request" in lp.output
    for name, pid in pids.items():
        wait_until(lambda pid=pid: not _alive(pid), 5, f"{name} (pid {pid}) to be gone")


def test_runtime_params_get_set_reject(tmp_path: Path, port: int,
                                       launcher_proc: list[LauncherProc]) -> None:
    lp = LauncherProc(str(write_graph(tmp_path / "g.yaml", [A], port)))
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    s = client_session(port)
    try:
        def ask(payload: bytes | None = None) -> dict:
            replies = list(s.get("t/config/a", payload=payload, timeout=5.0))
            assert replies and replies[0].ok is not None
            return json.loads(replies[0].ok.payload.to_bytes())

        r = ask()
        assert r["ok"] and r["params"]["rate_hz"] == 50
        r = ask(json.dumps({"rate_hz": 20, "label": "x"}).encode())
        assert r["ok"] and r["params"]["label"] == "x"
        r = ask(json.dumps({"rate_hz": -3}).encode())
        assert not r["ok"] and "rate_hz" in r["reason"] and r["params"]["rate_hz"] == 20
        r = ask(json.dumps({"no_such": 1}).encode())
        assert not r["ok"] and "no_such" in r["reason"]
        r = ask(json.dumps({"label": "forbidden"}).encode())
        assert not r["ok"] and "refused by this node" in r["reason"]
        assert ask()["params"]["label"] == "x"
        r = ask(b"not json")
        assert not r["ok"]
    finally:
        s.close()
    assert lp.stop() == 0


def test_launcher_killed_hard_leaves_no_orphans(tmp_path: Path, port: int,
                                                 launcher_proc: list[LauncherProc]) -> None:
    lp = LauncherProc(str(write_graph(tmp_path / "g.yaml", [A, B], port)))
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    pids = _pids(lp.output)
    lp.stop(signal.SIGKILL)  # no chance to clean up: the nodes must notice by themselves
    for name, pid in pids.items():
        wait_until(lambda pid=pid: not _alive(pid), 10, f"{name} (pid {pid}) to be gone")


def test_bad_messages_are_dropped_and_counted(tmp_path: Path, port: int,
                                              launcher_proc: list[LauncherProc]) -> None:
    import numpy as np

    from schemas import Health, decode, encode
    from schemas.messages import Setpoint

    lp = LauncherProc(str(write_graph(tmp_path / "g.yaml", [B], port)))
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    s = client_session(port)
    seen: list[Health] = []
    sub = s.declare_subscriber("t/health/b",
                               lambda smp: seen.append(decode(smp.payload.to_bytes(), Health)))
    try:
        for payload in (b"", b"garbage", b"\x94\xce\x00\x00\x00\x05", encode(
                Setpoint(stamp_ns=1, g_T_s=np.eye(4)))):  # last: valid, but the wrong type
            s.put("t/a/tick", payload)
        wait_until(lambda: bool(seen) and seen[-1].decode_errors.get("echo_in", 0) == 4, 10,
                   "b to count 4 decode errors")
    finally:
        sub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output  # still alive and stops cleanly


def test_a_storm_of_signals_still_stops_a_node(tmp_path: Path, port: int,
                                               launcher_proc: list[LauncherProc]) -> None:
    # Regression: a signal handler that called threading.Event.set() could deadlock when a
    # second signal arrived while the first handler held the Event's lock.
    lp = LauncherProc(str(write_graph(tmp_path / "g.yaml", [A], port)))
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    pid = _pids(lp.output)["a"]
    for _ in range(200):
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            break
    wait_until(lambda: not _alive(pid), 10, "node a to stop after 200 SIGTERMs")
    lp.stop()


def test_the_graph_stops_in_waves(tmp_path: Path, port: int) -> None:
    """A node of a later STOP_WAVE (simulated hardware, the recorder) is asked to stop only
    once every node of the earlier waves is gone: a KRC outlives the remote driving it."""
    log = tmp_path / "stops.log"
    nodes = [{"id": i, "run": str(FIXTURE_NODES / f"{m}.py"), "params": {"log": str(log)}}
             for i, m in (("late", "stopwatch_late"), ("a", "stopwatch"), ("b", "stopwatch"))]
    r = run_launcher(str(write_graph(tmp_path / "g.yaml", nodes, port)), "--duration", "2")
    assert r.returncode == 0, r.stderr
    rows = [ln.split() for ln in log.read_text().splitlines()]
    assert sorted(row[0] for row in rows) == ["a", "b", "late"], rows
    t = {row[0]: int(row[1]) for row in rows}
    assert t["late"] > max(t["a"], t["b"]), rows
    late = next(row for row in rows if row[0] == "late")
    assert late[3] == "-", f"wave-0 processes still running at wave 1's stop: {rows}"

