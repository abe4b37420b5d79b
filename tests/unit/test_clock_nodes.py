"""Strategy and fusion across skewed hosts: remote stamps are judged on the right clock.

The nodes run in-process on a real Zenoh peer session (loopback); their callbacks get the
receipt facts (``Rx``) a publisher on a host ``skew`` ahead of this one would produce (the
runtime's measured offset, ``recv - pub`` minimum, is then ``min delay - skew``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from duav.runtime.clock import ClockMapping
from duav.runtime.node import Rx
from duav.runtime.spec import NodeRuntimeSpec
from nodes.fusion import FusionNode
from nodes.strategy import StrategyNode
from schemas import ArmState, Estimate, ImuSample

S = 1_000_000_000
DELAY = 300_000  # 0.3 ms minimum transport delay


def _spec(node_id: str, inputs: dict[str, str]) -> NodeRuntimeSpec:
    return NodeRuntimeSpec(id=node_id, prefix=f"tclk{time.monotonic_ns()}", connect=[],
                           listen=["tcp/127.0.0.1:0"], inputs=inputs, wait_start=False,
                           outputs={"setpoint": "arm/setpoint", "state": "strategy/state",
                                    "estimate": "fusion/estimate"})


def _rx(recv: int, skew: int) -> Rx:
    return Rx(recv, recv - DELAY + skew, "k", DELAY - skew)


def test_mapping_hysteresis() -> None:
    m = ClockMapping()
    assert m.shift_ns(None) == 0 and m.shift_ns(40_000_000) == 0  # one host: unchanged
    assert m.shift_ns(-60_000_000) == -60_000_000
    assert m.shift_ns(30_000_000) == 30_000_000  # stays mapped above leave_ms
    assert m.shift_ns(20_000_000) == 0


@pytest.fixture
def strategy() -> Iterator[StrategyNode]:
    n = StrategyNode(_spec("strategy", {"estimate": "fusion/estimate", "arm": "arm/state"}))
    n.setup()
    yield n
    n._shutdown()


def _estimate(stamp: int) -> Estimate:
    return Estimate(stamp_ns=stamp, estimator="gtsam", g_T_m=np.eye(4), v_g=np.zeros(3),
                    cov=np.eye(6) * 1e-8, reliable=True, vision_age_s=0.01)


def _arm(stamp: int, x: float = 0.0) -> ArmState:
    T = np.eye(4)
    T[0, 3] = x
    return ArmState(stamp_ns=stamp, g_T_h=T, g_T_h_cmd=T, joints=np.zeros(7), fri_state=2,
                    quality=3, remote_state="CMD")


@pytest.mark.parametrize("skew", [-2 * S, 2 * S])
def test_strategy_judges_estimate_and_arm_age_on_its_clock(strategy: StrategyNode,
                                                           skew: int) -> None:
    """Fusion's host and the FRI host ``skew`` ahead: fresh while they publish, stale
    ``max_estimate_age_s`` after they stop (the stamps compared as they are: -2 s was
    stale at once, +2 s stayed fresh for 2 s after the stream died)."""
    for _ in range(5):
        now = time.time_ns()
        strategy.on_estimate(_estimate(now + skew - 2_000_000), _rx(now, skew))
        strategy.on_arm(_arm(now + skew - 1_000_000), _rx(now, skew))
    now = time.time_ns()
    est, why = strategy.op._usable(now)
    assert est is not None, why
    assert abs(now - strategy.op._arm_ns) < 0.05 * S  # the arm state is recent, here
    later = now + int((strategy.op.cfg.max_estimate_age_s + 0.05) * S)
    est, why = strategy.op._usable(later)
    assert est is None and "stale" in why, why
    assert strategy.extra_health["estimate_clock_shift_ms"] == pytest.approx(
        (DELAY - skew) / 1e6)


def test_strategy_on_one_host_uses_the_stamps_unchanged(strategy: StrategyNode) -> None:
    now = time.time_ns()
    strategy.on_estimate(_estimate(now), _rx(now, 0))
    strategy.on_arm(_arm(now), _rx(now, 0))
    assert strategy.op._est.stamp_ns == now and strategy.op._arm_ns == now
    assert strategy.extra_health["estimate_clock_shift_ms"] == 0.0


@pytest.mark.parametrize("skew", [-2 * S, 0, 2 * S])
def test_fusion_maps_arm_stamps_into_the_sensors_clock(skew: int) -> None:
    """The FRI host (arm states) is ``skew`` ahead of the sensors' host: the flange pose
    looked up at a sensor-clock instant is the one the arm had then."""
    n = FusionNode(_spec("fusion", {"imu": "imu", "marker": "vision/marker",
                                    "arm": "arm/state"}))
    n.setup()
    try:
        t0 = time.time_ns()
        n.on_arm(_arm(t0 + skew), _rx(t0, skew))  # before any sensor: clock unknown
        assert n.counters["arm_before_sensors"] == 1
        n.on_imu(ImuSample(stamp_ns=t0, accel_i=np.array([0, 0, 9.81]), gyro_i=np.zeros(3),
                           q_w_i=np.array([1.0, 0, 0, 0])), _rx(t0, 0))
        for i in range(50):
            t = t0 + i * 4_000_000
            n.on_arm(_arm(t + skew, 0.001 * i), _rx(t, skew))
        g_T_h = n.f._arm.at(t0 + 100_000_000)
        assert g_T_h is not None
        assert abs(g_T_h[0, 3] - 0.025) < 0.001, g_T_h[0, 3]
        assert n.extra_health["arm_clock_shift_ms"] == pytest.approx(-skew / 1e6)
    finally:
        n._shutdown()
