"""Trends over a soak's windows: is anything growing?  Read from a soak record.

    python -m duav.bench.trend docs/results/soak-A.json --out docs/results

"Flat" is a statistical claim about a handful of windows (six in a 30-minute soak), whose
figures also move with the machine: the FRI floor measured in the same windows varied 2x in
the soak of 2026-12-16.  So each series gets

* the **Mann-Kendall** statistic ``S`` (the number of later-larger minus later-smaller pairs)
  and its **exact one-sided p-value** for an upward trend under "no trend" (every order of the
  values equally likely: from the inversion counts of permutations without ties, every order
  enumerated with ties for ``n <= 8``, the normal approximation with ties above that);
* the **Theil-Sen** slope (the median of the pairwise slopes), per minute.

A series is ``growing`` when its upward trend is significant (``p_up < alpha``, 0.05) *and* its
Theil-Sen slope exceeds the series' own materiality threshold (memory: 0.05 MB/min, 3 MB an
hour; FRI: the ratio of our misses to the floor's rising by 0.01 per minute).  The FRI loop is
judged on that ratio -- our misses divided by the floor's in the same window -- because the
floor carries the machine's own variation; the raw misses per minute are reported beside it.
Memory is judged on each node's mean own (anonymous) memory per window after the first
(warm-up): what a leak grows.  Its resident memory also counts the pages of shared memory it
has read -- a frame subscriber maps the publisher's fixed Zenoh pool and its resident memory
climbs until it has read all of it (:mod:`duav.runtime.procmem`) -- so that series is reported
beside it, with the most shared memory resident, and not judged.  Records older than that
split carry resident memory only and are judged on it (``basis``).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import format_table, write_result

ALPHA = 0.05
MEM_MB_PER_MIN = 0.05  # a node growing slower than this (3 MB an hour) is not material
FRI_RATIO_PER_MIN = 0.01
_EXACT_MAX_N = 8


class TrendError(ValueError):
    """An input that is not a soak record with windows."""


@dataclass(frozen=True)
class Trend:
    """One series' trend.

    Attributes
    ----------
    n : number of values
    s : Mann-Kendall statistic (sum over pairs i < j of sign(x_j - x_i))
    p_up : one-sided p-value of an upward trend under "no trend"
    slope_per_min : Theil-Sen slope, the series' unit per minute
    growing : p_up < alpha and slope_per_min > the materiality threshold
    """

    n: int
    s: int
    p_up: float
    slope_per_min: float
    growing: bool


def mk_s(x: np.ndarray) -> int:
    """Mann-Kendall ``S`` of the sequence ``x`` (n,): later-larger minus later-smaller pairs."""
    x = np.asarray(x, float)
    d = np.sign(x[None, :] - x[:, None])  # d[i, j] = sign(x_j - x_i)
    return int(np.triu(d, 1).sum())


@functools.lru_cache(maxsize=32)
def _inversion_counts(n: int) -> tuple[int, ...]:
    """Number of permutations of n distinct values with k inversions, k = 0 .. n(n-1)/2."""
    counts = [1]
    for m in range(2, n + 1):  # inserting the m-th value adds 0 .. m-1 inversions
        new = [0] * (len(counts) + m - 1)
        for k, c in enumerate(counts):
            for add in range(m):
                new[k + add] += c
        counts = new
    return tuple(counts)


def mk_p_up(x: np.ndarray) -> float:
    """P(S >= S_observed) when every order of ``x``'s values is equally likely.

    Exact without ties (S = n(n-1)/2 - 2 * inversions; the inversion counts of permutations
    are known) and, with ties, for n <= 8 (every permutation); otherwise the normal
    approximation with the tie and continuity corrections.
    """
    x = np.asarray(x, float)
    n = len(x)
    if n < 3:
        return 1.0
    s = mk_s(x)
    if len(np.unique(x)) == n:
        counts = _inversion_counts(n)
        n_pairs = n * (n - 1) // 2
        # S >= s  <=>  inversions <= (n_pairs - s) / 2
        k_max = (n_pairs - s) // 2
        return sum(counts[: k_max + 1]) / math.factorial(n)
    if n <= _EXACT_MAX_N:
        count = total = 0
        for perm in itertools.permutations(x):
            total += 1
            count += mk_s(np.array(perm)) >= s
        return count / total
    _, ties = np.unique(x, return_counts=True)
    var = (n * (n - 1) * (2 * n + 5) - sum(t * (t - 1) * (2 * t + 5) for t in ties)) / 18.0
    if var <= 0:
        return 1.0
    z = (s - 1) / math.sqrt(var)  # P(S >= s), S moving in steps of 2: half a step
    return 0.5 * math.erfc(z / math.sqrt(2))


def theil_sen(t: np.ndarray, x: np.ndarray) -> float:
    """Median of the pairwise slopes (x_j - x_i) / (t_j - t_i), i < j, over distinct t."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    i, j = np.triu_indices(len(t), 1)
    dt = t[j] - t[i]
    keep = dt != 0
    return float(np.median((x[j] - x[i])[keep] / dt[keep])) if keep.any() else float("nan")


