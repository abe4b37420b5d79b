"""Typed device errors (one base class, so a node can catch every device failure at once)."""

from __future__ import annotations


class DeviceError(RuntimeError):
    """Base of every device error; the message names the device and what to check."""


class DeviceNotFoundError(DeviceError):
    """The device path or index does not exist or cannot be opened (permissions, unplugged)."""


class DeviceNotConnectedError(DeviceError):
    """An operation needs a connected device and there is none (call ``connect()`` first)."""


class DeviceAlreadyConnectedError(DeviceError):
    """``connect()`` was called twice."""


class DeviceTimeoutError(DeviceError):
    """The device did not answer in time (wrong baud rate, wrong port, wrong protocol?)."""


class DeviceProtocolError(DeviceError):
    """The device answered something the protocol does not allow (an Error message, a NAK)."""


class CalibrationMissingError(DeviceError):
    """A calibration the device needs is missing or does not match the device."""
