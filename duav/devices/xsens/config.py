"""Configuration of the Xsens MT driver (validated where the graph is loaded)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from duav.devices.mounting import MountingConfig

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


class XsensConfig(BaseModel):
    """An Xsens MT on a serial port.

    ``protocol``: ``mtdata`` for the legacy MTi/MTx (the thesis's MTi-28: calibrated
    accelerometer and gyro, quaternion, sample counter) or ``mtdata2`` for MTi-1/10/100/600
    (Acceleration, RateOfTurn, Quaternion, SampleTimeFine, PacketCounter).
    """

    model_config = ConfigDict(extra="forbid")
    port: str = Field(default="/dev/ttyUSB0", description="serial device (udev: /dev/xsens)")
    baud: int = Field(default=115200, description="serial baud rate (the device's setting)")
    protocol: Literal["mtdata", "mtdata2"] = "mtdata"
    rate_hz: int = Field(default=100, ge=1, le=512, description="output rate")
    configure: bool = Field(default=True, description="send the output configuration; "
                            "false: use what the device has stored (read it back)")
    mounting: MountingConfig = Field(default_factory=MountingConfig,
                                     description="sensor (casing) axes in the IMU frame FLU")
    latency_s: float = Field(default=0.0, ge=0.0, le=0.1,
                             description="device processing delay before output, subtracted "
                             "from the stamps (the wire time of each frame is subtracted "
                             "from the baud rate)")
    clock_window_s: float = Field(default=30.0, gt=1.0, le=600.0,
                                  description="window of the device-clock drift fit")
    reply_timeout_s: float = Field(default=1.0, gt=0.0, le=10.0)
    retries: int = Field(default=3, ge=1, le=20)

    @model_validator(mode="after")
    def _check(self) -> XsensConfig:
        if self.baud not in BAUD_RATES:
            raise ValueError(f"baud {self.baud} is not an Xsens rate; allowed: {BAUD_RATES}")
        if self.protocol == "mtdata" and 115200 % self.rate_hz:
            # legacy rate = 115200 / period; keep the period an integer number of ticks
            raise ValueError(f"rate_hz {self.rate_hz}: the legacy MTData period is "
                             "115200/rate ticks and must be an integer (e.g. 50, 100, 120, "
                             "128, 200, 256, 400, 512)")
        return self