def trend(t_min: np.ndarray, x: np.ndarray, material_per_min: float,
          alpha: float = ALPHA) -> Trend:
    """The trend of ``x`` (n,) sampled at minutes ``t_min`` (n,); NaNs left out."""
    t_min, x = np.asarray(t_min, float), np.asarray(x, float)
    ok = np.isfinite(t_min) & np.isfinite(x)
    t_min, x = t_min[ok], x[ok]
    if len(x) < 3:
        return Trend(len(x), 0, 1.0, float("nan"), False)
    p = mk_p_up(x)
    slope = theil_sen(t_min, x)
    return Trend(len(x), mk_s(x), p, slope, bool(p < alpha and slope > material_per_min))


def soak_trends(record: dict[str, Any], alpha: float = ALPHA) -> dict[str, Any]:
    """Trends of a soak record's windows: FRI misses (and their ratio to the floor) and each
    node's mean resident memory after the first window.

    Parameters
    ----------
    record : a ``soak`` record (its ``windows``, each with ``fri_miss_per_min``,
        ``floor_miss_per_min`` and ``_memory`` per node), or the result of ``soak.run``
    """
    wins = record.get("windows")
    if not isinstance(wins, list) or not wins:
        raise TrendError(f"field 'windows' = {type(wins).__name__}: allowed a non-empty list "
                         "of soak windows")
    w_min = float(record.get("window_s", 300.0)) / 60.0
    mid = (np.arange(len(wins)) + 0.5) * w_min  # each window's middle, minutes
    ours = np.array([float(w.get("fri_miss_per_min", np.nan)) for w in wins])
    floor = np.array([float(w.get("floor_miss_per_min", np.nan)) for w in wins])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(floor > 0, ours / floor, np.nan)
    out: dict[str, Any] = {
        "alpha": alpha,
        "fri": {"ratio_to_floor": asdict(trend(mid, ratio, FRI_RATIO_PER_MIN, alpha)),
                "ratio_per_window": [round(float(r), 3) for r in ratio],
                "miss_per_min": asdict(trend(mid, ours, math.inf, alpha)),
                "floor_miss_per_min": asdict(trend(mid, floor, math.inf, alpha)),
                # None: no window with both figures
                "every_window_at_or_below_floor": (
                    bool(np.all(ours[np.isfinite(ratio)] <= floor[np.isfinite(ratio)]))
                    if np.isfinite(ratio).any() else None)},
        "memory": {},
    }
    nodes = sorted({n for w in wins[1:] for n in (w.get("_memory") or {})})
    for node in nodes:
        def series(field: str, node: str = node) -> np.ndarray:
            return np.array([float((w.get("_memory") or {}).get(node, {}).get(field, np.nan))
                             for w in wins[1:]])

        rss, anon = series("mean_mb"), series("anon_mean_mb")
        # judged on the node's own memory where the record has it (shared-memory pages a
        # subscriber reads count in its resident memory, up to the publisher's fixed pool)
        basis, means = ("anon", anon) if np.isfinite(anon).all() else ("resident", rss)
        tr = trend(mid[1:], means, MEM_MB_PER_MIN, alpha)
        out["memory"][node] = {**asdict(tr), "basis": basis,
                               "mean_mb_per_window": [round(float(m), 2) for m in means]}
        if basis == "anon":
            out["memory"][node]["resident"] = {
                **asdict(trend(mid[1:], rss, MEM_MB_PER_MIN, alpha)),
                "mean_mb_per_window": [round(float(m), 2) for m in rss],
                "shmem_max_mb": float(np.nanmax(series("shmem_max_mb")))}
    out["growing"] = sorted(n for n, v in out["memory"].items() if v["growing"])
    out["fri_growing"] = out["fri"]["ratio_to_floor"]["growing"]
    return out


def rows(trends: dict[str, Any]) -> list[dict[str, Any]]:
    """One table row per series."""
    def row(name: str, t: dict[str, Any], unit: str) -> dict[str, Any]:
        return {"series": name, "n": t["n"], "S": t["s"], "p_up": round(t["p_up"], 3),
                "slope_per_min": round(t["slope_per_min"], 4), "unit": unit,
                "growing": t["growing"]}

    out = [row("FRI misses / floor", trends["fri"]["ratio_to_floor"], "ratio"),
           row("FRI misses per min", trends["fri"]["miss_per_min"], "misses/min")]
    for n, t in trends["memory"].items():
        own = t.get("basis") == "anon"
        out.append(row(f"memory {n}" + (" (own)" if own else ""), t, "MB"))
        if own:
            out.append({**row(f"memory {n} (resident)", t["resident"], "MB"),
                        "growing": None})  # not judged: see the module's docstring
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m duav.bench.trend",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("record", type=Path, help="a soak record (JSON)")
    p.add_argument("--alpha", type=float, default=ALPHA)
    p.add_argument("--out", type=Path, default=None,
                   help="folder for the derived record soak-trend-<utc>.json")
    args = p.parse_args(argv)
    try:
        rec = json.loads(args.record.read_text())
        if rec.get("benchmark") != "soak":
            raise TrendError(f"field 'benchmark' = {rec.get('benchmark')!r}: allowed 'soak'")
        result = soak_trends(rec, args.alpha)
    except (OSError, json.JSONDecodeError, TrendError) as exc:
        print(f"error: {args.record}: {exc}", file=sys.stderr)
        return 2
    table = rows(result)
    print(format_table(table))
    print(f"growing: {result['growing'] or 'none'}; FRI ratio growing: {result['fri_growing']}")
    if args.out is not None:
        path = write_result("soak-trend", {
            "source": {"path": str(args.record), "utc": rec.get("utc"), "code": rec.get("code")},
            "rows": table, **result}, args.out)
        print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
