"""The strategy's paths and reachable space stay inside the arm limiter's (the FRI loop's).

Measured on the real graph before this check: the strategy aimed at dock poses up to 0.758 m
from the shoulder while the loop's workspace ended at 0.750 m (37 % of a mission's setpoints
were clamped), and its catch path asked 0.8 m/s of a loop that allows 0.5 m/s, so the flange
fell behind until the path re-anchored on it, a sawtooth.  The launcher now refuses such a
graph, naming the file, the node and the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from duav.fri.limiter import LimiterConfig
from duav.runtime.graph import load_graph, node_class, validate_params
from duav.runtime.launcher import main
from duav.strategy import StrategyConfig
from duav.strategy.config import Sphere

REPO = Path(__file__).resolve().parents[2]
PATH_LIMITS = ("v_max_mps", "v_max_catch_mps", "a_max_mps2", "a_max_catch_mps2", "w_max_radps",
               "w_max_catch_radps", "alpha_max_radps2", "alpha_max_catch_radps2")
GRAPHS = [REPO / "graph.yaml", *sorted((REPO / "graphs").glob("*.yaml"))]


def _conflicts(cfg: StrategyConfig, lim: LimiterConfig) -> list[str]:
    return cfg.limit_conflicts(
        lin_vel_mps=lim.max_lin_vel_m_s, lin_acc_mps2=lim.max_lin_acc_m_s2,
        ang_vel_radps=lim.max_ang_vel_rad_s, ang_acc_radps2=lim.max_ang_acc_rad_s2,
        workspace_sphere=(lim.sphere_center_m, lim.sphere_radius_m)
        if lim.workspace == "sphere" else None,
        workspace_box=(lim.box_min_m, lim.box_max_m) if lim.workspace == "box" else None)


def test_the_defaults_are_consistent() -> None:
    assert _conflicts(StrategyConfig(), LimiterConfig()) == []


@pytest.mark.parametrize("field,value,limit", [
    ("v_max_catch_mps", 0.9, {"max_lin_vel_m_s": 0.5}),
    ("v_max_mps", 0.6, {"max_lin_vel_m_s": 0.5}),
    ("a_max_catch_mps2", 4.0, {"max_lin_acc_m_s2": 2.0}),
    ("w_max_catch_radps", 1.5, {"max_ang_vel_rad_s": 1.0}),
    ("w_max_radps", 1.2, {"max_ang_vel_rad_s": 1.1}),
    ("alpha_max_catch_radps2", 6.0, {"max_ang_acc_rad_s2": 5.0}),
])
def test_a_path_limit_above_the_limiters_is_named(field: str, value: float,
                                                   limit: dict[str, float]) -> None:
    slow = dict.fromkeys(PATH_LIMITS, 0.1)  # every other path limit well inside
    out = _conflicts(StrategyConfig(**{**slow, field: value}), LimiterConfig(**limit))
    assert len(out) == 1 and f"'{field}' = {value:g}" in out[0], out
    # at the limit exactly: allowed
    assert _conflicts(StrategyConfig(**{**slow, field: next(iter(limit.values()))}),
                      LimiterConfig(**limit)) == []


def test_a_reach_sphere_beyond_the_workspace_is_named() -> None:
    out = _conflicts(StrategyConfig(), LimiterConfig(sphere_radius_m=0.75))
    assert len(out) == 1 and "reach_spheres[0]" in out[0] and "0.75" in out[0]
    # an off-centre sphere inside a larger workspace is fine; one poking out is not
    inside = StrategyConfig(reach_spheres=(Sphere(center_m=(0.1, 0.0, 0.31), radius_m=0.6),))
    assert _conflicts(inside, LimiterConfig(sphere_radius_m=0.75)) == []
    out = _conflicts(inside, LimiterConfig(sphere_radius_m=0.65))
    assert len(out) == 1 and "reach_spheres[0]" in out[0]


def test_a_box_workspace_is_checked_above_the_floor() -> None:
    box = LimiterConfig(workspace="box", box_min_m=(-0.8, -0.8, 0.05), box_max_m=(0.8, 0.8, 1.1))
    cfg = StrategyConfig(reach_spheres=(Sphere(center_m=(0.0, 0.0, 0.31), radius_m=0.78),))
    # the sphere dips below z = 0.05, but the floor (0.10) cuts it off: only the top counts
    assert _conflicts(cfg, box) == []
    low = LimiterConfig(workspace="box", box_min_m=(-0.8, -0.8, 0.05), box_max_m=(0.8, 0.8, 1.0))
    out = _conflicts(cfg, low)
    assert len(out) == 1 and "box" in out[0]


@pytest.mark.parametrize("graph", GRAPHS, ids=lambda p: p.name)
def test_every_shipped_graph_passes_the_check(graph: Path) -> None:
    """Every node's graph check on the shipped graphs' validated params (the launcher's
    ``--check`` would also need the replay graph's recording, absent on a fresh checkout)."""
    g = load_graph(graph)
    specs = [n for n in g.nodes if n.enabled]
    classes = {n.id: node_class(n, g.source, graph.parent) for n in specs}
    configs = {n.id: validate_params(n, classes[n.id], g.source) for n in specs}
    checked = [n.id for n in specs if getattr(classes[n.id], "graph_check", None)]
    for i in checked:
        assert classes[i].graph_check(configs[i], configs) == [], (graph.name, i)
    has_fri = any(hasattr(getattr(c, "limiter", None), "max_lin_vel_m_s")
                  for c in configs.values())
    assert not has_fri or checked, f"{graph.name}: a limiter but no strategy check"


@pytest.mark.parametrize("sets,expect", [
    (["strategy.v_max_catch_mps=1.2"], "field 'v_max_catch_mps' = 1.2"),
    (["fri.limiter.sphere_radius_m=0.75"], "field 'reach_spheres[0]'"),
    (["fri.limiter.max_lin_acc_m_s2=3.0"], "field 'a_max_catch_mps2' = 4"),
])
def test_the_launcher_refuses_a_conflict_naming_file_node_and_field(
        sets: list[str], expect: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [str(REPO / "graph.yaml"), "--check"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "graph.yaml: node 'strategy': " in err and expect in err, err
    assert "(node 'fri' params.limiter)" in err


def test_the_graph_yaml_drone_center_is_its_hover_point() -> None:
    """``--set drone_sim.drone.motion=random`` moves the drone about the docking point."""
    g = yaml.safe_load((REPO / "graph.yaml").read_text())
    drone = next(n for n in g["nodes"] if n["id"] == "drone_sim")["params"]["drone"]
    assert list(drone["center_g"]) == list(drone["waypoints"][-1][1:])
