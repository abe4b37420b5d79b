"""Trends over a soak's windows (duav.bench.trend): the test statistic, its p-value, the
verdicts, on seeded series with a known truth."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from duav.bench import trend as tr

REPO = Path(__file__).resolve().parents[2]


def test_mann_kendall_s_counts_ordered_pairs() -> None:
    assert tr.mk_s(np.arange(6.0)) == 15
    assert tr.mk_s(np.arange(6.0)[::-1]) == -15
    assert tr.mk_s(np.array([1.0, 3.0, 2.0])) == 1  # +1 +1 -1
    assert tr.mk_s(np.ones(5)) == 0


@pytest.mark.parametrize("n", [3, 5, 6])
def test_exact_p_of_a_monotone_series_is_one_over_n_factorial(n: int) -> None:
    assert tr.mk_p_up(np.arange(float(n))) == pytest.approx(1.0 / math.factorial(n))
    assert tr.mk_p_up(np.arange(float(n))[::-1]) == pytest.approx(1.0)


def test_normal_approximation_agrees_with_permutations_above_eight() -> None:
    rng = np.random.default_rng(11)
    for trial in range(4):
        x = rng.normal(size=12) + 0.15 * trial * np.arange(12)
        s = tr.mk_s(x)
        perms = np.array([tr.mk_s(rng.permutation(x)) for _ in range(6000)])
        assert tr.mk_p_up(x) == pytest.approx(np.mean(perms >= s), abs=0.025)


def test_no_trend_is_called_significant_at_most_alpha_of_the_time() -> None:
    """Seeded iid series of six windows: the exact test's false-alarm rate <= alpha."""
    rng = np.random.default_rng(2026)
    hits = sum(tr.mk_p_up(rng.normal(size=6)) < tr.ALPHA for _ in range(600))
    assert hits / 600 <= tr.ALPHA + 3 * math.sqrt(tr.ALPHA * (1 - tr.ALPHA) / 600)


def test_theil_sen_ignores_one_outlier() -> None:
    t = np.arange(7.0) * 5.0
    x = 2.0 + 0.3 * t
    x[3] += 40.0
    assert tr.theil_sen(t, x) == pytest.approx(0.3)


def test_growth_needs_significance_and_size() -> None:
    rng = np.random.default_rng(7)
    t = (np.arange(5) + 1.5) * 5.0  # windows 2..6 of five minutes
    # 0.3 MB/min with 0.3 MB of noise: growing
    grow = tr.trend(t, 160.0 + 0.3 * t + rng.normal(0, 0.3, 5), tr.MEM_MB_PER_MIN)
    assert grow.growing and grow.slope_per_min == pytest.approx(0.3, abs=0.1)
    # monotone but 0.01 MB/min (0.6 MB an hour): significant, not material
    tiny = tr.trend(t, 112.0 + 0.01 * t, tr.MEM_MB_PER_MIN)
    assert tiny.p_up < tr.ALPHA and not tiny.growing
    # large but without order: not significant
    assert not tr.trend(t, np.array([160.0, 170.0, 158.0, 169.0, 161.0]),
                        tr.MEM_MB_PER_MIN).growing


def _record(vision_mb: list[float], ours: list[float], floor: list[float]) -> dict:
    wins = []
    for k, (v, o, f) in enumerate(zip(vision_mb, ours, floor, strict=True)):
        wins.append({"window": f"{5 * k}-{5 * k + 5} min", "fri_miss_per_min": o,
                     "floor_miss_per_min": f,
                     "_memory": {"vision": {"mean_mb": v},
                                 "fusion": {"mean_mb": 112.0 + 0.01 * k}}})
    return {"benchmark": "soak", "window_s": 300.0, "windows": wins}


def test_soak_trends_flag_the_growing_node_and_judge_fri_against_its_floor() -> None:
    # our misses rise with a floor that rises too (the machine): the ratio is flat
    floor = [300.0, 420.0, 250.0, 460.0, 560.0, 370.0]
    ours = [0.5 * f for f in floor]
    out = tr.soak_trends(_record([150.0, 160.0, 161.5, 163.0, 164.6, 166.0], ours, floor))
    assert out["growing"] == ["vision"]
    assert not out["fri_growing"] and out["fri"]["every_window_at_or_below_floor"]
    assert out["fri"]["ratio_per_window"] == [0.5] * 6
    # the first window is warm-up: a jump out of it alone is no growth
    assert tr.soak_trends(_record([100.0, 160.0, 159.0, 161.0, 160.0, 159.5], ours,
                                  floor))["growing"] == []


