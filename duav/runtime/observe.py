"""A read-only observer of a running graph for long runs (``python -m duav.bench soak``).

Connects to the graph's Zenoh endpoint as a client and keeps time-stamped samples (seconds
on ``time.monotonic()``) that a caller slices into windows:

* ``health[node]``: (t, rss_mb, drops + decode errors, the health ``extra``, ``counts``) once
  a second;
* ``memory[node]``: (t, rss_mb, anon_mb, shmem_mb) from the same health messages: resident,
  the node's own (what a leak grows) and shared-memory pages (:mod:`duav.runtime.procmem`);
* ``cycles``: a :class:`~duav.sim.cycles.CycleLog` of the strategy states, every catch
  attempt judged against the simulation truth latest at its arrival (the drone held by the
  grabber, the true flange-marker distance);
* ``pss``: (t, {node: proportional set size [MB]}) every ``pss_period_s`` (0: off), read from
  ``/proc/<pid>/smaps_rollup`` of the pids the nodes' health names -- what the graph holds
  together, each shared page counted once (the observer on the graph's machine only);
* ``vision_ms``: (t, image arrival -> detection published [ms], detector's own process_ms);
* ``fusion_ms``: (t, vision arrival at fusion -> first estimate that contains it [ms]);
* ``seq_gaps[key]``: messages missing in the per-publisher ``seq`` of the keys observed.

Estimates arrive at IMU rate: only their msgpack header is read (no arrays).
"""

from __future__ import annotations

import threading
import time
from typing import Any

from duav.runtime.procmem import read_pss
from duav.runtime.zsession import open_session
from duav.sim.cycles import CycleLog
from duav.strategy.catch import catch_error
from schemas import DecodeError, Health, MarkerDetection, SimArm, SimDrone, StrategyState, decode
from schemas.codec import decode_header


