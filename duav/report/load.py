"""Read a duav MCAP recording into arrays per message type (one pass, images skipped).

Message types are recognised from each payload's header, not from key names, so a
recording of any graph prefix (or with several estimators on different keys) loads.
Times are seconds since the recording's first log time (``t0_ns``), taken from each
message's ``stamp_ns`` (the measurement time).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from duav.geometry import is_transform
from duav.runtime.recording import RecordingStats, iter_recording
from schemas import DecodeError, decode
from schemas.codec import decode_header

#: types the report reads; the others (images, IMU samples...) are only counted
WANTED = frozenset({"Estimate", "SimDrone", "MarkerDetection", "StrategyState", "ArmState",
                    "SimArm", "Health", "Event", "Setpoint"})
MAX_TRACES_PER_KEY = 200_000


@dataclass
class EstimateSeries:
    key: str
    estimator: str = ""
    t: list[float] = field(default_factory=list)
    g_T_m: list[np.ndarray] = field(default_factory=list)
    cov: list[np.ndarray] = field(default_factory=list)
    reliable: list[bool] = field(default_factory=list)
    vision_age_s: list[float] = field(default_factory=list)


@dataclass
class TruthSeries:
    key: str
    t: list[float] = field(default_factory=list)
    g_T_m: list[np.ndarray] = field(default_factory=list)
    occluded: list[bool] = field(default_factory=list)


@dataclass
class DetectionSeries:
    key: str
    t: list[float] = field(default_factory=list)
    ok: list[bool] = field(default_factory=list)
    reason: list[str] = field(default_factory=list)


@dataclass
class StrategySeries:
    key: str
    t: list[float] = field(default_factory=list)
    strategy: list[str] = field(default_factory=list)
    previous: list[str] = field(default_factory=list)
    reason: list[str] = field(default_factory=list)
    catches: list[tuple[float, dict[str, Any]]] = field(default_factory=list)


@dataclass
class ArmSeries:
    """ArmState (measured) or SimArm (truth) -- ``source`` says which."""

    key: str
    source: str
    t: list[float] = field(default_factory=list)
    g_T_h: list[np.ndarray] = field(default_factory=list)
    quality: list[int] = field(default_factory=list)
    remote_state: list[str] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)  # the last message's
    reply_latency_us: dict[str, list[float]] = field(default_factory=dict)
    latency_hist_us: dict[str, int] = field(default_factory=dict)  # SimArm, the last one


@dataclass
class HealthSeries:
    node: str
    t: list[float] = field(default_factory=list)
    rss_mb: list[float] = field(default_factory=list)
    anon_mb: list[float] = field(default_factory=list)  # the node's own memory; 0: not reported
    cpu_pct: list[float] = field(default_factory=list)
    last_extra: dict[str, Any] = field(default_factory=dict)  # the last health's ``extra``


@dataclass
class Run:
    path: Path
    stats: RecordingStats
    t0_ns: int = 0
    duration_s: float = 0.0
    key_types: dict[str, str] = field(default_factory=dict)
    decode_errors: dict[str, int] = field(default_factory=dict)
    estimates: dict[str, EstimateSeries] = field(default_factory=dict)
    truth: TruthSeries | None = None
    detections: dict[str, DetectionSeries] = field(default_factory=dict)
    strategy: StrategySeries | None = None
    arm: ArmSeries | None = None
    sim_arm: ArmSeries | None = None
    health: dict[str, HealthSeries] = field(default_factory=dict)
    setpoints: dict[str, tuple[list[float], list[np.ndarray]]] = field(default_factory=dict)
    traces: dict[str, list[dict[str, int]]] = field(default_factory=dict)
    events: list[tuple[float, str, str, str, dict[str, Any]]] = field(default_factory=list)

    def sec(self, stamp_ns: int) -> float:
        return (stamp_ns - self.t0_ns) / 1e9


def load_run(path: str | Path, keys: Iterable[str] | None = None) -> Run:
    """One pass over the recording (raises ``RecordingError`` if it is not MCAP)."""
    stats = RecordingStats()
    run = Run(Path(path), stats)
    first = last = None
    for key, log_ns, _pub_ns, payload in iter_recording(path, keys, stats):
        if first is None:
            first = log_ns
            run.t0_ns = log_ns
        last = log_ns
        try:
            header, _ = decode_header(payload)
        except DecodeError:
            run.decode_errors[key] = run.decode_errors.get(key, 0) + 1
            continue
        tname = str(header.get("_t"))
        run.key_types.setdefault(key, tname)
        if tname not in WANTED:
            continue
        try:
            msg = decode(payload)
        except DecodeError:
            run.decode_errors[key] = run.decode_errors.get(key, 0) + 1
            continue
        _add(run, key, tname, msg)
    if first is not None and last is not None:
        run.duration_s = (last - first) / 1e9
    return run


def _add(run: Run, key: str, tname: str, m: Any) -> None:
    t = run.sec(m.stamp_ns)
    if m.trace:
        tr = run.traces.setdefault(key, [])
        if len(tr) < MAX_TRACES_PER_KEY:
            tr.append(dict(m.trace))
    if tname == "Estimate":
        e = run.estimates.setdefault(key, EstimateSeries(key, m.estimator))
        e.t.append(t)
        e.g_T_m.append(np.array(m.g_T_m))
        e.cov.append(np.array(m.cov))
        e.reliable.append(bool(m.reliable))
        e.vision_age_s.append(float(m.vision_age_s))
    elif tname == "SimDrone":
        if run.truth is None:
            run.truth = TruthSeries(key)
        if run.truth.key == key:
            run.truth.t.append(t)
            run.truth.g_T_m.append(np.array(m.g_T_m))
            run.truth.occluded.append(bool(m.occluded))
    elif tname == "MarkerDetection":
        d = run.detections.setdefault(key, DetectionSeries(key))
        d.t.append(t)
        d.ok.append(bool(m.ok))
        d.reason.append(m.reason)
    elif tname == "StrategyState":
        if run.strategy is None:
            run.strategy = StrategySeries(key)
        s = run.strategy
        s.t.append(t)
        s.strategy.append(m.strategy)
        s.previous.append(m.previous)
        s.reason.append(m.reason)
        if m.catch and (not s.catches or s.catches[-1][1] != m.catch):
            s.catches.append((t, dict(m.catch)))
    elif tname in ("ArmState", "SimArm"):
        attr = "arm" if tname == "ArmState" else "sim_arm"
        a = getattr(run, attr)
        if a is None:
            a = ArmSeries(key, tname)
            setattr(run, attr, a)
        if a.key != key:
            return
        a.counters = dict(m.counters)
        if not is_transform(m.g_T_h, tol=1e-3):
            return  # before the first MSR datagram the measured pose is all zeros
        a.t.append(t)
        a.g_T_h.append(np.array(m.g_T_h))
        a.quality.append(int(m.quality))
        a.counters = dict(m.counters)
        if tname == "ArmState":
            a.remote_state.append(m.remote_state)
            for k, v in m.reply_latency_us.items():
                a.reply_latency_us.setdefault(k, []).append(float(v))
        elif m.latency_hist_us:
            a.latency_hist_us = dict(m.latency_hist_us)
    elif tname == "Health":
        h = run.health.setdefault(m.node, HealthSeries(m.node))
        h.t.append(t)
        h.rss_mb.append(float(m.rss_mb))
        h.anon_mb.append(float(m.rss_anon_mb))
        h.cpu_pct.append(float(m.cpu_pct))
        h.last_extra = dict(m.extra)
    elif tname == "Setpoint":
        ts, ps = run.setpoints.setdefault(key, ([], []))
        ts.append(t)
        ps.append(np.array(m.g_T_s))
    elif tname == "Event":
        run.events.append((t, m.node, m.level, m.text, dict(m.data)))


def positions(poses: list[np.ndarray]) -> np.ndarray:
    """(N, 3) translations of a list of 4x4 poses."""
    if not poses:
        return np.zeros((0, 3))
    return np.stack(poses)[:, :3, 3]
