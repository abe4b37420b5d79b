"""KRC simulator cost: us per 1 kHz cycle (on_cycle + on_cmd + step_dynamics), vs the seed.

The optimised ``duav.sim.krc.KrcSim`` and the seed implementation
(``duav.sim.krc_reference.ReferenceKrcSim``) run the same scenario in the same
process, interleaved in blocks so machine load hits both alike: a ``FriRemote`` (as in
``duav.sim.mission``) answers every MSR, in Cartesian impedance command mode tracking a 3 cm
sine setpoint through the shared-memory setpoint, and in monitor mode (no command).  Only the
simulator's own calls are timed (``time.perf_counter_ns``), not the remote's.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.fri.remote import FriConfig, FriRemote, RemoteState
from duav.fri.shm import Setpoint
from duav.sim.krc import KrcConfig, KrcSim
from duav.sim.krc_reference import ReferenceKrcSim

KRC_ADDR = ("127.0.0.1", 49939)
REMOTE_ADDR = ("127.0.0.1", 49938)
T_NS = 1_000_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=20_000,
                        help="timed cycles per implementation and mode (default 20000 = 20 s)")
    parser.add_argument("--block", type=int, default=500,
                        help="cycles per interleaved block (default 500)")


class Rig:
    """One simulator + a FriRemote on a simulated clock (mono = wall = ``t``)."""

    def __init__(self, cls: type, command: bool) -> None:
        self.k = cls(KrcConfig(sample_time_s=0.001))
        self.r = FriRemote(FriConfig(krc_host=KRC_ADDR[0]))
        self.sp = Setpoint()
        self.rx = bytearray(2048)
        self.T0 = self.k.T.copy()
        self.command = command
        self.t = 0
        self.i = 0
        self.parts: dict[str, list[int]] = {"on_cycle": [], "on_cmd": [], "step_dynamics": []}
        self.total: list[int] = []
        self.run(1500, record=False)  # quality up, into command mode
        if command and self.r.state != RemoteState.CMD:
            raise RuntimeError(f"no command mode: {self.r.state!r} {self.k.stats()}")

    def run(self, n: int, record: bool = True) -> None:
        k, r, sp, rx = self.k, self.r, self.sp, self.rx
        pc = time.perf_counter_ns
        parts, total = self.parts, self.total
        for _ in range(n):
            t, i = self.t, self.i
            if self.command and i % 10 == 0:  # strategy setpoint at 100 Hz
                p = self.T0[:3].copy()
                p[2, 3] += 0.03 * math.sin(2 * math.pi * 0.5 * i * 1e-3)
                sp.valid = True
                sp.stamp_ns = t
                sp.seq += 1
                sp.request = 20
                sp.mode = 20
                sp.g_T_h[:] = p.ravel().tolist()
            a = pc()
            data = k.on_cycle(t, t + T_NS)
            b = pc()
            tx = None
            if data is not None:
                nb = len(data)
                rx[:nb] = data
                if r.on_datagram(rx, nb, KRC_ADDR, t, t, sp):
                    tx = bytes(r.tx)
                    r.on_sent(t, t + 50_000)
            c = pc()
            if tx is not None:
                k.on_cmd(tx, REMOTE_ADDR, t + 50_000)
            d = pc()
            k.step_dynamics(1e-3)
            e = pc()
            if record:
                parts["on_cycle"].append(b - a)
                parts["on_cmd"].append(d - c)
                parts["step_dynamics"].append(e - d)
                total.append((b - a) + (e - c))
            self.t += T_NS
            self.i += 1


def run(args: argparse.Namespace) -> dict[str, Any]:
    cycles = 1000 if args.smoke else args.cycles
    block = min(args.block, cycles)
    impls: list[tuple[str, type]] = [("optimised", KrcSim), ("reference (seed)", ReferenceKrcSim)]
    rows: list[dict[str, Any]] = []
    detail: dict[str, Any] = {}
    for mode, command in (("cart impedance, command", True), ("monitor", False)):
        rigs = {name: Rig(cls, command) for name, cls in impls}
        done = 0
        while done < cycles:  # interleave: both see the same machine load
            n = min(block, cycles - done)
            for rig in rigs.values():
                rig.run(n)
            done += n
        res = {}
        for name, rig in rigs.items():
            tot = percentiles(np.array(rig.total) / 1e3)
            res[name] = tot
            row = {"mode": mode, "impl": name, "p50_us": tot["p50"], "p99_us": tot["p99"],
                   "mean_us": float(np.mean(rig.total)) / 1e3}
            for part, v in rig.parts.items():
                row[f"{part}_p50_us"] = float(np.median(v)) / 1e3
            row["trips"] = rig.k.trips
            rows.append(row)
            detail[f"{mode} / {name}"] = {"total_us": tot, "stats": vars(rig.k.stats())}
        opt, ref = res["optimised"], res["reference (seed)"]
        for row in rows[-2:]:
            row["speedup_p50"] = ref["p50"] / opt["p50"]
    return {"rows": rows, "cycles": cycles, "block": block, "detail": detail,
            "reference": "duav.sim.krc_reference.ReferenceKrcSim",
            "goal": ">= 3x faster than the seed, <= 100 us median per cycle"}
