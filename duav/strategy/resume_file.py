"""What a restarted strategy operator resumes from: the grabber and the hold of a caught drone.

The grabber (an electromagnet at the flange) keeps its last command while the strategy's
process restarts; a restarted operator that started with it open would drop the drone it
had caught.  The strategy node keeps the grabber's state, the end of the hold and the last
catch summary in this small JSON file -- written on every transition and grabber change
(a few per catch cycle), atomically (a temporary file renamed over it) -- and reads it only
when the launcher restarts it.  A first start overwrites it; a clean stop removes it.

The file is the node's own (one per launcher process: its pid is in the default name), so
two graphs on one host never share one.  Read as a boundary: a missing, unreadable or
malformed file resumes with the grabber open, and says why.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from duav.strategy.operator import StrategyOperator


@dataclass(frozen=True)
class HeldState:
    """The grabber as the previous operator left it.

    engaged : the grabber closed (a caught drone held)
    hold_until_ns : when the hold ends and the drone is released, on the operator's clock
        (None: no release scheduled -- still retreating, or a mission without release)
    catch : the last catch summary (``CatchOutcome.summary()``), or None
    """

    engaged: bool
    hold_until_ns: int | None = None
    catch: dict[str, Any] | None = None


class ResumeFile:
    """The node's resume state on disk (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @classmethod
    def for_node(cls, prefix: str, node_id: str, launcher_pid: int | None = None
                 ) -> ResumeFile:
        """``<tmp>/duav-strategy-<prefix>-<node>-<launcher pid>.json`` (default: the parent
        process, the launcher that restarts this node)."""
        pid = os.getppid() if launcher_pid is None else launcher_pid
        safe = f"{prefix}-{node_id}".replace("/", "_")
        return cls(Path(tempfile.gettempdir()) / f"duav-strategy-{safe}-{pid}.json")

    def save(self, state: HeldState) -> None:
        doc = {"engaged": bool(state.engaged), "hold_until_ns": state.hold_until_ns,
               "catch": state.catch}
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(doc, default=float))
        os.replace(tmp, self.path)

    def load(self) -> tuple[HeldState | None, str]:
        """The saved state, or (None, why not)."""
        try:
            doc = json.loads(self.path.read_text())
        except FileNotFoundError:
            return None, f"{self.path}: no resume file"
        except (OSError, ValueError) as exc:
            return None, f"{self.path}: unreadable ({exc})"
        if not isinstance(doc, dict):
            return None, f"{self.path}: not a JSON object"
        engaged, until, catch = doc.get("engaged"), doc.get("hold_until_ns"), doc.get("catch")
        if not isinstance(engaged, bool):
            return None, f"{self.path}: field 'engaged' = {engaged!r}: allowed true or false"
        if until is not None and (isinstance(until, bool) or not isinstance(until, int)):
            return None, (f"{self.path}: field 'hold_until_ns' = {until!r}: allowed an "
                          "integer (ns) or null")
        if catch is not None and not isinstance(catch, dict):
            return None, f"{self.path}: field 'catch' = {catch!r}: allowed an object or null"
        return HeldState(engaged, until, catch), "ok"

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def start_operator(op: StrategyOperator, restarts: int, now_ns: int, file: ResumeFile
                   ) -> tuple[bool, str, HeldState | None]:
    """Start ``op``: at the first start (``restarts`` 0) Idle -> Spot; at a restart it
    resumes -- from the arm's measured pose, and with the grabber kept closed on a drone
    the previous operator had caught (``file``).  Returns (ok, why, the state resumed)."""
    if not restarts:
        ok, why = op.request({"cmd": "start"}, now_ns)
        return ok, why, None
    held, why_not = file.load()
    holding = held is not None and held.engaged
    ok, why = op.resume(now_ns, holding, held.hold_until_ns if held is not None else None)
    if not holding:
        why = f"{why} (grabber open: {why_not if held is None else 'it was open'})"
    return ok, why, held
