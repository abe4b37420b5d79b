"""Strategy operator: Idle/Spot/Watch/Stalk/Prey/Catch, setpoint and path generator.

Commands (idle, start, allow/disallow, release): JSON queries on ``<prefix>/strategy/command``;
parameters on ``<prefix>/config/strategy``.  The grabber command goes out on ``grabber`` (if
wired) on every change and with the state; a restart keeps it (``duav.strategy.resume_file``).
Input stamps go on this host's clock with their publishers' offsets (``duav.runtime.clock``)."""

from __future__ import annotations

import json
import time

import numpy as np

from duav.runtime.clock import ClockMapping
from duav.runtime.node import ConfigRejectedError, Node, Rx, run_node
from duav.strategy import StrategyConfig, StrategyOperator, StrategyOutput, graph_limiter_conflicts
from duav.strategy.config import NODE_FIELDS, StrategyNodeConfig
from duav.strategy.resume_file import HeldState, ResumeFile, start_operator
from schemas import ArmState, Estimate, GrabberCommand, Setpoint, StrategyState


class StrategyNode(Node):
    """Runs the strategy machine at ``rate_hz``; publishes setpoints and transitions."""

    Config = StrategyNodeConfig
    INPUTS = ("estimate", "arm")
    OUTPUTS = ("setpoint", "state")  # optional: grabber (arm/grabber)
    graph_check = staticmethod(graph_limiter_conflicts)  # the FRI limiter's, if any

    def setup(self) -> None:
        self.op = StrategyOperator(StrategyConfig.model_validate(
            self.config.model_dump(exclude=NODE_FIELDS)))
        self.last_est_trace: dict[str, int] = {}
        self.last_reason, self.last_catch = "start", None  # (last_catch: a catch summary)
        self._clock_offset_ns: int | None = None if self.config.clock == "data" else 0
        self.clocks = {"estimate": ClockMapping(), "arm": ClockMapping()}  # wall clock: skews
        self.advertise("setpoint", priority="control")
        self.advertise("state")
        self.grabber, self.grabber_reason = "grabber" in self.spec.outputs, "open at start"
        self.resume_file = ResumeFile.for_node(self.prefix, self.id)
        if self.grabber:
            self.advertise("grabber")
        self.subscribe("estimate", Estimate, self.on_estimate)
        self.subscribe("arm", ArmState, self.on_arm)
        self.queryable("strategy/command", self.on_command)
        self._start_pending = self.config.auto_start
        if self.config.auto_start and self.config.clock == "wall":
            self._start()
        self.timer(1.0 / self.config.rate_hz, self.on_step)
        self.timer(self.config.state_period_s, self.publish_state)

    def on_config(self, new: StrategyNodeConfig) -> None:  # type: ignore[override]
        ok, why = self.op.update_config(new.model_dump(exclude=NODE_FIELDS))
        if not ok:
            raise ConfigRejectedError(why)
        self.config = new

    def on_command(self, raw: bytes) -> bytes:
        ok, why = self.op.request_json(raw, time.time_ns())
        self.event(f"command {raw!r}: {'accepted' if ok else 'refused'}: {why}")
        return json.dumps({"ok": ok, "reason": why}).encode()

    def _start(self) -> None:  # a restarted operator resumes: the arm's pose, the grabber
        self._start_pending = False
        ok, why, held = start_operator(self.op, self.spec.restarts, self._now(), self.resume_file)
        if held is not None and held.engaged:
            self.last_catch, self.grabber_reason = held.catch, "kept across the restart"
        self.last_reason = why if ok else f"auto start refused: {why}"
        self._save()

    def _save(self) -> None:
        self.resume_file.save(HeldState(self.op.grabber_engaged, self.op.hold_until_ns,
                                        self.last_catch))

    def _now(self) -> int:
        return time.time_ns() + (self._clock_offset_ns or 0)

    def _stamp(self, name: str, stamp_ns: int, rx: Rx) -> int:
        """An input's stamp on the operator's clock (data mode: as it is)."""
        if self.config.clock == "data":
            self._clock_offset_ns = stamp_ns - rx.recv_ns
            if self._start_pending:  # start on the data's clock, not the wall's
                self._start()
            return stamp_ns
        shift = self.clocks[name].shift_ns(rx.offset_ns)
        self.extra_health[f"{name}_clock_shift_ms"] = shift / 1e6
        return stamp_ns + shift

    def on_estimate(self, m: Estimate, rx: Rx) -> None:
        ok, _why = self.op.on_estimate(self._stamp("estimate", m.stamp_ns, rx), m.g_T_m,
                                       m.v_g, m.cov, m.reliable, m.vision_age_s)
        if not ok:
            self.count("estimates_refused")
            return
        fresh_vision = m.trace.get("detection") != self.last_est_trace.get("detection")
        self.last_est_trace = {**m.trace, "estimate_rx": rx.recv_ns}
        if fresh_vision and "detection" in m.trace:
            self.on_step()  # a new camera frame is in the estimate: act on it now

    def on_arm(self, m: ArmState, rx: Rx) -> None:
        self.op.on_arm_state(self._stamp("arm", m.stamp_ns, rx), m.g_T_h)

    def on_step(self) -> None:
        if self._clock_offset_ns is None:  # data clock (input stamp - receipt), no input yet:
            return  # a step on the wall's clock would put the data clock in its "past"
        out: StrategyOutput = self.op.step(now := self._now())
        changed = bool(out.events or out.grabber_events or out.catch_outcome is not None)
        if out.catch_outcome is not None:
            self.last_catch = out.catch_outcome.summary()
        if changed:
            self._save()  # before anything goes out: a restart resumes from what was said
        for ev in out.events:
            self.last_reason = ev.reason
            self.event(f"{ev.from_strategy} -> {ev.to_strategy}: {ev.reason}")
        for stamp, engaged, why in out.grabber_events:
            self.grabber_reason = why
            self.event(f"grabber {'engaged' if engaged else 'released'}: {why}",
                       engaged=engaged, stamp_ns=stamp)
        if out.grabber_events:
            self.publish_grabber()
        if (c := out.catch_outcome) is not None:
            self.event(f"catch {'SUCCESS' if c.success else 'FAILED'}: {c.reason}",
                       **self.last_catch)
        if changed:
            self.publish_state(out)
        if out.g_T_s is not None and np.all(np.isfinite(out.g_T_s)):
            trace = {**self.last_est_trace, "setpoint": now}
            self.publish("setpoint", Setpoint(stamp_ns=now, trace=trace, g_T_s=out.g_T_s,
                                              strategy=str(out.strategy), twist=out.twist_b))
        self.extra_health.update(strategy=str(out.strategy), hold_reason=out.hold_reason,
                                 vision_delay_s=out.vision_delay_s)

    def publish_grabber(self) -> None:
        if self.grabber:
            self.publish("grabber", GrabberCommand(stamp_ns=time.time_ns(),
                                                   engaged=self.op.grabber_engaged,
                                                   reason=self.grabber_reason))

    def publish_state(self, out: StrategyOutput | None = None) -> None:
        strat = str(out.strategy) if out is not None else str(self.op.strategy)
        counters = {k: int(v) for k, v in vars(self.op.counters).items()
                    if isinstance(v, int | np.integer)}
        self.publish("state", StrategyState(
            stamp_ns=time.time_ns(), strategy=strat, reason=self.last_reason,
            allowed=[str(s) for s in self.op.cfg.allowed_strategies],
            catch=self.last_catch, counters=counters))
        if out is None:
            self.publish_grabber()

    def on_stop(self) -> None:
        self.resume_file.remove()  # a clean stop ends the run: the next start is a fresh one


NODE = StrategyNode

if __name__ == "__main__":
    run_node(NODE)
