"""Mission progress for the launcher's status line and summary.

Listens (read-only) to the strategy state, the fused estimate, simulation truth and
the arm state, and reports: the strategy and its last transition reason, the
tracking error of the estimate against truth (in simulation), the FRI quality and
missed cycles, and catch outcomes.  Keys that do not exist in a graph simply never
arrive, so the same code serves every graph.
"""

from __future__ import annotations

import bisect
import collections
import math
import threading
import time
from typing import Any

import numpy as np

from duav.sim.cycles import CycleLog
from duav.strategy.catch import catch_error
from schemas import ArmState, DecodeError, Estimate, SimArm, SimDrone, StrategyState, decode
from schemas.codec import decode_header

#: the grabber's tolerance the truth judges a grab against (thesis: 1 cm, 5 deg)
TRUTH_TOL_M = 0.01
TRUTH_TOL_RAD = math.radians(5.0)


def _truth_error(c: dict[str, Any], sep: str = ", ") -> str:
    """The truth's docking error of a judged grab, or why it has none: the truth or the arm
    had no sample within 50 ms of the grab's stamp (a gap on a loaded machine), and the grab
    was judged only by the drone being held afterwards."""
    if "truth_pos_err_mm" in c:
        return f"{c['truth_pos_err_mm']} mm{sep}{c.get('truth_ang_err_deg', math.nan)} deg"
    return "held" if c.get("truth_attached") else "no truth at the grab's stamp"


