"""A node killed mid-mission rejoins and the default graph still docks (real processes).

``graph.yaml`` restarts every node but the FRI loop on failure.  Here a real SIGKILL hits a
node while the strategy preys on the drone; the launcher restarts it and the mission must
still end in a catch judged against simulation truth:

* ``krc_sim`` -- the KRC: the arm outlives its controller (no jump in the arm's truth
  across the restart), the FRI link re-synchronises (command mode again, no safety trip);
* ``fusion`` -- the estimator: the strategy holds the arm while the estimator is silent,
  the restarted estimator re-initialises from the next frames;
* ``strategy`` -- the operator: the restarted one resumes in Spot holding the arm where it
  is, and if the marker is not usable from there (the old operator died mid-motion, the
  marker cut off) it drives to the Spot pose after ``resume_hold_s``.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from duav.bench.docking import analyse_graph_run
from duav.fri.codec import FriState
from duav.runtime.recording import iter_recording, seq_losses
from schemas import SimArm, decode
from tests.conftest import REPO, LauncherProc, free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


#: the drone arrives at once (as in test_mission_repeat_graph): Prey ~6 s sooner
FAST_ARRIVAL = ("--set", "drone_sim.drone.waypoints=[[0, 1.0, 0.05, 0.5], [3, 0.76, 0.0, 0.45]]")
#: and a 5 s return flight after a release (the default's is ~12 s)
FAST_RETURN = ("--set", "drone_sim.flight.out_s=1.5", "--set", "drone_sim.flight.via_s=1.5",
               "--set", "drone_sim.flight.in_s=2.0")


def _launch(launcher_proc: list[LauncherProc], rec: Path, *extra: str) -> LauncherProc:
    """The default graph on its own ports, recorded to ``rec``."""
    udp = free_port()
    lp = LauncherProc(
        str(REPO / "graph.yaml"), "--duration", "120", "--record", str(rec), *FAST_ARRIVAL,
        *extra,
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--status-period", "5",
        "--set", f"fri.port={udp}", "--set", f"krc_sim.remote_port={udp}",
        "--set", f"fri.shm_name=duav_fri_rj_{udp}",
        "--set", f"fri_bridge.shm_name=duav_fri_rj_{udp}")
    launcher_proc.append(lp)
    return lp


def _kill(lp: LauncherProc, node: str) -> int:
    """SIGKILL ``node``'s process; waits for the launcher's restart; the kill's wall time."""
    pid = next(int(m.group(1)) for m in (re.search(rf"started {node} \(pid (\d+)", ln)
                                          for ln in lp.lines) if m)
    os.kill(pid, signal.SIGKILL)
    t_kill = time.time_ns()
    lp.wait_for(f"restarting '{node}'", timeout=30)
    return t_kill


@pytest.mark.parametrize("node", ["krc_sim", "fusion", "strategy"])
def test_node_killed_in_prey_rejoins_and_the_drone_is_caught(
        tmp_path: Path, launcher_proc: list[LauncherProc], node: str) -> None:
    rec = tmp_path / "mission.mcap"
    lp = _launch(launcher_proc, rec)
    lp.wait_for("-> prey", timeout=120)
    _kill(lp, node)
    code = lp.wait(timeout=150)
    out = lp.output
    assert code == 0, out[-4000:]
    assert "mission complete: 1 catch cycle(s) (caught and retreated)" in out, out[-4000:]
    assert re.search(rf"{node}\s+stopped\s+exit=-9,0\s+restarts=1", out), out[-3000:]

    run = analyse_graph_run(rec)
    grabs = [c for c in run["catches"] if c.get("success")]
    assert len(grabs) == 1, run["catches"]
    assert grabs[0]["truth_pos_err_m"] <= 0.01, run["catches"]
    assert np.degrees(grabs[0]["truth_ang_err_rad"]) <= 5.0, run["catches"]

    # The arm's truth never jumps (a restarted KRC starts where the brakes held the arm),
    # and the KRC never tripped (re-synchronising made no commanded step).  Consecutive
    # recorded samples are 10 ms apart: the recording lost none of them.
    assert seq_losses(rec, ["duav/sim/arm"])["duav/sim/arm"] == 0
    arms = [decode(p, SimArm) for _k, _l, _p, p in iter_recording(rec, ["duav/sim/arm"])]
    # From the start: the arm follows its commands (the simulated arm that ran away near the
    # shoulder singularity on the way to Spot, 10.6 mm in 10 ms, is fixed: test_krc_limits)
    # and the restart does not move it.
    pos = np.array([a.g_T_h[:3, 3] for a in arms])
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert jumps.max() < 0.01, (jumps.max(), int(jumps.argmax()))
    trips = sum(max(0, b.counters["trips"] - a.counters["trips"])
                for a, b in zip(arms, arms[1:], strict=False))
    assert trips == 0
    if node == "krc_sim":
        # a new KRC (its datagram counter started again) went back to command mode
        restart = next(i for i in range(1, len(arms))
                       if arms[i].counters["sent"] < arms[i - 1].counters["sent"])
        assert any(a.fri_state == int(FriState.CMD) for a in arms[restart:])


def test_strategy_killed_holding_a_caught_drone_keeps_it_and_the_mission_goes_on(
        tmp_path: Path, launcher_proc: list[LauncherProc]) -> None:
    """The resilience bench (kill-strategy-catch, seed 506) killed the strategy right after
    its grab: the restarted strategy started with the grabber open and the magnet dropped
    the drone.  Killed while holding a caught drone, the restarted strategy keeps the
    grabber closed (the drone stays attached, judged by the simulated grabber), releases it
    at the end of the saved hold, and the repeating mission catches again."""
    from schemas import GrabberCommand, SimDrone

    rec = tmp_path / "mission.mcap"
    lp = _launch(launcher_proc, rec, "--repeat", "2", *FAST_RETURN)
    lp.wait_for("holding the drone", timeout=120)
    t_kill = _kill(lp, "strategy")
    code = lp.wait(timeout=150)
    out = lp.output
    assert code == 0, out[-4000:]
    assert "mission complete: 2 catch cycle(s)" in out, out[-4000:]
    assert "resumed: holding the drone caught before the restart" in out, out[-4000:]

    cmds = [decode(p, GrabberCommand) for _k, _l, _p, p in
            iter_recording(rec, ["duav/arm/grabber"])]
    after = [c for c in cmds if c.stamp_ns > t_kill]
    release = next(c for c in after if not c.engaged)
    # the first release after the kill is the resumed hold's end, not a fresh operator's
    # grabber "open at start"
    assert release.reason.startswith("held"), [(c.engaged, c.reason) for c in after[:5]]
    drone = [decode(p, SimDrone) for _k, _l, _p, p in iter_recording(rec, ["duav/sim/drone"])]
    held = [d.attached for d in drone if t_kill <= d.stamp_ns < release.stamp_ns]
    assert len(held) > 50 and all(held), (len(held), held.count(False))
