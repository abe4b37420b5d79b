"""Reconnect bookkeeping shared by the device nodes: when to retry, what was counted."""

from __future__ import annotations

import time
from collections.abc import Callable

from duav.devices.errors import DeviceError


class Reconnector:
    """Counts a device's losses and retries ``connect`` every ``period_s`` until it works.

    ``counts``: ``disconnects``, ``reconnects``, ``reconnect_failures``.  The methods return
    a line worth logging (or None), so the node decides how to report it.
    """

    def __init__(self, name: str, connect: Callable[[], None], disconnect: Callable[[], None],
                 period_s: float) -> None:
        self.name = name
        self._connect = connect
        self._disconnect = disconnect
        self.period_s = period_s
        self.counts = {"disconnects": 0, "reconnects": 0, "reconnect_failures": 0}
        self._retry_at = 0.0

    def lost(self, exc: DeviceError) -> str:
        self._disconnect()
        self.counts["disconnects"] += 1
        self._retry_at = time.monotonic() + self.period_s
        return f"{self.name} lost: {exc}; retrying every {self.period_s} s"

    def poll(self, idle_s: float = 0.005) -> str | None:
        """Try to reconnect if it is time (else sleep ``idle_s``)."""
        if time.monotonic() < self._retry_at:
            time.sleep(idle_s)
            return None
        try:
            self._connect()
        except DeviceError as exc:
            self.counts["reconnect_failures"] += 1
            self._retry_at = time.monotonic() + self.period_s
            n = self.counts["reconnect_failures"]
            return f"{self.name} reconnect failed ({n}): {exc}" if n in (1, 10, 100, 1000) else None
        self.counts["reconnects"] += 1
        return f"{self.name} reconnected"
