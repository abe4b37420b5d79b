"""A test/demo node: publishes a counter at a fixed rate and echoes what it hears.

Used by the runtime's integration tests and as the smallest example of a node.
"""

from __future__ import annotations

import time

from pydantic import BaseModel, ConfigDict, Field

from duav.runtime.node import ConfigRejectedError, Node, Rx, run_node
from schemas import Event


class TickerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rate_hz: float = Field(default=10.0, gt=0, le=10_000)
    count: int = Field(default=0, ge=0, description="stop after this many ticks (0: never)")
    crash_at_start: bool = False
    never_ready: bool = False
    label: str = "tick"


class Ticker(Node):
    """Publishes Event messages numbered 1, 2, ...; forwards received ones on 'echo'."""

    Config = TickerConfig
    OUTPUTS = ("tick",)

    def setup(self) -> None:
        if self.config.crash_at_start:
            raise RuntimeError("crash_at_start is set: failing on purpose")
        if self.config.never_ready:
            type(self).AUTO_READY = False
        self.n = 0
        self.advertise("tick")
        if "echo_in" in self.spec.inputs:
            self.subscribe("echo_in", Event, self.on_echo)
        self._timer = self.timer(1.0 / self.config.rate_hz, self.on_tick)

    def on_config(self, new: BaseModel) -> None:
        assert isinstance(new, TickerConfig)
        if new.label == "forbidden":
            raise ConfigRejectedError("label 'forbidden' is refused by this node")
        if new.rate_hz != self.config.rate_hz:
            self._timer.active = False
            self._timer = self.timer(1.0 / new.rate_hz, self.on_tick)
        self.config = new

    def on_tick(self) -> None:
        self.n += 1
        self.publish("tick", Event(stamp_ns=time.time_ns(), node=self.id, text=self.config.label,
                                   data={"n": self.n}))
        if self.config.count and self.n >= self.config.count:
            self.request_stop("count reached")

    def on_echo(self, msg: Event, rx: Rx) -> None:
        self.publish("echo", Event(stamp_ns=msg.stamp_ns, node=self.id, text="echo",
                                   data=msg.data))


NODE = Ticker

if __name__ == "__main__":
    run_node(NODE)
