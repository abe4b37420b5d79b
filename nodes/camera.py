"""Camera driver node: publishes ``Image`` on ``image`` exactly as camera_sim does.

``stamp_ns`` = mid-exposure on the wall clock, BGR pixels (or, with ``passthrough_jpeg``,
the camera's MJPEG frame as ``encoding: jpeg``), ``trace`` with ``exposure`` and ``image``.
The device going away is counted (``disconnects``, ``reconnects``) and retried every
``reconnect_period_s`` while the graph keeps running.  A missing device or calibration at
start is a clear error.  Device code: :mod:`duav.devices.camera`.
"""

from __future__ import annotations

import sys
import time

from duav.devices.camera import Camera, CameraConfig
from duav.devices.errors import DeviceError
from duav.devices.reconnect import Reconnector
from duav.runtime.node import ConfigRejectedError, Node, run_node
from schemas import Image


class CameraNode(Node):
    """Reads frames between event-loop turns; one Image per frame."""

    Config = CameraConfig
    OUTPUTS = ("image",)

    def setup(self) -> None:
        self.cam = Camera(self.config)
        try:
            self.cam.connect()
        except DeviceError as exc:
            print(f"[{self.id}] error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        self.event(f"camera {self.config.source}: {self.cam.stats.settings}")
        self.advertise("image", priority="bulk")
        self.link = Reconnector("camera", self.cam.connect, self.cam.disconnect,
                                self.config.reconnect_period_s)
        self.timer(1.0, self._health)

    def main(self) -> None:
        while not self.stopping:
            if self.cam.is_connected:
                try:
                    f = self.cam.read(0.02)
                except DeviceError as exc:
                    self.event(self.link.lost(exc), level="warning")
                else:
                    if f is not None:
                        trace = {"exposure": f.stamp_ns, "image": time.time_ns()}
                        self.publish("image", Image.from_jpeg(
                            f.jpeg, f.stamp_ns, frame_id="camera", trace=trace)
                            if f.jpeg is not None else Image(
                                stamp_ns=f.stamp_ns, data=f.bgr, frame_id="camera",
                                trace=trace))
            elif (line := self.link.poll(0.01)) is not None:
                self.event(line, level="info" if line.endswith("reconnected") else "warning")
            self.spin_once()

    def _health(self) -> None:
        self.counters.update(self.link.counts)
        self.extra_health.update(self.cam.counters())

    def on_config(self, new: CameraConfig) -> None:  # type: ignore[override]
        raise ConfigRejectedError("camera settings apply at connect: restart the node")

    def on_stop(self) -> None:
        self._health()
        self.cam.disconnect()


NODE = CameraNode

if __name__ == "__main__":
    run_node(NODE)
