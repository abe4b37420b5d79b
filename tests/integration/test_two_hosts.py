"""Two machines, one graph: each launcher runs its own nodes; Zenoh routes between them.

Both launchers run here on loopback with different endpoints, as two hosts would (with
security on, the link between the two routers is TLS, as it is between two machines).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from duav.security.credentials import load_users, save_users
from tests.conftest import REPO, LauncherProc, free_port, launcher_cmd

pytestmark = pytest.mark.integration


def test_two_launchers_share_one_graph(tmp_path: Path,
                                       launcher_proc: list[LauncherProc]) -> None:
    p1, p2 = free_port(), free_port()
    g = tmp_path / "two.yaml"
    g.write_text(yaml.safe_dump({
        "name": "two", "prefix": "t2h", "recording": {"enabled": False},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{p1}"]},
        "nodes": [
            {"id": "a", "run": "ticker", "host": "robot-pc", "outputs": {"tick": "a/tick"},
             "params": {"rate_hz": 50}},
            {"id": "b", "run": "ticker", "inputs": {"echo_in": "a/tick"},
             "outputs": {"tick": "b/tick", "echo": "b/echo"}},
        ]}))
    main = LauncherProc(str(g), "--status-period", "0")
    launcher_proc.append(main)
    main.wait_for("ready", timeout=30)
    robot = LauncherProc(str(g), "--host", "robot-pc", "--listen", f"tcp/127.0.0.1:{p2}",
                         "--connect", f"tcp/127.0.0.1:{p1}", "--status-period", "0",
                         "--duration", "3")
    launcher_proc.append(robot)
    assert robot.wait(timeout=60) == 0, robot.output
    assert "started a " in robot.output and "started b " not in robot.output
    assert main.stop() == 0, main.output
    assert "started b " in main.output and "started a " not in main.output
    m = re.search(r"\bb\s+stopped\s+exit=0\s+restarts=0 .*echo=(\d+)", main.output)
    assert m and int(m.group(1)) >= 50, main.output  # b heard a across the two routers


def _graph_with_security(path: Path, p1: int, t1: int) -> Path:
    path.write_text(yaml.safe_dump({
        "name": "two-sec", "prefix": "t2s", "recording": {"enabled": False},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{p1}", f"tls/127.0.0.1:{t1}"]},
        "security": {"enabled": True},
        "nodes": [
            {"id": "a", "run": "ticker", "host": "robot-pc", "outputs": {"tick": "a/tick"},
             "params": {"rate_hz": 50}},
            {"id": "b", "run": "ticker", "inputs": {"echo_in": "a/tick"},
             "outputs": {"tick": "b/tick", "echo": "b/echo"}, "params": {"rate_hz": 50}},
            {"id": "c", "run": "ticker", "host": "robot-pc", "inputs": {"echo_in": "b/tick"},
             "outputs": {"tick": "c/tick", "echo": "c/echo"}, "params": {"rate_hz": 50}},
        ]}))
    return path


def _monitor(ep: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "duav.monitor", "--connect", ep, "--prefix",
                           "t2s", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, stdin=subprocess.DEVNULL)


def test_two_hosts_with_security_authenticate_and_exchange_data(
        tmp_path: Path, security_dir: Path, launcher_proc: list[LauncherProc],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The robot PC's launcher authenticates to the main PC's router as the ``graph`` role
    over mutual TLS (and knows that router by its certificate); data crosses both ways,
    parameters of a node on the other host are read and changed through either router,
    and a robot PC without the right password is refused."""
    p1, t1, p2 = free_port(), free_port(), free_port()
    g = _graph_with_security(tmp_path / "two.yaml", p1, t1)
    main = LauncherProc(str(g), "--status-period", "0", "--quiet")
    launcher_proc.append(main)
    main.wait_for("ready in", timeout=60)
    robot_args = ("--host", "robot-pc", "--listen", f"tcp/127.0.0.1:{p2}", "--connect",
                  f"tls/127.0.0.1:{t1}", "--status-period", "0", "--quiet")
    # The robot PC gets a copy of the security directory without the CA's key
    # (docs/security.md, two machines)...
    robot_dir = tmp_path / "robot-sec"
    shutil.copytree(security_dir, robot_dir)
    (robot_dir / "tls" / "ca-key.pem").unlink()
    # ...first one whose graph password is wrong.
    wrong = tmp_path / "wrong-sec"
    shutil.copytree(robot_dir, wrong)
    users = load_users(wrong)
    users["duav-graph"] = "not-the-password"
    save_users(wrong, users)
    r = subprocess.run(launcher_cmd(str(g), *robot_args, "--duration", "1"), cwd=REPO,
                       capture_output=True, text=True, timeout=90, stdin=subprocess.DEVNULL,
                       env={**os.environ, "DUAV_SECURITY_DIR": str(wrong)})
    assert r.returncode != 0, r.stdout + r.stderr
    err = r.stdout + r.stderr
    assert "refused the session for user 'duav-graph'" in err, err
    assert "started a " not in err  # no node runs without the link
    # The same host with the graph's credentials.
    monkeypatch.setenv("DUAV_SECURITY_DIR", str(robot_dir))
    robot = LauncherProc(str(g), *robot_args)
    launcher_proc.append(robot)
    robot.wait_for("ready in", timeout=60)
    main_ep, robot_ep = f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"
    got = _monitor(main_ep, "--user", "monitor", "get", "c")  # c runs on the robot PC
    assert got.returncode == 0 and "rate_hz: 50.0" in got.stdout, got.stdout + got.stderr
    denied = _monitor(main_ep, "--user", "monitor", "--timeout", "2", "set", "c.label", "m")
    assert denied.returncode == 3 and "operator role" in denied.stderr, denied.stderr
    ok = _monitor(main_ep, "--user", "operator", "set", "c.label", "from-main")
    assert ok.returncode == 0 and 'ok: c.label = "from-main"' in ok.stdout, ok.stderr
    seen = _monitor(robot_ep, "--user", "monitor", "get", "c")  # read on the robot's router
    assert seen.returncode == 0 and "label: from-main" in seen.stdout, seen.stderr
    assert robot.stop() == 0, robot.output
    assert main.stop() == 0, main.output
    assert "started a " in robot.output and "started b " not in robot.output
    m = re.search(r"\bb\s+stopped\s+exit=0\s+restarts=0 .*echo=(\d+)", main.output)
    assert m and int(m.group(1)) >= 50, main.output  # b (main PC) heard a (robot PC)
    m = re.search(r"\bc\s+stopped\s+exit=0\s+restarts=0 .*echo=(\d+)", robot.output)
    assert m and int(m.group(1)) >= 50, robot.output  # c (robot PC) heard b (main PC)


