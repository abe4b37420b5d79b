"""Foxglove live view: serves the graph over the Foxglove WebSocket protocol (read-only).

The high-rate keys (arm state, estimate, truth, camera frames) are *sampled*: the newest
payload is kept by the Zenoh thread and converted (:mod:`duav.view.convert`) at ``rate_hz``,
and they are subscribed only while a viewer watches (the frames only while a viewer watches
the image), so an idle view receives none of them.  Strategy states, events and detections
are converted as they come (low rate, each one matters).  Off in graph.yaml by
default: ``enabled: true`` there, or ``python launcher.py graph.yaml --enable foxglove``;
from a laptop ``python -m duav.view --connect tcp/ROBOT:7447``.  See docs/foxglove.md.
"""

from __future__ import annotations

import time

from pydantic import Field, model_validator

from duav.runtime.node import Node, Rx, Sampled, run_node
from duav.view.convert import IMAGE, FoxgloveConverter, ViewConfig
from duav.view.sink import FoxgloveChannels, start_server
from schemas import DecodeError, Event, MarkerDetection, SimDrone, StrategyState, decode
from schemas.codec import decode_header

#: the keys a view reads (input name -> key), as in graph.yaml; ``truth`` is optional
DEFAULT_INPUTS = {"arm": "arm/state", "estimate": "fusion/estimate", "truth": "sim/drone",
                  "image": "camera/image", "marker": "vision/marker",
                  "strategy": "strategy/state", "events": "events/*"}
_LATEST = ("arm", "estimate", "truth", "image")  # high rate: the latest one at rate_hz
#: truths kept between two ticks (100 Hz truth, 1.3 s): every estimate is paired with the truth
#: of its own stamp, however far the estimate lags the newest truth
_TRUTH_HISTORY = 128
_EACH = {"marker": MarkerDetection, "strategy": StrategyState, "events": Event}


class FoxgloveNodeConfig(ViewConfig):
    host: str = Field(default="127.0.0.1", description="listen address (loopback by default)")
    port: int = Field(default=8765, ge=0, le=65535, description="WebSocket port (0: any)")
    rate_hz: float = Field(default=15.0, gt=0.0, le=250.0,
                           description="conversion rate of poses, plots and the scene")
    name: str = "duav"
    tls_cert: str | None = Field(default=None, description="PEM certificate (wss://)")
    tls_key: str | None = Field(default=None, description="PEM private key (wss://)")

    @model_validator(mode="after")
    def _tls_pair(self) -> FoxgloveNodeConfig:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        return self


class FoxgloveView(Node):
    """Duav graph -> Foxglove WebSocket server (frames, scene, image, plots, log)."""

    Config = FoxgloveNodeConfig
    INPUTS = ("arm", "estimate", "strategy", "events")

    def setup(self) -> None:
        c = self.config
        self.conv = FoxgloveConverter(c)
        self.chans = FoxgloveChannels()
        self.server = start_server(self.chans, c.host, c.port, c.name, c.tls_cert, c.tls_key)
        self.sampled: dict[str, Sampled] = {}
        for name in self.spec.inputs:
            if name in _EACH:
                self.subscribe(name, _EACH[name], self.on_message)
            elif name not in _LATEST:
                raise ValueError(f"node {self.id!r}: unknown input {name!r}; inputs are "
                                 f"{sorted(DEFAULT_INPUTS)}")
        self.timer(1.0 / c.rate_hz, self.on_tick)
        self.extra_health["port"] = self.server.port
        self.event(f"Foxglove view on ws://{c.host}:{self.server.port} "
                   f"(open it in Foxglove with docs/foxglove-layout.json)",
                   port=self.server.port)

    def on_message(self, msg: object, rx: Rx) -> None:
        if self.chans.any_wanted():
            self.chans.log(self.conv.convert(msg))

    def _watch(self) -> bool:
        """Open the sampled inputs a viewer needs now, close the others."""
        watching = self.chans.any_wanted()
        for name in _LATEST:
            if name not in self.spec.inputs:
                continue
            want = watching and (name != "image" or (self.chans.wanted(IMAGE)
                                                     and self.config.image_hz > 0))
            slot = self.sampled.get(name)
            if want and (slot is None or slot._sub is None):
                self.sampled[name] = self.sample(
                    name, history=_TRUTH_HISTORY if name == "truth" else 0)
            elif not want and slot is not None:
                slot.close()
        return watching

    def on_tick(self) -> None:
        if not self._watch():
            self.count("ticks_unwatched")
            return
        msgs = []
        truth = self.sampled.get("truth")
        for payload in truth.take_history() if truth is not None else ():
            try:  # the truths since the last tick, for pairing (the newest is converted below)
                self.conv.note_truth(decode(payload, SimDrone))
            except DecodeError:
                self.count("decode_error.truth")
        for name, slot in self.sampled.items():
            payload = slot.take()
            if payload is None or (name == "image" and not self._image_due(payload)):
                continue
            try:
                msgs.append(decode(payload))
            except DecodeError:
                self.count(f"decode_error.{name}")
        # the truth before the estimate: each estimate is plotted against the truth nearest it
        self.chans.log(self.conv.static(time.time_ns()) + self.conv.convert_latest(msgs))
        self.extra_health["sent"] = {k: v for k, v in self.chans.counts.items() if v}

    def _image_due(self, payload: bytes) -> bool:
        try:
            stamp = int(decode_header(payload)[0].get("stamp_ns", 0))
        except DecodeError:
            self.count("decode_error.image")
            return False
        return self.conv.image_due(stamp)

    def on_stop(self) -> None:
        self.server.stop()
        self.chans.close()


NODE = FoxgloveView

if __name__ == "__main__":
    run_node(NODE)
