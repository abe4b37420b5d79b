"""Configuration of the MAVLink IMU driver (PX4 or ArduPilot, over UDP, TCP or serial)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from duav.devices.mounting import MountingConfig


class MavlinkConfig(BaseModel):
    """A flight controller's IMU and attitude over MAVLink.

    ``url`` is a pymavlink connection string: ``udpin:0.0.0.0:14550`` (listen; the vehicle
    sends to us), ``udpout:HOST:PORT``, ``tcp:HOST:5760``, or a serial device
    (``/dev/ttyACM0``, with ``baud``).  The body frame FRD is turned into FLU and the NED
    attitude into duav's world frame w (north, west, up); ``mounting`` then rotates the
    flight controller's FLU body into the IMU frame ``i`` if it is mounted rotated.
    """

    model_config = ConfigDict(extra="forbid")
    url: str = "udpin:0.0.0.0:14550"
    baud: int = Field(default=57600, ge=9600, le=3_000_000, description="serial only")
    imu_message: Literal["HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3",
                         "RAW_IMU"] = "HIGHRES_IMU"
    imu_rate_hz: float = Field(default=200.0, gt=0.0, le=1000.0)
    attitude_rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    request_rates: bool = Field(default=True,
                                description="send MAV_CMD_SET_MESSAGE_INTERVAL for both")
    time_sync: Literal["fit", "timesync"] = Field(
        default="fit", description="fit: drift fit of device time against arrival; "
        "timesync: TIMESYNC round trips (PX4, ArduPilot)")
    timesync_period_s: float = Field(default=0.2, gt=0.0, le=10.0)
    source_system: int = Field(default=255, ge=1, le=255)
    source_component: int = Field(default=191, ge=0, le=255,
                                  description="191 = MAV_COMP_ID_ONBOARD_COMPUTER")
    target_component: int = Field(default=1, ge=0, le=255)
    heartbeat_timeout_s: float = Field(default=5.0, gt=0.0, le=60.0)
    mounting: MountingConfig = Field(default_factory=MountingConfig,
                                     description="flight controller FLU axes in the IMU frame")
    latency_s: float = Field(default=0.0, ge=0.0, le=0.2,
                             description="known delay from sample to send, subtracted")
    clock_window_s: float = Field(default=30.0, gt=1.0, le=600.0)
    max_attitude_age_s: float = Field(default=0.1, gt=0.0, le=2.0,
                                      description="older attitude: the sample is dropped")
