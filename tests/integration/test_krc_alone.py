"""krc_sim runs alone against any FRI remote: ``launcher.py graph.yaml --only krc_sim``."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading

import pytest

from duav.fri.remote import RemoteState
from schemas import SimArm, decode
from tests.conftest import REPO, LauncherProc, client_session, free_port

pytestmark = pytest.mark.integration


def test_krc_sim_alone_serves_an_external_remote(
        launcher_proc: list[LauncherProc], tmp_path: object) -> None:
    zport, udp = free_port(), free_port()
    lp = LauncherProc(str(REPO / "graph.yaml"), "--only", "krc_sim", "--listen",
                      f"tcp/127.0.0.1:{zport}", "--set", f"krc_sim.remote_port={udp}",
                      "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    # An FRI remote that is not part of the graph: the duav loop as its own process (as an
    # external remote would be; in a thread of this process it shares the GIL with the
    # subscriber below, and on a loaded machine the KRC never judges the link PERFECT).
    result = f"{tmp_path}/remote.json"
    remote = subprocess.Popen(
        [sys.executable, "-m", "duav.fri.loop", "--port", str(udp), "--auto-command",
         "--fifo", "20", "--result", result],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    s = client_session(zport, user="operator")  # graph.yaml has security on
    got: list[SimArm] = []
    in_cmd = threading.Event()

    def on_truth(sample: object) -> None:
        m = decode(sample.payload.to_bytes(), SimArm)  # type: ignore[attr-defined]
        got.append(m)
        if m.fri_state == 2:
            in_cmd.set()

    sub = s.declare_subscriber("duav/sim/arm", on_truth)
    try:
        assert in_cmd.wait(30), (got[-1] if got else None)
        assert got[-1].counters["trips"] == 0 and got[-1].power != 0
    finally:
        remote.send_signal(signal.SIGTERM)  # the loop ends command mode, then exits
        try:
            out, _ = remote.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            remote.kill()
            out, _ = remote.communicate()
        sub.undeclare()
        s.close()
    assert remote.returncode == 0, out
    with open(result) as f:
        res = json.load(f)
    # ENDCMD confirmed by the KRC: back in monitor mode (or INIT, once the KRC stops sending)
    assert res["clean_exit"] and res["final_state"] in (RemoteState.INIT, RemoteState.MON), res
    assert res["command_refused"] == 0 and res["cycles"] > 100, res
    assert lp.stop() == 0, lp.output
