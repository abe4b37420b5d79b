"""Two machines, one graph: each launcher runs its own nodes; Zenoh routes between them.

Both launchers run here on loopback with different endpoints, as two hosts would.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from tests.conftest import LauncherProc, free_port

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