class GraphObserver:
    """Subscribes to ``<prefix>/...`` through ``connect`` (e.g. ``tcp/127.0.0.1:7447``)."""

    def __init__(self, connect: str, prefix: str = "duav",
                 extra: dict[str, Any] | None = None, pss_period_s: float = 0.0,
                 pss_pids: dict[str, int] | None = None) -> None:
        # ``pss_pids``: more processes to sample beside the nodes, e.g. {"launcher": pid}
        # ``extra``: the session's security config (the monitor role suffices: it only reads)
        self.session = open_session("client", (), [connect], extra=extra)
        self.t0 = time.monotonic()
        self._lock = threading.Lock()
        self.health: dict[str, list[tuple[float, float, int, dict[str, Any], dict[str, int]]]] = {}
        self.memory: dict[str, list[tuple[float, float, float, float]]] = {}
        self.pss: list[tuple[float, dict[str, float]]] = []
        self._pids: dict[str, int] = dict(pss_pids or {})
        self._closed = threading.Event()
        self.cycles = CycleLog()
        self.vision_ms: list[tuple[float, float, float]] = []
        self.fusion_ms: list[tuple[float, float]] = []
        self.seq_gaps: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._truth_raw: bytes | None = None
        self._arm_raw: bytes | None = None
        self._fusion_rx_seen = 0
        p = prefix
        s = self.session
        self._subs = [
            s.declare_subscriber(f"{p}/health/*", self._on_health),
            s.declare_subscriber(f"{p}/strategy/state", self._on_strategy),
            s.declare_subscriber(f"{p}/sim/drone", self._on_truth),
            s.declare_subscriber(f"{p}/sim/arm", self._on_arm),
            s.declare_subscriber(f"{p}/vision/marker", self._on_marker),
            s.declare_subscriber(f"{p}/fusion/estimate", self._on_estimate),
        ]
        self._pss_thread: threading.Thread | None = None
        if pss_period_s > 0:
            self._pss_thread = threading.Thread(target=self._sample_pss, args=(pss_period_s,),
                                                name="observer-pss", daemon=True)
            self._pss_thread.start()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def close(self) -> None:
        self._closed.set()
        if self._pss_thread is not None:
            self._pss_thread.join(timeout=5.0)
        for sub in self._subs:
            sub.undeclare()
        self.session.close()

    def _gap(self, key: str, seq: int) -> None:
        last = self._seq.get(key)
        if last is not None and seq > last + 1:
            self.seq_gaps[key] = self.seq_gaps.get(key, 0) + seq - last - 1
        self._seq[key] = seq

    def _on_health(self, sample: Any) -> None:
        try:
            h = decode(sample.payload.to_bytes(), Health)
        except DecodeError:
            return
        bad = sum(h.drops.values()) + sum(h.decode_errors.values())
        with self._lock:
            t = self.now()
            self.health.setdefault(h.node, []).append(
                (t, h.rss_mb, bad, dict(h.extra), dict(h.counts)))
            self.memory.setdefault(h.node, []).append(
                (t, h.rss_mb, h.rss_anon_mb, h.rss_shmem_mb))
            self._pids[h.node] = h.pid

    def _sample_pss(self, period_s: float) -> None:
        while not self._closed.wait(period_s):
            with self._lock:
                pids = dict(self._pids)
            got: dict[str, float] = {}
            for node, pid in pids.items():
                try:
                    got[node] = read_pss(pid).pss_mb
                except OSError:  # gone (restarting), or not on this machine
                    continue
            if got:
                with self._lock:
                    self.pss.append((self.now(), got))

    def _on_truth(self, sample: Any) -> None:
        self._truth_raw = raw = sample.payload.to_bytes()
        try:
            held = bool(decode_header(raw)[0].get("attached", False))
        except DecodeError:
            return
        with self._lock:
            self.cycles.on_truth(held)  # the grabber's physics: the last grab held the drone

    def _on_arm(self, sample: Any) -> None:
        self._arm_raw = sample.payload.to_bytes()

    def _judge(self) -> dict[str, Any] | None:
        try:
            if self._truth_raw is None or self._arm_raw is None:
                return None
            d = decode(self._truth_raw, SimDrone)
            a = decode(self._arm_raw, SimArm)
        except DecodeError:
            return None
        return {"attached": d.attached, "grabber": d.grabber,
                "pos_err_m": catch_error(a.g_T_h, d.g_T_m)[0]}

    def _on_strategy(self, sample: Any) -> None:
        try:
            m = decode(sample.payload.to_bytes(), StrategyState)
        except DecodeError:
            return
        judged = self._judge()
        with self._lock:
            self._gap("strategy/state", m.seq)
            self.cycles.on_state(self.now(), m.strategy, m.reason, m.catch, judged)

    def _on_marker(self, sample: Any) -> None:
        try:
            m = decode(sample.payload.to_bytes(), MarkerDetection)
        except DecodeError:
            return
        tr = m.trace
        with self._lock:
            self._gap("vision/marker", m.seq)
            if "image_rx" in tr and "detection" in tr:
                self.vision_ms.append((self.now(), (tr["detection"] - tr["image_rx"]) / 1e6,
                                       float(m.process_ms)))

    def _on_estimate(self, sample: Any) -> None:
        try:
            head, _ = decode_header(sample.payload.to_bytes())
        except DecodeError:
            return
        tr = head.get("trace") or {}
        with self._lock:
            seq = head.get("seq")
            if isinstance(seq, int):
                self._gap("fusion/estimate", seq)
            rx, est = tr.get("fusion_rx"), tr.get("estimate")
            if isinstance(rx, int) and isinstance(est, int) and rx != self._fusion_rx_seen:
                self._fusion_rx_seen = rx
                self.fusion_ms.append((self.now(), (est - rx) / 1e6))

    def snapshot(self) -> dict[str, Any]:
        """Copies of the samples so far (safe to read while the graph runs)."""
        with self._lock:
            return {"health": {k: list(v) for k, v in self.health.items()},
                    "memory": {k: list(v) for k, v in self.memory.items()},
                    "pss": list(self.pss),
                    "attempts": list(self.cycles.attempts), "cycles": list(self.cycles.cycles),
                    "vision_ms": list(self.vision_ms), "fusion_ms": list(self.fusion_ms),
                    "seq_gaps": dict(self.seq_gaps)}