class Progress:
    def __init__(self, session: Any, prefix: str) -> None:
        self._lock = threading.Lock()
        self.strategy = ""
        self.reason = ""
        self.transitions: list[tuple[float, str, str]] = []
        self.catches: list[dict[str, Any]] = []
        self.err_mm: list[float] = []
        self.reliable = False
        self.quality = -1
        self.remote_state = ""
        self.misses = 0
        self.fri_counters: dict[str, int] = {}
        self._t0 = time.monotonic()
        self._subs = [
            session.declare_subscriber(f"{prefix}/strategy/state", self._on_strategy),
            session.declare_subscriber(f"{prefix}/fusion/estimate", self._on_estimate),
            session.declare_subscriber(f"{prefix}/sim/drone", self._on_truth),
            session.declare_subscriber(f"{prefix}/arm/state", self._on_arm),
            session.declare_subscriber(f"{prefix}/sim/arm", self._on_sim_arm),
        ]
        self._est_n = 0
        # ~2 s of raw truth (drone, arm) to judge a grab at its own stamp
        self._truth_hist: collections.deque[tuple[int, bytes]] = collections.deque(maxlen=500)
        self._arm_hist: collections.deque[tuple[int, bytes]] = collections.deque(maxlen=500)
        self.mission_complete = False
        self.cycles = CycleLog()
        self._n_printed = 0

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()

    def _on_strategy(self, sample: Any) -> None:
        try:
            m = decode(sample.payload.to_bytes(), StrategyState)
        except DecodeError:
            return
        with self._lock:
            if m.strategy != self.strategy:
                self.transitions.append((time.monotonic() - self._t0, m.strategy, m.reason))
                if (m.strategy in ("idle", "spot") and self.strategy == "catch"
                        and "success" in m.reason):
                    self.mission_complete = True
            truth, arm = self.truth, self.sim_arm
            judged = None
            if truth is not None and arm is not None:
                judged = {"attached": truth.attached, "grabber": truth.grabber,
                          "pos_err_m": catch_error(arm.g_T_h, truth.g_T_m)[0]}
            self.cycles.on_state(time.monotonic() - self._t0, m.strategy, m.reason, m.catch,
                                 judged)
            self.strategy, self.reason = m.strategy, m.reason
            if m.catch and not any(c.get("stamp_ns") == m.catch.get("stamp_ns")
                                   for c in self.catches):
                c = dict(m.catch)
                stamp = c.get("stamp_ns")
                truth = self._at(self._truth_hist, stamp, SimDrone)
                arm = self._at(self._arm_hist, stamp, SimArm)
                if truth is not None and arm is not None:
                    # Judged against simulation truth at the grab's own stamp (the
                    # grabber's tolerance: 1 cm, 5 deg)
                    pe, ae = catch_error(arm.g_T_h, truth.g_T_m)
                    c["truth_pos_err_mm"] = round(pe * 1e3, 2)
                    c["truth_ang_err_deg"] = round(float(np.degrees(ae)), 2)
                    geo = pe <= TRUTH_TOL_M and ae <= TRUTH_TOL_RAD
                    # with the grabber's physics a grab is judged by the drone being held
                    # (upgraded in _on_truth when the attach arrives after this state)
                    # The drone can be held before this state arrives (its attach message
                    # overtook the strategy's): then the latest truth already says so, and
                    # no rising edge will come to upgrade the grab in _on_truth.
                    held = bool(truth.attached or (
                        c.get("grabbed") and self.truth is not None and self.truth.attached))
                    c["truth_success"] = bool(held or (
                        geo and not (truth.grabber and c.get("grabbed"))))
                    c["truth_attached"] = held
                self.catches.append(c)
                print(f"[mission] catch {'SUCCESS' if c.get('success') else 'FAILED'}: "
                      f"{c.get('reason')}"
                      + (f"; against truth {c['truth_pos_err_mm']} mm, "
                         f"{c['truth_ang_err_deg']} deg" if "truth_pos_err_mm" in c else ""),
                      flush=True)

    @staticmethod
    def _at(hist: collections.deque[tuple[int, bytes]], stamp_ns: Any, cls: Any) -> Any:
        """The message of ``hist`` nearest ``stamp_ns`` (within 50 ms), decoded, or None."""
        # A Zenoh thread appends to ``hist`` meanwhile: search a snapshot (one C call,
        # atomic under the GIL; a Python-level walk of the deque itself can raise
        # "deque mutated during iteration" and lose the catch's verdict)
        snap = tuple(hist)
        if not isinstance(stamp_ns, int) or not snap:
            return None
        ts = [t for t, _ in snap]
        i = bisect.bisect_left(ts, stamp_ns)
        best = min((j for j in (i - 1, i) if 0 <= j < len(ts)),
                   key=lambda j: abs(ts[j] - stamp_ns))
        if abs(ts[best] - stamp_ns) > 50_000_000:
            return None
        try:
            return decode(snap[best][1], cls)
        except DecodeError:
            return None

    # Truth arrives at 100-250 Hz: keep the raw bytes, decode only when needed.
    def _on_truth(self, sample: Any) -> None:
        raw = sample.payload.to_bytes()
        self._truth_raw = raw
        self._truth_hist.append((time.time_ns(), raw))
        try:
            held = bool(decode_header(raw)[0].get("attached", False))
        except DecodeError:
            return
        with self._lock:
            if self.cycles.on_truth(held):  # the last grab held the drone: a catch
                last = next((c for c in reversed(self.catches) if c.get("grabbed")), None)
                if last is not None:
                    last["truth_success"] = last["truth_attached"] = True

    @property
    def truth(self) -> SimDrone | None:
        raw = getattr(self, "_truth_raw", None)
        try:
            return decode(raw, SimDrone) if raw else None
        except DecodeError:
            return None

    @property
    def sim_arm(self) -> SimArm | None:
        raw = getattr(self, "_sim_arm_raw", None)
        try:
            return decode(raw, SimArm) if raw else None
        except DecodeError:
            return None

    def _on_estimate(self, sample: Any) -> None:
        self._est_n += 1
        if self._est_n % 10:
            return
        try:
            e = decode(sample.payload.to_bytes(), Estimate)
        except DecodeError:
            return
        truth = self.truth
        with self._lock:
            self.reliable = e.reliable
            if truth is not None and e.reliable and abs(truth.stamp_ns - e.stamp_ns) < 20_000_000:
                err = float(np.linalg.norm(e.g_T_m[:3, 3] - truth.g_T_m[:3, 3])) * 1e3
                self.err_mm.append(err)
                if len(self.err_mm) > 100_000:
                    del self.err_mm[:50_000]

    def _on_sim_arm(self, sample: Any) -> None:
        raw = sample.payload.to_bytes()
        self._sim_arm_raw = raw
        self._arm_hist.append((time.time_ns(), raw))

    def _on_arm(self, sample: Any) -> None:
        self._arm_n = getattr(self, "_arm_n", 0) + 1
        if self._arm_n % 25:  # 250 Hz in; 10 Hz is plenty for a status line
            return
        try:
            a = decode(sample.payload.to_bytes(), ArmState)
        except DecodeError:
            return
        with self._lock:
            self.quality = a.quality
            self.remote_state = a.remote_state
            self.fri_counters = dict(a.counters)
            self.misses = int(a.counters.get("krc_miss_counter", a.counters.get("missed", 0)))

    def tick(self) -> None:
        with self._lock:
            for t, s, r in self.transitions[self._n_printed:]:
                print(f"[mission] t={t:6.1f}s  -> {s:<6} ({r})", flush=True)
            self._n_printed = len(self.transitions)

    def line(self) -> str:
        with self._lock:
            if not (self.strategy or self.remote_state):
                return ""
            err = f"err {np.median(self.err_mm[-50:]):.1f}mm" if self.err_mm else "err -"
            q = {-1: "?", 0: "UNACC", 1: "BAD", 2: "OK", 3: "PERFECT"}.get(self.quality, "?")
            cyc = self.cycles.line()
            return (f"{self.strategy or '-'} {err} {'rel' if self.reliable else 'unrel'} "
                    f"FRI {self.remote_state}/{q} miss {self.misses}"
                    + (f" | {cyc}" if cyc else ""))

    def summary(self) -> list[str]:
        with self._lock:
            out = []
            if self.transitions:
                out.append("strategy timeline: " + " -> ".join(
                    f"{s}@{t:.1f}s" for t, s, _ in self.transitions))
            if self.err_mm:
                e = np.asarray(self.err_mm)
                out.append(f"tracking error vs truth: median {np.median(e):.1f} mm, p95 "
                           f"{np.percentile(e, 95):.1f} mm over {e.size} samples")
            judged = []
            for c in self.catches:
                own = "SUCCESS" if c.get("success") else "FAILED"
                truth = ("" if "truth_success" not in c else
                         f"; truth: {'SUCCESS' if c['truth_success'] else 'FAILED'} "
                         f"({_truth_error(c)})")
                pe = c.get("pos_err_m", math.nan)
                out.append(f"catch (strategy) {own}: {c.get('reason')} after "
                           f"{c.get('duration_s', 0):.1f} s in Catch; predicted error "
                           f"{1e3 * pe:.1f} mm{truth}")
                if c.get("grabbed", c.get("success")) and "truth_success" in c:
                    judged.append(c)
            if judged:
                bad = [c for c in judged if bool(c.get("success")) != c["truth_success"]]
                out.append(f"grabs: {len(judged)}, strategy agrees with truth in "
                           f"{len(judged) - len(bad)}/{len(judged)}"
                           + ("" if not bad else "; disagreements: " + "; ".join(
                               f"strategy {'SUCCESS' if c.get('success') else 'FAILED'} vs "
                               f"truth {_truth_error(c, ' ')}"
                               for c in bad)))
            if not self.catches:
                out.append("no catch attempted")
            out.extend(self.cycles.summary())
            if self.remote_state:
                out.append(f"FRI: {self.remote_state}, quality {self.quality}, counters "
                           f"{self.fri_counters}")
            return out
