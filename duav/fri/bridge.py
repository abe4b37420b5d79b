"""The bridge side of the FRI shared memory, without any transport.

:class:`ArmRing` follows the realtime loop's arm-state ring: it reads every record (so the
reply-latency histogram and the counters see every cycle), keeps the newest one, and tells
whether the loop's heartbeat is fresh.  :func:`arm_state_fields` maps a record onto the
fields of the ``ArmState`` message.  ``nodes/fri_bridge.py`` wraps this with Zenoh.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from duav.fri import codec as C  # noqa: N812
from duav.fri.remote import RemoteState
from duav.fri.shm import ARM_INDEX, LINK_COUNTERS, ArmState, FriShm

MODES = {"joint_position": int(C.ControlMode.JOINT_POSITION),
         "cart_impedance": int(C.ControlMode.CART_IMPEDANCE),
         "joint_impedance": int(C.ControlMode.JOINT_IMPEDANCE)}
KRL_REQUEST = {"monitor": int(C.KrlRequest.MONITOR), "command": int(C.KrlRequest.COMMAND),
               "close": int(C.KrlRequest.CLOSE)}
COUNTERS = (*(name for name, _attr in LINK_COUNTERS), "krc_miss_counter")
HIST_BIN_US = 10.0
HIST_BINS = 500  # 0..5 ms, last bin = overflow


def _T(v: tuple[float, ...]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :] = np.asarray(v, dtype=float).reshape(3, 4)
    return T


class ArmRing:
    """Reader of the loop's arm-state ring (call :meth:`poll` periodically)."""

    def __init__(self, shm: FriShm) -> None:
        self.shm = shm
        self.next_index = 0
        self.latest: ArmState | None = None
        self.new_since_publish = False
        self.lost = 0
        self.records = 0
        self.hist = np.zeros(HIST_BINS, dtype=np.int64)
        self._last_write_count = -1
        self._last_change_ns = 0

    def poll(self, now_ns: int, heartbeat_timeout_s: float) -> bool:
        """Read new records; return True while the loop has written within the timeout."""
        recs, self.next_index, lost = self.shm.read_since(self.next_index)
        self.lost += lost
        if recs:
            self.records += len(recs)
            lat = np.fromiter((r[_LAT] for r in recs), dtype=float, count=len(recs))
            lat = lat[lat > 0]
            if lat.size:
                bins = np.minimum((lat / HIST_BIN_US).astype(np.int64), HIST_BINS - 1)
                np.add.at(self.hist, bins, 1)
            self.latest = ArmState.from_values(recs[-1])
            self.new_since_publish = True
        wc = self.shm.write_count
        if wc != self._last_write_count:
            self._last_write_count = wc
            self._last_change_ns = now_ns
        return wc > 0 and now_ns - self._last_change_ns < heartbeat_timeout_s * 1e9

    def percentile_us(self, q: float) -> float:
        total = int(self.hist.sum())
        if total == 0:
            return float("nan")
        k = int(np.searchsorted(np.cumsum(self.hist), q / 100.0 * total))
        return (k + 1) * HIST_BIN_US

    def health(self) -> dict[str, Any]:
        return {"records": self.records, "ring_lost": self.lost,
                "reply_p50_us": self.percentile_us(50), "reply_p99_us": self.percentile_us(99),
                "reply_p999_us": self.percentile_us(99.9)}


_LAT = ARM_INDEX["latency_us"]  # position in the flat record tuple


def arm_state_fields(rec: ArmState, ring: ArmRing) -> dict[str, Any]:
    """Fields of the ``ArmState`` message for one ring record."""
    counters = {k: int(getattr(rec, k)) for k in COUNTERS}
    counters["ring_lost"] = ring.lost
    try:
        rstate = RemoteState(rec.remote_state).name
    except ValueError:
        rstate = str(rec.remote_state)
    return {
        "g_T_h": _T(rec.msr_g_T_h), "g_T_h_cmd": _T(rec.cmd_g_T_h),
        "joints": np.asarray(rec.msr_q, dtype=float), "fri_state": int(rec.fri_state),
        "quality": int(rec.quality), "remote_state": rstate, "power": int(rec.power),
        "krc_seq": int(rec.msr_seq), "counters": counters,
        "reply_latency_us": {"last": float(rec.latency_us), "max": float(rec.latency_max_us),
                             "p50": ring.percentile_us(50), "p99": ring.percentile_us(99),
                             "p99.9": ring.percentile_us(99.9)},
    }
