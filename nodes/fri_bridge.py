"""FRI bridge: Zenoh <-> the realtime loop's shared memory (no Zenoh in the loop itself).

Writes each ``Setpoint`` into the loop's setpoint block (a seqlock: the loop reads it
each cycle in ~1 us and never waits), and publishes the loop's arm-state ring as
``ArmState`` at ``publish_hz`` (every record is read, so statistics see every cycle).
It declares the loop's liveliness token (``alive/<loop_node>``) while the loop's
heartbeat is fresh, so the launcher sees both processes ready.  Control mode and the
command/monitor request are params, changeable at runtime.

Clock-safe across hosts: the stamp written for the loop's staleness check is the setpoint's
stamp put on *this* host's clock with the measured offset of the strategy's host
(``rx.local_ns``, :mod:`duav.runtime.clock`), so a skew between the hosts neither holds the
arm nor lets a setpoint delayed in transit pass as fresh.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from duav.fri.bridge import KRL_REQUEST, MODES, ArmRing, arm_state_fields
from duav.fri.shm import FriShm, ShmLayoutError
from duav.runtime.node import Node, Rx, run_node
from schemas import ArmState, Setpoint


class FriBridgeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    shm_name: str = "duav_fri"
    loop_node: str = Field(default="fri", description="graph id of the realtime loop")
    publish_hz: float = Field(default=250.0, gt=0, le=2000)
    heartbeat_timeout_s: float = Field(default=0.5, gt=0, le=10)
    attach_timeout_s: float = Field(default=20.0, gt=0, le=120)
    mode: Literal["cart_impedance", "joint_position", "joint_impedance"] = "cart_impedance"
    request: Literal["command", "monitor", "close"] = "command"


class FriBridge(Node):
    """Setpoints into shared memory, arm state out of it."""

    Config = FriBridgeConfig
    INPUTS = ("setpoint",)
    OUTPUTS = ("state",)
    PRESTART_PERIOD_S = 0.05

    def prestart(self) -> None:
        # The launcher waits for the loop's token before it starts the graph.
        self.on_tick()

    def setup(self) -> None:
        self.shm: FriShm | None = None
        self.ring: ArmRing | None = None
        self.loop_token = None
        self.last_sp: Setpoint | None = None
        self.last_sp_local_ns = 0  # last_sp.stamp_ns on this host's clock
        self.last_trace: dict[str, int] = {}
        self.sp_seq = 0
        self.t_start = time.monotonic()
        self.advertise("state", priority="control")
        self.subscribe("setpoint", Setpoint, self.on_setpoint)
        self.timer(1.0 / self.config.publish_hz, self.on_tick)

    def _attach(self) -> bool:
        try:
            self.shm = FriShm.attach(self.config.shm_name)
        except (FileNotFoundError, ShmLayoutError):
            if time.monotonic() - self.t_start > self.config.attach_timeout_s:
                raise RuntimeError(f"no FRI shared memory {self.config.shm_name!r} after "
                                   f"{self.config.attach_timeout_s:g} s: is the "
                                   f"{self.config.loop_node!r} node running?") from None
            return False
        self.ring = ArmRing(self.shm)
        self._write(self.last_sp)
        return True

    def on_config(self, new: FriBridgeConfig) -> None:  # type: ignore[override]
        self.config = new
        self._write(self.last_sp)  # a mode or request change takes effect at once

    def _write(self, sp: Setpoint | None) -> None:
        if self.shm is None:
            return
        if sp is None:  # no setpoint yet: the loop monitors (mirrors the measured pose)
            g_T_h, stamp, req = (1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0), 0, "monitor"
        else:
            g_T_h, stamp, req = (tuple(sp.g_T_s[:3].ravel()), self.last_sp_local_ns,
                                 self.config.request)
        self.sp_seq += 1
        self.shm.write_setpoint(g_T_h, stamp, self.sp_seq, mode=MODES[self.config.mode],
                                request=KRL_REQUEST[req])

    def on_setpoint(self, msg: Setpoint, rx: Rx) -> None:
        if not np.all(np.isfinite(msg.g_T_s)):
            self.count("setpoint_nonfinite")  # the loop would reject it too; never forward
            return
        self.last_sp = msg
        self.last_sp_local_ns = rx.local_ns(msg.stamp_ns)
        self.extra_health["setpoint_age_at_rx_ms"] = (time.time_ns() - self.last_sp_local_ns) / 1e6
        self._write(msg)
        self.last_trace = {**msg.trace, "fri_command": time.time_ns()}  # in shm: next cycle

    def on_tick(self) -> None:
        if self.shm is None and not self._attach():
            return
        assert self.ring is not None
        fresh = self.ring.poll(time.time_ns(), self.config.heartbeat_timeout_s)
        if fresh and self.loop_token is None:
            self.loop_token = self.session.liveliness().declare_token(
                self.key(f"alive/{self.config.loop_node}"))
        elif not fresh and self.loop_token is not None:
            self.loop_token.undeclare()
            self.loop_token = None
            self.event(f"FRI loop heartbeat lost (> {self.config.heartbeat_timeout_s:g} s)",
                       level="warning")
        rec = self.ring.latest
        if rec is None or not self.ring.new_since_publish:
            return
        self.ring.new_since_publish = False
        trace = dict(self.last_trace)
        self.publish("state", ArmState(stamp_ns=rec.stamp_ns, trace=trace,
                                       **arm_state_fields(rec, self.ring)))
        self.extra_health.update(self.ring.health())

    def on_stop(self) -> None:
        if self.loop_token is not None:
            self.loop_token.undeclare()
        if self.shm is not None:
            self.shm.close()


NODE = FriBridge

if __name__ == "__main__":
    run_node(NODE)
