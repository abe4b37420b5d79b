"""A UDP impairment proxy: a real process relaying real datagrams, with losses and delays.

Put it on the FRI link (``krc_sim --remote_port--> proxy --> fri``) to test what the
remote and the KRC do when the cable is not perfect::

    python -m duav.sim.netem --listen 127.0.0.1:49940 --to 127.0.0.1:49938 \\
        --loss-burst-len 5 --loss-burst-every-s 2 --delay-ms 0.2 --jitter-ms 0.1 \\
        --dup-prob 0.05 --reorder-prob 0.05 --seed 1

The KRC side sends to ``--listen``; the proxy forwards each datagram from its own
socket to ``--to`` and relays the answers back to the last KRC address it heard from.
Each direction has its own seeded :class:`Impairment` (the schedule is pure and
tested in-process): loss bursts (``burst_len`` consecutive datagrams, bursts starting
with exponential inter-arrival of mean ``burst_every_s``), independent loss, a delay
with uniform jitter, duplication (a second copy ``dup_gap_ms`` later) and reordering
(a datagram held ``reorder_ms`` longer, so later ones overtake it).  On SIGTERM/SIGINT it
prints its counters as one JSON line and exits 0.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import json
import os
import select
import signal
import socket
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class ImpairConfig(BaseModel):
    """Impairments of one direction of the link."""

    model_config = ConfigDict(extra="forbid")
    loss_prob: float = Field(0.0, ge=0.0, le=1.0, description="independent loss")
    loss_burst_len: int = Field(0, ge=0, le=10_000, description="datagrams lost per burst")
    loss_burst_every_s: float = Field(1.0, gt=0.0, le=3600.0,
                                      description="mean time between burst starts")
    delay_ms: float = Field(0.0, ge=0.0, le=10_000.0)
    jitter_ms: float = Field(0.0, ge=0.0, le=10_000.0, description="uniform +- on the delay")
    dup_prob: float = Field(0.0, ge=0.0, le=1.0)
    dup_gap_ms: float = Field(0.05, ge=0.0, le=1000.0)
    reorder_prob: float = Field(0.0, ge=0.0, le=1.0)
    reorder_ms: float = Field(1.5, ge=0.0, le=10_000.0,
                              description="extra hold of a reordered datagram")


@dataclass
class ImpairCounters:
    received: int = 0
    dropped_burst: int = 0
    dropped_random: int = 0
    duplicated: int = 0
    reordered: int = 0
    sent: int = 0
    bursts: int = 0


class Impairment:
    """The schedule of one direction: ``plan(now_ns)`` -> release times (empty: dropped).

    Pure (no sockets, no clock): the same seed and arrival times give the same plan.
    """

    def __init__(self, cfg: ImpairConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.n = ImpairCounters()
        self._burst_left = 0
        self._next_burst_ns: int | None = None

    def _draw_next_burst(self, now_ns: int) -> None:
        gap = self.rng.exponential(self.cfg.loss_burst_every_s)
        self._next_burst_ns = now_ns + int(gap * 1e9)

    def plan(self, now_ns: int) -> list[int]:
        """Release times [ns] for a datagram received at ``now_ns``; [] if it is lost."""
        c, n = self.cfg, self.n
        n.received += 1
        if c.loss_burst_len:
            if self._next_burst_ns is None:
                self._draw_next_burst(now_ns)
            assert self._next_burst_ns is not None
            if self._burst_left == 0 and now_ns >= self._next_burst_ns:
                self._burst_left = c.loss_burst_len
                n.bursts += 1
                self._draw_next_burst(now_ns)
            if self._burst_left:
                self._burst_left -= 1
                n.dropped_burst += 1
                return []
        if c.loss_prob and self.rng.random() < c.loss_prob:
            n.dropped_random += 1
            return []
        delay = c.delay_ms
        if c.jitter_ms:
            delay += self.rng.uniform(-c.jitter_ms, c.jitter_ms)
        if c.reorder_prob and self.rng.random() < c.reorder_prob:
            delay += c.reorder_ms
            n.reordered += 1
        t = now_ns + int(max(delay, 0.0) * 1e6)
        out = [t]
        if c.dup_prob and self.rng.random() < c.dup_prob:
            out.append(t + int(c.dup_gap_ms * 1e6))
            n.duplicated += 1
        n.sent += len(out)
        return out


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if host not in ("127.0.0.1", "localhost"):
        raise argparse.ArgumentTypeError(f"{text!r}: only loopback (127.0.0.1) is allowed")
    try:
        return "127.0.0.1", int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 127.0.0.1:PORT") from None


class Proxy:
    """Relays datagrams between a client (the KRC) and a server (the FRI remote)."""

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], up: Impairment,
                 down: Impairment) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the KRC
        self.a.bind(listen)
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the remote
        self.b.bind(("127.0.0.1", 0))
        for s in (self.a, self.b):
            s.setblocking(False)
        self.to = to
        self.up, self.down = up, down  # up: KRC -> remote, down: remote -> KRC
        self.client: tuple[str, int] | None = None
        self._heap: list[tuple[int, int, int, bytes]] = []
        self._tie = itertools.count()
        self.stop = False

    @property
    def port(self) -> int:
        return int(self.a.getsockname()[1])

    def _take(self, sock: socket.socket, up: bool) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP from a closed peer port: keep relaying
                continue
            now = time.monotonic_ns()
            if up:
                self.client = addr
            imp = self.up if up else self.down
            for t in imp.plan(now):
                heapq.heappush(self._heap, (t, next(self._tie), 1 if up else 0, data))

    def _release(self, now: int) -> None:
        while self._heap and self._heap[0][0] <= now:
            _, _, up, data = heapq.heappop(self._heap)
            try:
                if up:
                    self.b.sendto(data, self.to)
                elif self.client is not None:
                    self.a.sendto(data, self.client)
            except OSError:
                pass  # the peer is not there (restarting): the datagram is lost, like on a wire

    def run(self) -> None:
        while not self.stop:
            now = time.monotonic_ns()
            self._release(now)
            timeout = 0.05
            if self._heap:
                timeout = max(0.0, (self._heap[0][0] - now) * 1e-9)
            try:
                ready, _, _ = select.select([self.a, self.b], [], [], timeout)
            except InterruptedError:
                continue
            for s in ready:
                self._take(s, s is self.a)

    def counters(self) -> dict[str, dict[str, int]]:
        return {"krc_to_remote": asdict(self.up.n), "remote_to_krc": asdict(self.down.n)}

    def close(self) -> None:
        self.a.close()
        self.b.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m duav.sim.netem", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=_addr, required=True, help="127.0.0.1:PORT the KRC sends to")
    p.add_argument("--to", type=_addr, required=True, help="127.0.0.1:PORT of the FRI remote")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cpu", type=int, default=None, help="pin to this core")
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (0: normal)")
    for name in ImpairConfig.model_fields:
        p.add_argument("--" + name.replace("_", "-"), type=float, default=None)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    vals = {k: getattr(args, k) for k in ImpairConfig.model_fields
            if getattr(args, k) is not None}
    if "loss_burst_len" in vals:
        vals["loss_burst_len"] = int(vals["loss_burst_len"])
    cfg = ImpairConfig(**vals)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    if args.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
        except PermissionError:
            print("netem: warning: SCHED_FIFO refused; normal scheduler", file=sys.stderr)
    proxy = Proxy(args.listen, args.to, Impairment(cfg, args.seed),
                  Impairment(cfg, args.seed + 1_000_003))

    def on_signal(*_: object) -> None:
        proxy.stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(json.dumps({"listening": proxy.port, "to": list(args.to), "config": cfg.model_dump()}),
          flush=True)
    try:
        proxy.run()
    finally:
        print(json.dumps({"counters": proxy.counters()}), flush=True)
        proxy.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
