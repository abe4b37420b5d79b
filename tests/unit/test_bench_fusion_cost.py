"""``python -m duav.bench fusion`` cost section: ours beside its baselines, interleaved (issue 15).

A short seeded stream through ``_cost``: every round runs every variant once in the seeded
order of :func:`duav.bench.method.plan`, each slice on the same stream with its load
recorded; per-variant figures are the per-round figures with their spread, the ratios are
per round; the estimators really estimated (keyframes fused) and the fast path's
estimates equal the reference's on that stream.
"""

from __future__ import annotations

import argparse
import math

from duav.bench import fusion as bench
from duav.bench.method import plan


def test_cost_rounds_are_interleaved_with_spread_ratios_and_load() -> None:
    args = argparse.Namespace(smoke=False, cost_seconds=6.0, rounds=3, seed=4, graph=False)
    rows, d = bench._cost(args, "mti-28")
    assert [r["estimator"] for r in rows] == list(bench.COST_VARIANTS)
    expect = [(s.round, s.position, s.variant) for s in plan(bench.COST_VARIANTS, 3, 4)]
    assert [(s["round"], s["position"], s["variant"]) for s in d["slices"]] == expect
    assert len({tuple(s["variant"] for s in d["slices"][3 * r:3 * r + 3]) for r in range(3)}) > 1
    for s in d["slices"]:
        assert s["on_imu_us"]["n"] > 500 and s["kf_ms"]["n"] > 50, s
        assert s["kf_cpu_ms"]["p50"] > 0.0 and 0.0 <= s["steal_pct"] <= 100.0
        assert math.isfinite(s["loadavg_1min_start"]) and math.isfinite(s["loadavg_1min_end"])
        assert s["counters"]["keyframes"] > 50 or s["variant"] == "ekf"
    for v in bench.COST_VARIANTS:
        sp = d["per_variant"][v]["on_imu_us_p50"]
        rounds = [s["on_imu_us"]["p50"] for s in d["slices"] if s["variant"] == v]
        assert sorted(sp["rounds"]) == sorted(rounds) and len(rounds) == 3
        assert sp["min"] <= sp["mean"] <= sp["max"]
    r = d["ratios"]["ours/before on_imu_us_p50"]["rounds"]
    ours = d["per_variant"]["ours"]["on_imu_us_p50"]["rounds"]
    before = d["per_variant"]["before"]["on_imu_us_p50"]["rounds"]
    assert r == [a / b for a, b in zip(ours, before, strict=True)]
    # the same stream, the same estimates: ours and before fused the same frames
    c = {s["variant"]: s["counters"] for s in d["slices"]}
    assert c["ours"] == c["before"]
    assert d["gtsam_calls_us_p50"]["ours: sum of the calls"] > 0.0
