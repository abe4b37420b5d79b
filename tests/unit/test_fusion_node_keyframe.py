"""The fusion node publishes the corrected estimate as soon as a vision result is fused
(``estimate_on_keyframe``), carrying that frame's trace, for the newest IMU sample's stamp --
not with the next IMU sample (issue 15's image -> setpoint latency); switched off, only IMU
samples publish.  The node runs in-process on a real Zenoh peer session (loopback), fed a
seeded known-truth stream as the graph's messages; what it publishes is taken at its
``publish``."""

from __future__ import annotations

import time

import pytest

from duav.fusion.simdata import Scenario
from duav.runtime.spec import NodeRuntimeSpec
from duav.sim.drone import DroneConfig
from duav.sim.imu import ImuConfig
from nodes.fusion import FusionNode
from schemas import Estimate, MarkerDetection
from tests.unit.test_fusion_node_cost import _rx, feed


@pytest.mark.parametrize("on_keyframe", [True, False])
def test_the_estimate_goes_out_on_the_keyframe(on_keyframe: bool) -> None:
    spec = NodeRuntimeSpec(
        id="fusion", prefix=f"tfkf{time.monotonic_ns()}", connect=[],
        listen=["tcp/127.0.0.1:0"], wait_start=False,
        inputs={"imu": "imu", "marker": "vision/marker", "arm": "arm/state"},
        outputs={"estimate": "fusion/estimate"},
        params={"arm_clock": "stamps", "backlog_s": None, "estimate_on_keyframe": on_keyframe})
    n = FusionNode(spec)
    n.setup()
    sent: list[Estimate] = []
    real_publish = n.publish

    def publish(name: str, msg: Estimate) -> None:
        sent.append(msg)
        real_publish(name, msg)

    n.publish = publish  # type: ignore[method-assign]
    try:
        sc = Scenario(drone=DroneConfig(motion="y_move", seed=4), imu=ImuConfig(seed=4),
                      seed=4, duration_s=4.0)
        last_imu_ns, on_marker_pubs, fused = None, [], 0
        for _arr, kind, pl in sc.events():
            if kind != "vision":
                feed(n, kind, pl)
                if kind == "imu":
                    last_imu_ns = pl[0].stamp_ns
            else:
                exp, ok, c_T_m, cov, reason = pl
                before, k0 = len(sent), n.f.counters["keyframes"]
                det_ns = exp + 1000
                n.on_marker(MarkerDetection(stamp_ns=exp, ok=ok, reason=reason, c_T_m=c_T_m,
                                            cov=cov, trace={"detection": det_ns}), _rx(exp))
                added = n.f.counters["keyframes"] > k0
                fused += added
                on_marker_pubs.append((added, sent[before:], last_imu_ns, det_ns))
        assert fused > 90, n.f.counters
        if not on_keyframe:
            assert all(not pubs for _a, pubs, _t, _d in on_marker_pubs)
            assert "estimates_on_keyframe" not in n.counters
            return
        with_pub = [(a, pubs, t, d) for a, pubs, t, d in on_marker_pubs if pubs]
        # one estimate per fused frame once initialised, none for a frame not fused
        assert all(a and len(pubs) == 1 for a, pubs, _t, _d in with_pub)
        assert len(with_pub) >= fused - 5 and n.counters["estimates_on_keyframe"] == len(with_pub)
        for _a, (est,), t_imu, det_ns in with_pub:
            assert est.stamp_ns == t_imu  # the newest IMU sample, corrected
            assert est.trace["detection"] == det_ns  # the frame it carries
    finally:
        n._shutdown()
