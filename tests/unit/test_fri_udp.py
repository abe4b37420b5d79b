"""Real UDP on 127.0.0.1: the KRC driver against the FRI loop (threads and processes)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from duav.fri import codec as C  # noqa: N812
from duav.fri.loop import run
from duav.fri.remote import FriConfig, FriRemote, RemoteState
from duav.fri.shm import ARM_INDEX, ArmState, FriShm, ShmLayoutError
from duav.sim.krc import KrcConfig, KrcSim, run_krc

# 10 ms sample time and command quality OK: robust to ~100 ms stalls of a loaded 2-vCPU CI
# machine (the realtime figures are the benchmark's business, not the unit tests').
KRC_T = 0.01


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def krc_cfg(port: int) -> KrcConfig:
    return KrcConfig(remote_port=port, sample_time_s=KRC_T,
                     command_quality=C.FriQuality.OK)


class KrcThread:
    def __init__(self, cfg: KrcConfig, cond=None) -> None:
        self.sim = KrcSim(cfg)
        self.stop = threading.Event()
        self.reached = threading.Event()
        self.cond = cond or (lambda s: s.fri_state == C.FriState.CMD)
        self.th = threading.Thread(target=run_krc, args=(cfg, self.stop.is_set, self.sim),
                                   kwargs={"on_period": self._on_period}, daemon=True)

    def _on_period(self, s: KrcSim) -> None:
        if self.cond(s):
            self.reached.set()

    def __enter__(self) -> KrcThread:
        self.th.start()
        return self

    def __exit__(self, *a) -> None:
        self.stop.set()
        self.th.join(5)


def test_loop_thread_reaches_command_mode_and_stops_cleanly() -> None:
    port = free_port()
    cfg = FriConfig(port=port, auto_command=True, recv_timeout_s=0.5)
    remote = FriRemote(cfg)
    stop = threading.Event()
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", run(cfg, None, stop,
                                                                  remote=remote)))
    th.start()
    try:
        both_cmd = (lambda s: s.fri_state == C.FriState.CMD  # noqa: E731
                    and remote.state == RemoteState.CMD)
        with KrcThread(krc_cfg(port), both_cmd) as k:
            assert k.reached.wait(20), (k.sim.stats(), remote.state)
            stop.set()
            th.join(5)
            assert not th.is_alive()
            res = out["r"]
            assert res.clean_exit and res.final_state in (RemoteState.INIT, RemoteState.MON)
            assert k.sim.trips == 0 and k.sim.fri_state == C.FriState.MON
            assert k.sim.stats().replies > 50 and res.tx > 50
    finally:
        stop.set()
        th.join(5)


def test_loop_process_tracks_shm_setpoint_and_exits_on_sigterm(tmp_path) -> None:
    port = free_port()
    name = f"duav_udp_{os.getpid()}"
    result = tmp_path / "loop.json"
    proc = subprocess.Popen([sys.executable, "-m", "duav.fri.loop", "--port", str(port),
                             "--shm", name, "--result", str(result), "--recv-timeout", "1.0"])
    try:
        shm = None
        t_end = time.monotonic() + 10
        while shm is None and time.monotonic() < t_end:
            try:
                shm = FriShm.attach(name)
            except (FileNotFoundError, ShmLayoutError):  # not yet created / initialised
                time.sleep(0.02)
        assert shm is not None, "loop did not create its shared memory"
        with KrcThread(krc_cfg(port)) as k:
            T0 = k.sim.T.copy()
            pose = [float(x) for x in T0[:3].ravel()]
            seq = 0
            pace = threading.Event()
            seen_cmd = False
            index = 0
            records = []
            t_end = time.monotonic() + 25
            t_move = None
            while time.monotonic() < t_end:
                seq += 1
                p = list(pose)
                if t_move is not None:  # 3 cm sine in z at 0.5 Hz, commanded via shm
                    p[11] += 0.03 * math.sin(math.pi * (time.monotonic() - t_move))
                shm.write_setpoint(p, time.time_ns(), seq, mode=20, request=20)
                recs, index, _ = shm.read_since(index)
                records.extend(recs)
                if not seen_cmd and k.sim.fri_state == C.FriState.CMD:
                    seen_cmd = True
                    t_move = time.monotonic()
                if t_move is not None and time.monotonic() - t_move > 3.0:
                    break
                pace.wait(0.005)
            assert seen_cmd, k.sim.stats()
            st = ArmState.from_values(records[-1])
            assert st.remote_state == RemoteState.CMD and st.fri_state == C.FriState.CMD, (
                st, k.sim.stats())
            # ring indices are contiguous: the bridge loses nothing at this rate
            idx = [r[0] for r in records]
            assert idx == list(range(idx[0], idx[0] + len(idx)))
            cmd_z = np.array([r[ARM_INDEX["cmd_g_T_h"]][11] for r in records
                              if r[ARM_INDEX["remote_state"]] == RemoteState.CMD])
            assert cmd_z.max() - T0[2, 3] > 0.02  # it moved up with the setpoint
            assert T0[2, 3] - cmd_z.min() > 0.02  # and down
            # hold the last setpoint: the command and then the arm settle on it
            t_hold = time.monotonic() + 0.8
            while time.monotonic() < t_hold:
                seq += 1
                shm.write_setpoint(p, time.time_ns(), seq, mode=20, request=20)
                pace.wait(0.005)
            st = ArmState.from_values(shm.read_latest())
            assert st.remote_state == RemoteState.CMD, (st, k.sim.stats())
            assert abs(st.cmd_g_T_h[11] - p[11]) < 1e-4
            assert abs(st.msr_g_T_h[11] - st.cmd_g_T_h[11]) < 1e-3
            assert np.allclose(st.msr_g_T_h, p, atol=1e-3)
            assert k.sim.trips == 0
            proc.send_signal(signal.SIGTERM)
            proc.wait(10)
            assert proc.returncode == 0
            res = json.loads(result.read_text())
            assert res["clean_exit"] and res["final_state"] in (RemoteState.INIT,
                                                                 RemoteState.MON)
            assert k.sim.fri_state == C.FriState.MON and k.sim.trips == 0, (k.sim.stats(), res)
            assert k.sim.power == 0x7F
            # steady command mode is answered from prepared replies (compute-ahead), counted
            # in the ring and the result; a prepared reply that cannot be used is a miss
            assert st.fast_hits > 0 and res["fast_hits"] >= st.fast_hits, (st, res)
            assert res["fast_hits"] + res["fast_misses"] <= res["tx"], res
        shm.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_krc_silence_times_out_and_resyncs() -> None:
    port = free_port()
    cfg = FriConfig(port=port, auto_command=True, recv_timeout_s=0.05)
    remote = FriRemote(cfg)
    stop = threading.Event()
    th = threading.Thread(target=run, args=(cfg, None, stop), kwargs={"remote": remote})
    th.start()
    try:
        kc = krc_cfg(port)
        with KrcThread(kc) as k:
            assert k.reached.wait(20), k.sim.stats()
        # KRC silent (driver stopped and joined, sim state kept in command mode).  Count from
        # here: under load a GIL/scheduler stall longer than recv_timeout while the KRC still
        # ran is a (real) earlier timeout from which the remote resynchronised to CMD, so
        # "the first timeout" is not necessarily this outage's.  No datagram can arrive after
        # the join, so the remote must reach INIT with exactly one more timeout and stay there.
        assert not k.th.is_alive(), "KRC driver thread did not stop"
        n0 = remote.timeouts
        t_end = time.monotonic() + 5
        while (remote.timeouts == n0 or remote.state != RemoteState.INIT) and (
                time.monotonic() < t_end):
            time.sleep(0.01)
        assert remote.timeouts == n0 + 1 and remote.state == RemoteState.INIT, (
            n0, remote.timeouts, remote.state)
        k.sim.fri_state = C.FriState.MON  # the real KRC drops to monitor on missed packets
        k.sim.krl_state = C.KrlState.MONITOR
        # resume with the same sim object
        k3 = KrcThread(kc)
        k3.sim = k.sim
        k3.th = threading.Thread(target=run_krc, args=(kc, k3.stop.is_set, k.sim),
                                 kwargs={"on_period": k3._on_period}, daemon=True)
        with k3:
            assert k3.reached.wait(20), k.sim.stats()
        assert remote.timeouts >= 1 and k.sim.trips == 0
    finally:
        stop.set()
        th.join(5)


def test_foreign_sender_is_ignored() -> None:
    port = free_port()
    cfg = FriConfig(port=port, krc_host="127.0.0.2", recv_timeout_s=0.05)
    remote = FriRemote(cfg)
    stop = threading.Event()
    ready = threading.Event()
    th = threading.Thread(target=run, args=(cfg, None, stop),
                          kwargs={"remote": remote, "on_ready": lambda p: ready.set()})
    th.start()
    try:
        assert ready.wait(5)
        k = KrcSim(krc_cfg(port))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.2)
            for i in range(5):
                s.sendto(bytes(k.on_cycle(i)), ("127.0.0.1", port))
            try:
                s.recvfrom(2048)
                got = True
            except TimeoutError:
                got = False
        t_end = time.monotonic() + 5
        while remote.foreign < 5 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert not got and remote.foreign == 5 and remote.tx_count == 0
    finally:
        stop.set()
        th.join(5)


def test_enter_realtime_reports_warnings_not_raises() -> None:
    code = (
        "from duav.fri.realtime import enter_realtime\n"
        "r = enter_realtime(cpu=[999], policy='fifo', priority=1000, lock_memory=False,"
        " dma_latency=False)\n"
        "print(len(r.warnings), r.ok)\n"
        "r2 = enter_realtime(cpu=[0], policy='other')\n"
        "print(r2.cpu)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == "2" and lines[1] == "False"
    assert "WARNING" in out.stderr
    assert out.stdout.strip().endswith("(0,)")
