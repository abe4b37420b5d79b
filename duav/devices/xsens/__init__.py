"""Xsens MT over serial (Xbus): legacy MTData (MTi-28) and MTData2 (MTi-1/10/100/600)."""

from duav.devices.xsens.config import XsensConfig
from duav.devices.xsens.device import ImuReading, XsensMT

__all__ = ["ImuReading", "XsensConfig", "XsensMT"]
