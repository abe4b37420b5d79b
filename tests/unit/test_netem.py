"""The UDP impairment proxy: its seeded schedule in-process, and the real process on loopback."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from duav.sim.netem import ImpairConfig, Impairment
from tests.conftest import REPO

MS = 1_000_000


def _feed(imp: Impairment, n: int, period_ns: int = MS) -> list[list[int]]:
    return [imp.plan(i * period_ns) for i in range(n)]


def test_no_impairment_relays_everything_at_once() -> None:
    plans = _feed(Impairment(ImpairConfig(), seed=1), 1000)
    assert all(p == [i * MS] for i, p in enumerate(plans))


def test_loss_bursts_drop_runs_of_exactly_the_burst_length() -> None:
    imp = Impairment(ImpairConfig(loss_burst_len=5, loss_burst_every_s=0.5), seed=3)
    plans = _feed(imp, 20_000)  # 20 s at 1 kHz
    lost = [not p for p in plans]
    runs, k = [], 0
    for x in lost + [False]:
        if x:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    assert runs and set(runs) <= {5, 10}  # two bursts may touch, never a partial one
    assert imp.n.dropped_burst == sum(runs)
    assert 20 <= imp.n.bursts <= 60  # mean 40 bursts in 20 s (exponential gaps)


def test_same_seed_same_plan_other_seed_other_plan() -> None:
    cfg = ImpairConfig(loss_prob=0.1, dup_prob=0.1, jitter_ms=0.2, delay_ms=0.5)
    a = _feed(Impairment(cfg, seed=7), 2000)
    b = _feed(Impairment(cfg, seed=7), 2000)
    c = _feed(Impairment(cfg, seed=8), 2000)
    assert a == b and a != c


def test_delay_jitter_duplication_and_reordering() -> None:
    imp = Impairment(ImpairConfig(delay_ms=0.3, jitter_ms=0.1, dup_prob=0.2, dup_gap_ms=0.05,
                                  reorder_prob=0.1, reorder_ms=1.5), seed=2)
    plans = _feed(imp, 5000)
    for i, p in enumerate(plans):
        d = (p[0] - i * MS) / MS
        assert 0.2 - 1e-9 <= d <= 0.4 + 1.5 + 1e-9
        if len(p) == 2:
            assert p[1] - p[0] == 0.05 * MS
    assert 800 <= imp.n.duplicated <= 1200
    assert 350 <= imp.n.reordered <= 650
    # a reordered datagram is released after the next one
    firsts = [p[0] for p in plans]
    overtaken = sum(1 for i in range(len(firsts) - 1) if firsts[i] > firsts[i + 1])
    assert overtaken >= 0.8 * imp.n.reordered


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _start_proxy(to_port: int, *extra: str) -> tuple[subprocess.Popen[str], int]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    p = subprocess.Popen([sys.executable, "-m", "duav.sim.netem", "--listen",
                          f"127.0.0.1:{port}", "--to", f"127.0.0.1:{to_port}", *extra],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert p.stdout is not None
    first = p.stdout.readline()
    assert json.loads(first)["listening"] == port, first
    return p, port


def _stop(p: subprocess.Popen[str]) -> dict:
    p.terminate()
    out, _ = p.communicate(timeout=10)
    return json.loads(out.strip().splitlines()[-1])["counters"]


def _exchange(krc: socket.socket, remote: socket.socket, port: int, n: int
              ) -> tuple[list[int], list[int]]:
    """krc sends n numbered datagrams through the proxy; remote echoes each one back."""
    got_remote: list[int] = []
    got_krc: list[int] = []
    for i in range(n):
        krc.sendto(i.to_bytes(4, "little") * 229, ("127.0.0.1", port))  # 916 B, like an MSR
        time.sleep(0.0005)
        for sock, sink in ((remote, got_remote), (krc, got_krc)):
            sock.settimeout(0.0)
            while True:
                try:
                    data, addr = sock.recvfrom(2048)
                except BlockingIOError:
                    break
                sink.append(int.from_bytes(data[:4], "little"))
                if sock is remote:
                    remote.sendto(data, addr)  # answer the proxy, as the FRI remote does
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        for sock, sink in ((remote, got_remote), (krc, got_krc)):
            sock.settimeout(0.02)
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, TimeoutError):
                continue
            sink.append(int.from_bytes(data[:4], "little"))
            if sock is remote:
                remote.sendto(data, addr)
    return got_remote, got_krc


@pytest.mark.timeout(30)
def test_real_proxy_relays_both_ways_in_order() -> None:
    krc, remote = _udp(), _udp()
    p, port = _start_proxy(remote.getsockname()[1])
    try:
        got_remote, got_krc = _exchange(krc, remote, port, 300)
    finally:
        counters = _stop(p)
    assert got_remote == list(range(300))
    assert got_krc == list(range(300))
    assert counters["krc_to_remote"]["sent"] == 300 == counters["remote_to_krc"]["sent"]


@pytest.mark.timeout(30)
def test_real_proxy_drops_bursts_and_duplicates() -> None:
    krc, remote = _udp(), _udp()
    p, port = _start_proxy(remote.getsockname()[1], "--loss-burst-len", "10",
                           "--loss-burst-every-s", "0.1", "--dup-prob", "0.2", "--seed", "5")
    try:
        got_remote, _got_krc = _exchange(krc, remote, port, 600)
    finally:
        counters = _stop(p)
    up = counters["krc_to_remote"]
    assert up["received"] == 600
    assert up["bursts"] >= 1 and up["dropped_burst"] == 10 * up["bursts"]
    assert len(got_remote) == 600 - up["dropped_burst"] + up["duplicated"]
    assert len(set(got_remote)) == 600 - up["dropped_burst"]
    assert up["duplicated"] > 0 and len(got_remote) > len(set(got_remote))
