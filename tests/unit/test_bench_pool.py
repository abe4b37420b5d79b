"""Pooling resilience records: every run once, every disagreement listed, the 50 ms rule."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from duav.bench.common import code_version
from duav.bench.pool import PoolError, load_records, main, pool


def _grab(ok: bool, truth_mm: float | None, dt_ms: float = 3.0) -> dict:
    g = {"strategy_success": ok, "reason": ("grabbed" if ok else "aborted before the grab")
         + ": predicted 2.0 mm + 2.5 x 1.5 mm, 0.0 deg + 2.5 x 0.2 deg"}
    if truth_mm is not None:
        g.update(truth_pos_mm=truth_mm, truth_ang_deg=0.1, truth_dt_ms=dt_ms)
    return g


def _record(path: Path, seed: int, runs: list[dict]) -> Path:
    for r in runs:
        r.setdefault("seed", seed)
        r.setdefault("load_before", [1.0, 1.0, 1.0])
    path.write_text(json.dumps({"benchmark": "resilience", "utc": f"u{seed}", "seeds": [seed],
                                "cells": sorted({r["cell"] for r in runs}),
                                "code": {"commit": "abc", "dirty": False}, "runs": runs}))
    return path


def test_pool_counts_cells_grabs_and_reacquisitions(tmp_path: Path) -> None:
    a = _record(tmp_path / "a.json", 1, [
        {"cell": "x", "pass": True, "grabs": [_grab(True, 4.0)], "reacquire_s": [1.0, 4.0]},
        {"cell": "y", "pass": False, "grabs": [_grab(True, 12.0)], "reacquire_s": [None]}])
    b = _record(tmp_path / "b.json", 2, [
        {"cell": "x", "pass": True, "grabs": [_grab(False, 3.0), _grab(True, 30.0, 300.0)],
         "reacquire_s": []},
        {"cell": "y", "pass": True, "grabs": [_grab(True, None)], "reacquire_s": [2.9]}])
    out = pool(load_records([a, b]))
    rows = {r["cell"]: r for r in out["rows"]}
    assert (rows["x"]["runs"], rows["x"]["pass"], rows["x"]["seeds"]) == (2, 2, 2)
    assert rows["y"]["failed_seeds"] == [1] and rows["y"]["reacq_never"] == 1
    t = out["total"]
    # 5 grabs; judged: 4 mm ok, 12 mm false, 3 mm aborted (conservative); the 30 mm one has
    # truth 300 ms away and the last none: not judged
    assert (t["grabs"], t["grabs_judged"], t["agree"]) == (5, 3, 1)
    # the grabs proper: 4 mm (agrees) and 12 mm (false grab); the abort is left out
    assert (t["closed_grabs_judged"], t["closed_agree"]) == (2, 1)
    assert sorted((d["cell"], d["seed"], d["strategy"], d["aborted"])
                  for d in out["disagreements"]) == [("x", 2, "fail", True),
                                                     ("y", 1, "success", False)]
    assert out["disagreements"][0]["k"] == 2.5
    assert (t["losses"], t["reacq_fast"], t["reacq_never"]) == (4, 2, 1)
    assert t["seeds_per_cell_min"] == 2 and t["cells_all_passed"] == 1
    assert [i["code"]["commit"] for i in out["inputs"]] == ["abc", "abc"]


def test_a_run_pooled_twice_is_refused_naming_both_files(tmp_path: Path) -> None:
    a = _record(tmp_path / "a.json", 1, [{"cell": "x", "pass": False}])
    b = _record(tmp_path / "b.json", 1, [{"cell": "x", "pass": True}])
    with pytest.raises(PoolError, match=r"b\.json: cell 'x' seed 1 is also in .*a\.json"):
        load_records([a, b])
    bad = tmp_path / "c.json"
    bad.write_text(json.dumps({"benchmark": "soak", "runs": []}))
    with pytest.raises(PoolError, match="field 'benchmark' = 'soak'"):
        load_records([bad])
    assert main([str(a), str(b)]) == 2


def test_pooled_record_is_written(tmp_path: Path) -> None:
    a = _record(tmp_path / "a.json", 1, [{"cell": "x", "pass": True, "grabs": []}])
    assert main([str(a), "--out", str(tmp_path / "out")]) == 0
    (rec,) = (tmp_path / "out").glob("resilience-pooled-*.json")
    d = json.loads(rec.read_text())
    assert d["benchmark"] == "resilience-pooled" and d["total"]["runs"] == 1


def test_records_carry_the_commit_they_ran() -> None:
    v = code_version()
    assert set(v) == {"commit", "dirty"}
    assert v["commit"] is None or len(v["commit"]) == 40
