"""MAVLink IMU node (PX4, ArduPilot): params ``mavlink`` (duav.devices.mavlink.MavlinkConfig).

HIGHRES_IMU (or SCALED_IMU) body FRD into the IMU frame FLU, ATTITUDE_QUATERNION (FRD ->
NED) into w (north, west, up), stamps from the vehicle's clock (drift fit or TIMESYNC).
Publishes ``ImuSample`` on ``imu`` like drone_sim; the shared loop is nodes/_imu_driver.py.
"""

from __future__ import annotations

from duav.runtime.node import run_node
from nodes._imu_driver import ImuDriverNode


class MavlinkImuNode(ImuDriverNode):
    """A flight controller's IMU and attitude over UDP, TCP or serial."""

    DEVICE = "mavlink"

    def describe(self) -> str:
        c = self.config.mavlink
        return (f"{c.url}, system {self.dev.target_system}, {c.imu_message} at "
                f"{c.imu_rate_hz} Hz, time by {c.time_sync}")

    def _health(self) -> None:
        super()._health()
        c = self.config.mavlink
        rate = self.dev.timesync.rate if c.time_sync == "timesync" else self.dev.clock.rate
        self.extra_health["clock_rate_ppm"] = (rate - 1.0) * 1e6


NODE = MavlinkImuNode

if __name__ == "__main__":
    run_node(NODE)
