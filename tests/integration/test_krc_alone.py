"""krc_sim runs alone against any FRI remote: ``launcher.py graph.yaml --only krc_sim``."""

from __future__ import annotations

import threading

import pytest

from duav.fri.loop import run
from duav.fri.remote import FriConfig, FriRemote, RemoteState
from schemas import SimArm, decode
from tests.conftest import REPO, LauncherProc, client_session, free_port

pytestmark = pytest.mark.integration


def test_krc_sim_alone_serves_an_external_remote(launcher_proc: list[LauncherProc]) -> None:
    zport, udp = free_port(), free_port()
    lp = LauncherProc(str(REPO / "graph.yaml"), "--only", "krc_sim", "--listen",
                      f"tcp/127.0.0.1:{zport}", "--set", f"krc_sim.remote_port={udp}",
                      "--status-period", "0")
    launcher_proc.append(lp)
    lp.wait_for("ready", timeout=30)
    # An FRI remote that is not part of the graph (here: the duav loop in a thread).
    remote = FriRemote(FriConfig(port=udp, auto_command=True))
    stop = threading.Event()
    th = threading.Thread(target=run, args=(remote.cfg, None, stop), kwargs={"remote": remote})
    s = client_session(zport, user="operator")  # graph.yaml has security on
    got: list[SimArm] = []
    in_cmd = threading.Event()

    def on_truth(sample: object) -> None:
        m = decode(sample.payload.to_bytes(), SimArm)  # type: ignore[attr-defined]
        got.append(m)
        if m.fri_state == 2:
            in_cmd.set()

    sub = s.declare_subscriber("duav/sim/arm", on_truth)
    th.start()
    try:
        assert in_cmd.wait(20), (remote.state, got[-1] if got else None)
        assert remote.state == RemoteState.CMD
        assert got[-1].counters["trips"] == 0 and got[-1].power != 0
    finally:
        stop.set()
        th.join(10)
        sub.undeclare()
        s.close()
    assert lp.stop() == 0, lp.output
