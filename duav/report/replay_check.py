"""Compare the perception of two runs (e.g. two replays of one recording): detections and
the fused estimate, each also against the recorded truth.

``python -m duav.report.replay_check A.mcap B.mcap [--tol-mm 5.0]`` prints a JSON summary
and exits 1 when the detections differ or the estimates differ by more than the tolerance.

Detections are matched by their frame's stamp (``stamp_ns`` = exposure), estimates by
their ``stamp_ns``; truth (``SimDrone``) is interpolated to nothing: the nearest sample
(truth runs at the IMU rate, 5 ms apart).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from duav.runtime.recording import RecordingError, iter_recording
from schemas import DecodeError, decode
from schemas.codec import decode_header

_TYPES = {"MarkerDetection", "Estimate", "SimDrone"}


@dataclass
class Perception:
    """Detections, estimates and truth of one run, keyed by stamp."""

    detections: dict[int, tuple[bool, str, np.ndarray | None]] = field(default_factory=dict)
    estimates: dict[int, tuple[np.ndarray, bool]] = field(default_factory=dict)
    truth_t: list[int] = field(default_factory=list)
    truth_p: list[np.ndarray] = field(default_factory=list)

    def truth_at(self, stamp_ns: int) -> np.ndarray | None:
        if not self.truth_t:
            return None
        ts = np.asarray(self.truth_t)
        i = int(np.clip(np.searchsorted(ts, stamp_ns), 1, len(ts) - 1))
        j = i if abs(ts[i] - stamp_ns) < abs(ts[i - 1] - stamp_ns) else i - 1
        return self.truth_p[j] if abs(ts[j] - stamp_ns) < 20_000_000 else None


def load_perception(path: str | Path) -> Perception:
    out = Perception()
    for _key, _log, _pub, payload in iter_recording(path):
        try:
            t = decode_header(payload)[0].get("_t")
            if t not in _TYPES:
                continue
            m = decode(payload)
        except DecodeError:
            continue
        if t == "MarkerDetection":
            out.detections[m.stamp_ns] = (m.ok, m.reason, m.c_T_m)
        elif t == "Estimate":
            out.estimates[m.stamp_ns] = (np.array(m.g_T_m[:3, 3]), bool(m.reliable))
        else:
            out.truth_t.append(m.stamp_ns)
            out.truth_p.append(np.array(m.g_T_m[:3, 3]))
    order = np.argsort(out.truth_t, kind="stable")
    out.truth_t = [out.truth_t[i] for i in order]
    out.truth_p = [out.truth_p[i] for i in order]
    return out


def _stats_mm(v: list[float]) -> dict[str, float]:
    if not v:
        return {"n": 0}
    a = np.asarray(v) * 1e3
    return {"n": int(a.size), "p50": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


def truth_error(p: Perception) -> dict[str, float]:
    """Position error of the reliable estimates against the nearest truth sample (mm)."""
    errs = []
    for s, (pos, reliable) in p.estimates.items():
        tr = p.truth_at(s)
        if reliable and tr is not None:
            errs.append(float(np.linalg.norm(pos - tr)))
    return _stats_mm(errs)


def compare(a: Perception, b: Perception) -> dict[str, Any]:
    """Detections (same frames, same outcome, pose difference) and estimates (at the same
    stamps: position difference) of two runs, and each run's estimate against truth."""
    common = sorted(set(a.detections) & set(b.detections))
    outcome_diff = [s for s in common if a.detections[s][:2] != b.detections[s][:2]]
    pose_d = []
    for s in common:
        pa, pb = a.detections[s][2], b.detections[s][2]
        if pa is not None and pb is not None:
            pose_d.append(float(np.linalg.norm(pa[:3, 3] - pb[:3, 3])))
    est = sorted(set(a.estimates) & set(b.estimates))
    est_d = [float(np.linalg.norm(a.estimates[s][0] - b.estimates[s][0])) for s in est]
    return {
        "detections": {"a": len(a.detections), "b": len(b.detections), "common": len(common),
                       "ok_a": sum(d[0] for d in a.detections.values()),
                       "ok_b": sum(d[0] for d in b.detections.values()),
                       "outcome_differs": len(outcome_diff),
                       "pose_diff_mm": _stats_mm(pose_d)},
        "estimates": {"a": len(a.estimates), "b": len(b.estimates), "common": len(est),
                      "position_diff_mm": _stats_mm(est_d)},
        "truth_error_mm": {"a": truth_error(a), "b": truth_error(b)},
    }


def verdict(c: dict[str, Any], tol_mm: float) -> list[str]:
    """Why two runs do not agree (empty: they agree within ``tol_mm``)."""
    d, e = c["detections"], c["estimates"]
    why = []
    if d["a"] != d["b"] or d["common"] != d["a"] or d["outcome_differs"]:
        why.append(f"detections differ: {d['a']} vs {d['b']} frames, {d['common']} common, "
                   f"{d['outcome_differs']} with another outcome")
    if d["pose_diff_mm"].get("max", 0.0) > 1e-6:
        why.append(f"detection poses differ by up to {d['pose_diff_mm']['max']:.3g} mm")
    if not e["common"]:
        why.append("no estimate at a common stamp")
    elif e["position_diff_mm"]["max"] > tol_mm:
        why.append(f"estimates differ by up to {e['position_diff_mm']['max']:.3g} mm "
                   f"(> {tol_mm} mm)")
    return why


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.report.replay_check",
                                 description=(__doc__ or "").strip().splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--tol-mm", type=float, default=5.0,
                    help="largest estimate difference at a common stamp (default 5 mm)")
    args = ap.parse_args(argv)
    try:
        c = compare(load_perception(args.a), load_perception(args.b))
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    why = verdict(c, args.tol_mm)
    print(json.dumps({**c, "agree": not why, "why": why}, indent=1))
    return 1 if why else 0


if __name__ == "__main__":
    raise SystemExit(main())
