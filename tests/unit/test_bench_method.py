"""The comparison method every benchmark uses: seeded interleaved plan, spread, load probe."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from duav.bench.method import LoadProbe, fmt_spread, plan, spread


@given(st.lists(st.text(min_size=1, max_size=5), min_size=1, max_size=6, unique=True),
       st.integers(1, 8), st.integers(0, 2**31))
def test_plan_gives_every_variant_one_slot_per_round(variants, rounds, seed):
    p = plan(variants, rounds, seed)
    assert len(p) == rounds * len(variants)
    for r in range(rounds):
        assert sorted(s.variant for s in p if s.round == r) == sorted(variants)
        assert [s.position for s in p if s.round == r] == list(range(len(variants)))
    assert plan(variants, rounds, seed) == p  # reproducible from the recorded seed


def test_plan_shuffles_the_order_so_no_variant_always_goes_first():
    firsts = Counter(next(s.variant for s in plan(["a", "b", "c"], 60, 1) if s.round == r
                          and s.position == 0) for r in range(60))
    assert set(firsts) == {"a", "b", "c"} and min(firsts.values()) >= 10


@pytest.mark.parametrize(("variants", "rounds"), [([], 3), (["a", "a"], 3), (["a"], 0)])
def test_plan_refuses_bad_input(variants, rounds):
    with pytest.raises(ValueError):
        plan(variants, rounds, 0)


def test_spread_reports_rounds_range_and_a_bootstrap_interval():
    s = spread([10.0, 12.0, 11.0, float("nan"), 13.0], seed=4)
    assert s["rounds"][3] != s["rounds"][3]  # the NaN round is kept in the record
    assert (s["min"], s["max"], s["mean"]) == (10.0, 13.0, 11.5)
    lo, hi = s["ci95"]
    assert 10.0 <= lo < 11.5 < hi <= 13.0
    assert fmt_spread(s) == "11.5 [10–13]"
    empty = spread([float("nan")])
    assert math.isnan(empty["mean"]) and empty["rounds"] != []


def test_load_probe_measures_the_slice():
    with LoadProbe() as p:
        np.linalg.svd(np.random.default_rng(0).random((200, 200)))
    r = p.result()
    assert r["loadavg_1min_start"] >= 0 and r["loadavg_1min_end"] >= 0
    assert 0.0 <= r["steal_pct"] <= 100.0
