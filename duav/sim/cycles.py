"""Catch cycles of a (repeating) mission, counted for the launcher's status line and summary.

A *cycle* ends when the strategy leaves Catch after a catch it believes in (then holds,
releases and goes back to Spot in a repeating mission); its time is measured from the end
of the previous cycle (the first from the start).  Every catch *attempt* is judged against
simulation truth when there is one: caught only if the strategy grabbed and -- where the
grabber's physics is simulated (``SimDrone.grabber``) -- the drone was then held
(``SimDrone.attached``; the attach can come a few messages after the strategy's state, so
:meth:`CycleLog.on_truth` upgrades the last grab when it does), else if the true flange was
within the grabber's 1 cm of the true marker.  An attempt the strategy aborted is a failure
even where the flange touched.  Pure bookkeeping: the caller feeds strategy states and truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: the grabber's tolerance used for the truth verdict when the drone reports no attach
GRAB_TOL_M = 0.01


@dataclass
class CycleLog:
    """Attempts and cycles; ``t_s`` are seconds since the start of the run."""

    attempts: list[dict[str, Any]] = field(default_factory=list)
    cycles: list[dict[str, Any]] = field(default_factory=list)
    _strategy: str = ""
    _last_end_s: float = 0.0
    _seen: set[int] = field(default_factory=set)
    _closed: set[int] = field(default_factory=set)  # catch stamps that ended a cycle
    _attached: bool = False

    def on_state(self, t_s: float, strategy: str, reason: str, catch: dict[str, Any] | None,
                 truth: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """A strategy state.  ``truth``: ``{"attached": bool, "pos_err_m": float, ...}`` at
        its arrival, or None.  Returns the new attempt record if this state reports one."""
        new = None
        stamp = catch.get("stamp_ns") if catch else None
        if catch and isinstance(stamp, int) and stamp not in self._seen:
            self._seen.add(stamp)
            new = {"t_s": round(t_s, 3), "success": bool(catch.get("success")),
                   "reason": catch.get("reason", ""), "duration_s": catch.get("duration_s")}
            if truth is not None:
                pe = float(truth.get("pos_err_m", np.nan))
                # held: the truth with this state says so, or the truth seen by on_truth
                # (another thread's newer message may have come first)
                held = bool(truth.get("attached", False)) or (new["success"] and self._attached)
                new["truth_attached"] = held
                new["truth_pos_err_mm"] = round(pe * 1e3, 2)
                new["truth_success"] = new["success"] and (
                    held if truth.get("grabber") else (held or pe <= GRAB_TOL_M))
            self.attempts.append(new)
        # A cycle ends on the state after a believed catch: seen as the transition out of
        # Catch, or -- where that transition was lost (a remote host's link; the state is
        # re-published every state period with its reason and last catch) -- as the first
        # state whose last catch is a success that has not ended a cycle yet.
        done = strategy in ("idle", "spot") and "success" in reason and not (
            isinstance(stamp, int) and stamp in self._closed)
        seen_exit = strategy != self._strategy and self._strategy == "catch"
        late = bool(catch and catch.get("success") and isinstance(stamp, int))
        if done and (seen_exit or late):
            if isinstance(stamp, int):
                self._closed.add(stamp)
            in_cycle = [a for a in self.attempts if a["t_s"] >= self._last_end_s]
            for a in in_cycle:
                a["cycle"] = len(self.cycles) + 1
            self.cycles.append({"n": len(self.cycles) + 1, "end_s": round(t_s, 3),
                                "cycle_s": round(t_s - self._last_end_s, 3),
                                "attempts": len(in_cycle),
                                "truth_caught": any(a.get("truth_success", a["success"])
                                                    for a in in_cycle)})
            self._last_end_s = t_s
        self._strategy = strategy
        return new

    def on_truth(self, attached: bool) -> bool:
        """The simulated drone's ``attached`` (every truth message, or its changes).  When it
        becomes held, the last grab (an attempt the strategy believes in) was a catch:
        returns True if that upgraded an attempt."""
        rising = attached and not self._attached
        self._attached = attached
        if not rising:
            return False
        last = next((a for a in reversed(self.attempts) if a["success"]), None)
        if last is None or last.get("truth_attached"):
            return False
        last["truth_attached"] = last["truth_success"] = True
        n = last.get("cycle")
        if n is not None:
            self.cycles[n - 1]["truth_caught"] = True
        return True

    # -- figures -----------------------------------------------------------------------------
    @property
    def catches(self) -> int:
        """Attempts caught against truth (the strategy's verdict without truth)."""
        return sum(bool(a.get("truth_success", a["success"])) for a in self.attempts)

    @property
    def failures(self) -> int:
        return len(self.attempts) - self.catches

    def cycle_times_s(self) -> list[float]:
        return [c["cycle_s"] for c in self.cycles]

    def line(self) -> str:
        """Status-line fragment, '' before the first attempt."""
        if not self.attempts:
            return ""
        last = f" last {self.cycles[-1]['cycle_s']:.1f}s" if self.cycles else ""
        return (f"cycles {len(self.cycles)} catches {self.catches} "
                f"fail {self.failures}{last}")

    def summary(self) -> list[str]:
        if not self.attempts:
            return []
        out = [f"cycles: {len(self.cycles)} completed; catch attempts {len(self.attempts)}: "
               f"{self.catches} caught, {self.failures} failed (against truth where known)"]
        ts = self.cycle_times_s()
        if ts:
            out.append("cycle times: " + ", ".join(f"{t:.1f}" for t in ts)
                       + f" s (median {float(np.median(ts)):.1f} s)")
        return out