def test_default_graph_split_over_two_hosts_with_security_docks(
        tmp_path: Path, security_dir: Path, launcher_proc: list[LauncherProc],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The default graph (security on) split as docs/security.md describes: the FRI side
    (krc_sim, fri, fri_bridge) on the robot PC, the rest on the main PC, the routers linked
    over mutual TLS.  Camera renders need the robot's flange (sim/arm), the strategy's
    setpoints cross to the bridge and the arm state crosses back: the drone is docked."""
    p1, t1, p2, udp = free_port(), free_port(), free_port(), free_port()
    shm = f"duav_fri_2h_{udp}"
    sets = ["--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
            "--set", f"fri.shm_name={shm}", "--set", f"fri_bridge.shm_name={shm}"]
    graph = str(REPO / "graph.yaml")
    main = LauncherProc(graph, "--only", "drone_sim", "camera_sim", "vision", "fusion",
                        "strategy", "--no-record", "--listen", f"tcp/127.0.0.1:{p1}",
                        "--listen", f"tls/127.0.0.1:{t1}", "--status-period", "0", "--quiet",
                        "--duration", "100", *sets)
    launcher_proc.append(main)
    main.wait_for("ready in", timeout=60)
    robot_dir = tmp_path / "robot-sec"
    shutil.copytree(security_dir, robot_dir)
    (robot_dir / "tls" / "ca-key.pem").unlink()
    monkeypatch.setenv("DUAV_SECURITY_DIR", str(robot_dir))
    robot = LauncherProc(graph, "--only", "krc_sim", "fri", "fri_bridge", "--no-record",
                         "--listen", f"tcp/127.0.0.1:{p2}", "--connect", f"tls/127.0.0.1:{t1}",
                         "--status-period", "0", "--quiet", *sets)
    launcher_proc.append(robot)
    assert main.wait(timeout=160) == 0, main.output[-4000:]
    # The robot PC's launcher follows the same mission and ends after the catch too.
    assert robot.wait(timeout=60) == 0, robot.output[-4000:]
    assert "mission complete: 1 catch cycle(s) (caught and retreated)" in main.output, \
        main.output[-4000:]
    assert re.search(r"catch \(strategy\) SUCCESS: .*truth: SUCCESS", main.output), \
        main.output[-3000:]
    assert "started fri " in robot.output and "started strategy " not in robot.output
