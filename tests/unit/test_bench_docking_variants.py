"""The docking bench's graph variants: a graph with node scheduling fields changed, written
beside the original and loaded by the launcher's own loader; bad variants named exactly;
per-variant pooling of the runs' latencies."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from duav.bench.docking import (
    VariantError,
    _variant_summary,
    parse_variant,
    round_orders,
    variant_graph,
)
from duav.runtime.graph import load_graph, node_class, validate_params

REPO = Path(__file__).resolve().parents[2]
IDS = [n.id for n in load_graph(str(REPO / "graph.yaml")).nodes]


def test_a_variant_changes_only_the_fields_it_names(tmp_path: Path) -> None:
    label, ch = parse_variant("rm:fusion.realtime.priority=23, strategy.realtime.priority=22,"
                              "vision.cpu=[0]", IDS)
    assert label == "rm" and ch == {"fusion": {"realtime.priority": 23},
                                    "strategy": {"realtime.priority": 22},
                                    "vision": {"cpu": [0]}}
    out = tmp_path / "g.yaml"
    variant_graph(REPO / "graph.yaml", ch, out)
    a, b = load_graph(str(REPO / "graph.yaml")), load_graph(str(out))
    for na in a.nodes:
        nb = b.node(na.id)
        if na.id == "fusion":
            assert nb.realtime.priority == 23 and nb.realtime.policy == na.realtime.policy
        elif na.id == "strategy":
            assert nb.realtime.priority == 22
        else:
            assert nb.realtime == na.realtime, na.id
        assert (nb.params, nb.inputs, nb.outputs, nb.cpu) == (na.params, na.inputs,
                                                              na.outputs, na.cpu), na.id


@pytest.mark.parametrize("text, match", [
    ("rm", "expected LABEL"),
    ("graph:fusion.nice=1", "other than 'graph'"),
    ("rm:fuson.nice=1", "unknown node 'fuson'"),
    ("rm:fusion.inputs=1", "field 'inputs' of 'fusion' cannot be changed; allowed"),
    ("rm:fusion.params.=1", "field 'params.' of 'fusion' cannot be changed; allowed"),
    ("rm:fusion.nice", "not NODE.FIELD=VALUE"),
])
def test_bad_variants_are_refused_with_what_is_allowed(text: str, match: str) -> None:
    with pytest.raises(VariantError, match=match):
        parse_variant(text, IDS)


def test_a_priority_the_graph_refuses_fails_in_its_loader(tmp_path: Path) -> None:
    out = tmp_path / "g.yaml"
    variant_graph(REPO / "graph.yaml", parse_variant("x:fusion.realtime.priority=500",
                                                     IDS)[1], out)
    with pytest.raises(Exception, match="fusion"):
        load_graph(str(out))


def test_a_params_variant_sets_nested_node_params_and_the_loader_checks_them(
        tmp_path: Path) -> None:
    label, ch = parse_variant("late:fusion.params.estimate_on_keyframe=false,"
                              "drone_sim.params.drone.seed=7", IDS)
    assert label == "late"
    out = tmp_path / "g.yaml"
    variant_graph(REPO / "graph.yaml", ch, out)
    a, b = load_graph(str(REPO / "graph.yaml")), load_graph(str(out))
    assert b.node("fusion").params == {**a.node("fusion").params, "estimate_on_keyframe": False}
    assert b.node("drone_sim").params["drone"] == {**a.node("drone_sim").params.get("drone", {}),
                                                   "seed": 7}
    g = load_graph(str(out))
    fusion = g.node("fusion")
    assert validate_params(fusion, node_class(fusion, g.source), g.source)  # as the launcher
    variant_graph(REPO / "graph.yaml", parse_variant("x:fusion.params.estimate_on_keyfram=1",
                                                     IDS)[1], out)
    g = load_graph(str(out))
    fusion = g.node("fusion")
    with pytest.raises(Exception, match="fusion.*estimate_on_keyfram"):
        validate_params(fusion, node_class(fusion, g.source), g.source)


def test_variant_summary_pools_the_samples_of_its_runs() -> None:
    runs = [{"caught": True, "_samples": {"image_rx -> setpoint": [float(x) for x in
                                                                  range(1, 101)]},
             "image_rx -> setpoint": {"p99": 99.0}, "rss_total_max_mb": 800.0,
             "fusion_keyframe_ms_p99": 4.0},
            {"caught": False, "_samples": {"image_rx -> setpoint": [1000.0] * 100},
             "image_rx -> setpoint": {"p99": 1000.0}, "rss_total_max_mb": 900.0,
             "fusion_keyframe_ms_p99": 6.0}]
    row = _variant_summary("rm", runs)
    assert row["success_%"] == 50.0 and row["runs"] == 2
    assert row["image_to_setpoint_ms_p50"] == 550.0  # the median of both runs pooled
    assert row["image_to_setpoint_ms_p99"] == 1000.0
    assert row["image_to_setpoint_ms_p99_runs"] == "99-1e+03"
    assert math.isnan(row["vision_ms_p99"]) and row["rss_total_mb"] == 900.0
    assert row["fusion_keyframe_ms_p99_runs"] == "4.00/6.00"


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_round_orders_are_balanced_permutations_and_repeatable(k: int) -> None:
    for n in range(1, 10):
        orders = round_orders(k, n, np.random.default_rng(5))
        assert len(orders) == n and all(sorted(o) == list(range(k)) for o in orders)
        assert orders == round_orders(k, n, np.random.default_rng(5))
        counts = np.zeros((k, k), int)  # variant x position
        for o in orders:
            for pos, v in enumerate(o):
                counts[v, pos] += 1
        assert counts.max() - counts.min() <= (0 if n % k == 0 else 1), (n, counts)
    if k == 2:  # two variants: each round swaps the order of the one before within a block
        o = round_orders(2, 4, np.random.default_rng(0))
        assert o[0] != o[1] and o[2] != o[3]
