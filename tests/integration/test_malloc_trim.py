"""``DUAV_MALLOC_TRIM_S`` in a node's graph ``env``: the node trims its heap on that period
and says so in its health (trims, MB released); a bad value stops the launch with the node,
the variable and the value named.  Real processes, real Zenoh on loopback."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path
from typing import Any

import pytest

from schemas import Health, decode
from tests.conftest import FIXTURE_NODES, LauncherProc, client_session, run_launcher, write_graph

pytestmark = pytest.mark.integration


def _nodes(trim: str) -> list[dict[str, Any]]:
    return [
        {"id": "gen", "run": str(FIXTURE_NODES / "loadgen.py"),
         "outputs": {"image": "camera/image", "imu": "imu", "arm": "arm/state"},
         "params": {"duration_s": 4.0, "image_hz": 30, "imu_hz": 100, "arm_hz": 10,
                    "start_delay_s": 1.0}},
        {"id": "sink", "run": str(FIXTURE_NODES / "slowsink.py"),
         "inputs": {"image": "camera/image", "frames": "camera/image", "imu": "imu"},
         "params": {"image_work_s": 0.01}, "env": {"DUAV_MALLOC_TRIM_S": trim}},
    ]


def test_a_node_trims_its_heap_on_the_period_its_env_sets(
        tmp_path: Path, port: int, launcher_proc: list[LauncherProc]) -> None:
    g = write_graph(tmp_path / "g.yaml", _nodes("1"), port)
    lp = LauncherProc(str(g), "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=40)
    s = client_session(port)
    got: list[dict] = []
    enough = threading.Event()

    def on_health(sample: Any) -> None:
        h = decode(sample.payload.to_bytes(), Health)
        trim = h.extra.get("malloc_trim")
        if trim is not None:
            got.append(trim)
            if trim["trims"] >= 3:
                enough.set()

    sub = s.declare_subscriber("t/health/sink", on_health)
    try:
        assert enough.wait(30), (got[-3:], lp.output[-20:])
    finally:
        sub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output
    # one trim a health period (1 s) at most, counted, each timed, what it freed summed
    trims = [t["trims"] for t in got]
    assert trims == sorted(trims) and all(b - a <= 1 for a, b in itertools.pairwise(trims))
    assert got[-1]["released_mb"] >= 0.0 and got[-1]["last_ms"] > 0.0


def test_a_bad_trim_period_names_the_node_the_variable_and_the_value(
        tmp_path: Path, port: int) -> None:
    g = write_graph(tmp_path / "g.yaml", _nodes("soon"), port)
    r = run_launcher(str(g), "--duration", "5", "--status-period", "0", timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode != 0, out[-2000:]
    assert "node 'sink'" in out and "DUAV_MALLOC_TRIM_S='soon'" in out, out[-2000:]
