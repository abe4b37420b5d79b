"""Fusion operator: GTSAM IMU preintegration with delayed vision keyframes (or the thesis EKF,
or vision only), publishing the estimate for *now* at IMU rate, and at once after each fused
vision result (the corrected estimate of the newest IMU sample: ``estimate_on_keyframe``).

The smoother update runs on the event loop right after each vision result (30 Hz,
~2 ms); the IMU-rate prediction is a few microseconds.  ``docs/fusion.md`` has the
measured GIL stall that decided against a worker thread.

Clock-safe across hosts: the estimator runs on the sensors' clock (IMU and camera stamps:
one host, or chrony/PTP); arm stamps (the FRI host) are mapped into it when the two
publishers' measured offsets differ (``duav.runtime.clock``), and the backlog check puts
the IMU stamp on this host's clock first.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Literal

import numpy as np
from pydantic import Field

from duav.fusion import Estimate as FusedEstimate
from duav.fusion import FusionConfig, make_estimator
from duav.runtime.clock import ClockMapping
from duav.runtime.node import Node, Rx, run_node
from schemas import ArmState, Estimate, ImuSample, MarkerDetection


class FusionNodeConfig(FusionConfig):
    #: an IMU sample older than this when handled is behind a backlog (see on_imu); None
    #: publishes every estimate (replay: the same estimates on every run, however loaded)
    backlog_s: float | None = Field(0.025, gt=0.0, le=1.0)
    #: "measured": arm stamps mapped into the sensors' clock when the publishers' measured
    #: offsets differ (hosts with skewed clocks); "stamps": used as they are (a replay: one
    #: recording, one clock -- its pauses would read as a skew and shift them)
    arm_clock: Literal["measured", "stamps"] = "measured"
    #: publish the corrected estimate of the newest IMU sample as soon as a vision result
    #: is fused, not with the next IMU sample (up to one IMU period later): the strategy
    #: acts on a new frame one hop sooner (issue 15's image -> setpoint latency)
    estimate_on_keyframe: bool = True


class FusionNode(Node):
    """Estimates g_T_m from IMU, vision and the arm-state history."""

    Config = FusionNodeConfig
    INPUTS = ("imu", "marker", "arm")
    OUTPUTS = ("estimate",)

    def setup(self) -> None:
        self.f = make_estimator(self.config)
        self.vision_trace: dict[str, int] = {}
        self.last_pub_ns = 0
        self.arm_clock, self.imu_clock = ClockMapping(), ClockMapping()
        # The sensors' host as the IMU input (else the marker input) measures it.
        self.sensor_offset_ns: dict[str, int | None] = {"imu": None, "marker": None}
        # the node's own cost over the last minute (health "cost"): keyframe updates at 30 Hz
        # and on_imu calls at 200 Hz, as the running graph sees them (issue 15)
        self.update_ms: deque[float] = deque(maxlen=1800)
        self.on_imu_us: deque[float] = deque(maxlen=12000)
        self.advertise("estimate")
        self.subscribe("arm", ArmState, self.on_arm)
        self.subscribe("imu", ImuSample, self.on_imu)
        self.subscribe("marker", MarkerDetection, self.on_marker)
        self.timer(1.0, self.report)

    def on_config(self, new: FusionNodeConfig) -> None:  # type: ignore[override]
        # A new estimator restarts from the next consistent vision poses.
        self.f = make_estimator(new)
        self.config = new
        self.event(f"estimator re-created ({new.estimator})")

    def on_arm(self, m: ArmState, rx: Rx) -> None:
        if self.config.arm_clock == "stamps":
            self.f.on_arm_state(m.stamp_ns, m.g_T_h)
            return
        ref = self.sensor_offset_ns["imu"]
        ref = self.sensor_offset_ns["marker"] if ref is None else ref
        if ref is None or rx.offset_ns is None:
            self.count("arm_before_sensors")  # the sensors' clock is not known yet
            return
        shift = self.arm_clock.shift_ns(rx.offset_ns - ref)
        self.extra_health["arm_clock_shift_ms"] = shift / 1e6
        self.f.on_arm_state(m.stamp_ns + shift, m.g_T_h)

    def on_marker(self, m: MarkerDetection, rx: Rx) -> None:
        self.sensor_offset_ns["marker"] = rx.offset_ns
        self.f.on_vision(m.stamp_ns, m.ok, m.c_T_m, m.cov, m.reason)
        t0 = time.perf_counter_ns()
        added = self.f.update()
        dt_ns = time.perf_counter_ns() - t0
        self.count("update_us_total", dt_ns // 1000)
        if m.ok:
            self.vision_trace = {**m.trace, "fusion_rx": rx.recv_ns}
        if added:
            self.update_ms.append(dt_ns * 1e-6)
            if self.config.estimate_on_keyframe and (est := self.f.estimate_now()) is not None:
                self.count("estimates_on_keyframe")
                self._publish_estimate(est)

    def on_imu(self, m: ImuSample, rx: Rx) -> None:
        self.sensor_offset_ns["imu"] = rx.offset_ns
        t0 = time.perf_counter_ns()
        est = self.f.on_imu(m.stamp_ns, m.accel_i, m.gyro_i, m.q_w_i)
        self.on_imu_us.append((time.perf_counter_ns() - t0) * 1e-3)
        if est is None:
            return
        now = time.time_ns() - self.imu_clock.shift_ns(rx.offset_ns)  # on the IMU's clock
        # The estimate is for the sample's stamp: behind a backlog (a slow update, a loaded
        # core) publishing every old sample only keeps the node behind; integrate them all
        # but publish the estimate of now (and at least one every backlog_s).  A replay
        # (stamps minutes old, the clock paused by lockstep) sets backlog_s None: every
        # estimate, the same ones on every run.
        backlog = self.config.backlog_s
        if backlog is not None:
            backlog_ns = int(backlog * 1e9)
            if now - m.stamp_ns > backlog_ns and now - self.last_pub_ns < backlog_ns:
                self.count("estimates_skipped_backlog")
                return
        self.last_pub_ns = now
        self._publish_estimate(est)

    def _publish_estimate(self, est: FusedEstimate) -> None:
        self.publish("estimate", Estimate(
            stamp_ns=est.stamp_ns, trace={**self.vision_trace, "estimate": time.time_ns()},
            estimator=est.estimator, g_T_m=est.g_T_m, v_g=est.v_m_g(),
            bias_acc=est.accel_bias_i, bias_gyro=est.gyro_bias_i, cov=est.pose_cov,
            reliable=est.reliable, vision_age_s=est.vision_age_s,
            success_rate=est.success_rate))
        self.extra_health["status"] = est.status

    def report(self) -> None:
        self.extra_health["counters"] = {k: v for k, v in self.f.counters.items() if v}
        cost: dict[str, float | int] = {"keyframes": len(self.update_ms),
                                        "imu_samples": len(self.on_imu_us)}
        for name, window in (("update_ms", self.update_ms), ("on_imu_us", self.on_imu_us)):
            if window:
                p50, p99 = np.percentile(np.fromiter(window, float), (50, 99))
                cost[f"{name}_p50"], cost[f"{name}_p99"] = float(p50), float(p99)
        self.extra_health["cost"] = cost


NODE = FusionNode

if __name__ == "__main__":
    run_node(NODE)
