"""Xsens MT IMU node (serial, Xbus): params ``xsens`` (see duav.devices.xsens.XsensConfig).

Publishes ``ImuSample`` on ``imu`` like drone_sim; the shared driver loop, reconnects and
counters are in ``nodes/_imu_driver.py``.
"""

from __future__ import annotations

from duav.runtime.node import run_node
from nodes._imu_driver import ImuDriverNode


class XsensImu(ImuDriverNode):
    """An Xsens MTi-28 (legacy MTData) or MTi-1/600 (MTData2) on a serial port."""

    DEVICE = "xsens"

    def describe(self) -> str:
        c = self.config.xsens
        self.extra_health["clock_rate_ppm"] = 0.0
        return (f"{c.protocol} on {c.port}, device id {self.dev.device_id or 0:08X}, "
                f"{c.rate_hz} Hz")

    def _health(self) -> None:
        super()._health()
        self.extra_health["clock_rate_ppm"] = (self.dev.clock.rate - 1.0) * 1e6


NODE = XsensImu

if __name__ == "__main__":
    run_node(NODE)
