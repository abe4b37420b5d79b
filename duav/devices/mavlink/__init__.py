"""MAVLink IMU (pymavlink): HIGHRES_IMU or SCALED_IMU plus ATTITUDE_QUATERNION."""

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 framing

from duav.devices.mavlink.config import MavlinkConfig  # noqa: E402
from duav.devices.mavlink.device import MavlinkImu, TimesyncFit  # noqa: E402

__all__ = ["MavlinkConfig", "MavlinkImu", "TimesyncFit"]
