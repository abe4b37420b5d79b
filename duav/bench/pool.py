"""Pool resilience records: the matrix over every seed of several runs of the bench.

``python -m duav.bench resilience --seeds 1 --first-seed N`` writes one record per seed (a
seed of the whole matrix is ~15 min of this machine).  This pools such records into one:

    python -m duav.bench.pool docs/results/resilience-A.json docs/results/resilience-B.json \
        --out docs/results

Per cell: runs, passes, the seeds that failed; per attempt judged against truth: whether the
strategy's verdict agreed (every disagreement listed with its prediction and truth), over
every attempt and over the grabs proper (the grabber closed; an abort is not a grab); per
loss of the track: re-acquired within ``--reacq-s`` (3 s) or never.  The inputs are listed
with their time, seeds, load and the code they ran (``code.commit``, where recorded), so a
pool over code versions says so.  A (cell, seed) pair present in two inputs is an error:
pooling must not pick the better of two runs.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import format_table
from duav.bench.resilience import TRUTH_MAX_DT_NS

GRAB_TOL_MM, GRAB_TOL_DEG = 10.0, 5.0
_PRED = re.compile(r"predicted ([\d.]+) mm \+ ([\d.]+) x ([\d.]+) mm")


class PoolError(ValueError):
    """An input that is not a resilience record, or a (cell, seed) run twice."""


def load_records(paths: list[Path]) -> list[dict[str, Any]]:
    """The records, validated: each a resilience record with runs; no (cell, seed) twice."""
    recs, seen = [], {}
    for p in paths:
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PoolError(f"{p}: not readable as JSON: {exc}") from None
        if d.get("benchmark") != "resilience" or not isinstance(d.get("runs"), list):
            raise PoolError(f"{p}: field 'benchmark' = {d.get('benchmark')!r}: allowed "
                            "'resilience' (with a list of runs)")
        for r in d["runs"]:
            key = (r.get("cell"), r.get("seed"))
            if key in seen:
                raise PoolError(f"{p}: cell {key[0]!r} seed {key[1]} is also in {seen[key]}: "
                                "each run may be pooled once")
            seen[key] = p
        recs.append({"path": p, **d})
    return recs


def _judged(g: dict[str, Any]) -> bool | None:
    """Truth's verdict on a grab (None: no truth within TRUTH_MAX_DT_NS of it, not judged --
    the rule of the bench since 2026-12-16; older records judged on any sample).  A grab
    made while the arm's simulator was down is judged by the simulated grabber
    (``truth_source`` "grabber": did it hold the drone)."""
    if g.get("truth_source") == "grabber":
        return None if g.get("truth_success") is None else bool(g["truth_success"])
    if g.get("truth_pos_mm") is None or (g.get("truth_dt_ms") or 0.0) * 1e6 > TRUTH_MAX_DT_NS:
        return None
    return bool(g["truth_pos_mm"] <= GRAB_TOL_MM and g["truth_ang_deg"] <= GRAB_TOL_DEG)


def pool(recs: list[dict[str, Any]], reacq_s: float = 3.0) -> dict[str, Any]:
    """The pooled matrix of ``recs`` (see the module docstring)."""
    runs = [r for d in recs for r in d["runs"]]
    cells = list(dict.fromkeys(r["cell"] for r in runs))
    rows, disagreements = [], []
    for cell in cells:
        rs = [r for r in runs if r["cell"] == cell]
        losses = [x for r in rs for x in r.get("reacquire_s", [])]
        fast = sum(1 for x in losses if x is not None and x <= reacq_s)
        passed = sum(bool(r.get("pass")) for r in rs)
        rows.append({
            "cell": cell, "runs": len(rs), "pass": passed,
            "pass_%": round(100.0 * passed / len(rs), 1),
            "seeds": len({r["seed"] for r in rs}),
            "failed_seeds": sorted(r["seed"] for r in rs if not r.get("pass")),
            "losses": len(losses), f"reacq_le_{reacq_s:g}s": fast,
            "reacq_never": sum(1 for x in losses if x is None),
            "reacq_s_max": max((x for x in losses if x is not None), default=float("nan")),
        })
    grabs = judged = agree = closed = closed_agree = 0
    for r in runs:
        for g in r.get("grabs", []):  # every attempt's verdict: a grab, or an abort
            grabs += 1
            truth = _judged(g)
            if truth is None:
                continue
            judged += 1
            abort = (g.get("reason") or "").startswith("aborted")
            if not abort:  # the grabber closed
                closed += 1
                closed_agree += int(bool(g.get("strategy_success")) == truth)
            if bool(g.get("strategy_success")) == truth:
                agree += 1
                continue
            m = _PRED.search(g.get("reason") or "")
            disagreements.append({
                "cell": r["cell"], "seed": r["seed"],
                "strategy": "success" if g.get("strategy_success") else "fail",
                "aborted": abort,
                "truth_pos_mm": g.get("truth_pos_mm"), "truth_ang_deg": g.get("truth_ang_deg"),
                "truth_source": g.get("truth_source", "poses"),
                "truth_dt_ms": g.get("truth_dt_ms"),
                "predicted_mm": float(m.group(1)) if m else None,
                "k": float(m.group(2)) if m else None,
                "sigma_mm": float(m.group(3)) if m else None,
                "load_before": (r.get("load_before") or [None])[0]})
    losses = [x for r in runs for x in r.get("reacquire_s", [])]
    fast = sum(1 for x in losses if x is not None and x <= reacq_s)
    seeds_per_cell = [row["seeds"] for row in rows]
    loads = [float(r["load_before"][0]) for r in runs if r.get("load_before")]
    total = {
        "runs": len(runs), "pass": sum(bool(r.get("pass")) for r in runs),
        "cells": len(cells), "seeds_per_cell_min": min(seeds_per_cell, default=0),
        "cells_all_passed": sum(1 for row in rows if row["pass"] == row["runs"]),
        "cells_ge_95_%": sum(1 for row in rows if row["pass_%"] >= 95.0),
        "grabs": grabs, "grabs_judged": judged, "agree": agree,
        "agree_%": round(100.0 * agree / judged, 2) if judged else float("nan"),
        # the grabs proper (the grabber closed; aborts left out): the "of grabs"
        "closed_grabs_judged": closed, "closed_agree": closed_agree,
        "closed_agree_%": round(100.0 * closed_agree / closed, 2) if closed else float("nan"),
        "losses": len(losses), "reacq_fast": fast, "reacq_s_limit": reacq_s,
        "reacq_fast_%": round(100.0 * fast / len(losses), 1) if losses else float("nan"),
        "reacq_never": sum(1 for x in losses if x is None),
        "load_before_range": [round(min(loads), 1), round(max(loads), 1)] if loads else None,
        "load_before_p50": round(float(np.median(loads)), 1) if loads else None,
    }
    inputs = [{"record": d["path"].name, "utc": d.get("utc"), "seeds": d.get("seeds"),
               "cells": len(d.get("cells") or []), "code": d.get("code"),
               "loadavg": (d.get("machine") or {}).get("loadavg"), "wall_s": d.get("wall_s")}
              for d in recs]
    return {"rows": rows, "total": total, "disagreements": disagreements, "inputs": inputs}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m duav.bench.pool", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("records", nargs="+", type=Path, help="resilience records (JSON)")
    p.add_argument("--reacq-s", type=float, default=3.0,
                   help="a loss re-acquired within this long counts as fast (default 3)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for the pooled record resilience-pooled-<utc>.json")
    args = p.parse_args(argv)
    try:
        result = pool(load_records(args.records), args.reacq_s)
    except PoolError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(result["rows"]))
    print(json.dumps(result["total"], indent=1))
    for d in result["disagreements"]:
        print(f"disagreement: {d}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        path = args.out / f"resilience-pooled-{stamp}.json"
        path.write_text(json.dumps({"benchmark": "resilience-pooled", "utc": stamp,
                                    "argv": sys.argv, **result}, indent=1, default=float))
        print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