def test_memory_is_judged_on_the_nodes_own_memory_where_the_record_has_it() -> None:
    """A subscriber's resident memory climbs while it reads a publisher's fixed shared-memory
    pool; its own (anonymous) memory is what a leak grows, and the verdict follows that."""
    floor = [400.0] * 6
    rec = _record([150.0 + 2.0 * k for k in range(6)], [100.0] * 6, floor)
    for k, w in enumerate(rec["windows"]):
        w["_memory"]["vision"].update(anon_mean_mb=60.0 + 0.001 * (-1) ** k,
                                      shmem_max_mb=20.0 + 2.0 * k)
    out = tr.soak_trends(rec)
    vis = out["memory"]["vision"]
    assert vis["basis"] == "anon" and not vis["growing"] and out["growing"] == []
    assert vis["resident"]["growing"] and vis["resident"]["shmem_max_mb"] == 30.0
    assert out["memory"]["fusion"]["basis"] == "resident"  # no split in the record
    names = [r["series"] for r in tr.rows(out)]
    assert "memory vision (own)" in names and "memory vision (resident)" in names
    assert next(r for r in tr.rows(out) if r["series"] == "memory vision (resident)"
                )["growing"] is None
    # and a leak in its own memory is growing, whatever the resident series does
    for k, w in enumerate(rec["windows"]):
        w["_memory"]["vision"]["anon_mean_mb"] = 60.0 + 1.5 * k
    assert tr.soak_trends(rec)["growing"] == ["vision"]


def test_fri_ratio_rising_over_the_run_is_growing() -> None:
    floor = [400.0] * 6
    ours = [100.0 + 50.0 * k for k in range(6)]  # ratio 0.25 -> 0.875, 0.025 per minute
    out = tr.soak_trends(_record([160.0] * 6, ours, floor))
    assert out["fri_growing"]
    assert out["fri"]["every_window_at_or_below_floor"]  # below the floor, yet growing
    # no floor measured: no verdict on "below the floor"
    none = tr.soak_trends(_record([160.0] * 6, ours, [float("nan")] * 6))
    assert none["fri"]["every_window_at_or_below_floor"] is None and not none["fri_growing"]


def test_a_record_without_windows_is_refused_with_the_field(tmp_path: Path) -> None:
    with pytest.raises(tr.TrendError, match="windows"):
        tr.soak_trends({"benchmark": "soak"})
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"benchmark": "docking"}))
    assert tr.main([str(bad)]) == 2


def test_the_committed_soak_record_reanalysed(tmp_path: Path) -> None:
    src = sorted((REPO / "docs" / "results").glob("soak-2*.json"))
    src = [p for p in src if isinstance(json.loads(p.read_text()).get("windows"), list)
           and len(json.loads(p.read_text())["windows"]) >= 4]
    assert src, "no committed soak record with windows"
    assert tr.main([str(src[-1]), "--out", str(tmp_path)]) == 0
    (out,) = tmp_path.glob("soak-trend-*.json")
    d = json.loads(out.read_text())
    assert d["source"]["utc"] == json.loads(src[-1].read_text())["utc"]
    assert set(d["memory"]) and all(
        isinstance(v["growing"], bool) for v in d["memory"].values())
    # every permutation's S lies in [-n(n-1)/2, n(n-1)/2]
    for v in d["memory"].values():
        assert abs(v["s"]) <= v["n"] * (v["n"] - 1) // 2
    assert d["rows"][0]["series"] == "FRI misses / floor"


def test_exact_p_without_ties_matches_enumeration() -> None:
    rng = np.random.default_rng(3)
    for n in (4, 6, 7):
        x = rng.normal(size=n)
        s = tr.mk_s(x)
        perms = [tr.mk_s(np.array(p)) >= s for p in itertools.permutations(x)]
        assert tr.mk_p_up(x) == pytest.approx(np.mean(perms))
    # with ties: enumeration
    x = np.array([1.0, 2.0, 2.0, 3.0, 1.0])
    s = tr.mk_s(x)
    perms = [tr.mk_s(np.array(p)) >= s for p in itertools.permutations(x)]
    assert tr.mk_p_up(x) == pytest.approx(np.mean(perms))
