"""The fusion node reports its own cost in its health: keyframe updates and on_imu (issue 15).

The node runs in-process on a real Zenoh peer session (loopback) and is fed a seeded
known-truth stream (:mod:`duav.fusion.simdata`) as the messages the graph would send; its
health ``cost`` must count the updates that fused a frame and give p50 <= p99 of their
duration and of on_imu's, over the last minute only.
"""

from __future__ import annotations

import time

import numpy as np

from duav.fusion.simdata import Scenario
from duav.runtime.node import Rx
from duav.runtime.spec import NodeRuntimeSpec
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig
from nodes.fusion import FusionNode
from schemas import ArmState, ImuSample, MarkerDetection


def _rx(t_ns: int) -> Rx:
    return Rx(t_ns, t_ns, "k", 0)


def feed(n: FusionNode, kind: str, pl: tuple) -> None:
    """One :class:`duav.fusion.simdata.Scenario` event as the message the graph would send;
    vision results go to ``on_marker`` with no trace (callers with one build their own)."""
    if kind == "arm":
        t, T = pl
        n.on_arm(ArmState(stamp_ns=t, g_T_h=T, g_T_h_cmd=T, joints=np.zeros(7),
                          fri_state=2, quality=3, remote_state="CMD"), _rx(t))
    elif kind == "imu":
        s, _truth = pl
        n.on_imu(ImuSample(stamp_ns=s.stamp_ns, accel_i=s.accel_i, gyro_i=s.gyro_i,
                           q_w_i=s.q_w_i), _rx(s.stamp_ns))
    else:
        exp, ok, c_T_m, cov, reason = pl
        n.on_marker(MarkerDetection(stamp_ns=exp, ok=ok, reason=reason, c_T_m=c_T_m, cov=cov),
                    _rx(exp))


def test_fusion_node_health_reports_keyframe_and_on_imu_cost() -> None:
    spec = NodeRuntimeSpec(
        id="fusion", prefix=f"tfcost{time.monotonic_ns()}", connect=[],
        listen=["tcp/127.0.0.1:0"], wait_start=False,
        inputs={"imu": "imu", "marker": "vision/marker", "arm": "arm/state"},
        outputs={"estimate": "fusion/estimate"},
        params={"arm_clock": "stamps", "backlog_s": None})
    n = FusionNode(spec)
    n.setup()
    try:
        sc = Scenario(drone=DroneConfig(motion="y_move", seed=2), imu=ImuConfig(seed=2),
                      seed=2, duration_s=4.0)
        fused_updates = 0
        for _arr, kind, pl in sc.events():
            before = n.f.counters["keyframes"]
            feed(n, kind, pl)
            fused_updates += kind == "vision" and n.f.counters["keyframes"] > before
        n.report()
        cost = n.extra_health["cost"]
        assert fused_updates > 90, n.f.counters
        assert cost["keyframes"] == fused_updates
        assert cost["imu_samples"] == n.f.counters["imu_received"] == 800
        assert 0.0 < cost["update_ms_p50"] <= cost["update_ms_p99"] < 1000.0
        assert 0.0 < cost["on_imu_us_p50"] <= cost["on_imu_us_p99"]
        # the window is the last minute: bounded however long the node runs
        assert n.update_ms.maxlen == 1800 and n.on_imu_us.maxlen == 12000
    finally:
        n._shutdown()
