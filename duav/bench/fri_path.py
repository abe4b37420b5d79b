"""In-process cost of the FRI remote's critical path: full path vs compute-ahead.

Times, per cycle, "MSR datagram in the receive buffer" -> "CMD bytes ready to send"
(``perf_counter_ns``), in steady command mode with a moving setpoint in shared memory:

* ``full``: ``read_setpoint`` + :meth:`FriRemote.on_datagram` (the path before compute-ahead);
* ``ahead``: :meth:`FriRemote.try_fast`, else the full path (``commit_fast``, the arm-state
  decode and the next ``prepare`` follow the send and are not timed).

The two variants run on two remote/KRC-simulator pairs, interleaved in slices whose order is
shuffled per round; the first cycles of each slice are a warm-up and not counted.  No sockets,
no realtime scheduling: a helper's measurement, not a record.

    python -m duav.bench.fri_path --rounds 3 --cycles 20000 [--pollute]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import time

from duav.fri.remote import FriConfig, FriRemote, RemoteState
from duav.fri.shm import FriShm, Setpoint
from duav.sim.krc import KrcConfig, KrcSim

T_NS = 1_000_000
KRC = ("127.0.0.1", 50000)
REMOTE = ("127.0.0.1", 49938)


class _Pair:
    """A KRC simulator and a remote in command mode, its setpoint in a shared-memory block."""

    def __init__(self, ahead: bool, name: str, setpoint_every: int) -> None:
        self.ahead = ahead
        self.k = KrcSim(KrcConfig())
        self.r = FriRemote(FriConfig(compute_ahead=ahead))
        self.shm = FriShm.create(name)
        self.sp = Setpoint()
        self.buf = bytearray(2048)
        self.now = 0
        self.i = 0
        self.seq = 0
        self.every = setpoint_every
        self.base = [float(x) for x in self.k.T[:3].ravel()]
        self.hits = 0
        for _ in range(2000):
            self.cycle(None)
            if self.r.state == RemoteState.CMD and self.i > 300:
                break
        if self.r.state != RemoteState.CMD:
            raise RuntimeError("the remote did not reach command mode")

    def close(self) -> None:
        self.shm.close()

    def _write(self) -> None:
        self.seq += 1
        p = list(self.base)
        p[11] += 0.05 * math.sin(self.i * 2e-3)
        p[3] += 0.03 * math.cos(self.i * 1.3e-3)
        self.shm.write_setpoint(p, time.time_ns(), self.seq, mode=20, request=20)

    def cycle(self, out: list[int] | None) -> None:
        if self.i % self.every == 0:
            self._write()
        d = self.k.on_cycle(self.now)
        assert d is not None
        n = len(d)
        self.buf[:n] = d
        buf, r, sp, shm = self.buf, self.r, self.sp, self.shm
        rx = self.now + 5_000
        perf = time.perf_counter_ns
        wall = time.time_ns()
        if self.ahead:
            t0 = perf()
            k = r.try_fast(buf, n, KRC, wall)
            if not k:
                shm.read_setpoint(sp)
                k = r.on_datagram(buf, n, KRC, rx, wall, sp)
                hit = False
            else:
                hit = True
            t1 = perf()
        else:
            t0 = perf()
            shm.read_setpoint(sp)
            k = r.on_datagram(buf, n, KRC, rx, wall, sp)
            t1 = perf()
            hit = False
        if out is not None:
            out.append(t1 - t0)
            self.hits += hit
        if k:
            self.k.on_cmd(bytes(r.tx), REMOTE, self.now + 60_000)
            r.on_sent(rx, rx + 60_000)
        if hit:
            r.commit_fast(buf)
        if self.ahead:
            shm.read_setpoint(sp)
            r.prepare(sp, wall)
        self.k.step_dynamics(T_NS * 1e-9)
        self.now += T_NS
        self.i += 1


class _Polluter:
    """Between cycles: stream 4 MB through the caches and run unrelated Python code."""

    def __init__(self) -> None:
        self.src = bytearray(os.urandom(4 << 20))
        self.dst = bytearray(4 << 20)
        self.rng = random.Random(0)
        self.items = [self.rng.random() for _ in range(3000)]

    def __call__(self) -> None:
        self.dst[:] = self.src
        sorted(self.items)
        json.dumps({str(i): i * 0.5 for i in range(200)})


def _pct(xs: list[int], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))] / 1e3


def main(argv: list[str] | None = None) -> int:
    """Interleaved full vs compute-ahead critical-path timing; prints JSON per round."""
    p = argparse.ArgumentParser(prog="python -m duav.bench.fri_path", description=__doc__)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--cycles", type=int, default=20000, help="timed cycles per variant/round")
    p.add_argument("--slice", type=int, default=2000, help="cycles per interleaved slice")
    p.add_argument("--warmup", type=int, default=200, help="untimed cycles per slice")
    p.add_argument("--setpoint-every", type=int, default=10, help="cycles per setpoint write")
    p.add_argument("--pollute", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    rng = random.Random(a.seed)
    tag = f"{os.getpid()}"
    pairs = {"full": _Pair(False, f"duav_bfp_f{tag}", a.setpoint_every),
             "ahead": _Pair(True, f"duav_bfp_a{tag}", a.setpoint_every)}
    pollute = _Polluter() if a.pollute else None
    try:
        for rnd in range(a.rounds):
            got: dict[str, list[int]] = {"full": [], "ahead": []}
            hits0 = pairs["ahead"].hits
            while min(len(v) for v in got.values()) < a.cycles:
                order = list(pairs)
                rng.shuffle(order)
                for name in order:
                    pair = pairs[name]
                    for j in range(a.warmup + a.slice):
                        if pollute is not None:
                            pollute()
                        pair.cycle(got[name] if j >= a.warmup else None)
            res = {"round": rnd, "loadavg": os.getloadavg()[0], "pollute": a.pollute,
                   "setpoint_every": a.setpoint_every}
            for name, xs in got.items():
                xs = xs[:a.cycles]
                res[name] = {"n": len(xs), "p50_us": round(_pct(xs, 50), 2),
                             "p99_us": round(_pct(xs, 99), 2),
                             "p999_us": round(_pct(xs, 99.9), 2),
                             "max_us": round(max(xs) / 1e3, 1)}
            res["ahead"]["hit_rate"] = round((pairs["ahead"].hits - hits0)
                                             / max(1, len(got["ahead"])), 4)
            print(json.dumps(res), flush=True)
    finally:
        for pair in pairs.values():
            pair.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
