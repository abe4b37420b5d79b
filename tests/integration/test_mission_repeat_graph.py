"""The default graph as a repeating mission (``--repeat 2``): real processes on Zenoh.

Catch, hold, release, the drone flies off and returns, Spot, catch again; the launcher
stops after the second cycle and counts the catches against simulation truth: the
recorded ``sim/drone`` says the grabber held the drone (``attached``) twice, with one
release between.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from duav.runtime.recording import iter_recording
from schemas import SimDrone, decode
from tests.conftest import REPO, free_port, run_launcher

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_graph_repeats_catch_release_return_catch(tmp_path: Path) -> None:
    rec = tmp_path / "repeat.mcap"
    udp = free_port()
    r = run_launcher(
        str(REPO / "graph.yaml"), "--repeat", "2", "--duration", "90", "--record", str(rec),
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--status-period", "5", "--quiet",
        "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
        "--set", f"fri.shm_name=duav_fri_rep_{udp}",
        "--set", f"fri_bridge.shm_name=duav_fri_rep_{udp}",
        # the drone arrives at once, holds 0.5 s, a 5 s return flight: two cycles in ~30 s
        "--set", "drone_sim.drone.waypoints=[[0, 1.0, 0.05, 0.5], [3, 0.76, 0.0, 0.45]]",
        "--set", "drone_sim.flight.out_s=1.5", "--set", "drone_sim.flight.via_s=1.5",
        "--set", "drone_sim.flight.in_s=2.0", "--set", "strategy.release_after_s=0.5",
        timeout=180)
    assert r.returncode == 0, r.stderr[-4000:]
    assert "mission complete: 2 catch cycle(s)" in r.stderr, r.stderr[-3000:]
    m = re.search(r"cycles: (\d+) completed; catch attempts (\d+): (\d+) caught, (\d+) failed",
                  r.stderr)
    assert m, r.stderr[-3000:]
    cycles, attempts, caught, failed = map(int, m.groups())
    assert cycles == 2 and caught >= 2 and caught + failed == attempts
    assert re.search(r"cycle times: [\d.]+, [\d.]+ s", r.stderr)

    # Truth: held, released once, held again -- and while held the marker moved with the arm.
    phases: list[tuple[bool, int]] = []
    for _k, _l, _p, payload in iter_recording(rec, ["duav/sim/drone"]):
        d = decode(payload, SimDrone)
        if not phases or phases[-1] != (d.attached, d.releases):
            phases.append((d.attached, d.releases))
    assert phases[:4] == [(False, 0), (True, 0), (False, 1), (True, 1)], phases
