"""occlusion: the thesis experiment 4.2.2 three ways — GTSAM fusion, the thesis EKF, vision only.

Runs ``graphs/occlusion.yaml`` (the marker moves 25 cm in Y and back, occluded between A
and B, the arm follows at the stalk distance) once per estimator through the launcher,
then builds the comparison report (thesis table 4.1: maximum arm velocity, maximum
arm-marker relative velocity, maximum arm acceleration; figure 4.4: Y against time) with
``duav.report``.  Expected, as the thesis found: with the IMU the arm tracks through the
occlusion and its peaks are lower than vision only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
ESTIMATORS = ("gtsam", "ekf", "vision_only")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=32.0, help="seconds per run")
    p.add_argument("--graph", default=str(REPO / "graphs" / "occlusion.yaml"))
    p.add_argument("--report-dir", default="bench-results/occlusion",
                   help="where the comparison report and recordings go")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from duav.report.build import build_compare

    out = Path(args.report_dir)
    out.mkdir(parents=True, exist_ok=True)
    dur = 14.0 if args.smoke else args.duration
    recs = []
    for est in ESTIMATORS:
        rec = out / f"occlusion-{est}.mcap"
        cmd = [sys.executable, str(REPO / "launcher.py"), args.graph, "--duration", str(dur),
               "--record", str(rec), "--quiet", "--status-period", "0",
               "--set", f"fusion.estimator={est}"]
        print(f"  running {est} ({dur:g} s)", file=sys.stderr, flush=True)
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=dur + 120)
        if p.returncode != 0:
            raise RuntimeError(f"{est} run failed ({p.returncode}):\n{p.stderr[-3000:]}")
        recs.append(rec)
    page = build_compare(recs, list(ESTIMATORS), out)
    rows = [{k: v for k, v in r.items() if k != "recording"}
            for r in json.loads((out / "table4_1.json").read_text())]
    return {"rows": rows, "report": str(page), "recordings": [str(r) for r in recs]}
