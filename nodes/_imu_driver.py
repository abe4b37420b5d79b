"""The IMU driver node shared by ``xsens_imu`` and ``mavlink_imu`` (a base, not a node).

Publishes ``ImuSample`` on ``imu`` exactly as drone_sim does: accelerometer and gyro in the
IMU frame FLU, the AHRS quaternion in w (north, west, up), ``stamp_ns`` = the sample
instant from device time.  A device that goes away is counted and retried every
``reconnect_period_s`` while the graph keeps running; a missing device at start is a clear
error (exit status 2).
"""

from __future__ import annotations

import sys
import time
from typing import Any, ClassVar, Literal

from duav.devices.errors import DeviceError
from duav.devices.imu import ImuDriverConfig, open_device
from duav.devices.reconnect import Reconnector
from duav.runtime.node import ConfigRejectedError, Node
from schemas import ImuSample


class ImuDriverNode(Node):
    """Reads the device between event-loop turns; one ImuSample per device sample."""

    Config = ImuDriverConfig
    OUTPUTS = ("imu",)
    DEVICE: ClassVar[Literal["xsens", "mavlink"]]

    def setup(self) -> None:
        self.dev: Any = open_device(self.DEVICE, self.config)
        try:
            self.dev.connect()
        except DeviceError as exc:
            print(f"[{self.id}] error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        self.event(f"{self.DEVICE} connected: {self.describe()}")
        self.link = Reconnector(self.DEVICE, self.dev.connect, self.dev.disconnect,
                                self.config.reconnect_period_s)
        self.advertise("imu")
        self.timer(1.0, self._health)

    def describe(self) -> str:
        return ""

    def main(self) -> None:
        while not self.stopping:
            if self.dev.is_connected:
                try:
                    for r in self.dev.read(0.005):
                        self.publish("imu", ImuSample(stamp_ns=r.stamp_ns, accel_i=r.accel_i,
                                                      gyro_i=r.gyro_i, q_w_i=r.q_w_i,
                                                      trace={"imu": time.time_ns()}))
                except DeviceError as exc:
                    self.event(self.link.lost(exc), level="warning")
            elif (line := self.link.poll()) is not None:
                self.event(line, level="info" if line.endswith("reconnected") else "warning")
            self.spin_once()

    def _health(self) -> None:
        self.counters.update(self.link.counts)
        self.extra_health.update(self.dev.counters())

    def on_config(self, new: ImuDriverConfig) -> None:  # type: ignore[override]
        raise ConfigRejectedError("device settings apply at connect: restart the node")

    def on_stop(self) -> None:
        self._health()
        self.dev.disconnect()
