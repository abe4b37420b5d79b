"""docking: catch success and time to catch over seeded gusting hovers, plus the latency and
memory budget of the real graph.

Two parts, each beside its baseline in the same run:

* **catch** (in-process mission on a simulated clock, :mod:`duav.sim.mission`): ``--runs``
  seeded missions with a hovering, gusting drone; ours (the catch aims at the *predicted*
  pose, re-seeded from fresh estimates) beside the thesis's rule (save the last reliable pose
  and approach it).  Success = the grabber within 1 cm of the marker **against truth**;
  ``time_to_catch_s`` from the mission start (the drone arrives after ~9 s), ``catch_s`` from
  entering Catch to the grab, ``attempts_mean`` catch attempts per mission (a failed one is
  retreated from and retried).
* **graph** (``--graph-runs`` runs of ``graph.yaml`` through the launcher, real processes on
  Zenoh): per-stage latency from the messages' traces (exposure → image → detection →
  estimate → setpoint → FRI command; the goal is image arrival → setpoint < 15 ms p99),
  the resident memory of every node (whole graph < 2 GB, no node growing), catch outcome
  against the recorded truth, and FRI misses.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from duav.bench.common import percentiles
from duav.sim.drone import DroneConfig
from duav.sim.mission import MissionConfig, run_mission
from duav.strategy import StrategyConfig, catch_error

REPO = Path(__file__).resolve().parents[2]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=20, help="seeded in-process missions per variant")
    p.add_argument("--gust-m", type=float, default=0.01, help="gust RMS per horizontal axis")
    p.add_argument("--graph-runs", type=int, default=2, help="runs of graph.yaml (0: none)")
    p.add_argument("--graph-duration", type=float, default=40.0, help="seconds per graph run")
    p.add_argument("--graph", default=str(REPO / "graph.yaml"))


def _hover(seed: int, gust_m: float) -> DroneConfig:
    # The default approach, then a gusting hover at the docking point.
    return DroneConfig(motion="waypoints", seed=seed,
                       waypoints=[(0, 1.30, 0.12, 0.52), (4, 1.30, 0.12, 0.52),
                                  (9, 0.76, 0.0, 0.45)],
                       gust_amplitude_m=gust_m, gust_bandwidth_hz=0.5)


def catch_part(args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    variants = {"ours (predicted, tracked)": "tracked", "thesis (saved pose)": "saved"}
    rows, detail = [], {}
    n = 1 if args.smoke else args.runs
    for label, aim in variants.items():
        results = []
        t0 = time.perf_counter()
        for seed in range(1, n + 1):
            cfg = MissionConfig(seed=seed, duration_s=12.0 if args.smoke else 30.0,
                                drone=_hover(seed, args.gust_m),
                                strategy=StrategyConfig(d_stalk_m=0.40, d_prey_m=0.25,
                                                        spot_position_m=(0.28, 0.0, 0.50),
                                                        catch_aim=aim))
            r = run_mission(cfg).summary()
            results.append(r)
            print(f"  {label} seed {seed}: success {r['success']} "
                  f"t {r['time_to_catch_s']:.1f} s", file=sys.stderr, flush=True)
        ok = [r for r in results if r["success"]]
        # the grab each successful mission ended with (the operator stops after a grab it
        # believes in; earlier attempts of the same mission failed and were retried)
        good = [next(c for c in r["catches"] if c["success"] and c["truth_pos_err_m"] <= 0.01)
                for r in ok]
        errs = [c["truth_pos_err_m"] * 1e3 for r in results for c in r["catches"]
                if c["success"]]
        rows.append({
            "part": "catch", "variant": label, "runs": n,
            "success_%": 100.0 * len(ok) / n,
            "time_to_catch_s_p50": float(np.median([r["time_to_catch_s"] for r in ok]))
            if ok else float("nan"),
            "catch_s_p50": float(np.median([c["duration_s"] for c in good]))
            if good else float("nan"),
            "attempts_mean": float(np.mean([len(r["catches"]) for r in results])),
            # truth error of every grab the operator declared (successful missions or not)
            "grab_err_mm_p50": float(np.median(errs)) if errs else float("nan"),
            "grab_err_mm_max": float(np.max(errs)) if errs else float("nan"),
            "wall_s": time.perf_counter() - t0,
        })
        detail[label] = results
    return rows, detail


def _nearest(ts: np.ndarray, t: float) -> int:
    i = int(np.searchsorted(ts, t))
    return min(max(i, 0), len(ts) - 1)


def analyse_graph_run(path: Path) -> dict[str, Any]:
    from duav.report.analysis import memory_trend, stage_latencies
    from duav.report.load import load_run

    run = load_run(path)
    out: dict[str, Any] = {"recording": str(path), "duration_s": run.duration_s}
    lat = stage_latencies(run.traces.get(next((k for k in run.traces if
                                               k.endswith("arm/setpoint")), ""), []))
    # Every consecutive stage pair on the setpoints' traces (exposure -> image -> image_rx ->
    # detection -> fusion_rx -> estimate -> estimate_rx -> setpoint).
    out["stages_ms"] = {k: percentiles(v, (50, 99)) for k, v in lat.items()}
    # Image arrival -> the setpoint that uses it: sum along each setpoint's trace.
    sp_key = next((k for k in run.traces if k.endswith("arm/setpoint")), None)
    if sp_key:
        d = [(tr["setpoint"] - tr["image_rx"]) / 1e6 for tr in run.traces[sp_key]
             if "setpoint" in tr and "image_rx" in tr]
        # A setpoint reuses the latest estimate; count each image once (its first setpoint).
        firsts: dict[int, float] = {}
        for tr in run.traces[sp_key]:
            if "image_rx" in tr and "setpoint" in tr:
                firsts.setdefault(tr["image_rx"], (tr["setpoint"] - tr["image_rx"]) / 1e6)
        out["image_rx -> setpoint"] = percentiles(list(firsts.values()) or d, (50, 99))
    mem = {}
    for node, h in run.health.items():
        m = memory_trend(node, np.asarray(h.t), np.asarray(h.rss_mb))
        mem[node] = {"max_mb": m.max_mb, "slope_mb_per_min": m.slope_mb_per_min}
    out["memory"] = mem
    out["rss_total_max_mb"] = float(sum(v["max_mb"] for v in mem.values()
                                        if np.isfinite(v["max_mb"])))
    if run.strategy is not None:
        out["strategies"] = list(dict.fromkeys(run.strategy.strategy))
    # Each catch against truth: flange truth vs marker truth at the grab time.
    catches = []
    seen: set[int] = set()
    for _t, c in (run.strategy.catches if run.strategy is not None else []):
        ts = c.get("stamp_ns")
        if ts is None or ts in seen:
            continue
        seen.add(ts)
        c = dict(c)
        if run.truth is not None and run.sim_arm is not None:
            t = run.sec(ts)
            g_T_m = run.truth.g_T_m[_nearest(np.asarray(run.truth.t), t)]
            g_T_h = run.sim_arm.g_T_h[_nearest(np.asarray(run.sim_arm.t), t)]
            pe, ae = catch_error(g_T_h, g_T_m)
            c["truth_pos_err_m"], c["truth_ang_err_rad"] = float(pe), float(ae)
        catches.append(c)
    out["catches"] = catches
    out["caught"] = any(c.get("success") and c.get("truth_pos_err_m", 1.0) <= 0.01
                        for c in catches)
    if run.arm is not None:
        out["fri_counters"] = run.arm.counters
    return out


def graph_part(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    n = min(1, args.graph_runs) if args.smoke else args.graph_runs
    rows, detail = [], []
    for i in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            rec = Path(tmp) / f"docking-{i}.mcap"
            dur = 25.0 if args.smoke else args.graph_duration
            cmd = [sys.executable, str(REPO / "launcher.py"), args.graph, "--duration",
                   str(dur), "--record", str(rec), "--status-period", "5", "--quiet",
                   "--set", f"drone_sim.drone.seed={i + 1}",
                   "--set", f"drone_sim.imu.seed={i + 1}"]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                               timeout=dur + 120)
            r = analyse_graph_run(rec) if rec.exists() else {"error": "no recording"}
            r["launcher_exit"] = p.returncode
            r["launcher_tail"] = p.stderr.splitlines()[-15:]
            r["wall_s"] = time.perf_counter() - t0
        detail.append(r)
        lat = r.get("image_rx -> setpoint", {})
        rows.append({"part": "graph", "variant": f"run {i + 1}", "runs": 1,
                     "success_%": 100.0 if r.get("caught") else 0.0,
                     "image_to_setpoint_ms_p50": lat.get("p50", float("nan")),
                     "image_to_setpoint_ms_p99": lat.get("p99", float("nan")),
                     "rss_total_mb": r.get("rss_total_max_mb", float("nan")),
                     "exit": r["launcher_exit"]})
    return rows, detail


def run(args: argparse.Namespace) -> dict[str, Any]:
    rows, catch_detail = catch_part(args)
    graph_rows, graph_detail = graph_part(args) if args.graph_runs else ([], [])
    return {"rows": rows + graph_rows, "catch": catch_detail, "graph": graph_detail}
