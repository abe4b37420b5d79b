"""One method for every comparison: interleaved equal slices, randomised order, spread, load.

A figure is only comparable with its baseline when both saw the same machine.  On a shared VM
the background load drifts over minutes, so every benchmark that compares variants runs them

* in **rounds**; in each round every variant gets one **slice of equal length**;
* in an **order shuffled per round** (seeded, so the plan is reproducible and recorded), so no
  variant always runs first (after start-up) or last;
* after a **warm-up** that is not measured (imports, caches, the load starting);

and reports each variant's **per-round figures with their spread** (min–max and a bootstrap
95 % interval of the mean) beside the **load average and hypervisor steal** of each slice.

:func:`plan` makes the schedule, :class:`LoadProbe` measures one slice's load and steal,
:func:`spread` summarises per-round figures.  They import no transport and run no process:
each benchmark runs its own variants.
"""

from __future__ import annotations

import os
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Slot:
    """One measured slice: ``round`` (0-based), ``position`` in the round, ``variant``."""

    round: int
    position: int
    variant: str


def plan(variants: Sequence[str], rounds: int, seed: int) -> list[Slot]:
    """The interleaved schedule: ``rounds`` rounds, each a seeded permutation of ``variants``.

    Raises
    ------
    ValueError
        for fewer than 1 round, no variants, or a repeated variant name.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    if not variants or len(set(variants)) != len(variants):
        raise ValueError(f"variants must be distinct and non-empty, got {list(variants)}")
    rng = random.Random(seed)
    out = []
    for r in range(rounds):
        order = list(variants)
        rng.shuffle(order)
        out += [Slot(r, i, v) for i, v in enumerate(order)]
    return out


def _cpu_ticks() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs (``/proc/stat``; zeros where there is none)."""
    try:
        with open("/proc/stat") as f:
            parts = f.readline().split()
    except OSError:
        return 0, 0
    vals = [int(x) for x in parts[1:]]
    return (vals[7] if len(vals) > 7 else 0), sum(vals[:8])


class LoadProbe:
    """Load average and steal over one slice: ``with LoadProbe() as p: ...; p.result()``."""

    def __enter__(self) -> LoadProbe:
        self._s0, self._t0 = _cpu_ticks()
        self._la0 = os.getloadavg()[0]
        return self

    def __exit__(self, *exc: object) -> None:
        s1, t1 = _cpu_ticks()
        self._steal_pct = 100.0 * (s1 - self._s0) / max(t1 - self._t0, 1)
        self._la1 = os.getloadavg()[0]

    def result(self) -> dict[str, float]:
        """``{"loadavg_1min_start", "loadavg_1min_end", "steal_pct"}`` of the slice."""
        return {"loadavg_1min_start": self._la0, "loadavg_1min_end": self._la1,
                "steal_pct": self._steal_pct}


def spread(per_round: Sequence[float], seed: int = 0, n_boot: int = 2000) -> dict[str, Any]:
    """Summary of one variant's per-round figures.

    Returns
    -------
    ``{"rounds": [...], "mean", "min", "max", "ci95": [lo, hi]}`` -- the bootstrap 95 %
    interval of the mean (percentile method, seeded); NaN rounds are left out of the summary
    but kept in ``rounds``.
    """
    vals = np.asarray([float(v) for v in per_round], dtype=float)
    ok = vals[np.isfinite(vals)]
    out: dict[str, Any] = {"rounds": [float(v) for v in vals]}
    if ok.size == 0:
        return {**out, "mean": float("nan"), "min": float("nan"), "max": float("nan"),
                "ci95": [float("nan"), float("nan")]}
    rng = np.random.default_rng(seed)
    boots = rng.choice(ok, size=(n_boot, ok.size), replace=True).mean(axis=1)
    return {**out, "mean": float(ok.mean()), "min": float(ok.min()), "max": float(ok.max()),
            "ci95": [float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))]}


def fmt_spread(s: dict[str, Any], digits: int = 3) -> str:
    """``"mean [min–max]"`` for a table cell."""
    return f"{s['mean']:.{digits}g} [{s['min']:.{digits}g}–{s['max']:.{digits}g}]"
