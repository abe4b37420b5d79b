"""The shipped graphs' Spot pose: the arm can reach it, and from it the camera sees the drone.

Spot is where every lost track falls back to (and where a restarted node's mission
re-acquires the drone), so it must be a pose the LWR4+ really reaches -- inverse
kinematics within the joint limits, not only inside the strategy's sphere model -- and
the whole marker (all 8 dots, with a margin) must be in the image both when the drone
waits far away and when it hovers at its docking point.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from duav.geometry import inv
from duav.sim import lwr4
from duav.sim.camera import RenderConfig, Renderer
from duav.sim.drone import DroneConfig, DroneSim
from duav.strategy import StrategyConfig
from duav.vision import CameraModel, load_marker
from duav.vision.camera import DEFAULT_CAMERA_PATH
from tests.conftest import REPO

H_T_C = np.array([[1.0, 0, 0, 0.0], [0, 1.0, 0, 0.06], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
MARGIN_PX = 40.0
JOINT_MARGIN_RAD = np.radians(8.0)


def _graph(path: str) -> dict:
    return yaml.safe_load((REPO / path).read_text())


def _params(doc: dict, node: str) -> dict:
    return next(n for n in doc["nodes"] if n["id"] == node).get("params", {})


@pytest.mark.parametrize("graph", ["graph.yaml"])
def test_spot_is_reachable_and_sees_the_drone_far_and_hovering(graph: str) -> None:
    doc = _graph(graph)
    sp = _params(doc, "strategy")
    cfg = StrategyConfig(**{k: v for k, v in sp.items()
                            if k in StrategyConfig.model_fields})
    g_T_spot = cfg.g_T_spot()
    ik = lwr4.ik_dls(g_T_spot)
    assert ik.converged, f"{graph}: Spot {cfg.spot_position_m} not reachable by the LWR4+"
    assert lwr4.within_limits(ik.q, JOINT_MARGIN_RAD), np.degrees(ik.q)

    drone = DroneSim(DroneConfig(**_params(doc, "drone_sim")["drone"]), t0_ns=0)
    wps = drone.config.waypoints
    cam = CameraModel.load(DEFAULT_CAMERA_PATH)
    ren = Renderer(RenderConfig(), cam, load_marker())
    g_T_c = g_T_spot @ H_T_C
    for t_s in (0.0, wps[-1][0] + 5.0):  # waiting far away; hovering at the docking point
        g_T_m = drone.truth(int(t_s * 1e9)).g_T_m
        uv = ren.project_dots(inv(g_T_c) @ g_T_m)
        assert np.all(np.isfinite(uv))
        margin = min(uv[:, 0].min(), cam.width - uv[:, 0].max(),
                     uv[:, 1].min(), cam.height - uv[:, 1].max())
        assert margin >= MARGIN_PX, (t_s, uv.min(axis=0), uv.max(axis=0))


def test_the_old_spot_was_not_reachable() -> None:
    """The check has teeth: the former Spot (0.28, 0, 0.50) ends on joint 4's limit."""
    ik = lwr4.ik_dls(StrategyConfig(spot_position_m=(0.28, 0.0, 0.50)).g_T_spot())
    assert not (ik.converged and lwr4.within_limits(ik.q, JOINT_MARGIN_RAD))


@pytest.mark.parametrize("graph", ["graph.yaml", "graphs/occlusion.yaml"])
def test_shipped_graphs_restart_every_node_but_the_fri_loop(graph: str) -> None:
    """Every node rejoins after a crash (on-failure, backoff, a limit); the realtime loop
    never restarts: its death stops the graph while the KRC holds the arm."""
    from duav.runtime.graph import load_graph

    g = load_graph(REPO / graph)
    for n in g.nodes:
        pol = n.restart
        if n.run.split(":")[0] == "fri":
            assert pol.policy == "never", n.id
            continue
        assert pol.policy == "on-failure", n.id
        assert 1 <= pol.max_restarts <= 10 and pol.backoff_s > 0, (n.id, pol)
