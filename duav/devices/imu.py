"""The IMU driver nodes' shared config: one graph entry describes both devices, and the
node's ``run:`` line (``xsens_imu`` or ``mavlink_imu``) chooses which one is used."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from duav.devices.mavlink.config import MavlinkConfig
from duav.devices.xsens.config import XsensConfig


class ImuDriverConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    xsens: XsensConfig = Field(default_factory=XsensConfig)
    mavlink: MavlinkConfig = Field(default_factory=MavlinkConfig)
    reconnect_period_s: float = Field(default=1.0, gt=0.0, le=60.0)


def open_device(kind: Literal["xsens", "mavlink"], cfg: ImuDriverConfig) -> object:
    """The (unconnected) device for ``kind``; both offer connect/read/disconnect/counters."""
    if kind == "xsens":
        from duav.devices.xsens.device import XsensMT

        return XsensMT(cfg.xsens)
    from duav.devices.mavlink.device import MavlinkImu

    return MavlinkImu(cfg.mavlink)
