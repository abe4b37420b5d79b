"""Xsens MT IMU driver node: publishes ``ImuSample`` on ``imu`` exactly as drone_sim does.

Accelerometer and gyro in the IMU frame FLU (the configured mounting applied), the AHRS
quaternion in w (north, west, up), ``stamp_ns`` = the sample instant from device time.
The device going away (unplugged, port error) is counted and retried; the graph keeps
running.  Device code: :mod:`duav.devices.xsens`.
"""

from __future__ import annotations

import sys
import time

from duav.devices.errors import DeviceError
from duav.devices.xsens import XsensConfig, XsensMT
from duav.runtime.node import ConfigRejectedError, Node, run_node
from schemas import ImuSample


class XsensImu(Node):
    """Reads the serial port between event-loop turns; one ImuSample per device sample."""

    Config = XsensConfig
    OUTPUTS = ("imu",)

    def setup(self) -> None:
        self.dev = XsensMT(self.config)
        try:
            self.dev.connect()  # a missing device or a wrong protocol: a clear error at start
        except DeviceError as exc:
            print(f"[{self.id}] error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from None
        self.event(f"xsens {self.config.protocol} on {self.config.port}: device id "
                   f"{self.dev.device_id or 0:08X}, {self.config.rate_hz} Hz")
        self.advertise("imu")
        self.count("disconnects", 0)
        self.count("reconnects", 0)
        self._retry_at = 0.0
        self.timer(1.0, self._health)

    def main(self) -> None:
        while not self.stopping:
            if self.dev.is_connected:
                try:
                    for r in self.dev.read(0.005):
                        self.publish("imu", ImuSample(stamp_ns=r.stamp_ns, accel_i=r.accel_i,
                                                      gyro_i=r.gyro_i, q_w_i=r.q_w_i,
                                                      trace={"imu": time.time_ns()}))
                except DeviceError as exc:
                    self._lost(exc)
            else:
                self._reconnect()
            self.spin_once()

    def _lost(self, exc: DeviceError) -> None:
        self.dev.disconnect()
        self.count("disconnects")
        self.event(f"xsens lost: {exc}", level="warning")
        self._retry_at = time.monotonic() + self.config.reconnect_period_s

    def _reconnect(self) -> None:
        if time.monotonic() < self._retry_at:
            time.sleep(0.005)
            return
        try:
            self.dev.connect()
        except DeviceError as exc:
            self.count("reconnect_failures")
            self._retry_at = time.monotonic() + self.config.reconnect_period_s
            if self.counters["reconnect_failures"] in (1, 10, 100):
                self.event(f"xsens reconnect failed: {exc}", level="warning")
            return
        self.count("reconnects")
        self.event("xsens reconnected")

    def _health(self) -> None:
        self.extra_health.update(self.dev.counters())
        self.extra_health["clock_rate_ppm"] = (self.dev.clock.rate - 1.0) * 1e6

    def on_config(self, new: XsensConfig) -> None:  # type: ignore[override]
        raise ConfigRejectedError("device settings apply at connect: restart the node")

    def on_stop(self) -> None:
        self._health()
        self.dev.disconnect()


NODE = XsensImu

if __name__ == "__main__":
    run_node(NODE)
